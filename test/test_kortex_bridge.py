"""KortexBridge against the emulated Kortex arm (the project's only test double)."""

import math

import numpy as np
import pytest

from kinova_torque_ctrl.control.safety import SafeHold
from kinova_torque_ctrl.core.config import DEFAULT_RATE_HZ
from kinova_torque_ctrl.hardware.bridge_core import (
    BridgeConfig,
    BridgeState,
    KortexBridge,
    KortexBridgeError,
)
from kinova_torque_ctrl.hardware.emulated_arm import FOLLOWING_ERROR_BIT, EmulatedKortexArm
from kinova_torque_ctrl.hardware.kortex_client import (
    ControlMode,
    CyclicCommand,
    KortexCommandError,
    KortexUnavailableError,
    ServoingMode,
)
from kinova_torque_ctrl.hardware.kortex_units import rad_to_deg360
from kinova_torque_ctrl.model import NV, RobotModel
from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig

DT = 1.0 / DEFAULT_RATE_HZ  # the plant's step (PlantConfig.timestep), the bridge's cycle
POSITION_ALL = [ControlMode.POSITION] * NV


@pytest.fixture(scope="module")
def model():
    return RobotModel()


@pytest.fixture
def make(model):
    """make(plant_config=None, **bridge_kw) -> (arm, bridge): an emulated arm and its bridge.
    Every bridge made is closed after the test, however the test ends (close is idempotent:
    a test that closes its bridge itself, to check what closing does, may)."""
    bridges: list[KortexBridge] = []

    def make_bridge(plant_config=None, **bridge_kw):
        plant = MujocoPlant(plant_config if plant_config is not None else PlantConfig.ideal())
        arm = EmulatedKortexArm(plant)
        bridge = KortexBridge(arm, SafeHold(model, 5.0), BridgeConfig(**bridge_kw),
                              log=lambda level, msg: None)
        bridges.append(bridge)
        return arm, bridge

    yield make_bridge
    for bridge in bridges:
        bridge.close()


def assert_back_in_position_mode(arm):
    assert arm.modes == POSITION_ALL
    assert arm.servoing == ServoingMode.SINGLE_LEVEL_SERVOING
    assert arm.violations == 0, [e for e in arm.events if e.kind == "violation"]


def run_gravity(bridge, model, fb, n, t0=0.0, extra=None):
    for i in range(n):
        tau = model.gravity(fb.q) if extra is None else model.gravity(fb.q) + extra
        fb = bridge.step(tau, t0 + (i + 1) * DT)
    return fb


# -- the safe sequence ----------------------------------------------------------------------
def test_safe_sequence_order_on_the_arm(make):
    arm, bridge = make()
    bridge.start(0.0)
    log = [(e.kind, e.detail) for e in arm.events]
    expected = [("servoing", "SINGLE_LEVEL_SERVOING"), ("refresh_feedback", ""),
                ("servoing", "LOW_LEVEL_SERVOING"),
                ("send", "LOW_LEVEL_SERVOING [" + ",".join(["POSITION"] * 7) + "]")]
    expected += [("control_mode", f"{i}:TORQUE") for i in range(1, 8)]
    assert log == expected
    assert arm.sends == 1  # exactly one Refresh before the TORQUE switch
    assert arm.violations == 0
    assert arm.max_following_error_deg == 0.0  # the first command's position was measured
    assert bridge.state == BridgeState.TORQUE
    bridge.close()
    log = [(e.kind, e.detail) for e in arm.events][len(expected):]
    # exit: a position command (one more send), POSITION x 7, then single-level, then close
    assert log == ([("send", "LOW_LEVEL_SERVOING [" + ",".join(["TORQUE"] * 7) + "]")]
                   + [("control_mode", f"{i}:POSITION") for i in range(1, 8)]
                   + [("servoing", "SINGLE_LEVEL_SERVOING"), ("close", "")])
    assert arm.sends == 2
    assert_back_in_position_mode(arm)
    kinds = bridge.event_kinds()
    assert kinds.index("position_command") < kinds.index("stopped")


def test_torque_applied_only_after_each_actuator_switched(model, make):
    arm, bridge = make()
    fb = bridge.start(0.0)
    switch_tick = {int(e.detail.split(":")[0]): e.tick for e in arm.events
                   if e.kind == "control_mode" and e.detail.endswith("TORQUE")}
    assert np.all(arm.first_torque_tick < 0)  # no commanded torque applied during start
    run_gravity(bridge, model, fb, 5)
    for dev in range(1, 8):
        assert arm.first_torque_tick[dev - 1] >= switch_tick[dev]


