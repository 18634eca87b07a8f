"""The kortex_bridge node end to end, as a subprocess: the emulated arm on the ROS graph.

The node spawns its cyclic process (hardware/cyclic_process.py): Ctrl-C is SIGINT to the
process group (both get it), SIGTERM goes to the node alone (it stops the child)."""

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

# graph_helpers.module_domain registry, block 7 (Kortex): 116..117 here, 118..119 cyclic node
DOMAIN = 116 + os.getpid() % 2


def node_env(**extra):
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(DOMAIN)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONFAULTHANDLER"] = "1"  # a hung process dumps its threads on SIGABRT
    env.update(extra)
    return env


def start_node(*args):
    # A session of its own: killpg() is then the Ctrl-C of a terminal (node and child).
    return subprocess.Popen(
        [sys.executable, "-m", "kinova_torque_ctrl.nodes.kortex_bridge", *args],
        env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)


def child_pid(log):
    marker = "in the cyclic process (pid "
    at = log.index(marker) + len(marker)
    return int(log[at:].split(",")[0].split(")")[0])


def summary(log):
    marker = "cyclic process summary (json): "
    line = next(ln for ln in log.splitlines() if marker in ln)
    return json.loads(line.split(marker, 1)[1])


def gone(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" in f.read()  # a zombie has exited
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("sig", ["ctrl-c", "sigterm"])
def test_emulated_node_holds_the_arm_and_stops_in_position_mode(sig):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from kinova_torque_ctrl.interfaces import messages as m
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
        if sig == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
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
    s = summary(log)
    assert s["exit_code"] == 0
    # a Ctrl-C reaches the child itself; a SIGTERM to the node reaches it as a stop record
    assert s["stop_reason"] == ("signal SIGINT" if sig == "ctrl-c"
                                else "stop requested by the node"), s["stop_reason"]
    assert s["cycles"] >= 1500
    # (nearly) every answer of ours reached the cycle (best effort may lose a few)
    assert s["commands"] >= 0.8 * len(states) and s["commanded"] >= 0.8 * len(states), s
    assert s["arm"].startswith("emulated arm after exit: SINGLE_LEVEL_SERVOING, actuators "
                               "POSITION (")  # the emulated arm's own modes
    assert gone(child_pid(log))  # no cyclic process left behind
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


def test_refused_parameter_exits_2_before_any_cyclic_process():
    proc = start_node("--ros-args", "-p", "emulated:=true", "-p", "orphan_timeout:=-1.0")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2, out + err
    assert "orphan_timeout: must be >= 0" in err, err
    assert "cyclic process" not in out + err
