"""The simulated graph on a full Jazzy install (`ros2 launch kinova_torque_ctrl sim.launch.py`):
sim_bridge, task_qp, inner_loop (and the recorder with record:=true), parameters from the
package's config/gen3_sim.yaml, sim time from the bridge's /clock.

    ros2 launch kinova_torque_ctrl sim.launch.py compensator:=ET payload:=1.25 record:=true

One description with `ktc bringup` (`apps.bringup.plan_graph`): the same nodes, the same
params files, the same checks (a choice the nodes would refuse ends the launch before any
node starts), and the arguments written per node, under each node's own section of a params
file passed last. They must be: launch_ros writes a `parameters=[{...}]` dict under `/**`
(Jazzy, `Node._create_params_file_from_dict`, when the node has no namespace), and a params
file's `inner_loop:` section wins over `/**` whatever the order, so `compensator:=ET` given
that way ran PF. test/test_launch.py feeds the nodes these files through rcl's own parser.

As `ktc bringup` does: a control node that exits ends the launch; the recorder exiting (a
full disk ends its recording) leaves the control graph running. One graph per
namespace of a ROS domain (two arms in one domain: `namespace:=arm1` and `namespace:=arm2`,
README "Two arms"; each node in the namespace, with its own arm1/clock and the config's
sections qualified by it): give each its own namespace or ROS_DOMAIN_ID (`ktc bringup`
picks a free one; `ros2 launch` takes the environment's); a second graph's bridge refuses to
run (exit 4, naming the nodes already there) before it publishes anything.
"""

import os
import tempfile
from pathlib import Path

from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch_ros.actions import Node

from kinova_torque_ctrl.apps.bringup import GraphOptions, plan_graph
from launch import LaunchDescription

PACKAGE = "kinova_torque_ctrl"


def _flag(context, name):
    value = context.launch_configurations[name].strip().lower()
    if value not in ("true", "false"):
        raise ValueError(f"{name}:={value}: true or false")
    return value == "true"


def _config(context):
    """The `config` argument: a params file in place of the package's (empty: the package's)."""
    path = context.launch_configurations["config"].strip()
    return Path(path).expanduser() if path else None


def _namespace(context):
    """The `namespace` argument under any namespace pushed around this launch file
    (PushRosNamespace), absolute as launch_ros makes it; `plan_graph` checks it."""
    arg = context.launch_configurations["namespace"].strip()
    pushed = (context.launch_configurations.get("ros_namespace") or "").rstrip("/")
    return arg if arg.startswith("/") else f"{pushed}/{arg}"


def _nodes(context):
    arg = context.launch_configurations
    plan = plan_graph(GraphOptions(
        compensator=arg["compensator"].strip(), payload=float(arg["payload"]),
        duration=float(arg["duration"]), stepping=arg["stepping"].strip(),
        record=_flag(context, "record"), namespace=_namespace(context),
        config=_config(context)))
    overrides = os.path.join(tempfile.mkdtemp(prefix="ktc_sim_launch_"), "overrides.yaml")
    with open(overrides, "w") as f:
        f.write(plan.overrides_yaml())
    # In a namespace, the config files with their node sections qualified by it.
    files = plan.params_files(os.path.dirname(overrides))

    def node(name):
        # A control node's exit stops the graph; the recorder's does not (an observer).
        stop = None if name == "recorder" else Shutdown(reason=f"{name} exited")
        return Node(package=PACKAGE, executable=name, name=name, output="screen",
                    namespace=plan.namespace or None, remappings=list(plan.remaps),
                    parameters=[*(str(files[f]) for f in plan.files[name]), overrides],
                    on_exit=stop)

    # /tf: the package publishes none (tf2_msgs is not among the wheels it is tested with);
    # on a full install robot_state_publisher makes /tf of every link from /joint_states and
    # the URDF (README, "Visualise"), for RViz's RobotModel and TF displays. To run it with
    # the graph, add to the list returned below:
    #   Node(package="robot_state_publisher", executable="robot_state_publisher",
    #        namespace=plan.namespace or None, remappings=list(plan.remaps),
    #        parameters=[{"robot_description": default_urdf().read_text(),
    #                     "use_sim_time": True}])
    # (default_urdf from kinova_torque_ctrl.core.paths: the text the bridge publishes on
    # robot_description; /joint_states names the URDF's joints, test_visualisation.py).
    return [node(n) for n in plan.nodes]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("compensator", default_value="PF",
                              description="inner loop: ID, PF or ET"),
        DeclareLaunchArgument("payload", default_value="0.0",
                              description="kg at the tool, unknown to the model"),
        DeclareLaunchArgument("stepping", default_value="lockstep",
                              description="lockstep or realtime"),
        DeclareLaunchArgument("duration", default_value="0.0",
                              description="s of sim time, 0: forever"),
        DeclareLaunchArgument("record", default_value="false",
                              description="record the graph to bags/"),
        DeclareLaunchArgument("config", default_value="",
                              description="params file in place of the package's "
                                          "config/gen3_sim.yaml"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="the graph's ROS namespace (two arms: arm1, arm2)"),
        OpaqueFunction(function=_nodes),
    ])
