"""The one pacer of both bridges (`control.bridge_pacer`), on wall times we choose, over
both plants: the sim bridge's (the MuJoCo plant under `CommandedArm`, `sim.stepper.Stepper`)
and the Kortex cyclic process's (a `KortexBridge` on the emulated arm, `BridgePlant`, in this
process). What the old tests checked on one bridge only is checked here on both: the frozen
gap, the dead graph and its watchdog on the plant's time, the re-sends, the refused answers;
and what differs on purpose: catch-up and stale refusal in real time, the waiting reads."""

from __future__ import annotations

import numpy as np
import pytest

from kinova_torque_ctrl.control.bridge_pacer import (
    BridgePacer,
    CommandHold,
    PacerStats,
    valid_command,
)
from kinova_torque_ctrl.control.pacing import LockstepPacing
from kinova_torque_ctrl.control.safety import SafeHold
from kinova_torque_ctrl.hardware.bridge_core import KortexBridge, KortexBridgeConfig
from kinova_torque_ctrl.hardware.cyclic.child import BridgePlant
from kinova_torque_ctrl.hardware.emulated_arm import EmulatedKortexArm
from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig
from kinova_torque_ctrl.sim.stepper import Stepper
from kinova_torque_ctrl.system.config import DEFAULT_RATE_HZ

DT = 1.0 / DEFAULT_RATE_HZ
TIMEOUT = 0.010  # s, the watchdog's
PLANTS = ("sim", "kortex")


@pytest.fixture
def make(model):
    """make(kind, lockstep=True, dead=0.5) -> (pacer, logs): a pacer over the sim's plant or
    over a started KortexBridge on the emulated arm (closed after the test)."""
    bridges: list[KortexBridge] = []

    def make_pacer(kind: str, lockstep: bool = True, dead: float = 0.5):
        logs: list[str] = []
        if kind == "sim":
            s = Stepper(MujocoPlant(PlantConfig()), SafeHold(model, 5.0), TIMEOUT,
                        "lockstep" if lockstep else "realtime", log=logs.append,
                        dead_graph_timeout=dead)
            return s, logs
        arm = EmulatedKortexArm(MujocoPlant(PlantConfig()))
        # the exit timeout beyond every test here: the watchdog's hold is what is looked at
        bridge = KortexBridge(arm, SafeHold(model, 5.0),
                              KortexBridgeConfig(watchdog_timeout=TIMEOUT,
                                                 watchdog_exit_timeout=5.0),
                              log=lambda level, msg: None)
        bridges.append(bridge)
        plant = BridgePlant(bridge, lockstep)
        plant.feedback = bridge.start(plant.time())
        pacer = BridgePacer(plant, DT, lockstep, dead_graph_timeout=dead,
                            log=lambda level, msg: logs.append(msg), catch_up=False,
                            refuse_stale=False)
        return pacer, logs

    yield make_pacer
    for bridge in bridges:
        bridge.close()


def state(pacer):
    """The plant's latest state (q, qd): the sim's reading or the bridge's feedback."""
    plant = pacer.plant
    return plant.state if hasattr(plant, "state") else plant.feedback


def answer(model, pacer, now, stamp=None):
    """Gravity for the latest state, answering `stamp` (the state's by default)."""
    st = state(pacer)
    return pacer.on_command(pacer.stamp if stamp is None else stamp, model.gravity(st.q), now)


@pytest.mark.parametrize("kind", PLANTS)
def test_lockstep_a_stopped_bridge_does_not_blame_the_graph(model, make, kind):
    """No poll for 1 s (SIGSTOP of the bridge): that is no silence of the graph."""
    p, logs = make(kind, dead=0.5)
    p.published(0.0)
    assert answer(model, p, 0.0)
    p.published(0.0)
    for k in range(1, 4):
        assert not p.poll(k * 0.001)
    assert not p.poll(1.003)  # the next poll, a second later
    assert not p.pacing.dead and p.stats.unanswered_steps == 0
    assert answer(model, p, 1.004)
    assert p.stats.commanded == 2 and p.stats.trips == 0
    assert not any("counts as gone" in m for m in logs), logs


