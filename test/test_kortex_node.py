"""The kortex_bridge node end to end, as a subprocess: the emulated arm on the ROS graph."""

import importlib.util
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

DOMAIN = 106


def node_env():
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(DOMAIN)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONFAULTHANDLER"] = "1"  # a hung process dumps its threads on SIGABRT
    return env


def start_node(*args):
    return subprocess.Popen(
        [sys.executable, "-m", "kinova_torque_ctrl.nodes.kortex_bridge", *args],
        env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_emulated_node_holds_the_arm_and_stops_in_position_mode(sig):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from kinova_torque_ctrl import messages as m
    from kinova_torque_ctrl.model import RobotModel
    from kinova_torque_ctrl.nodes.common import STREAM_QOS

    model = RobotModel()
    offset = np.array([0, 0, 0, 0, 0, 0, 0.5])  # below joint 7's 1.25 N m friction: no motion
    proc = start_node("--ros-args", "-p", "emulated:=true")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    states = []
    try:
        node = rclpy.create_node("kortex_node_test", context=ctx)
        pub = node.create_publisher(JointState, m.EFFORT_COMMAND, STREAM_QOS)

        def on_state(msg):
            q = np.asarray(msg.position)
            states.append((q, np.asarray(msg.effort)))
            pub.publish(m.joint_state(m.time_to_ns(msg.header.stamp),
                                      effort=model.gravity(q) + offset))

        node.create_subscription(JointState, m.JOINT_STATES, on_state, STREAM_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 20.0
        while len(states) < 1500 and time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(sig)
        try:
            out, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            out, err = proc.communicate()
    log = out + err
    assert len(states) >= 1500, log
    assert proc.returncode == 0, log
    assert "Traceback" not in log, log
    assert "all actuators back in POSITION mode, single-level servoing" in log, log
    assert "commands again" in log, log  # our /effort_command reached the bridge
    q = np.array([s[0] for s in states])
    effort = np.array([s[1] for s in states])
    assert np.max(np.abs(q - q[0])) < 1e-2  # held still
    # many published efforts are ours (gravity + 0.5 on joint 7), not the hold's
    late = slice(len(states) // 2, None)
    ours = np.abs(effort[late, 6] - (np.array([model.gravity(x)[6] for x in q[late]]) + 0.5))
    assert np.mean(ours < 0.05) > 0.5, np.mean(ours < 0.05)


@pytest.mark.skipif(importlib.util.find_spec("kortex_api") is not None,
                    reason="kortex_api is installed here")
def test_real_arm_without_kortex_api_exits_nonzero_with_the_install_message():
    proc = start_node()
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, out + err
    assert "kortex_api-2.6.0.post3" in err and "pip install" in err, err
    assert "--emulated" in err
    assert "Traceback" not in out + err
