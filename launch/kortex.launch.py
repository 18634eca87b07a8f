"""The graph on the real Gen3 (`ros2 launch kinova_torque_ctrl kortex.launch.py`): kortex_bridge
(Kortex low-level torque servoing), task_qp, inner_loop (and the recorder with record:=true),
in real time: the arm sets the pace and the stamps are the wall clock (no /clock, no sim
time).

    ros2 launch kinova_torque_ctrl kortex.launch.py ip:=192.168.1.10 compensator:=PF
    ros2 launch kinova_torque_ctrl kortex.launch.py emulated:=true record:=true   # no robot

Parameters: every node gets config/gen3_sim.yaml (the gains, the task, the reference); the
control nodes then config/gen3_kortex.yaml (the arm's address and limits, real-time
stepping, SCHED_FIFO priorities: README, "Real time"); then this launch's choices, last.

The choices are written per node, under each node's own section of a params file of their
own (as `ktc bringup` does): a section `inner_loop:` of a params file wins over its `/**`
section whatever the order of the files, and launch_ros writes a `parameters=[{...}]` dict
under `/**` unless the node is given a namespace (Jazzy's launch_ros,
`Node._create_params_file_from_dict`), and rcl puts a plain `-p name:=value` under `/**`; so
`compensator:=ET` passed either way would lose against gen3_sim.yaml's `inner_loop:
compensator: PF`. A later file's `inner_loop:` section overrides the earlier one's.

payload: the kg at the tool that the model does not know. With emulated:=true it is the
emulated arm's payload; on the real arm it is what you mounted, and it goes only into the
bag's metadata (`ktc.payload_kg`: the analysis compares u_r with it).

As `ktc bringup --kortex` does: a control node that exits ends the launch (the bridge's
cyclic process has by then returned the arm to position mode); the recorder exiting (a full
disk ends its recording) leaves the control graph running. One graph per ROS domain: the
bridge refuses to start (exit 4, naming the nodes already there) before it touches the arm.
"""

import os
import tempfile

import yaml
from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "kinova_torque_ctrl"
CONTROL = ("kortex_bridge", "task_qp", "inner_loop")
COMPENSATORS = ("ID", "PF", "ET")


def _flag(context, name):
    value = context.launch_configurations[name].strip().lower()
    if value not in ("true", "false"):
        raise ValueError(f"{name}:={value}: true or false")
    return value == "true"


def _overrides(context):
    """This launch's choices, each under the section of the node it is for."""
    compensator = context.launch_configurations["compensator"].strip()
    if compensator not in COMPENSATORS:
        raise ValueError(f"compensator:={compensator}: one of {', '.join(COMPENSATORS)}")
    payload = float(context.launch_configurations["payload"])
    duration = float(context.launch_configurations["duration"])
    if not payload >= 0 or not duration >= 0:
        raise ValueError("payload and duration: >= 0")
    emulated = _flag(context, "emulated")
    realtime = {"use_sim_time": False, "stepping": "realtime"}
    return {
        "kortex_bridge": {**realtime, "emulated": emulated,
                          "ip": context.launch_configurations["ip"].strip(),
                          "duration": duration, "plant": {"payload": {"mass": payload}}},
        "task_qp": dict(realtime),
        "inner_loop": {**realtime, "compensator": compensator},
        "recorder": {"use_sim_time": False,
                     "name": f"{'emulated' if emulated else 'gen3'}_{compensator}"},
        # Not started: the recorder describes the run from these sections (the bag's
        # ktc.stepping and ktc.payload_kg), as it does for `ktc bringup --kortex`.
        "sim_bridge": {"stepping": "realtime", "plant": {"payload": {"mass": payload}}},
    }


def _nodes(context):
    share = get_package_share_directory(PACKAGE)
    sim = os.path.join(share, "config", "gen3_sim.yaml")
    arm = os.path.join(share, "config", "gen3_kortex.yaml")
    over = _overrides(context)
    folder = tempfile.mkdtemp(prefix="ktc_kortex_launch_")
    overrides = os.path.join(folder, "overrides.yaml")
    with open(overrides, "w") as f:
        yaml.safe_dump({node: {"ros__parameters": p} for node, p in over.items()}, f)
    record = _flag(context, "record")

    def node(name):
        # The recorder, an observer, does not take the arm's file (priorities, the bridge's
        # section) and its exit does not stop the graph; a control node's does.
        files = [sim, overrides] if name == "recorder" else [sim, arm, overrides]
        stop = None if name == "recorder" else Shutdown(reason=f"{name} exited")
        return Node(package=PACKAGE, executable=name, name=name, output="screen",
                    parameters=files, on_exit=stop)

    return [node(n) for n in (("recorder",) if record else ()) + CONTROL[::-1]]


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
        DeclareLaunchArgument("duration", default_value="0.0",
                              description="s of torque control, then a clean stop (0: "
                                          "until Ctrl-C)"),
        OpaqueFunction(function=_nodes),
    ])
