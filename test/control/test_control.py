"""The task QP, the reference, the inner loop's safety and the validation of every input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinova_torque_ctrl.apps.config import load_setup
from kinova_torque_ctrl.apps.experiment import RunOptions, run_experiment
from kinova_torque_ctrl.control import CircleReference, InnerLoop, TaskQP, check_reachable
from kinova_torque_ctrl.control.compensators import LoopInput, PassivityFeedback
from kinova_torque_ctrl.control.config import InnerLoopConfig, ReferenceConfig, TaskConfig
from kinova_torque_ctrl.control.safety import SafeHold
from kinova_torque_ctrl.core.fields import ConfigError
from kinova_torque_ctrl.core.gen3 import HOME_Q
from kinova_torque_ctrl.model import NV

HOME = np.array(HOME_Q)


# -- the QP -----------------------------------------------------------------------------------
def kkt_solution(dyn, q, qd, cfg: TaskConfig, target):
    """The unconstrained optimum by hand: (JᵀJ + w I) q̈ = Jᵀ(x̃̈ − J̇q̇) + w q̈p."""
    J = dyn.J[:3]
    xdd = target[2] + cfg.dd * (target[1] - J @ qd) + cfg.dp * (target[0] - dyn.position)
    err = cfg.home_q - q
    err = np.pi - np.mod(np.pi - err, 2 * np.pi)
    qdd_p = cfg.posture_kp * err - cfg.posture_kd * qd
    w = cfg.posture_weight
    return np.linalg.solve(J.T @ J + w * np.eye(NV), J.T @ (xdd - dyn.dJdq[:3]) + w * qdd_p)


def cost(dyn, q, qd, cfg: TaskConfig, target, qdd) -> float:
    """The tasks' least squares by hand: ‖J q̈ + J̇q̇ − x̃̈‖² + w ‖q̈ − q̈p‖²."""
    J = dyn.J[:3]
    xdd = target[2] + cfg.dd * (target[1] - J @ qd) + cfg.dp * (target[0] - dyn.position)
    err = cfg.home_q - q
    qdd_p = cfg.posture_kp * (np.pi - np.mod(np.pi - err, 2 * np.pi)) - cfg.posture_kd * qd
    r = J @ qdd + dyn.dJdq[:3] - xdd
    return float(r @ r + cfg.posture_weight * (qdd - qdd_p) @ (qdd - qdd_p))


def test_qp_equals_the_least_squares_solution_when_no_limit_is_active(rotor_model):
    """With no limit binding, the QP's answer is the KKT solution of the tasks alone (an
    independent form: (JᵀJ + w I) q̈ = ...), to rounding: `TaskQP` takes the unconstrained
    minimiser then, not OSQP's answer within its tolerances."""
    rng = np.random.default_rng(11)
    cfg = TaskConfig()
    qp = TaskQP(cfg, rotor_model.limits)
    free = 0
    for _ in range(30):
        q = HOME + rng.uniform(-0.2, 0.2, NV)
        qd = rng.uniform(-0.1, 0.1, NV)
        dyn = rotor_model.dynamics(q, qd)
        target = (dyn.position + rng.uniform(-0.01, 0.01, 3), rng.uniform(-0.05, 0.05, 3),
                  np.zeros(3))
        res = qp.solve(q, qd, dyn, target)
        expected = kkt_solution(dyn, q, qd, cfg, target)
        assert res.ok
        if np.all(np.abs(expected) < 0.9 * cfg.acceleration_limit):
            free += 1
            assert not res.bound
            assert np.allclose(res.qdd, expected, rtol=1e-8, atol=1e-9)
    assert free >= 20