@pytest.mark.parametrize("kind", PLANTS)
def test_lockstep_dead_graph_steps_the_last_command_then_holds_on_plant_time(model, make,
                                                                             kind):
    """Silence after 50 answers: nothing steps for dead_graph_timeout of wall time, then an
    unanswered step every HOLD_PERIOD: 10 on the last command (the watchdog's 10 ms of the
    plant's time), then the hold; an answer brings commands back."""
    p, logs = make(kind, dead=0.5)
    now = 0.0
    p.published(now)
    for _ in range(50):
        assert answer(model, p, now)
        p.published(now)
    while now < 0.499:
        now += 0.001
        if p.poll(now):
            p.published(now)
    assert p.stats.ticks == 50 and p.stats.unanswered_steps == 0
    for _ in range(400):
        now += 0.001
        if p.poll(now):
            p.published(now)
    st = p.stats
    assert st.unanswered == 10 and st.trips == 1
    assert st.held == st.ticks - 60 > 0 and st.unanswered_steps == st.ticks - 50
    assert any("no answer for 500 ms of wall time" in m for m in logs), logs
    assert answer(model, p, now)
    assert any("the graph answers again" in m for m in logs), logs
    assert p.stats.commanded == 51
    assert not answer(model, p, now, stamp=p.stamp - 1_000_000)
    assert p.stats.stale_commands == 1


@pytest.mark.parametrize("kind", PLANTS)
def test_lockstep_resends_at_growing_intervals(model, make, kind):
    p, _ = make(kind)
    p.published(0.0)
    assert answer(model, p, 0.0)
    p.published(0.0)
    resends = []
    for k in range(1, 400):
        if p.poll(k * 0.001):
            resends.append(k)
            p.published(k * 0.001)
    first = round(LockstepPacing.RESEND_AFTER * 1e3)
    assert resends[:4] == [first, 2 * first, 4 * first, 8 * first]
    assert p.stats.ticks == 1 and p.stats.resent == len(resends) == 5  # 20 .. 320 ms


@pytest.mark.parametrize("kind", PLANTS)
def test_an_invalid_answer_is_no_answer(model, make, kind):
    """A NaN or misshapen command answering the state is counted and steps nothing."""
    p, _ = make(kind)
    p.published(0.0)
    assert answer(model, p, 0.0)
    p.published(0.0)
    ticks = p.stats.ticks
    assert not p.on_command(p.stamp, np.full(7, np.nan), 0.001)
    assert not p.on_command(p.stamp, np.zeros(6), 0.001)
    assert p.stats.invalid_commands == 2 and p.stats.ticks == ticks
    if kind == "kortex":  # the bridge's own count, its /diagnostics figure
        assert p.plant.bridge.stats.invalid_commands == 2
    assert answer(model, p, 0.002)


@pytest.mark.parametrize("kind", PLANTS)
def test_realtime_before_the_first_command_counts_no_deadline(model, make, kind):
    """Before a command: the sim's time stands still (no step); the arm reads its feedback
    each tick (position mode). No deadline counts, however late a tick."""
    p, _ = make(kind, lockstep=False)
    for now in (0.0, 0.001, 0.050):
        p.tick(now)
        p.published(now)
    assert p.stats.missed_deadlines == 0 and p.stats.commanded == 0
    assert p.stats.ticks == p.stats.waiting == (0 if kind == "sim" else 3)


@pytest.mark.parametrize("kind", PLANTS)
def test_realtime_a_late_tick_steps_the_missed_periods_only_with_catch_up(model, make, kind):
    p, _ = make(kind, lockstep=False)
    now = 0.0
    for _ in range(5):
        p.tick(now)
        p.published(now)
        answer(model, p, now + 0.0004)
        now += DT
    ticks, missed = p.stats.ticks, p.stats.missed_deadlines
    p.tick(now + 2 * DT)  # three periods went by
    assert p.stats.missed_deadlines == missed + 2
    assert p.stats.ticks == ticks + (3 if kind == "sim" else 1)  # the arm: one exchange