def test_emulated_arm_refuses_torque_mode_out_of_order(model):
    arm = EmulatedKortexArm(MujocoPlant(PlantConfig.ideal()))
    with pytest.raises(KortexCommandError):
        arm.set_control_mode(1, ControlMode.TORQUE)  # still single-level
    arm.set_servoing_mode(ServoingMode.LOW_LEVEL_SERVOING)
    with pytest.raises(KortexCommandError):
        arm.set_control_mode(1, ControlMode.TORQUE)  # no Refresh yet
    assert arm.violations == 2 and arm.modes == POSITION_ALL


def test_step_before_start_sends_nothing(make):
    arm, bridge = make()
    with pytest.raises(KortexBridgeError):
        bridge.step(np.zeros(7), 0.0)
    assert arm.sends == 0


def test_start_refused_on_a_fault_and_leaves_the_arm_alone(make):
    arm, bridge = make()
    arm.fault_bank_a[2] = 0x4
    with pytest.raises(KortexBridgeError, match="actuator 3 fault_bank_a=0x4"):
        bridge.start(0.0)
    assert arm.sends == 0 and bridge.state == BridgeState.STOPPED
    assert_back_in_position_mode(arm)


# -- the cycle ------------------------------------------------------------------------------
def test_command_position_always_measured_across_the_wrap(model, make):
    """Joint 7 spun through ±π and joint 1 swung across 0/360°: never a following error, and
    the reported angles stay continuous and equal to the plant's."""
    arm, bridge = make()
    fb = bridge.start(0.0)
    q_prev = fb.q.copy()
    max_jump = 0.0
    kd = 20.0 * model.mass_matrix(fb.q).diagonal()  # light damping, stable on every joint
    kd[6] = 0.0
    for i in range(3000):
        t = (i + 1) * DT
        tau = model.gravity(fb.q) - kd * fb.qd
        tau[6] += 0.5 * (0.9 - fb.qd[6])  # joint 7 at ~0.9 rad/s: 1.57 -> past π -> ~4.2
        tau[0] += 20.0 * (0.05 * math.sin(8 * t) - fb.q[0])  # joint 1 around 0 rad (0/360°)
        fb = bridge.step(tau, t)
        max_jump = max(max_jump, float(np.max(np.abs(fb.q - q_prev))))
        q_prev = fb.q.copy()
    assert fb.status == "command" and bridge.active
    assert not arm.faulted and arm.warning_bank_a.sum() == 0
    assert arm.max_following_error_deg < 0.1  # one 1 ms step of motion at most
    assert fb.q[6] > math.pi + 0.5  # it did cross the wrap
    np.testing.assert_allclose(fb.q, arm.plant.true_state().q, atol=1e-9)
    assert max_jump < 0.01
    assert arm.frame_errors == 0


def test_emulated_following_error_faults_on_an_offset_position(model):
    arm = EmulatedKortexArm(MujocoPlant(PlantConfig.ideal()))
    fb = arm.refresh_feedback()
    arm.set_servoing_mode(ServoingMode.LOW_LEVEL_SERVOING)
    cmd = CyclicCommand(frame_id=1, command_id=np.ones(7, dtype=np.int64),
                        position=fb.position.copy(), torque_joint=fb.torque.copy())
    cmd.position[4] = (cmd.position[4] + 6.0) % 360.0  # joint 5 sits at 0°: across the wrap
    out = arm.send(cmd, 0.003)
    assert out.fault_bank_a[4] & FOLLOWING_ERROR_BIT
    assert out.fault_bank_a[[0, 1, 2, 3, 5, 6]].sum() == 0


def test_watchdog_trips_within_the_timeout_then_recovers(model, make):
    arm, bridge = make(watchdog_timeout=0.010)
    hold = SafeHold(model, 5.0)
    fb = bridge.start(0.0)
    fb = run_gravity(bridge, model, fb, 50)  # commands up to t = 0.050
    t_last = 0.050
    tripped_at = None
    for i in range(1, 30):
        t = t_last + i * DT
        prev = (fb.q.copy(), fb.qd.copy())
        fb = bridge.step(None, t)
        if fb.status == "hold":
            tripped_at = t
            np.testing.assert_allclose(fb.tau_command, hold.torque(*prev), atol=1e-9)
            break
    assert tripped_at is not None
    assert 0.010 < tripped_at - t_last <= 0.010 + DT + 1e-12
    tau = model.gravity(fb.q) + 0.1
    fb = bridge.step(tau, tripped_at + DT)
    assert fb.status == "command"
    np.testing.assert_allclose(fb.tau_command, tau, atol=1e-12)  # the command, not the hold
    assert bridge.stats.watchdog_trips == 1
    assert bridge.event_kinds().count("watchdog_recover") == 2  # first command, and now