def test_the_shortcut_is_the_osqp_solution_and_never_taken_when_a_limit_binds(rotor_model):
    """On random states and targets, near and far: the answer meets every limit (to OSQP's
    tolerance when it solved), and OSQP solved it exactly when the unconstrained minimiser
    breaks one; otherwise it is that minimiser, whose cost OSQP's answer does not beat."""
    cfg = TaskConfig()
    qp, forced = TaskQP(cfg, rotor_model.limits), TaskQP(cfg, rotor_model.limits)
    forced._strictly_convex = False  # OSQP every tick: the reference
    rng = np.random.default_rng(3)
    tau_max = cfg.torque_margin * rotor_model.limits.effort
    seen = {True: 0, False: 0}
    for k in range(60):
        q = HOME + rng.uniform(-0.5, 0.5, NV)
        qd = rng.uniform(-1.0, 1.0, NV) * (k % 3 == 0)
        dyn = rotor_model.dynamics(q, qd)
        reach = [0.01, 0.1, 0.6][k % 3]
        target = (dyn.position + rng.uniform(-reach, reach, 3), rng.uniform(-1, 1, 3),
                  np.zeros(3))
        res, ref = qp.solve(q, qd, dyn, target), forced.solve(q, qd, dyn, target)
        assert res.ok and ref.ok and ref.bound
        seen[res.bound] += 1
        free = kkt_solution(dyn, q, qd, cfg, target)
        tau_free = dyn.M @ free + dyn.C @ qd + dyn.g
        v = rotor_model.limits.velocity
        meets = (np.all(np.abs(free) <= cfg.acceleration_limit)
                 and np.all(np.abs(tau_free) <= tau_max)
                 and np.all(np.abs(qd + cfg.velocity_horizon * free) <= v))
        assert res.bound == (not meets), k
        if not res.bound:  # the exact optimum: OSQP's answer is no better
            assert np.allclose(res.qdd, free, rtol=1e-8, atol=1e-9), k
            assert cost(dyn, q, qd, cfg, target, res.qdd) <= \
                cost(dyn, q, qd, cfg, target, ref.qdd) + 1e-9, k
        tau = dyn.M @ res.qdd + dyn.C @ qd + dyn.g
        assert np.all(np.abs(tau) <= tau_max * (1 + 1e-3))
        assert np.all(np.abs(res.qdd) <= cfg.acceleration_limit * (1 + 1e-3))
    assert seen[True] >= 10 and seen[False] >= 10, seen


def test_qp_respects_torque_and_acceleration_limits(rotor_model):
    cfg = TaskConfig()
    qp = TaskQP(cfg, rotor_model.limits)
    q, qd = HOME.copy(), np.zeros(7)
    dyn = rotor_model.dynamics(q, qd)
    far = (dyn.position + np.array([0.0, 0.5, 0.5]), np.zeros(3), np.zeros(3))  # a huge step
    res = qp.solve(q, qd, dyn, far)
    assert res.ok
    tau = dyn.M @ res.qdd + dyn.C @ qd + dyn.g
    tau_max = cfg.torque_margin * rotor_model.limits.effort
    assert np.all(np.abs(tau) <= tau_max * (1 + 1e-3))
    assert np.all(np.abs(res.qdd) <= cfg.acceleration_limit * (1 + 1e-3))
    # the limit is active: the unconstrained optimum would exceed it
    free = kkt_solution(dyn, q, qd, cfg, far)
    assert np.any(np.abs(dyn.M @ free + dyn.g) > tau_max) or np.any(
        np.abs(free) > cfg.acceleration_limit)


