# ruff: noqa: F811 (the fixtures imported from test_kortex_api are parameters here)
"""The bridge against the stand-in behaving as a real Gen3 (kortex_api._gen3's switches):
reply latency, lost replies and a pulled cable, session expiry, a refused login, the arm's
dynamics in wall time, latched faults and the e-stop. Through KortexApiArm, as
test_kortex_api.py drives it (its `standin` and `rig` fixtures). No ROS."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import numpy as np
import pytest
from kortex_rig import run_gravity
from test_kortex_api import (  # noqa: F401 (fixtures)
    _diagnostics_of,
    assert_safe_exit,
    rig,
    standin,
)

from kinova_torque_ctrl.hardware.bridge_core import BridgeState, KortexBridgeConfig
from kinova_torque_ctrl.hardware.kortex_api_arm import ConnectionConfig, KortexApiArm
from kinova_torque_ctrl.hardware.kortex_client import (
    ControlMode,
    KortexLoginError,
    KortexSessionError,
    ServoingMode,
)
from kinova_torque_ctrl.hardware.kortex_units import wrap_pi
from kinova_torque_ctrl.model import NV
from kinova_torque_ctrl.sim.plant_config import PlantConfig

DT = 1e-3
TIMEOUT = KortexBridgeConfig().reply_timeout


def torque_running(rig, model, n=30, conn=None, plant=None, wall=True, **kw):
    """A bridge in torque control holding gravity for `n` cycles, the arm on the wall clock
    (the full plant by default: its friction damps what a loaded machine's slow cycles
    excite)."""
    plant = PlantConfig() if plant is None else plant
    emu, server, arm, bridge = rig(devices=None, conn=conn, plant=plant, **kw)
    server.gen3.wall_clock = wall
    fb = run_gravity(bridge, model, bridge.start(0.0), n)
    assert bridge.state == BridgeState.TORQUE, bridge.fault
    return emu, server, arm, bridge, fb


def cycles_until_stopped(bridge, model, fb, t0, limit=100, extra=None):
    """Gravity (+ extra) commands until the bridge leaves torque control: the cycles it
    took (the one that ended it included)."""
    for i in range(1, limit + 1):
        tau = model.gravity(fb.q) if extra is None else model.gravity(fb.q) + extra
        fb = bridge.step(tau, t0 + i * DT)
        if bridge.state != BridgeState.TORQUE:
            return i, fb
    raise AssertionError(f"still in torque control after {limit} cycles")


# -- latency -------------------------------------------------------------------------------------
def test_refresh_latency_follows_its_distribution_and_late_replies_are_missed(rig, model,
                                                                             standin):
    """With a round trip of 250-600 µs and a 5 % tail to 5 ms: each Refresh takes at least
    its drawn latency, the median is inside 250-600 µs, exactly the replies drawn later than
    the 3 ms reply timeout are missed (ridden through), and every reply that came carries
    the arm's state at its sampling instant."""
    emu, server, arm, bridge, fb = torque_running(rig, model, n=5)
    g = server.gen3
    g.latency = standin.Latency(tail=0.05, tail_hi=5e-3, seed=3)
    took, drawn, agree = [], [], []
    for i in range(400):
        k = len(g.latencies)
        t = time.perf_counter()
        fb = bridge.step(model.gravity(fb.q), (10 + i) * DT)
        took.append(time.perf_counter() - t)
        drawn.append(g.latencies[k])
        if fb.fresh:
            agree.append(np.abs(wrap_pi(fb.q - g.samples[-1][1])).max())
    drawn_a, took_a = np.array(drawn), np.array(took)
    assert 250e-6 <= np.median(drawn_a) <= 600e-6
    # a reply is waited for until it lands, or the timeout
    assert np.all(took_a >= np.minimum(drawn_a, TIMEOUT) - 50e-6)
    late = int(np.sum(drawn_a > TIMEOUT))
    assert late >= 3  # the tail reached past the timeout: the case is tried
    # a draw within 0.2 ms of the timeout may fall either way on a loaded machine
    near = int(np.sum(np.abs(drawn_a - TIMEOUT) < 2e-4))
    assert late - near <= bridge.stats.missed_replies <= late + near
    assert bridge.state == BridgeState.TORQUE and bridge.stats.max_missed_in_row < 20
    assert max(agree) < 1e-5  # rad: the sampled state (float32 degrees on the wire)
    bridge.close()
    assert_safe_exit(server, emu, arm)


