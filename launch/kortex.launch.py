"""The graph on the real Gen3 (`ros2 launch kinova_torque_ctrl kortex.launch.py`): kortex_bridge
(Kortex low-level torque servoing), task_qp, inner_loop (and the recorder with record:=true),
in real time: the arm sets the pace and the stamps are the wall clock (no /clock, no sim
time).

    ros2 launch kinova_torque_ctrl kortex.launch.py ip:=192.168.1.10 compensator:=PF
    ros2 launch kinova_torque_ctrl kortex.launch.py emulated:=true record:=true   # no robot

Parameters (`cli.bringup.plan.launch_plan`, through `plan_graph`, the one description `ktc
bringup --kortex` uses): every node gets config/gen3_sim.yaml (the gains, the task, the
reference); on the real arm the bridge and the control nodes then config/gen3_kortex.yaml
(the arm's address and limits, real-time stepping, SCHED_FIFO priorities: docs/realtime.md,
docs/gen3.md); then this launch's choices, last, per node (see launch/sim.launch.py for why
per node).

payload: the kg at the tool that the model does not know. With emulated:=true it is the
emulated arm's payload; on the real arm it is what you mounted, and it goes only into the
bag's metadata (`ktc.payload_kg`: the analysis compares u_r with it).

As `ktc bringup --kortex` does: a control node that exits ends the launch (the bridge's
cyclic process has by then returned the arm to position mode); the recorder exiting (a full
disk ends its recording) leaves the control graph running. One graph per namespace of a
ROS domain (`namespace:=arm1`: docs/simulation.md, "Two arms"): the bridge refuses to start (exit 4,
naming the nodes already there) before it touches the arm.
"""

import tempfile

from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch_ros.actions import Node

from kinova_torque_ctrl.cli.bringup.plan import launch_plan
from launch import LaunchDescription


def _nodes(context):
    """The nodes of `launch_plan` (the one description `ktc bringup --kortex` uses), with this
    launch's choices under each node's own section of a params file passed last."""
    plan = launch_plan("kortex.launch.py", context.launch_configurations)
    nodes = plan.launch_nodes(tempfile.mkdtemp(prefix="ktc_kortex_launch_"))
    # A control node's exit stops the graph; the recorder's does not (an observer).
    return [Node(**kw, output="screen",
                 on_exit=None if n == "recorder" else Shutdown(reason=f"{n} exited"))
            for n, kw in nodes]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("ip", default_value="192.168.1.10",
                              description="the arm's address (Kinova's factory default)"),
        DeclareLaunchArgument("compensator", default_value="PF",
                              description="inner loop: ID, PF, ET or HY (the hybrid)"),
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
        DeclareLaunchArgument("single_loop", default_value="false",
                              description="the task QP and the inner loop in the bridge's "
                                          "cyclic process, called each cycle"),
        DeclareLaunchArgument("duration", default_value="0.0",
                              description="s of torque control, then a clean stop (0: "
                                          "until Ctrl-C)"),
        OpaqueFunction(function=_nodes),
    ])