def test_qp_keeps_velocity_within_limits_over_its_horizon(rotor_model):
    cfg = TaskConfig()
    qp = TaskQP(cfg, rotor_model.limits)
    qd = 0.98 * rotor_model.limits.velocity
    dyn = rotor_model.dynamics(HOME, qd)
    res = qp.solve(HOME, qd, dyn, (dyn.position + 0.3, np.ones(3), np.zeros(3)))
    assert res.ok
    assert np.all(qd + cfg.velocity_horizon * res.qdd <= rotor_model.limits.velocity * (1 + 1e-3))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_a_non_finite_problem_fails_at_once_and_the_next_one_solves(rotor_model):
    """A non-finite target never yields a q̈c (ok False: the inner loop holds safe), and is
    not handed to OSQP to run to max_iter; the QP solves the next sane tick."""
    qp = TaskQP(TaskConfig(), rotor_model.limits)
    dyn = rotor_model.dynamics(HOME, np.zeros(7))
    for bad in (np.nan, np.inf, -np.inf):
        res = qp.solve(HOME, np.zeros(7), dyn, (dyn.position + bad, np.zeros(3), np.zeros(3)))
        assert not res.ok and res.iterations == 0 and res.status == "problem not finite"
    far = qp.solve(HOME, np.zeros(7), dyn, (dyn.position + 0.5, np.zeros(3), np.zeros(3)))
    near = qp.solve(HOME, np.zeros(7), dyn, (dyn.position + 0.001, np.zeros(3), np.zeros(3)))
    assert far.ok and far.bound and near.ok and not near.bound


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_bounds_that_cross_fail_the_tick_instead_of_raising(rotor_model):
    """q̇ = 1e20 rad/s: the torque rows' bounds pass OSQP's infinity, and its clamp to ±1e30
    would make one cross (l > u), which OSQP refuses by raising; the tick fails with the
    reason instead (q̈c NaN for the inner loop: the safe command), and the next sane tick
    solves."""
    qp = TaskQP(TaskConfig(), rotor_model.limits)
    qd = np.full(7, 1e20)
    dyn = rotor_model.dynamics(HOME, qd)
    res = qp.solve(HOME, qd, dyn, (dyn.position, np.zeros(3), np.zeros(3)))
    assert not res.ok and res.status == "bounds beyond OSQP's infinity", res
    dyn = rotor_model.dynamics(HOME, np.zeros(7))
    far = qp.solve(HOME, np.zeros(7), dyn, (dyn.position + 0.5, np.zeros(3), np.zeros(3)))
    assert far.ok and far.bound


def test_pf_restart_on_a_singular_matrix_starts_from_zero_velocity_error():
    """PF's bumpless restart solves (C + K) s = u_fb; with no solution (K = 0 and C = 0, or
    terms not finite) it restarts at q̇c = q̇ (s = 0) rather than raising."""
    pf = PassivityFeedback(k_mass=0.0, k_identity=0.0)
    z = np.zeros((7, 7))
    x = LoopInput(M=z, C=z, g=np.zeros(7), qd=np.arange(7.0), qdd_c=np.zeros(7), dt=1e-3)
    pf.start(x, np.ones(7))
    assert np.array_equal(pf.qd_c, x.qd)


def test_qp_is_warm_started_and_updated_in_place(rotor_model):
    qp = TaskQP(TaskConfig(), rotor_model.limits)
    dyn = rotor_model.dynamics(HOME, np.zeros(7))
    target = (dyn.position + 0.5, np.zeros(3), np.zeros(3))  # far: the limits bind
    first = qp.solve(HOME, np.zeros(7), dyn, target)
    solver = qp._solver
    again = qp.solve(HOME, np.zeros(7), dyn, target)
    assert first.bound and again.bound and qp.bound_ticks == 2
    assert qp._solver is solver  # same OSQP object: updated, not rebuilt
    assert again.iterations <= first.iterations
    # The same optimum, to OSQP's tolerances (joint 7 only feels the posture task's 1e-4:
    # its q̈ may differ, the cost may not).
    cfg = TaskConfig()
    f1, f2 = (cost(dyn, HOME, np.zeros(7), cfg, target, r.qdd) for r in (first, again))
    assert f2 == pytest.approx(f1, rel=1e-4)


