"""The Kortex bridge's single loop (`ktc bringup --kortex --emulated --single-loop`): the
task QP and the inner loop run in the cyclic process, each cycle on the state it just read
(`control.cycle_controller`), the task_qp and inner_loop nodes in the bridge's process their
ROS faces. One recorded lockstep run on the emulated arm, switched PF -> ET mid-run by
another process through /inner_loop's SetParameters service:

- every step applies the command answering the state it steps from, and no command came over
  DDS (the cyclic process received none);
- the switch reaches the cyclic process's loop and shows in the recorded diagnostics from the
  cycle after it;
- the run tracks as the headless run with the switch at that tick, 1 ms later (the safe
  start's extra step): the same RMSE to 1e-9 (the emulated arm's units round-trip to
  rounding; the switch one tick off moves it by far more);
- the arm ends in position mode, single-level servoing;
- the compiled tick (numba's llvmlite) is loaded in the cyclic process, which ticks, and not
  in the bridge's, whose two nodes only publish.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import (
    fast_overrides,
    make_graph,
    module_domain,
    position,
    read_log,
    sim_clock,
    spin_until_sim_time,
    stamped,
)

from kinova_torque_ctrl.apps.config import load_setup
from kinova_torque_ctrl.apps.experiment import HeadlessRun, rmse_mm
from kinova_torque_ctrl.bag import read_messages
from kinova_torque_ctrl.interfaces import messages as m

pytestmark = pytest.mark.graph
DOMAIN = module_domain(8)  # block 8: Kortex (the graph tests run one at a time)
DURATION = 1.6
SWITCH_AT = 1.0  # s of emulation time: the short protocol's ramp
TOLERANCE = 1e-9  # relative, per axis (seen: 1e-13)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from kinova_torque_ctrl.cli.param_client import ParamClient

    tmp = tmp_path_factory.mktemp("kortex_single_loop")
    graph = make_graph(tmp, DOMAIN, compensator="PF", duration=DURATION, record=True,
                       bag_name="kortex_single", kortex=True, emulated=True,
                       single_loop=True)
    graph.start()
    client = ParamClient(domain_id=DOMAIN)
    try:
        now = sim_clock(client)
        assert spin_until_sim_time(client, now, SWITCH_AT * 1e9, 120), \
            read_log(graph, "kortex_bridge")[-3000:]
        result = client.set("inner_loop", "compensator", "ET")
        assert result.successful, result.reason
        child = re.search(r"in the cyclic process \(pid (\d+)", read_log(graph, "kortex_bridge"))
        assert child, read_log(graph, "kortex_bridge")[-3000:]
        maps = {name: Path(f"/proc/{pid}/maps").read_text() for name, pid in (
            ("bridge", graph.procs["kortex_bridge"].pid), ("cyclic", int(child.group(1))))}
        first = graph.wait(120)
        assert first == ("kortex_bridge", 0), (first, read_log(graph, "kortex_bridge")[-3000:])
    finally:
        client.close()
        graph.stop()
    log = read_log(graph, "kortex_bridge")
    summary = json.loads(log.split("cyclic process summary (json): ", 1)[1].splitlines()[0])
    codes: dict[int, str] = {}
    for b in read_messages(graph.bag, topics=[m.DIAGNOSTICS]):
        d = m.read_diagnostics(b.message)
        codes.setdefault(d.stamp_ns, d.compensator)
    return graph, log, summary, codes, maps


def test_every_cycle_applies_its_own_states_command_and_none_comes_over_dds(run):
    _, log, s, *_ = run
    assert s["single_loop"] and s["exit_code"] == 0, s
    assert s["commanded_steps"] == s["in_cycle"] == s["cycles"] == s["commanded"] > 1500, s
    assert s["commands"] == 0 and s["held"] == 0 and s["torque_entries"] == 1, s
    assert "Traceback" not in log


def test_the_switch_reaches_the_cyclic_processs_loop_at_the_next_cycle(run):
    _, log, s, codes, _ = run
    assert s["reconfigured"] == 1, s
    set_at = re.search(r"inner loop parameters set at t = ([\d.]+) s \(ET from the next "
                       r"cycle\)", log)
    assert set_at, log[-3000:]
    t_set = round(float(set_at.group(1)) * 1e9)
    stamps = sorted(codes)
    et = [t for t in stamps if codes[t] == "ET"]
    assert codes[stamps[0]] == "PF" and et, codes
    assert all(codes[t] == "PF" for t in stamps if t <= t_set)
    assert all(codes[t] == "ET" for t in stamps if t > t_set)
    assert et[0] == t_set + 1_000_000  # the next cycle's state


def test_it_tracks_as_the_headless_run_with_the_same_switch(run):
    graph, _, _, codes, _ = run
    t_first_et = min(t for t, c in codes.items() if c == "ET")
    setup = load_setup(graph.config, fast_overrides("PF"))
    head = HeadlessRun(setup)
    # The Kortex run's stamps are 1 ms behind the headless ones (its safe start steps once).
    shift = 1_000_000

    def on_tick(k, st, out, il) -> None:
        if m.s_to_ns(st.t) + shift == t_first_et - 1_000_000:
            head.inner.switch("ET")

    res = head.run(duration=DURATION, on_tick=on_tick)
    assert res.compensator == "ET"
    pos = stamped(graph.bag, m.TASK_STATE, position)
    ref = stamped(graph.bag, m.TASK_REFERENCE, position)
    window = [k for k in range(len(res.t)) if res.tracking[k]]
    keep = [k for k in window if m.s_to_ns(res.t[k]) + shift in pos]
    assert len(keep) >= 0.99 * len(window) > 300
    stamps = [m.s_to_ns(res.t[k]) + shift for k in keep]
    g, _ = rmse_mm(np.array([ref[s] for s in stamps]), np.array([pos[s] for s in stamps]))
    h, _ = rmse_mm(res.reference[keep], res.position[keep])
    print(f"Kortex single loop RMSE {g} mm, headless {h} mm")
    for axis in "xyz":
        assert g[axis] == pytest.approx(h[axis], rel=TOLERANCE), (axis, g, h)


def test_only_the_cyclic_process_loads_the_compiled_tick(run):
    maps = run[4]
    assert "llvmlite" in maps["cyclic"] and "llvmlite" not in maps["bridge"]


def test_the_arm_ends_in_position_mode(run):
    _, log, s, *_ = run
    assert "SINGLE_LEVEL_SERVOING, actuators POSITION (" + ",".join(["POSITION"] * 7) in \
        s["arm"], s["arm"]
    assert "all actuators back in POSITION mode" in log
