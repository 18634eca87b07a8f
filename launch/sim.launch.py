"""The simulated graph on a full Jazzy install (`ros2 launch kinova_torque_ctrl sim.launch.py`):
sim_bridge, task_qp, inner_loop (and the recorder with record:=true), parameters from the
package's config/gen3_sim.yaml, sim time from the bridge's /clock.

    ros2 launch kinova_torque_ctrl sim.launch.py compensator:=ET payload:=1.25 record:=true

One description with `ktc bringup` (`cli.bringup.plan.launch_plan`, through `plan_graph`): the
same nodes, the same params files, the same checks (a choice the nodes would refuse ends the
launch before any node starts), and the arguments written per node, under each node's own
section of a params file passed last. They must be: launch_ros writes a `parameters=[{...}]`
dict under `/**` (Jazzy, `Node._create_params_file_from_dict`, when the node has no
namespace), and a params file's `inner_loop:` section wins over `/**` whatever the order, so
`compensator:=ET` given that way ran PF. test/graph/test_launch.py feeds the nodes these files
through rcl's own parser.

As `ktc bringup` does: a control node that exits ends the launch; the recorder exiting (a
full disk ends its recording) leaves the control graph running. One graph per
namespace of a ROS domain (two arms in one domain: `namespace:=arm1` and `namespace:=arm2`,
docs/simulation.md, "Two arms"; each node in the namespace, with its own arm1/clock and the
config's sections qualified by it): give each its own namespace or ROS_DOMAIN_ID (`ktc bringup`
picks a free one; `ros2 launch` takes the environment's); a second graph's bridge refuses to
run (exit 4, naming the nodes already there) before it publishes anything.
"""

import tempfile

from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch_ros.actions import Node

from kinova_torque_ctrl.cli.bringup.plan import launch_plan
from launch import LaunchDescription


def _nodes(context):
    """The nodes of `launch_plan` (the one description `ktc bringup` uses), with this
    launch's choices under each node's own section of a params file passed last."""
    plan = launch_plan("sim.launch.py", context.launch_configurations)
    nodes = plan.launch_nodes(tempfile.mkdtemp(prefix="ktc_sim_launch_"))
    # /tf: the package publishes none (tf2_msgs is not among the wheels it is tested with);
    # on a full install robot_state_publisher makes /tf of every link from /joint_states and
    # the URDF (docs/simulation.md, "Visualise"), for RViz's RobotModel and TF displays. To
    # run it with the graph, add to the list returned below:
    #   Node(package="robot_state_publisher", executable="robot_state_publisher",
    #        namespace=plan.namespace or None, remappings=list(plan.remaps),
    #        parameters=[{"robot_description": default_urdf().read_text(),
    #                     "use_sim_time": True}])
    # (default_urdf from kinova_torque_ctrl.core.paths: the text the bridge publishes on
    # robot_description; /joint_states names the URDF's joints, test_visualisation.py).
    # A control node's exit stops the graph; the recorder's does not (an observer).
    return [Node(**kw, output="screen",
                 on_exit=None if n == "recorder" else Shutdown(reason=f"{n} exited"))
            for n, kw in nodes]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("compensator", default_value="PF",
                              description="inner loop: ID, PF, ET or HY (the hybrid)"),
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
        DeclareLaunchArgument("single_loop", default_value="false",
                              description="the task QP and the inner loop in the bridge's "
                                          "process, called each cycle"),
        OpaqueFunction(function=_nodes),
    ])