def test_infeasible_qp_yields_nan_and_the_inner_loop_falls_back(rotor_model):
    setup = load_setup()
    from kinova_torque_ctrl.control import TaskController

    tc = TaskController(setup.task, setup.reference, rotor_model, check=False)
    # gravity needs more than 5 % of the peak torque and the box allows almost no q̈:
    # the torque rows contradict the acceleration bounds
    tight = dataclasses.replace(setup.task, torque_margin=0.05,
                                acceleration_limit=np.full(7, 0.01))
    tc.qp = TaskQP(tight, rotor_model.limits)
    q = HOME.copy()
    q[1] = 1.2  # shoulder far out: large gravity torque
    out = tc.step(0.0, q, np.zeros(7))
    assert not out.qp.ok and np.all(np.isnan(out.qdd_c))
    loop = InnerLoop(setup.inner_loop, rotor_model.limits.effort, rotor_model)
    il = loop.step(q, np.zeros(7), out.qdd_c, np.zeros(7), 1e-3)
    assert il.fallback and "commanded acceleration" in il.reason
    expected = SafeHold(rotor_model, setup.inner_loop.fallback_damping).torque(q, np.zeros(7))
    assert np.allclose(il.tau, expected)


# -- the inner loop's safety ------------------------------------------------------------------
def test_nan_state_never_yields_a_torque(rotor_model):
    loop = InnerLoop(InnerLoopConfig(), rotor_model.limits.effort, rotor_model)
    q = HOME.copy()
    q[3] = np.nan
    il = loop.step(q, np.zeros(7), np.zeros(7), np.zeros(7), 1e-3)
    assert il.fallback and np.all(il.tau == 0.0)
    qd = np.full(7, np.inf)
    il = loop.step(HOME, qd, np.zeros(7), np.zeros(7), 1e-3)
    assert il.fallback and np.all(np.isfinite(il.tau))


def test_torque_is_clipped_to_the_effort_limits(rotor_model):
    loop = InnerLoop(InnerLoopConfig(compensator="ID"), rotor_model.limits.effort, rotor_model)
    il = loop.step(HOME, np.zeros(7), np.full(7, 1e4), np.zeros(7), 1e-3)
    assert il.saturated and not il.fallback
    assert np.all(np.abs(il.tau) <= rotor_model.limits.effort)


def test_et_residual_runs_in_every_mode(rotor_model):
    """The estimate is ready when ET is switched in: it ran while ID was active."""
    loop = InnerLoop(InnerLoopConfig(compensator="ID"), rotor_model.limits.effort, rotor_model)
    for _ in range(300):
        # the arm is held at rest by torques that are short of gravity by 1 N m on joint 2
        tau = rotor_model.gravity(HOME) - np.array([0, 1.0, 0, 0, 0, 0, 0])
        loop.step(HOME, np.zeros(7), np.zeros(7), tau, 1e-3)
    # at rest, eq. 5 says the residual sees u_d = g − u: 1 N m on joint 2
    assert loop.residual.u_r[1] == pytest.approx(1.0, rel=0.02)
    assert loop.active == "ID"


# -- the reference ------------------------------------------------------------------------
def test_reference_is_smooth_and_consistent():
    cfg = ReferenceConfig()
    start = np.array([0.457, 0.0013, 0.434])
    ref = CircleReference(cfg, start)
    dt = 1e-4
    ts = np.arange(0, ref.duration, dt)
    P = np.array([ref.sample(t).position for t in ts])
    V = np.array([ref.sample(t).velocity for t in ts])
    A = np.array([ref.sample(t).acceleration for t in ts])
    # velocity and acceleration are the derivatives of position and velocity
    assert np.allclose(np.gradient(P, dt, axis=0)[1:-1], V[1:-1], atol=1e-3)
    assert np.allclose(np.gradient(V, dt, axis=0)[1:-1], A[1:-1], atol=2e-2)
    # no jump in acceleration anywhere (phase boundaries included)
    assert np.abs(np.diff(A, axis=0)).max() < 0.01
    # the tracking phase is the circle: radius r, angular speed ω, in the y–z plane
    tr = np.array([ref.sample(t).phase == "track" for t in ts])
    rel = P[tr] - cfg.center
    assert np.allclose(np.linalg.norm(rel, axis=1), cfg.radius, atol=1e-9)
    assert np.allclose(rel[:, 0], 0.0, atol=1e-12)
    assert np.allclose(np.linalg.norm(V[tr], axis=1), cfg.radius * cfg.omega, atol=1e-9)
    assert tr.sum() * dt == pytest.approx(cfg.periods * 2 * np.pi / cfg.omega, abs=2 * dt)
    assert np.allclose(P[0], start)