@pytest.mark.parametrize("bad", [np.full(7, np.nan), np.array([0, 0, np.inf, 0, 0, 0, 0.0]),
                                 np.zeros(6), np.array([1.0, 2.0, np.nan, 0, 0, 0, 0])])
def test_nan_command_never_reaches_the_arm(model, make, bad):
    arm, bridge = make()
    fb = bridge.start(0.0)
    fb = run_gravity(bridge, model, fb, 5)
    for i in range(30):
        fb = bridge.step(bad, 0.005 + (i + 1) * DT)
        assert np.all(np.isfinite(fb.tau_command))
    assert arm.nonfinite_commands == 0  # the arm would have refused (and counted) a NaN
    assert bridge.stats.invalid_commands == 30
    assert fb.status == "hold"  # a bad command is no command: the watchdog tripped
    assert np.all(np.isfinite(arm.plant.true_state().q))


def test_torque_clipped_to_effort_limits(make):
    arm, bridge = make()
    fb = bridge.start(0.0)
    fb = bridge.step(np.full(7, 100.0), DT)
    np.testing.assert_array_equal(fb.tau_command, [39.0] * 4 + [9.0] * 3)
    assert bridge.stats.clipped == 1


def test_velocity_over_the_limit_holds_and_reports(model, make):
    arm, bridge = make(PlantConfig(),  # armature: joint 7 speeds up over ~0.1 s
                       velocity_limit=(1.3963,) * 4 + (1.2218,) * 2 + (0.5,))
    fb = bridge.start(0.0)
    push = np.array([0, 0, 0, 0, 0, 0, 2.5])
    over_at = first_over = None
    for i in range(400):
        fb = bridge.step(model.gravity(fb.q) + push, (i + 1) * DT)
        if fb.status == "hold":
            over_at = i
            break
        if first_over is None and abs(fb.qd[6]) > 0.5:
            first_over = i
    # the first cycle answering a state beyond the limit holds
    assert first_over is not None and over_at == first_over + 1
    assert "velocity limit" in fb.fault and "joint_7" in fb.fault
    peak = fb.qd[6]
    for i in range(300):  # the controller keeps pushing; the hold ignores it
        prev = (fb.q.copy(), fb.qd.copy())
        fb = bridge.step(model.gravity(fb.q) + push, 1.0 + i * DT)
        assert fb.status == "hold"
    np.testing.assert_allclose(fb.tau_command, SafeHold(model, 5.0).torque(*prev), atol=1e-9)
    assert abs(fb.qd[6]) < 0.5 * peak  # damped, not driven
    assert bridge.active  # the hold needs torque mode: it stays on


def test_fault_bank_ends_torque_control(model, make):
    arm, bridge = make()
    fb = bridge.start(0.0)
    fb = run_gravity(bridge, model, fb, 20)
    arm.inject_fault(4)
    fb = bridge.step(model.gravity(fb.q), 0.021)
    assert fb.status == "stopped" and bridge.state == BridgeState.STOPPED
    assert "actuator 4 fault_bank_a" in bridge.fault
    assert_back_in_position_mode(arm)
    sends = arm.sends
    fb = bridge.step(model.gravity(fb.q), 0.022)  # after the stop: nothing is sent
    assert arm.sends == sends and fb.status == "stopped"


def test_exception_mid_loop_runs_shutdown(model, make):
    arm, bridge = make()
    fb = bridge.start(0.0)
    fb = run_gravity(bridge, model, fb, 10)
    arm.fail_next_send(RuntimeError("cable pulled"))
    with pytest.raises(RuntimeError, match="cable pulled"):
        bridge.step(model.gravity(fb.q), 0.011)
    assert bridge.state == BridgeState.STOPPED and "shutdown" in bridge.event_kinds()
    assert_back_in_position_mode(arm)


def test_exception_in_the_callers_loop_runs_shutdown(model, make):
    arm, bridge = make()
    with pytest.raises(ZeroDivisionError), bridge:
        fb = bridge.step(None, DT)
        fb = run_gravity(bridge, model, fb, 10, t0=DT)
        _ = 1 / 0
    assert bridge.state == BridgeState.STOPPED
    assert_back_in_position_mode(arm)
    assert arm.closed


