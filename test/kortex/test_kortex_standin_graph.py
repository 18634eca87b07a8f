"""The whole graph on the `kortex_api` stand-in, as on the arm: `ktc bringup --kortex`'s
processes (kortex_bridge through `KortexApiArm` and Kinova's API, task_qp, inner_loop, the
recorder) in real time, with the stand-in in place of Kinova's wheel. The stand-in is served
in the bridge's 1 kHz child process from the environment (kortex_api/_from_env.py): its arm
is the emulated Gen3 on the MuJoCo plant, integrating the commanded torques, and it keeps a
journal of the calls on the wall clock.

The paper's circle is tracked through it; the inner loop is then killed: torque control
ends `watchdog_exit_timeout` after its last command (the next cycle past it), every actuator
back in POSITION, then single-level servoing, then both sessions closed, in that order, and
the node exits 1 with the reason.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import fast_config, module_domain, read_log, ros_env, wait_for

from kinova_torque_ctrl.apps.analysis import analyse_bag
from kinova_torque_ctrl.cli.bringup.plan import GraphOptions
from kinova_torque_ctrl.cli.bringup.supervisor import Graph

STANDIN = Path(__file__).parent / "kortex_api_standin"
DOMAIN = module_domain(8)  # block 8: Kortex (the graph tests run one at a time)
# 0.5 s, not the default 0.1 s: on a loaded machine the real-time inner loop can stall past
# 0.1 s and the bridge would rightly end torque control before the test's kill.
EXIT_S = 0.5
CONTROL = ("kortex_bridge", "task_qp", "inner_loop")


def journal(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def calls(lines: list[dict], method: str, summary: str | None = None) -> list[dict]:
    return [x for x in lines if x.get("method") == method
            and (summary is None or x["summary"].endswith(summary))]


@pytest.mark.graph
def test_the_graph_on_the_standin_tracks_then_a_killed_inner_loop_ends_torque(tmp_path):
    log_path = tmp_path / "standin.jsonl"
    env = ros_env(DOMAIN, tmp_path)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(STANDIN), *filter(None, [env.get("PYTHONPATH")])])
    env["KORTEX_STANDIN_SERVE"] = "{}"
    env["KORTEX_STANDIN_JOURNAL"] = str(log_path)
    params: dict = {n: {"rt_priority": 0} for n in CONTROL}  # no SCHED_FIFO in the suite
    params["kortex_bridge"].update(ip="127.0.0.1", watchdog_exit_timeout=EXIT_S)
    params["task_qp"]["reference"] = {"periods": 1}
    graph = Graph(GraphOptions(kortex=True, stepping="realtime", record=True,
                               config=fast_config(tmp_path), params=params,
                               log_dir=tmp_path / "logs", bag_dir=tmp_path / "bags"),
                  env=env, log=print)
    graph.start()
    try:
        entered = wait_for(lambda: len(calls(journal(log_path), "SetControlMode",
                                             ":TORQUE")) == 7, 60.0)
        assert entered, read_log(graph, "kortex_bridge")
        # settle 0.1 + approach 0.6 + ramp 0.5 s, then one turn (pi s at 2 rad/s)
        done = graph.wait(1.2 + np.pi + 0.3)
        assert done is None, (done, read_log(graph, done[0]))
        graph.signal("inner_loop", signal.SIGKILL)
        t_kill = time.time()
        done = graph.wait(10.0, ignore=("inner_loop",))
        assert done == ("kortex_bridge", 1), (done, read_log(graph, "kortex_bridge"))
    finally:
        graph.stop()
    log = read_log(graph, "kortex_bridge")
    lines = journal(log_path)
    # how the bridge met the arm: both sessions, single-level servoing, low-level with the
    # first command, single-level again at the end
    assert [x["summary"] for x in calls(lines, "CreateSession")] == ["10000 admin",
                                                                      "10001 admin"]
    servo = [x["summary"] for x in calls(lines, "SetServoingMode")]
    assert servo == ["SINGLE_LEVEL_SERVOING", "LOW_LEVEL_SERVOING", "SINGLE_LEVEL_SERVOING"]
    # after the kill: the seven actuators to POSITION, then single-level servoing, then the
    # sessions closed, in that order
    after = [x for x in lines if x["t"] > t_kill]
    order = [x.get("method") for x in after if "method" in x]
    assert order == ["SetControlMode"] * 7 + ["SetServoingMode", "CloseSession",
                                              "CloseSession"], order
    assert all(x["summary"].endswith(":POSITION") for x in after[:7]), after[:7]
    assert after[7]["summary"] == "SINGLE_LEVEL_SERVOING"
    # within watchdog_exit_timeout of the last command (the cycle past it: the longest
    # period late, printed to 0.1 ms), and that within the exit time of the kill
    ended = re.search(r"torque_control_ended: commands stopped for ([\d.]+) ms "
                      rf"\(watchdog exit timeout {EXIT_S * 1e3:.1f} ms\)", log)
    assert ended, log
    silence = float(ended.group(1)) * 1e-3
    summary = json.loads(log.split("cyclic process summary (json): ", 1)[1].splitlines()[0])
    assert EXIT_S <= silence <= EXIT_S + summary["period"]["max"] + 5e-5, (silence, summary)
    # the last command came before the kill, so the exit's calls within `silence` of it
    # (and the seven calls' own time)
    assert 0 < after[6]["t"] - t_kill <= silence + 0.05, (after[6]["t"] - t_kill, silence)
    assert summary["torque_entries"] == 1 and summary["stop_reason"].startswith(
        "commands stopped"), summary
    exit_state = lines[-1]["exit"]
    assert exit_state["servoing"] == "SINGLE_LEVEL_SERVOING"
    assert exit_state["modes"] == ["POSITION"] * 7 and exit_state["sessions"] == {}
    assert "Traceback" not in log and "the Gen3 at 127.0.0.1" in log
    # the circle, tracked through the stand-in's arm in real time: PF's error is 3/12/6 mm
    # (x/y/z) on a quiet machine, 2/22/36 mm with the cycle at 0.8x real time and 5/57/49 mm
    # in a fresh clone's CI beside two busy loops (the graph behind the arm: ID-like
    # errors); a wrong sign, unit or joint order diverges (hundreds of mm, or a velocity
    # fault that ends the bridge before the kill, which the wait above catches)
    rmse = analyse_bag(graph.bag).rmse_mm
    assert max(rmse.values()) < 150.0, rmse