def test_unreachable_circle_centre_is_refused(rotor_model):
    cfg = ReferenceConfig(center=np.array([1.2, 0.0, 0.4]))
    with pytest.raises(ConfigError, match=r"reference\.center.*not reachable"):
        check_reachable(cfg, rotor_model, HOME)
    check_reachable(ReferenceConfig(), rotor_model, HOME)  # the default one is fine


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"inner_loop": {"compensator": "XY"}}, "compensator"),
        ({"inner_loop": {"pf": {"k_mass": -1.0}}}, "pf.k_mass"),
        ({"inner_loop": {"pf": {"k_mass": 0.0, "k_identity": 0.0}}}, "pf.k_mass"),
        ({"inner_loop": {"et": {"lambda": 0.0}}}, "et.lambda"),
        ({"inner_loop": {"et": {"lambda": [1.0, 2.0]}}}, "et.lambda"),
        ({"task_qp": {"task": {"dp": 0.0}}}, "task.dp"),
        ({"task_qp": {"task": {"dd": -2.0}}}, "task.dd"),
        ({"task_qp": {"reference": {"radius": -0.1}}}, "reference.radius"),
        ({"task_qp": {"reference": {"periods": 0}}}, "reference.periods"),
        # typos are refused, not silently left at their defaults
        ({"inner_loop": {"pf": {"k_mas": 30.0}}}, "pf.k_mas: unknown field"),
        ({"inner_loop": {"compensater": "ET"}}, "compensater: unknown field"),
        ({"task_qp": {"task": {"dpp": 1.0}}}, "task.dpp: unknown field"),
        ({"task_qp": {"referense": {}}}, "referense: unknown field"),
    ],
)
def test_bad_values_are_refused_with_field_and_value(overrides, field):
    with pytest.raises(ConfigError) as err:
        load_setup(overrides=overrides)
    assert field in str(err.value)
    assert "gen3_sim.yaml" in str(err.value)


def test_unreachable_centre_refuses_the_run_before_it_starts(tmp_path):
    with pytest.raises(ConfigError, match="not reachable"):
        run_experiment(RunOptions(), out_dir=tmp_path, config=_config_with(
            tmp_path, "center: [0.45, 0.0, 0.45]", "center: [1.5, 0.0, 0.45]"))
    assert not list(tmp_path.glob("*.mcap"))  # nothing ran, nothing written


def _config_with(tmp_path, old, new):
    from kinova_torque_ctrl.core.params_file import default_config_path

    text = default_config_path().read_text()
    assert old in text
    p = tmp_path / "cfg.yaml"
    p.write_text(text.replace(old, new))
    return p


def test_set_gains_refuses_and_changes_nothing(rotor_model):
    loop = InnerLoop(InnerLoopConfig(), rotor_model.limits.effort, rotor_model)
    before = (loop.pf.k_mass, loop.pf.k_identity, loop.residual.Lambda.copy())
    for kwargs in ({"k_mass": -1}, {"k_mass": 0, "k_identity": 0}, {"et_lambda": [1, 2]},
                   {"et_lambda": -3.0}, {"k_identity": float("nan")}):
        with pytest.raises(ConfigError):
            loop.set_gains(**kwargs)
        assert (loop.pf.k_mass, loop.pf.k_identity) == before[:2]
        assert np.array_equal(loop.residual.Lambda, before[2])
    with pytest.raises(ConfigError, match="one of"):
        loop.switch("XY")
    assert loop.active == "PF"


