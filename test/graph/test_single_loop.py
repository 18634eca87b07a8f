"""The single loop (`ktc bringup --single-loop`: the task QP and the inner loop in the sim
bridge's process, called each cycle), as a user runs it.

- Lockstep, recorded, switched PF -> ET mid-run by another process through the inner loop's
  SetParameters service: the run is the headless one with the same switch at the same tick,
  to the bit (the same objects on the same states: no message on the critical path), the
  switch shows in the diagnostics from the tick after the set, and every tick's command
  answers its own state.
- Real time: every commanded step applies the command answering the state it steps from
  (`PacerStats.in_cycle`), but for the periods a late tick catches up (missed deadlines):
  the separate graph's commands miss their cycle whenever the round trip over DDS is late.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from graph_helpers import (
    fast_overrides,
    make_graph,
    module_domain,
    position,
    read_log,
    run_graph,
    sim_clock,
    spin_until_sim_time,
    stamped,
)

from kinova_torque_ctrl.apps.config import load_setup
from kinova_torque_ctrl.apps.experiment import HeadlessRun
from kinova_torque_ctrl.bag import read_messages
from kinova_torque_ctrl.interfaces import messages as m

DOMAIN = module_domain(0)  # block 0, as test_graph_lockstep (the graph tests run one at a time)
DURATION = 1.6
SWITCH_AT = 1.0  # s of sim time: the ramp phase of the short protocol
SUMMARY = re.compile(r"(?P<ticks>\d+) ticks \((?P<commanded>\d+) commanded.*?"
                     r"(?P<missed>\d+) missed deadlines.*?(?P<in_cycle>\d+) of the "
                     r"(?P<of>\d+) commanded steps on the command answering their own state")


def bridge_figures(graph) -> dict[str, int]:
    found = SUMMARY.findall(read_log(graph, "sim_bridge"))
    assert found, read_log(graph, "sim_bridge")[-2000:]
    return dict(zip(("ticks", "commanded", "missed", "in_cycle", "of"),
                    map(int, found[-1]), strict=True))


@pytest.fixture(scope="module")
def switched(tmp_path_factory):
    """The recorded lockstep single loop, switched to ET at SWITCH_AT s: (graph, the first
    stamp whose diagnostics say ET, the stamp the inner loop logged the set at)."""
    from kinova_torque_ctrl.cli.param_client import ParamClient

    tmp = tmp_path_factory.mktemp("single_loop")
    graph = make_graph(tmp, DOMAIN, compensator="PF", duration=DURATION, record=True,
                       bag_name="single", single_loop=True)
    graph.start()
    client = ParamClient(domain_id=DOMAIN)
    try:
        now = sim_clock(client)
        assert spin_until_sim_time(client, now, SWITCH_AT * 1e9, 120), \
            read_log(graph, "sim_bridge")
        result = client.set("inner_loop", "compensator", "ET")
        assert result.successful, result.reason
        first = graph.wait(120)
        assert first == ("sim_bridge", 0), first
    finally:
        client.close()
        graph.stop()
    assert graph.bag is not None and graph.bag.exists()
    codes = {}
    for b in read_messages(graph.bag, topics=[m.DIAGNOSTICS]):
        d = m.read_diagnostics(b.message)
        codes.setdefault(d.stamp_ns, d.compensator)
    et = sorted(t for t, c in codes.items() if c == "ET")
    assert et, "the switch never showed in the diagnostics"
    asked = re.search(r"switching PF -> ET at the next tick \(t = ([\d.]+) s\)",
                      read_log(graph, "sim_bridge"))
    assert asked, read_log(graph, "sim_bridge")[-3000:]
    return graph, et[0], round(float(asked.group(1)) * 1e9), codes


def test_lockstep_single_loop_is_the_headless_run_with_its_switch(switched):
    """Tool positions, references and torques at every stamp equal the headless run's with
    the switch made at the same tick (exactly: one process, the same objects in the same
    order, float64 throughout)."""
    graph, t_switch, _, _ = switched
    setup = load_setup(graph.config, fast_overrides("PF"))
    run = HeadlessRun(setup)
    tau: dict[int, np.ndarray] = {}

    def on_tick(k, st, out, il) -> None:
        t_ns = m.s_to_ns(st.t)
        tau[t_ns] = il.tau
        if t_ns == t_switch - 1_000_000:
            run.inner.switch("ET")  # takes effect at the next tick, as the node's set did

    head = run.run(duration=DURATION, on_tick=on_tick)
    assert head.compensator == "ET"
    pos = stamped(graph.bag, m.TASK_STATE, position)
    ref = stamped(graph.bag, m.TASK_REFERENCE, position)
    cmd = stamped(graph.bag, m.EFFORT_COMMAND, lambda msg: msg.effort)
    stamps = [m.s_to_ns(t) for t in head.t]
    # Best effort to the recorder: it may lose a sample on a loaded machine, never a value.
    kept = [k for k, s in enumerate(stamps) if s in pos and s in ref and s in cmd]
    assert len(kept) >= 0.99 * len(stamps)
    for k in kept:
        s = stamps[k]
        assert np.array_equal(pos[s], head.position[k]), (s, pos[s], head.position[k])
        assert np.array_equal(ref[s], head.reference[k]), s
        assert np.array_equal(cmd[s], tau[s]), s
    assert any(s >= t_switch for s in (stamps[k] for k in kept))


def test_switch_through_the_parameter_service_takes_effect_at_the_next_tick(switched):
    graph, t_switch, t_asked, codes = switched
    stamps = sorted(codes)
    assert codes[stamps[0]] == "PF"
    assert all(codes[s] == "ET" for s in stamps if s >= t_switch)  # stays switched
    assert all(codes[s] == "PF" for s in stamps if s < t_switch)
    assert t_asked < t_switch <= t_asked + 1_000_000
    assert t_asked >= SWITCH_AT * 1e9


def test_every_lockstep_step_applies_its_own_states_command(switched):
    graph, *_ = switched
    f = bridge_figures(graph)
    n = round(DURATION * 1000)
    assert f["ticks"] == f["commanded"] == f["in_cycle"] == f["of"] == n, f
    for node in ("sim_bridge", "recorder"):
        assert "Traceback" not in read_log(graph, node)


def test_real_time_single_loop_applies_each_command_in_its_cycle(tmp_path):
    graph = make_graph(tmp_path, DOMAIN, compensator="PF", duration=1.5, stepping="realtime",
                       single_loop=True)
    run_graph(graph)
    f = bridge_figures(graph)
    assert f["commanded"] >= 1000, f
    # A late tick steps the periods it missed on the command in force (catch_up): those
    # steps alone may apply a command of an earlier state.
    assert f["commanded"] - f["in_cycle"] <= f["missed"], f
