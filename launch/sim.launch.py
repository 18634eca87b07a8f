"""The simulated graph on a full Jazzy install (`ros2 launch kinova_torque_ctrl sim.launch.py`):
sim_bridge, task_qp, inner_loop (and the recorder with record:=true), parameters from the
package's config/gen3_sim.yaml, sim time from the bridge's /clock.

    ros2 launch kinova_torque_ctrl sim.launch.py compensator:=ET payload:=1.25 record:=true

As `ktc bringup` does (here, PyPI wheels, no launch): a control node that exits ends the
launch; the recorder exiting (a full disk ends its recording) leaves the control graph
running. One graph per ROS domain: give each its own ROS_DOMAIN_ID (`ktc bringup` picks a
free one; `ros2 launch` takes the environment's); a second graph's bridge refuses to run
(exit 4, naming the nodes already there) before it publishes anything.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "kinova_torque_ctrl"


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory(PACKAGE), "config", "gen3_sim.yaml")
    compensator = LaunchConfiguration("compensator")
    payload = LaunchConfiguration("payload")
    stepping = LaunchConfiguration("stepping")
    record = LaunchConfiguration("record")
    duration = LaunchConfiguration("duration")
    sim_time = {"use_sim_time": True}

    def node(name, extra=None, condition=None):
        # The dict after the params file wins over the file's section for this node.
        # A control node's exit stops the graph; the recorder's does not (an observer).
        stop = None if name == "recorder" else Shutdown(reason=f"{name} exited")
        return Node(package=PACKAGE, executable=name, name=name, output="screen",
                    parameters=[config, {**sim_time, **(extra or {})}], condition=condition,
                    on_exit=stop)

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
        node("recorder", condition=IfCondition(record)),
        node("inner_loop", {"compensator": compensator, "stepping": stepping}),
        node("task_qp"),
        node("sim_bridge", {
            "stepping": stepping,
            "plant.payload.mass": PythonExpression(["float(", payload, ")"]),
            "duration": PythonExpression(["float(", duration, ")"]),
        }),
    ])
