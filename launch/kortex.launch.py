"""The graph on the real Gen3 (`ros2 launch kinova_torque_ctrl kortex.launch.py`): kortex_bridge
(Kortex low-level torque servoing), task_qp, inner_loop (and the recorder with record:=true),
in real time: the arm sets the pace and the stamps are the wall clock (no /clock, no sim
time).

    ros2 launch kinova_torque_ctrl kortex.launch.py ip:=192.168.1.10 compensator:=PF
    ros2 launch kinova_torque_ctrl kortex.launch.py emulated:=true record:=true   # no robot

Parameters (`apps.bringup.plan_graph`, the one description `ktc bringup --kortex` uses):
every node gets config/gen3_sim.yaml (the gains, the task, the reference); on the real arm
the bridge and the control nodes then config/gen3_kortex.yaml (the arm's address and
limits, real-time stepping, SCHED_FIFO priorities: README, "Real time"); then this launch's
choices, last, per node (see launch/sim.launch.py for why per node).

payload: the kg at the tool that the model does not know. With emulated:=true it is the
emulated arm's payload; on the real arm it is what you mounted, and it goes only into the
bag's metadata (`ktc.payload_kg`: the analysis compares u_r with it).

As `ktc bringup --kortex` does: a control node that exits ends the launch (the bridge's
cyclic process has by then returned the arm to position mode); the recorder exiting (a full
disk ends its recording) leaves the control graph running. One graph per namespace of a
ROS domain (`namespace:=arm1`: README "Two arms"): the bridge refuses to start (exit 4,
naming the nodes already there) before it touches the arm.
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
    """The nodes of `plan_graph` (the one description `ktc bringup --kortex` uses), with
    this launch's choices under each node's own section of a params file passed last."""
    arg = context.launch_configurations
    emulated, compensator = _flag(context, "emulated"), arg["compensator"].strip()
    plan = plan_graph(GraphOptions(
        compensator=compensator, payload=float(arg["payload"]),
        duration=float(arg["duration"]), stepping="realtime", record=_flag(context, "record"),
        bag_name=f"{'emulated' if emulated else 'gen3'}_{compensator}", kortex=True,
        emulated=emulated, params={"kortex_bridge": {"ip": arg["ip"].strip()}},
        namespace=_namespace(context),
        config=_config(context)))
    overrides = os.path.join(tempfile.mkdtemp(prefix="ktc_kortex_launch_"), "overrides.yaml")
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

    return [node(n) for n in plan.nodes]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("ip", default_value="192.168.1.10",
                              description="the arm's address (Kinova's factory default)"),
        DeclareLaunchArgument("compensator", default_value="PF",
                              description="inner loop: ID, PF or ET"),
        DeclareLaunchArgument("payload", default_value="0.0",
                              description="kg at the tool, unknown to the model (emulated: "
                                          "the emulated arm's; real arm: for the bag)"),
        DeclareLaunchArgument("record", default_value="false",
                              description="record the graph to bags/"),
        DeclareLaunchArgument("emulated", default_value="false",
                              description="true: the MuJoCo-emulated arm, no robot"),
        DeclareLaunchArgument("config", default_value="",
                              description="params file in place of the package's "
                                          "config/gen3_sim.yaml"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="the graph's ROS namespace (two arms: arm1, arm2)"),
        DeclareLaunchArgument("duration", default_value="0.0",
                              description="s of torque control, then a clean stop (0: "
                                          "until Ctrl-C)"),
        OpaqueFunction(function=_nodes),
    ])
