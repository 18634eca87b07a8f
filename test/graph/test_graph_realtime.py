"""(e) In real time the inner loop answers each joint state it takes at once with the latest
q̈c: the effort command carries the very state's stamp; a state that came while the node was
busy is superseded (depth-1 reader), never answered late, so no long run of states goes
unanswered, even while the QP is stopped; the q̈c used is held (zero-order hold) and rarely
older than `max_acceleration_age` (its age is in the diagnostics; the median age is speed,
in benchmarks/bench_graph.py); a QP that stops answering (SIGSTOP) gives the safe command
once its last q̈c is older than `max_acceleration_age`; commands resume when it answers
again."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from graph_helpers import make_graph, module_domain, read_log, stamped, wait_for
from oracles import longest_run

from kinova_torque_ctrl.apps.soak import BRIDGE_FIGURES
from kinova_torque_ctrl.bag import read_messages
from kinova_torque_ctrl.interfaces import messages as m
from kinova_torque_ctrl.system.config import DEFAULT_RATE_HZ

DOMAIN = module_domain(10)
MAX_AGE = 0.020
STATS_PERIOD = 1.0  # s: the bridge's running figures this often (the soak reads them)
# The QP's stop: 0.3 s of wall time. An inner loop that waited for the q̈c would leave that
# long unanswered; one that answers at once leaves a few states (7 seen, under two busy
# loops on both cores too).
STOP_S = 0.3
MAX_UNANSWERED_RUN = 20  # published states in a row
MAX_ANSWER_GAP_S = 0.1  # sim time between two answered states
# Ticks whose q̈c is past MAX_AGE outside the stop (safe commands a late QP caused): 0.7 %,
# 1.0 % (two busy loops on both cores) and 6.1 % (a shared machine at its busiest, median
# age 9 ms) measured, and 16.9 % in a fresh clone's CI beside two busy loops (median 9 ms,
# p90 27 ms: the QP itself behind). A hold that reuses a stale q̈c (a new one taken only
# 25 ms after the one held) has (base age + 5 ms) / 25 ms of its ticks past it: 28-56 %.
# The bound sits between the two.
MAX_LATE_SHARE = 0.25


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A recorded real-time graph; task_qp is stopped (SIGSTOP) for 0.3 s of wall time."""
    tmp = tmp_path_factory.mktemp("realtime")
    graph = make_graph(tmp, DOMAIN, stepping="realtime", duration=4.0, record=True,
                       bag_name="realtime", params={"sim_bridge": {"stats_period": STATS_PERIOD}})
    graph.start()
    stopped_at = None
    try:
        assert wait_for(lambda: "phase track" in read_log(graph, "task_qp")
                        or graph.exited() is not None, 120), read_log(graph, "sim_bridge")
        time.sleep(0.3)
        graph.signal("task_qp", signal.SIGSTOP)
        stopped_at = time.time()  # the bag's publish times are on this clock
        time.sleep(STOP_S)
        graph.signal("task_qp", signal.SIGCONT)
        graph.stop_window = (stopped_at, time.time())
        first = graph.wait(60)
        assert first is not None and first[0] == "sim_bridge", first
    finally:
        graph.signal("task_qp", signal.SIGCONT)
        graph.stop()
    assert stopped_at is not None
    return graph


def diagnostics(bag, with_time=False):
    """Every recorded /inner_loop/diagnostics; with `with_time`, (its publish time s, it)."""
    out = []
    for b in read_messages(bag, topics=[m.DIAGNOSTICS]):
        d = m.read_diagnostics(b.message)
        out.append((b.publish_time_ns * 1e-9, d) if with_time else d)
    return out


def test_states_are_answered_with_their_own_stamp_and_none_left_for_long(run):
    states = stamped(run.bag, m.JOINT_STATES, lambda msg: msg.position)
    efforts = stamped(run.bag, m.EFFORT_COMMAND, lambda msg: msg.effort)
    accs = stamped(run.bag, m.COMMANDED_ACCELERATION, lambda msg: msg.points[0].accelerations)
    # 4 s at 1 kHz: how many states the recorder keeps is speed (~3800 with the lean executor
    # on a quiet machine, 1431 with rclpy's stock one on a slow machine): enough to judge.
    assert len(states) > 1000
    # No answer to a state that was never sent: every command carries a stamp of the bridge's
    # 1 ms grid, within the run. (Not "a recorded state's": a loaded machine's recorder loses
    # a state now and then, and the command answering it was seen in the bag without it.)
    grid = round(1e9 / DEFAULT_RATE_HZ)
    assert all(t % grid == 0 and min(states) <= t <= max(states) + grid for t in efforts)
    assert len(set(efforts) - set(states)) <= 0.2 * len(efforts)
    # A depth-1 best-effort reader keeps only the newest state: one that came while the
    # node was busy is never answered. How many are is speed, for the benchmark (~94 % with
    # the lean executor here, ~60 % with rclpy's; 66-70 % on a loaded machine); the share
    # guarantees nothing. What answering at once guarantees is that no state waits: a
    # superseded state's successor is answered, so unanswered states come a few in a row,
    # never for long, not even while the QP is stopped (a loop that waited for the q̈c would
    # leave the 0.3 s stop unanswered).
    answered_stamps = set(efforts) | {d.stamp_ns for d in diagnostics(run.bag)}
    published = sorted(states)
    answered = np.array([t in answered_stamps for t in published])
    assert answered.mean() > 0.1, answered.mean()  # 0.29 seen on a machine 2.5x slower
    assert longest_run(~answered) <= MAX_UNANSWERED_RUN, longest_run(~answered)
    gaps = np.diff(np.array(sorted(answered_stamps & set(states)))) * 1e-9
    assert gaps.max() < MAX_ANSWER_GAP_S, gaps.max()
    # Answered at once, not when the q̈c of the same stamp comes: a loop that waited for it
    # would use a q̈c of age 0 every time. Answering at once, the q̈c used is older than the
    # state (the QP answers that state a hop later) except where the QP's answer reached the
    # inner loop before the state did (kept: it is that state's own; ~20 % of ticks on a
    # loaded machine, fewer on a quiet one).
    diags = diagnostics(run.bag)
    ages = np.array([d.qdd_c_age for d in diags if not d.fallback])
    assert np.mean(ages > 0) > 0.5, np.mean(ages > 0)
    # The diagnostics carry the stamp of the state their tick answered: the command's.
    assert all(d.stamp_ns % grid == 0 and min(states) <= d.stamp_ns <= max(states) + grid
               for d in diags)
    assert len({d.stamp_ns for d in diags} - set(efforts)) <= 0.2 * len(diags)
    assert len(accs) > 0