# -- the arm in wall time --------------------------------------------------------------------------
def test_a_stalled_bridge_lets_the_arm_sag_as_gravity_predicts(rig, model):
    """Torque control holding gravity, then one command short of it by δ (N m) and a 60 ms
    stall: the arm falls for the stall's wall time, not one cycle: as the URDF's model
    integrates that torque over the plant time between the two samples (≈ ½ M⁻¹(−δ) T²
    from rest), that plant time being the wall time between them (the ideal plant)."""
    # the ideal plant, which the model must match; entered in lockstep, where gravity holds
    # it still whatever the machine's load, then on the wall clock
    emu, server, arm, bridge, fb = torque_running(rig, model, n=30, plant=PlantConfig.ideal(),
                                                  wall=False)
    g = server.gen3
    g.wall_clock = True
    delta = np.array([0.0, 2.0, 0.0, 1.5, 0.0, 0.0, 0.0])
    tau = model.gravity(fb.q) - delta
    bridge.step(tau, 0.031)
    t1, q1, qd1, tick1 = g.samples[-1]
    time.sleep(0.060)
    k = len(g.samples)
    # (a loaded machine's longer stall may trip the following error in this cycle: the
    # sample is still the arm's state when the Refresh came)
    bridge.step(tau, 0.032)
    t2, q2, _, tick2 = g.samples[k]
    T = (tick2 - tick1) * DT  # plant time from the first sample to the second
    # the plant's time is the wall time, within the stepping's granularity
    assert abs(T - (t2 - t1)) < 2e-3, (T, t2 - t1)
    assert T > 0.058
    # Gravity's prediction, from the URDF's model: the arm's state at the first sample, the
    # short torque over the plant time to the second, integrated.
    q, qd = q1.copy(), qd1.copy()
    for _ in range(tick2 - tick1):
        qdd = np.linalg.solve(model.mass_matrix(q), tau - model.rnea(q, qd, np.zeros(NV)))
        qd = qd + qdd * DT
        q = q + qd * DT
    sag = q2 - q1
    np.testing.assert_allclose(sag, q - q1, rtol=0.03, atol=1e-4)
    # beyond the drift it had, ½ M⁻¹(−δ) T²: the stall's fall, not one cycle's
    fall = sag - qd1 * T
    assert np.abs(fall[[1, 3]]).min() > 1e-3  # rad: > 60x one cycle's
    first = -0.5 * np.linalg.solve(model.mass_matrix(q1), delta) * T**2
    np.testing.assert_allclose(fall[[1, 3]], first[[1, 3]], rtol=0.15)
    bridge.close()
    assert_safe_exit(server, emu, arm)


# -- lost replies ----------------------------------------------------------------------------------
@pytest.mark.parametrize("lost_as", ["timeout", "kclient"])
def test_a_lost_reply_and_a_short_burst_ride_through_a_longer_one_ends(rig, model, lost_as):
    """One lost reply, then a burst of max_missed_replies - 1: torque control rides through
    (the arm got every command: its frames keep advancing); max_missed_replies in a row end
    it, at the cycle of the last, through the safe exit."""
    emu, server, arm, bridge, fb = torque_running(rig, model, n=20, max_missed_replies=10)
    g = server.gen3
    g.lost_as = lost_as
    g.lose(1)
    fb = run_gravity(bridge, model, fb, 20, t0=0.02)
    assert bridge.stats.missed_replies == 1 and bridge.stats.max_missed_in_row == 1
    g.lose(9)
    fb = run_gravity(bridge, model, fb, 30, t0=0.04)
    assert bridge.state == BridgeState.TORQUE
    assert bridge.stats.missed_replies == 10 and bridge.stats.max_missed_in_row == 9
    assert emu.frame_errors == 0 and np.abs(fb.qd).max() < 0.05
    sends = emu.sends
    g.lose(10)
    n, fb = cycles_until_stopped(bridge, model, fb, 0.07)
    assert n == 10 and emu.sends == sends + 10 + 1  # + the exit's position command
    assert "lost link: 10 missed replies in a row" in bridge.fault
    assert ("KClientException" if lost_as == "kclient" else "TimeoutError") in bridge.fault
    bridge.close()
    assert_safe_exit(server, emu, arm)