@pytest.mark.parametrize("kind", PLANTS)
def test_realtime_an_answer_to_an_unknown_state_is_refused_only_when_asked(model, make,
                                                                          kind):
    """The sim refuses an answer to none of its last states (stale); the arm takes the
    latest command whatever it answers, as the cyclic process always has."""
    p, _ = make(kind, lockstep=False)
    p.tick(0.0)
    p.published(0.0)
    answer(model, p, 0.0004, stamp=p.stamp + 12345)
    if kind == "sim":
        assert p.stats.stale_commands == 1 and not p.started
    else:
        assert p.stats.stale_commands == 0 and p.started
    assert p.stats.latency.n == 0  # no known state: no latency
    answer(model, p, 0.0005)  # the state's own stamp: its latency
    assert p.started and p.stats.latency.n == 1


@pytest.mark.parametrize("kind", PLANTS)
def test_realtime_in_cycle_counts_the_steps_on_the_command_of_their_own_state(model, make,
                                                                             kind):
    """A command answering a state before the next tick is applied in the cycle of its
    state; one that comes after it is a cycle late: that tick steps on the previous
    state's command, and the next on one that answers a state it does not step from."""
    p, _ = make(kind, lockstep=False)
    p.tick(0.0)
    p.published(0.0)
    answer(model, p, 0.0004)  # on time
    p.tick(0.001)  # in its cycle
    p.published(0.001)
    late = p.stamp
    p.tick(0.002)  # no answer yet: the last command, a cycle late
    p.published(0.002)
    answer(model, p, 0.0024, stamp=late)
    p.tick(0.003)  # on the late answer, from the state after its own
    p.published(0.003)
    answer(model, p, 0.0034)
    p.tick(0.004)  # in its cycle again
    s = p.stats
    assert (s.commanded, s.in_cycle, s.missed_deadlines) == (4, 2, 0), s
    assert s.summary().endswith(", 2 of the 4 commanded steps on the command answering "
                                "their own state")


def test_realtime_a_same_cycle_command_after_an_overrun_steps_first_from_its_state(model,
                                                                                    make):
    """The single loop's command comes in the cycle of its state, however long that cycle
    took: no tick is stepped before it is taken (a DDS command that late is, so that it
    does not feed the watchdog across the silence), and the next tick catches up from its
    state on it: one step in its cycle, the rest on it as missed periods."""
    # (missed, commanded, in cycle): the DDS command's late tick first steps two periods on
    # the last command, then the next tick steps on it from a state it does not answer.
    for same_cycle, figures in ((True, (1, 3, 2)), (False, (1, 4, 1))):
        p, _ = make("sim", lockstep=False)
        p.tick(0.0)
        p.published(0.0)
        answer(model, p, 0.0004)
        p.tick(0.001)  # in its cycle
        p.published(0.001)
        st = state(p)
        p.on_command(p.stamp, model.gravity(st.q), 0.0035, same_cycle=same_cycle)  # overran
        p.tick(0.0036)
        s = p.stats
        assert (s.missed_deadlines, s.commanded, s.in_cycle) == figures, (same_cycle, s)


def test_the_summary_line_names_waiting_steps_only_when_there_are_some():
    s = PacerStats(ticks=5, commanded=5)
    assert s.summary().startswith("5 ticks (5 commanded, 0 held, 0 unanswered), 0 watchdog ")
    s.waiting, s.ticks = 3, 8
    assert s.summary().startswith("8 ticks (5 commanded, 0 held, 0 unanswered, 3 waiting), ")


def test_command_hold_restarts_silently_counts_trips_over_restarts_and_holds(model):
    h = CommandHold(SafeHold(model, 5.0), TIMEOUT)
    assert h.tripped  # nothing commanded yet
    tau = np.arange(7.0)
    h.restart(tau, 0.0)
    assert not h.tripped and h.check(0.010) is None
    ev = h.check(0.0101)
    assert ev is not None and ev.tripped and h.trips == 1
    q, qd = np.zeros(7), np.ones(7)
    hold, held = h.torque(q, qd)
    assert held and np.allclose(hold, SafeHold(model, 5.0).torque(q, qd))
    ev = h.feed(2 * tau, 0.02)
    assert ev is not None and not ev.tripped
    u, held = h.torque(q, qd)
    assert not held and np.array_equal(u, 2 * tau)
    h.restart(tau, 1.0)  # a new claim: a new watchdog, the count goes on
    h.check(1.5)
    assert h.trips == 2


def test_valid_command():
    assert valid_command([0.0] * 7) is not None
    assert valid_command(np.r_[np.zeros(6), np.inf]) is None
    assert valid_command(np.zeros(8)) is None