def test_qdd_age_is_rarely_past_max_acceleration_age_outside_the_stop(run):
    """Every tick outside the QP's stop (and 0.1 s after it, its backlog), safe commands
    included: the q̈c it used is past `max_acceleration_age` for at most MAX_LATE_SHARE of
    them, its median well within it. How old it is where the machine keeps up (a tick or
    two: median 1-3 ms measured on a quiet machine, 5-9 ms on a loaded one) is speed, in
    benchmarks/bench_graph.py."""
    t0, t1 = run.stop_window
    diags = [d for t, d in diagnostics(run.bag, with_time=True) if not t0 <= t < t1 + 0.1]
    ages = np.array([d.qdd_c_age for d in diags])
    assert ages.size > 300  # answered and recorded: ~1000 on a quiet machine, ~800 on a slow one
    late = ages > MAX_AGE + 1e-9
    assert late.mean() <= MAX_LATE_SHARE, (late.mean(), np.percentile(ages, [50, 90, 99]))
    assert np.median(ages) < MAX_AGE, np.median(ages)
    torques = np.array([e for e in stamped(run.bag, m.EFFORT_COMMAND,
                                           lambda msg: msg.effort).values()])
    assert np.all(np.isfinite(torques))


def test_a_stopped_qp_gives_the_safe_command_then_commands_resume(run):
    timed = diagnostics(run.bag, with_time=True)
    fallback = np.array([d.fallback for _, d in timed])
    # The 0.3 s stop: safe commands once the last q̈c is 20 ms old (how many the recorder
    # got is speed: 97-200 seen), with commands before and after it.
    t0, t1 = run.stop_window
    stopped = np.array([d.fallback for t, d in timed if t0 + MAX_AGE + 0.03 <= t < t1])
    assert stopped.size > 20 and stopped.mean() > 0.95, (stopped.size, stopped.mean())
    runs = np.flatnonzero(np.diff(fallback.astype(int)) != 0)
    # Resumed: few safe ones at the end (none on a quiet machine; a few late q̈c where the
    # graph cannot keep up), against all of them while the QP was stopped.
    assert fallback[-200:].mean() < 0.5, "commands did not resume after the QP came back"
    assert len(runs) >= 2
    text = read_log(run, "inner_loop")
    assert "commanded acceleration" in text and "max_acceleration_age 20.0 ms" in text


def test_the_bridge_logs_its_running_figures_every_stats_period(run):
    """While it runs, not only at the end: a line every STATS_PERIOD s of wall time, whose
    sim time (real time: it keeps up with the wall clock) advances by that much, and whose
    counts only grow up to the final summary's."""
    lines = read_log(run, "sim_bridge").splitlines()
    running = [BRIDGE_FIGURES.search(x) for x in lines if "[sim_bridge]: t = " in x]
    final = [BRIDGE_FIGURES.search(x) for x in lines if "[sim_bridge_summary]: t = " in x]
    figures = [(float(f["t"]), int(f["ticks"]), int(f["missed"])) for f in running if f]
    assert len(final) == 1 and final[0] is not None
    assert len(figures) >= 3, lines
    ticks = [f[1] for f in figures] + [int(final[0]["ticks"])]
    missed = [f[2] for f in figures] + [int(final[0]["missed"])]
    assert ticks == sorted(ticks) and missed == sorted(missed)
    started = [f[0] for f in figures if f[1] > 0]
    gaps = np.diff(started[1:])  # the first may follow a line from before the first command
    assert len(gaps) >= 1 and np.all((gaps > 0.9 * STATS_PERIOD) & (gaps < 2.0 * STATS_PERIOD)), \
        started


def test_a_realtime_bag_logs_every_topic_on_one_clock(run):
    """Issue 20: a real-time bag's /parameter_events were logged at their wall-clock stamps
    beside the sim-time rest (`bag info`: 1.8e9 s, and `replay --start 1000000` published
    nothing, exit 0). Every log time is on the graph's clock now: the bag spans its run's
    4 s (and a start), bag info sees nothing impossible, and such a start is refused."""
    from kinova_torque_ctrl.apps.replay_schedule import plan_replay
    from kinova_torque_ctrl.bag import bag_info
    from kinova_torque_ctrl.core.fields import ConfigError

    info = bag_info(run.bag)
    assert info.clock_problem is None and info.duration_s < 30, info.duration_s
    events = [b.log_time_ns for b in read_messages(run.bag, topics=[m.PARAMETER_EVENTS],
                                                   decode=False)]
    # (the nodes' start events reach the recorder only if it matched them first: not in
    # every run; the lockstep recording of test_bag_metadata.py has them always)
    assert all(0 <= t <= info.end_ns for t in events)
    with pytest.raises(ConfigError, match="--start: must be within the bag's"):
        plan_replay(run.bag, start=1_000_000)