def test_joint_states_in_another_order_are_read_in_ours():
    from kinova_torque_ctrl.interfaces import messages as m

    q = np.arange(7) * 0.1
    msg = m.joint_state(0, q, q + 1, q + 2)
    perm = [3, 0, 6, 1, 5, 2, 4]
    msg.name = [msg.name[i] for i in perm]
    msg.position = [q[i] for i in perm]
    msg.velocity = [q[i] + 1 for i in perm]
    msg.effort = [q[i] + 2 for i in perm]
    a, b, c = m.joint_arrays(msg)
    assert np.allclose(a, q) and np.allclose(b, q + 1) and np.allclose(c, q + 2)
    msg.name = ["joint_1"] * 7  # not our joints: refused downstream (wrong shape)
    assert m.joint_arrays(msg)[0].shape != (7,)


# -- what the loop refuses and how it recovers (issue 8) -------------------------------------
@pytest.mark.parametrize("gains, words", [
    ({"et_lambda": 2500.0}, "Λ dt must be <= 1"),  # e_k = (1 − Λdt) e_(k−1): diverges at ≥ 2
    ({"et_lambda": [15.0] * 6 + [1000.1]}, "Λ dt must be <= 1"),
    ({"k_identity": 400.0}, "PF's s decays"),  # dt (a + b / 0.22 kg m²) = 1.83
    ({"k_mass": 990.0}, "PF's s decays"),
    ({"k_mass": float("nan")}, "finite"),
    ({"et_lambda": float("inf")}, "finite"),
])
def test_gains_the_loop_cannot_run_at_1khz_are_refused_and_nothing_changes(rotor_model, gains,
                                                                          words):
    loop = InnerLoop(InnerLoopConfig(), rotor_model.limits.effort, rotor_model, dt=1e-3)
    before = (loop.pf.k_mass, loop.pf.k_identity, loop.residual.Lambda.copy())
    with pytest.raises(ConfigError, match=words):
        loop.set_gains(**gains)
    assert (loop.pf.k_mass, loop.pf.k_identity) == before[:2]
    assert np.array_equal(loop.residual.Lambda, before[2])
    # the bound is the loop's rate: at 250 Hz a quarter of the gain is the limit
    with pytest.raises(ConfigError, match="Λ dt"):
        InnerLoop(InnerLoopConfig(et_lambda=np.full(7, 300.0)), rotor_model.limits.effort,
                  rotor_model, dt=4e-3)
    loop.set_gains(et_lambda=1000.0)  # exactly at the bound: accepted


def test_a_diverged_residual_reseeds_itself_and_et_works_again(rotor_model):
    """Eq. 7 from a corrupted state: the residual restarts from the momentum of now (said
    once), and ET then estimates the external torque again instead of holding safe."""
    loop = InnerLoop(InnerLoopConfig(compensator="ET"), rotor_model.limits.effort, rotor_model)
    tau = rotor_model.gravity(HOME) - np.array([0, 1.0, 0, 0, 0, 0, 0])
    for _ in range(50):
        loop.step(HOME, np.zeros(7), np.zeros(7), tau, 1e-3)
    loop.residual.integral[:] = np.inf  # what a NaN input or an unstable gain leaves behind
    out = loop.step(HOME, np.zeros(7), np.zeros(7), tau, 1e-3)
    assert loop.recoveries == 1 and "re-seeded" in loop.last_recovery
    assert np.all(np.isfinite(out.tau)) and not out.fallback
    for _ in range(300):
        out = loop.step(HOME, np.zeros(7), np.zeros(7), tau, 1e-3)
    assert loop.residual.u_r[1] == pytest.approx(1.0, rel=0.02)  # u_d = g − u again
    assert not out.fallback and loop.recoveries == 1