def test_the_cable_pulled_ends_torque_control_within_max_missed_replies(rig, model):
    """Nothing reaches the arm any more on either router: torque control ends at the
    max_missed_replies-th cycle, the exit's calls each wait call_timeout_ms once or
    call_retries times (bounded, not Kortex's 10 s), and the base, after the connection
    inactivity timeout without a Refresh, has stopped the movement itself: every actuator
    in POSITION, single-level servoing."""
    call = 0.040  # s, call_timeout_ms
    conn = ConnectionConfig(call_timeout_ms=round(call * 1e3),
                            connection_inactivity_timeout_ms=150)
    # set up in lockstep: a loaded machine's slow setup must not trip the short timeout
    emu, server, arm, bridge, fb = torque_running(rig, model, n=20, conn=conn, wall=False,
                                                  max_missed_replies=20)
    g = server.gen3
    g.wall_clock = True
    g.pull_cable()
    t = time.perf_counter()
    n, fb = cycles_until_stopped(bridge, model, fb, 0.02)
    took = time.perf_counter() - t
    assert n == 20 and "lost link: 20 missed replies in a row" in bridge.fault
    # 20 Refreshes + the position command (3 ms each), SetControlMode: 3 attempts then 1
    # each, SetServoingMode 1: 10 calls of call_timeout_ms; a loaded machine's slack on top
    assert took < 21 * TIMEOUT + 10 * call + 0.5, took
    assert "tcp" in arm.silent
    assert sorted(set(e[1] for e in g.lost)) == ["Refresh", "SetControlMode",
                                                 "SetServoingMode"]
    assert g.base_stops == 1
    assert emu.modes == [ControlMode.POSITION] * NV
    assert emu.servoing == ServoingMode.SINGLE_LEVEL_SERVOING
    assert bridge.interface.release_failed  # the bridge says it could not confirm it
    bridge.close()
    assert server.sessions == {10000: "admin", 10001: "admin"}  # the arm never heard
    assert server.connected == set()


# -- sessions ------------------------------------------------------------------------------------
def test_an_expired_session_ends_the_bridge_without_logging_in_again(rig, model):
    """A stall longer than the session inactivity timeout: the arm has closed both
    sessions (and the base stopped the movement after the shorter connection inactivity
    timeout); the next Refresh is refused INVALID_SESSION: the bridge raises
    KortexSessionError, is stopped, tries no CreateSession, and its exit calls are each
    refused once (no retries)."""
    conn = ConnectionConfig(session_inactivity_timeout_ms=300,
                            connection_inactivity_timeout_ms=200)
    emu, server, arm, bridge, fb = torque_running(rig, model, n=20, conn=conn, wall=False)
    g = server.gen3
    g.wall_clock = True
    g.expire_sessions = True
    time.sleep(0.4)
    mark = len(server.log)
    with pytest.raises(KortexSessionError, match=r"session has expired.*INVALID_SESSION"):
        bridge.step(model.gravity(fb.q), 0.021)
    assert bridge.state == BridgeState.STOPPED
    assert "session has expired" in bridge.fault
    assert sorted(g.expired) == [10000, 10001] and g.base_stops == 1
    calls = [e[1] for e in server.log[mark:]]
    assert "CreateSession" not in calls
    assert calls.count("SetControlMode") == NV and calls.count("SetServoingMode") == 1
    assert emu.modes == [ControlMode.POSITION] * NV
    assert emu.servoing == ServoingMode.SINGLE_LEVEL_SERVOING
    bridge.close()
    assert "CreateSession" not in [e[1] for e in server.log[mark:]]