@pytest.mark.parametrize("dropped,stops", [(19, False), (20, True), (40, True)])
def test_missed_replies_in_a_row_end_torque_control(model, make, dropped, stops):
    arm, bridge = make(max_missed_replies=20)
    fb = bridge.start(0.0)
    fb = run_gravity(bridge, model, fb, 10)
    arm.drop_replies(dropped)
    fb = run_gravity(bridge, model, fb, 25, t0=0.010)
    assert (bridge.state == BridgeState.STOPPED) == stops
    if stops:
        assert "lost link: 20 missed replies" in bridge.fault
        assert_back_in_position_mode(arm)  # the TCP mode changes ran even over a dead UDP link
        if dropped > 20:
            assert "position_command_failed" in bridge.event_kinds()
    else:
        assert bridge.active and bridge.stats.max_missed_in_row == 19 and fb.fresh


def test_frame_id_wraps_modulo_65536(model, make):
    arm, bridge = make(first_frame_id=65530)
    fb = bridge.start(0.0)
    run_gravity(bridge, model, fb, 20)
    assert arm.frame_errors == 0
    assert bridge._cmd.frame_id == (65530 + 21) % 65536


def test_shutdown_is_idempotent(make):
    arm, bridge = make()
    bridge.start(0.0)
    bridge.shutdown()
    n = len(arm.events)
    bridge.shutdown()
    bridge.close()
    bridge.close()
    assert len(arm.events) == n + 1  # only the one close
    assert_back_in_position_mode(arm)


@pytest.mark.parametrize("plant_config", [PlantConfig.ideal(), PlantConfig()],
                         ids=["ideal", "friction+armature"])
def test_gravity_compensation_through_the_bridge_holds_still(model, make, plant_config):
    arm, bridge = make(plant_config)
    fb = bridge.start(0.0)
    q0 = fb.q.copy()
    fb = run_gravity(bridge, model, fb, 1000)
    drift = float(np.max(np.abs(fb.q - q0)))
    assert drift < 1e-2, drift
    assert fb.status == "command" and bridge.stats.commanded == 1000
    bridge.close()
    assert_back_in_position_mode(arm)


def test_real_arm_without_kortex_api_says_how_to_install():
    import importlib.util

    if importlib.util.find_spec("kortex_api") is not None:
        pytest.skip("kortex_api is installed here")
    from kinova_torque_ctrl.hardware.kortex_client import ConnectionConfig, KortexApiArm

    with pytest.raises(KortexUnavailableError, match=r"kortex_api-2\.6\.0\.post3"):
        KortexApiArm(ConnectionConfig())


def test_units_of_the_feedback(make):
    arm, bridge = make()
    fb = bridge.start(0.0)
    true = arm.plant.true_state()
    np.testing.assert_allclose(fb.q, true.q, atol=1e-9)
    raw = arm.refresh_feedback()
    np.testing.assert_allclose(raw.position, rad_to_deg360(true.q), atol=1e-9)
    assert np.all((raw.position >= 0) & (raw.position < 360))


def test_close_during_a_shutdown_in_another_thread_waits_for_it(model, make):
    """The node's exit (close) racing its cyclic thread's shutdown: the sessions are closed
    only after every actuator is back in POSITION mode."""
    import threading
    import time

    arm, bridge = make()
    fb = bridge.start(0.0)
    run_gravity(bridge, model, fb, 10)
    slow_set_mode = arm.set_control_mode

    def slow(actuator, mode):
        time.sleep(0.02)  # a TCP round trip
        slow_set_mode(actuator, mode)

    arm.set_control_mode = slow
    modes_at_close = {}
    real_close = arm.close

    def close():
        modes_at_close["modes"] = list(arm.modes)
        modes_at_close["servoing"] = arm.servoing
        real_close()

    arm.close = close
    worker = threading.Thread(target=bridge.shutdown, args=("Ctrl-C",))
    worker.start()
    time.sleep(0.03)  # the worker is in the middle of the mode changes
    bridge.close()
    worker.join()
    assert modes_at_close["modes"] == POSITION_ALL
    assert modes_at_close["servoing"] == ServoingMode.SINGLE_LEVEL_SERVOING


def test_bridge_default_limits_are_the_urdf_limits(model):
    """The bridge's defaults must not drift from the model's (one set of Gen3 limits)."""
    from kinova_torque_ctrl.hardware.bridge_core import GEN3_EFFORT, GEN3_VELOCITY

    assert np.allclose(GEN3_EFFORT, model.limits.effort)
    assert np.allclose(GEN3_VELOCITY, model.limits.velocity)