def test_a_reported_torque_no_drive_can_apply_is_not_believed(rotor_model):
    loop = InnerLoop(InnerLoopConfig(compensator="ET"), rotor_model.limits.effort, rotor_model)
    for _ in range(20):
        out = loop.step(HOME, np.zeros(7), np.zeros(7), np.full(7, 1e300), 1e-3)
    assert np.all(np.isfinite(loop.residual.u_r)) and loop.recoveries == 0
    assert np.all(np.abs(out.tau) <= rotor_model.limits.effort)


def test_restart_starts_every_integrator_again(rotor_model):
    loop = InnerLoop(InnerLoopConfig(compensator="PF"), rotor_model.limits.effort, rotor_model)
    for _ in range(100):
        loop.step(HOME, np.full(7, 0.1), np.ones(7), rotor_model.gravity(HOME), 1e-3)
    assert np.any(loop.residual.u_r != 0) and np.any(loop.pf.s != 0)
    loop.restart()
    out = loop.step(HOME, np.zeros(7), np.zeros(7), rotor_model.gravity(HOME), 1e-3)
    assert np.all(out.u_r == 0) and np.all(out.s == 0) and np.all(out.u_fb == 0)
    assert loop.active == "PF" and (loop.pf.k_mass, loop.pf.k_identity) == (15.0, 10.0)


def test_a_tick_integrates_over_the_time_since_the_last_state_within_bounds(rotor_model):
    """InnerLoop.elapsed: one period at the first state, the gap since the last state when
    states were dropped (real time), never below one period nor above MAX_STEP_TICKS; a
    restart starts again at one period."""
    loop = InnerLoop(InnerLoopConfig(), rotor_model.limits.effort, rotor_model, dt=1e-3)
    assert loop.elapsed(5_000_000) == pytest.approx(1e-3)
    assert loop.elapsed(8_000_000) == pytest.approx(3e-3)  # two states dropped
    assert loop.elapsed(8_100_000) == pytest.approx(1e-3)  # early: at least one period
    assert loop.elapsed(1_000_000_000) == pytest.approx(loop.MAX_STEP_TICKS * 1e-3)
    loop.restart()
    assert loop.elapsed(2_000_000) == pytest.approx(1e-3)


def test_each_task_objective_is_its_weighted_squared_residual(rotor_model, rng):
    """The Task base (mink's manner): ½ q̈ᵀ H q̈ + cᵀ q̈ + w eᵀe = w ‖J q̈ + e‖² for any q̈,
    for every task, from the task's own Jacobian and error."""
    from kinova_torque_ctrl.control.qp_types import QPContext
    from kinova_torque_ctrl.control.tasks import OrientationTask, PositionTask, PostureTask

    q, qd = rng.uniform(-2, 2, NV), rng.uniform(-1, 1, NV)
    ctx = QPContext(q=q, qd=qd, dyn=rotor_model.dynamics(q, qd))
    position = PositionTask(60.0, 15.5, weight=2.0)
    position.set_target(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))
    for task in (position, PostureTask(np.zeros(NV), 10.0, 6.3, 1e-2),
                 OrientationTask(60.0, 15.5, 0.5)):
        obj = task.objective(ctx)
        J, e = task.jacobian(ctx), task.error(ctx)
        for _ in range(5):
            qdd = rng.normal(size=NV) * 10
            quad = 0.5 * qdd @ obj.H @ qdd + obj.c @ qdd + task.weight * e @ e
            assert quad == pytest.approx(task.weight * np.sum((J @ qdd + e) ** 2), rel=1e-9)


@pytest.mark.parametrize("make, words", [
    (lambda: __import__("kinova_torque_ctrl.control.tasks", fromlist=["x"]).PositionTask(
        -1.0, 15.5), "dp: must be > 0"),
    (lambda: __import__("kinova_torque_ctrl.control.tasks", fromlist=["x"]).PostureTask(
        np.zeros(NV), 1.0, 1.0, float("nan")), "weight: must be >= 0"),
])
def test_a_task_checks_its_own_gains(make, words):
    with pytest.raises(ConfigError, match=words):
        make()
