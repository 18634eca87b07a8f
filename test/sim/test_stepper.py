"""The sim bridge's stepping without ROS, on wall times we choose: in lockstep the watchdog
counts unanswered steps (sim time), so a slow graph changes nothing while a dead one is
held after exactly `watchdog_timeout` of sim time; in real time it runs on wall time.
What the sim bridge shares with the Kortex one (the frozen gap, the dead graph, the re-sends,
invalid answers) is tested over both plants in test/control/test_bridge_pacer.py; here, what
only the sim's stepping does (catch-up of a late tick, slow answers changing nothing)."""

from __future__ import annotations

import numpy as np

from kinova_torque_ctrl.control.safety import SafeHold
from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig
from kinova_torque_ctrl.sim.stepper import Stepper
from kinova_torque_ctrl.system.config import DEFAULT_RATE_HZ

DT = 1.0 / DEFAULT_RATE_HZ  # the plant's step (PlantConfig.timestep)


def make(model, mode="lockstep", timeout=0.010, dead=0.5) -> Stepper:
    return Stepper(MujocoPlant(PlantConfig()), SafeHold(model, 5.0), timeout, mode,
                   log=lambda s: None, dead_graph_timeout=dead)


def controller(model, st):
    """A deterministic command: gravity plus a PD pull towards a pose."""
    target = np.array([0.3, 0.5, 3.0, -2.0, 0.2, 1.0, 1.2])
    return model.gravity(st.q) + 20.0 * (target - st.q) - 4.0 * st.qd


def run_lockstep(model, delays, n):
    """n commanded steps; the answer to step k comes delays[k] s of wall time after the
    state, while poll() runs every 1 ms of wall time."""
    s = make(model)
    now = 0.0
    s.published(now)
    for k in range(n):
        tau = controller(model, s.state)
        answer_at = now + delays[k]
        while now + 0.001 < answer_at:
            now += 0.001
            if s.poll(now):
                s.published(now)
        now = answer_at
        assert s.on_command(s.stamp, tau, now)
        s.published(now)
    return s


def test_lockstep_slow_answers_change_nothing(model):
    rng = np.random.default_rng(1)
    fast = run_lockstep(model, np.full(300, 0.0003), 300)
    # Up to 0.3 s per answer: 30 times the watchdog's 10 ms, below dead_graph_timeout.
    slow = run_lockstep(model, rng.uniform(0.0, 0.3, 300), 300)
    assert np.array_equal(fast.state.q, slow.state.q) and np.array_equal(fast.state.qd,
                                                                         slow.state.qd)
    for s in (fast, slow):
        assert (s.stats.commanded, s.stats.held, s.stats.unanswered, s.stats.trips) == \
            (300, 0, 0, 0)
    assert slow.stats.resent > 0  # it asked again (a best-effort sample may be lost)


def test_realtime_watchdog_on_wall_time_and_missed_deadlines(model):
    s = make(model, mode="realtime", timeout=0.010)
    now = 0.0
    for _ in range(20):  # commands answer each state within the tick
        s.tick(now)
        s.published(now)
        s.on_command(s.stamp, controller(model, s.state), now + 0.0004)
        now += DT
    # The first tick came before any command: nothing stepped (sim time starts with it).
    assert not s.tripped and (s.stats.held, s.stats.commanded) == (0, 19)
    # No commands from now on: tripped after 10 ms of wall time.
    trip_at = None
    for _ in range(30):
        s.tick(now)
        s.published(now)
        if s.tripped and trip_at is None:
            trip_at = now
        now += DT
    assert trip_at is not None and 0.010 <= trip_at - (now - 30 * DT - DT + 0.0004) < 0.012
    # A late wake-up: three periods went by; the plant steps through them.
    ticks = s.stats.ticks
    s.tick(now + 2 * DT)
    assert s.stats.missed_deadlines == 2 and s.stats.ticks == ticks + 3


def test_realtime_a_stopped_bridge_trips_when_a_command_comes_before_the_late_tick(model):
    """SIGSTOP of the real-time bridge for 1 s, and on SIGCONT the queued command is handled
    before the late timer tick (make faults saw no trip then): the missed periods are stepped
    first, the watchdog trips at 10 ms into them and the hold steps the rest; then the
    command recovers it and is the one in force."""
    s = make(model, mode="realtime", timeout=0.010)
    now = 0.0
    for _ in range(20):
        s.tick(now)
        s.published(now)
        s.on_command(s.stamp, controller(model, s.state), now + 0.0004)
        now += DT
    ticks, held = s.stats.ticks, s.stats.held
    s.published(now)
    stamp = s.stamp
    resumed = now + 1.0  # no tick ran meanwhile; the answer is read first
    s.on_command(stamp, controller(model, s.state), resumed)
    assert s.stats.trips == 1 and not s.tripped  # tripped over the gap, recovered by it
    stepped = s.stats.ticks - ticks
    assert stepped >= 990 and s.stats.missed_deadlines >= 990, stepped
    assert s.stats.held - held >= stepped - 20  # all but the first ~10 ms on the hold
    s.tick(resumed + 0.0005)  # the timer's late tick: not due yet, nothing more to step
    assert s.stats.ticks - ticks in (stepped, stepped + 1)


def test_realtime_stats_stay_bounded_and_their_median_is_numpys(model):
    """A real-time bridge's figures over many ticks take the memory of their histogram's
    bins, not of every tick (a list of every latency grew ~2 MB a minute): 8,000 more ticks
    of latencies from the same range change the stats' pickled size by less than 1 kB (the
    list: +72 kB), and the median and p99 are numpy's of the same latencies to half a 10 µs
    bin."""
    import pickle

    rng = np.random.default_rng(3)
    s = make(model, "realtime")
    lat = rng.uniform(0.0002, 0.0006, 10_000)  # s: 40 bins, all seen by 2,000
    now, sizes = 0.0, []
    for k, d in enumerate(lat):
        s.published(now)
        s.on_command(s.stamp, np.zeros(7), now + d)
        now += DT
        s.tick(now)
        if k + 1 in (2_000, 10_000):
            sizes.append(len(pickle.dumps(s.stats)))
    assert s.stats.latency.n == len(lat)
    assert sizes[1] - sizes[0] < 1024, sizes
    for p, got in ((50, s.stats.latency.quantile(0.5)), (99, s.stats.latency.quantile(0.99))):
        assert abs(got * 1e-9 - np.percentile(lat, p)) <= 5e-6, (p, got)