@pytest.mark.parametrize("user, password, code", [("admin", "wrong", "INVALID_PASSWORD"),
                                                   ("nobody", "admin", "USER_NOT_FOUND")])
def test_a_refused_login_is_one_line_and_nothing_is_left_open(standin, user, password,
                                                              code):
    from kinova_torque_ctrl.hardware.emulated_arm import EmulatedKortexArm
    from kinova_torque_ctrl.sim.plant import MujocoPlant

    server = standin.serve(EmulatedKortexArm(MujocoPlant(PlantConfig.ideal())))
    try:
        with pytest.raises(KortexLoginError) as info:
            KortexApiArm(ConnectionConfig(username=user, password=password))
        text = str(info.value)
        assert "\n" not in text and code in text and repr(user) in text
        assert info.value.__cause__ is None  # nothing chained to print
        assert server.sessions == {} and server.connected == set()
        assert not server.calls("BaseClient") and not server.calls("BaseCyclicClient")
    finally:
        standin.reset()


def test_the_cyclic_process_refused_login_exits_1_with_one_error_line(standin, capfd):
    """The cyclic process (its main, in this process, on the stand-in) with a wrong
    password: exit code 1 (EXIT_FAULT, hardware/cyclic/records.py), one error record naming
    INVALID_PASSWORD, no traceback on stderr, the arm never touched."""
    from kinova_torque_ctrl.hardware.cyclic.child import child_main
    from kinova_torque_ctrl.hardware.cyclic.records import EXIT_FAULT
    from kinova_torque_ctrl.hardware.emulated_arm import EmulatedKortexArm
    from kinova_torque_ctrl.nodes.kortex_bridge import kortex_bridge_defaults
    from kinova_torque_ctrl.sim.plant import MujocoPlant

    server = standin.serve(EmulatedKortexArm(MujocoPlant(PlantConfig.ideal())))
    params = dict(kortex_bridge_defaults(), password="wrong")
    pipes = [os.pipe() for _ in range(3)]
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    stdin = sys.stdin
    try:
        # The parameters on a pipe, as the parent hands them to the child.
        stdin_r, stdin_w = os.pipe()
        os.write(stdin_w, json.dumps(params).encode() + b"\n")
        os.close(stdin_w)
        sys.stdin = os.fdopen(stdin_r)
        code = child_main(["--commands", str(pipes[0][0]), "--states", str(pipes[1][1]),
                           "--events", str(pipes[2][1])])
        os.set_blocking(pipes[2][0], False)
        events = os.read(pipes[2][0], 65536).decode(errors="replace")
    finally:
        if sys.stdin is not stdin:
            sys.stdin.close()
        sys.stdin = stdin
        for s, h in saved.items():
            signal.signal(s, h)
        for r, w in pipes:
            os.close(r)
            os.close(w)
        standin.reset()
    assert code == EXIT_FAULT == 1
    assert "INVALID_PASSWORD" in events and "refused the login of 'admin'" in events
    assert "Traceback" not in events
    err = capfd.readouterr().err
    assert "Traceback" not in err
    assert server.sessions == {} and not server.calls("BaseClient")


# -- faults and the e-stop -------------------------------------------------------------------------
FAULTS = [
    # (name, how, actuator, bridge config, extra torque)
    ("FOLLOWING_ERROR", lambda g, emu: g.trip(3, "following_error"), 3, {}, None),
    ("JOINT_LIMIT_HIGH", lambda g, emu: g.trip(4, "joint_limit_high"), 4, {}, None),
    ("MAXIMUM_MOTOR_TEMPERATURE", lambda g, emu: g.heat(5, 95.0), 5, {}, None),
    # the arm's own velocity safety: the bridge's limit set above it so the arm's trips
    ("MAXIMUM_VELOCITY", None, 7, {"velocity_limit": (10.0,) * NV},
     np.array([0, 0, 0, 0, 0, 0, 5.0])),
    # a torque beyond the actuator's peak, which the bridge's effort limit let through
    ("MAXIMUM_TORQUE", None, 7, {"effort_limit": (50.0,) * NV}, np.array([0, 0, 0, 0, 0, 0, 12.0])),
]


@pytest.mark.parametrize("name, how, actuator, cfg, extra", FAULTS, ids=[f[0] for f in FAULTS])
def test_a_latched_fault_ends_torque_control_at_once_named(rig, model, name, how, actuator,
                                                          cfg, extra):
    """The arm's safety latches its bank bit: the reply that carries it ends torque control
    in that cycle, the fault named (actuator and bit) in the bridge's fault and in the loop's
    /diagnostics status; the arm is braked and stays faulted until ClearFaults."""
    from diagnostic_msgs.msg import DiagnosticStatus

    emu, server, arm, bridge, fb = torque_running(rig, model, n=20, **cfg)
    g = server.gen3
    g.limits = True
    if how is not None:
        how(g, emu)
    for i in range(1, 2000):
        k = len(g.samples)
        fb = bridge.step(model.gravity(fb.q) + (0 if extra is None else extra), 0.02 + i * DT)
        if bridge.state != BridgeState.TORQUE:
            break
    if how is not None:
        assert i == 1  # the next reply carries it
    if name == "MAXIMUM_VELOCITY":  # ended at the first cycle beyond the arm's threshold
        assert abs(g.samples[k][2][6]) > g.velocity_trip[6] >= abs(g.samples[k - 1][2][6])
    if name == "MAXIMUM_TORQUE":
        assert i == 1
    words = f"actuator {actuator} fault_bank_a=0x"
    assert words in bridge.fault and f"({name})" in bridge.fault, bridge.fault
    status = _diagnostics_of(bridge)
    assert status.level == DiagnosticStatus.ERROR and name in status.message, status.message
    assert emu.faulted  # latched: the bridge does not clear it
    bridge.close()
    assert_safe_exit(server, emu, arm)


def test_the_emergency_stop_ends_torque_control_and_refuses_commands_until_cleared(rig,
                                                                                   model):
    """E-stop pressed: the next reply carries the base's EMERGENCY_STOP_ACTIVATED and every
    actuator's EMERGENCY_LINE_ASSERTED: torque control ends in that cycle, the e-stop named;
    the exit's Refresh is refused (ROBOT_IN_EMERGENCY_STOP), POSITION and single-level
    servoing go through; the arm, braked, does not move; a new bridge is refused until the
    e-stop is released and ClearFaults."""
    emu, server, arm, bridge, fb = torque_running(rig, model, n=20)
    g = server.gen3
    g.press_estop()
    q0 = emu.plant.true_state().q.copy()
    fb = bridge.step(model.gravity(fb.q), 0.021)
    assert bridge.state == BridgeState.STOPPED
    assert "base fault_bank_a=0x800000 (EMERGENCY_STOP_ACTIVATED)" in bridge.fault
    assert "(EMERGENCY_LINE_ASSERTED)" in bridge.fault
    assert fb.q is not None and bridge.last_raw.active_state == 4  # ARMSTATE_IN_FAULT
    failed = [e.detail for e in bridge.events if e.kind == "position_command_failed"]
    assert failed and "ROBOT_IN_EMERGENCY_STOP" in failed[0]
    status = _diagnostics_of(bridge)
    assert "EMERGENCY_STOP_ACTIVATED" in status.message, status.message
    bridge.close()
    assert_safe_exit(server, emu, arm)
    time.sleep(0.05)  # the arm braked on the wall clock
    arm2 = KortexApiArm(ConnectionConfig())
    try:
        arm2.refresh_feedback()  # a feedback is still answered: the e-stop shows
        assert np.abs(emu.plant.true_state().q - q0).max() < np.deg2rad(0.1)
        with pytest.raises(Exception, match="ROBOT_IN_EMERGENCY_STOP"):
            arm2.clear_faults()  # still pressed
        g.release_estop()
        arm2.clear_faults()
        fb2 = arm2.refresh_feedback()
        assert fb2.faults() == [] and not emu.faulted
    finally:
        arm2.close()
