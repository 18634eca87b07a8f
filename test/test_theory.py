"""The inner loops against the paper's closed forms, on the real MuJoCo plant and model.

Each test runs the plant in closed loop with the same objects the nodes use (TaskController,
InnerLoop) and compares a measured quantity with the theory of sections III and IV.
"""

from __future__ import annotations

import numpy as np
import pytest

from kinova_torque_ctrl.config import load_setup
from kinova_torque_ctrl.control import InnerLoop, TaskController
from kinova_torque_ctrl.control.inner_loops import (
    LoopInput,
    MomentumResidual,
    PassivityFeedback,
    inverse_dynamics,
)
from kinova_torque_ctrl.model import RobotModel
from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig

DT = 1e-3
U_D = np.array([0.0, 2.0, 0.5, -1.5, 0.3, 0.4, 0.2])  # N m, constant joint disturbance


ARMATURE = [0.40] * 4 + [0.22] * 3  # kg m²; the model knows it, so it stays exact


def make_loop(compensator: str, joint_torque=None, inner: dict | None = None):
    """Rigid plant with rotor inertia (+ a constant joint torque), the exact model of it,
    a set-point at the start. Without the rotor inertia the wrist is so light that
    K = 15 M + 10 I exceeds what a 1 ms loop can integrate (K dt > 2 M on joint 7)."""
    overrides = {
        "inner_loop": {"compensator": compensator, **(inner or {})},
        "task_qp": {"reference": {"settle_time": 1000.0}},
    }
    setup = load_setup(overrides=overrides)
    extras = {"armature": {"enabled": True, "values": ARMATURE}}
    if joint_torque is not None:
        extras["disturbance"] = {"joint_torque": list(joint_torque)}
    plant = MujocoPlant(PlantConfig.ideal(**extras))
    model = RobotModel(armature=ARMATURE)
    task = TaskController(setup.task, setup.reference, model, check=False)
    loop = InnerLoop(setup.inner_loop, model.limits.effort, model)
    plant.reset()
    st = plant.state()
    task.start(st.t, st.q)
    return plant, model, task, loop, setup


def run(plant, task, loop, n, record=None):
    for _ in range(n):
        st = plant.state()
        out = task.step(st.t, st.q, st.qd)
        il = loop.step(st.q, st.qd, out.qdd_c, st.tau_applied, DT, dyn=out.dyn)
        assert not il.fallback, il.reason
        if record is not None:
            record(st, out, il)
        plant.step(il.tau)
    return out, il


def test_pf_error_energy_decays_at_least_at_rate_alpha():
    """Section III-A: V = ½ sᵀ M s, V̇ = −sᵀ K s <= −α V, α = σmin(K) / σmax(M)."""
    plant, model, task, loop, setup = make_loop("PF")
    st = plant.state()
    s0 = np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.3, 0.2])  # rad/s
    loop.pf.qd_c = st.qd + s0
    V, alpha = [], []
    a, b = setup.inner_loop.k_mass, setup.inner_loop.k_identity

    def rec(st, out, il):
        M = out.dyn.M
        ev = np.linalg.eigvalsh(M)
        V.append(il.V)
        alpha.append((a * ev.min() + b) / ev.max())

    run(plant, task, loop, 400, rec)
    V = np.array(V)
    t = np.arange(len(V)) * DT
    alpha_min = min(alpha)
    bound = V[0] * np.exp(-alpha_min * t)
    assert V[0] > 1e-3
    # the bound holds all along (a 2 % allowance for the 1 ms discretisation) ...
    assert np.all(V <= bound * 1.02 + 1e-12), np.max(V / bound)
    # ... and the decay is real: after 0.4 s V lost more than the bound's guarantee at 0.1 s
    assert V[-1] < V[0] * np.exp(-alpha_min * 0.1)


def test_et_residual_follows_first_order_response():
    """Eq. 7: u̇_r = Λ (u_d − u_r): u_r(t) = (1 − e^(−Λt)) u_d, 63 % at t = 1/Λ."""
    plant, model, task, loop, setup = make_loop("ET", joint_torque=U_D)
    lam = float(setup.inner_loop.et_lambda[0])
    ur = []
    run(plant, task, loop, int(3 / lam / DT) + 2, lambda st, out, il: ur.append(il.u_r))
    ur = np.array(ur)
    big = np.abs(U_D) > 0.1
    k63 = round(1 / lam / DT)
    ratio = ur[k63, big] / U_D[big]
    assert np.all(np.abs(ratio - (1 - np.exp(-1))) < 0.05 * (1 - np.exp(-1))), ratio
    # and the whole curve, including 95 % at 3/Λ
    t = np.arange(len(ur)) * DT
    expected = (1 - np.exp(-lam * t))[:, None] * U_D[None, big]
    assert np.max(np.abs(ur[:, big] - expected)) < 0.05 * np.abs(U_D).max()


def _settle(compensator, seconds=6.0):
    plant, model, task, loop, setup = make_loop(compensator, joint_torque=U_D)
    out, il = run(plant, task, loop, int(seconds / DT))
    st = plant.state()
    e = out.position - task.reference.sample(st.t).position
    return plant, model, loop, setup, st, e, out


def test_id_static_error_matches_eq_28():
    """Eq. 28: e_ss = Dp⁻¹ J M⁻¹ u_d under pure inverse dynamics."""
    plant, model, loop, setup, st, e, out = _settle("ID")
    assert np.linalg.norm(st.qd) < 1e-3  # static
    d = model.dynamics(st.q, np.zeros(7))
    predicted = d.J[:3] @ np.linalg.solve(d.M, U_D) / setup.task.dp
    assert np.linalg.norm(predicted) > 5e-3  # a sizeable error, so 10 % has meaning
    assert np.linalg.norm(e - predicted) < 0.10 * np.linalg.norm(predicted), (e, predicted)


def test_pf_static_error_vanishes_and_qdc_balances_disturbance_eq_31():
    """Eq. 31: e_ss = 0 and q̇c_ss = −K⁻¹ u_d."""
    plant, model, loop, setup, st, e, out = _settle("PF")
    assert np.linalg.norm(e) < 2e-4
    d = model.dynamics(st.q, np.zeros(7))
    K = loop.pf.gain(d.M)
    expected = -np.linalg.solve(K, U_D)
    assert np.linalg.norm(loop.pf.qd_c - expected) < 0.10 * np.linalg.norm(expected)


def test_et_static_error_vanishes_eq_32():
    """Eq. 32: residual cancellation leaves no static task error; u_r = u_d."""
    plant, model, loop, setup, st, e, out = _settle("ET")
    assert np.linalg.norm(e) < 2e-4
    assert np.allclose(loop.residual.u_r, U_D, atol=1e-3)


def test_et_with_lambda_k_minv_equals_pf_eq_11():
    """Eq. 11 with M frozen (so C = 0): Λ = K M⁻¹ makes ET's torque that of PF, tick by tick.

    A linear plant M q̈ = u + u_d (M constant, g = 0) under the same q̈c sequence; with a
    mismatched Λ the torques differ, so the agreement is no accident.
    """
    rng = np.random.default_rng(3)
    A = rng.normal(size=(7, 7))
    M = A @ A.T + 0.5 * np.eye(7)
    C = np.zeros((7, 7))
    g = np.zeros(7)
    a, b = 15.0, 10.0
    K = a * M + b * np.eye(7)
    u_d = rng.normal(size=7)
    qdd_c = [np.sin(0.01 * k + np.arange(7)) for k in range(500)]

    def simulate(law):
        qd = rng.normal(size=7) * 0 + 0.1
        taus = []
        prev = np.zeros(7)
        for k in range(500):
            x = LoopInput(M=M, C=C, g=g, qd=qd, qdd_c=qdd_c[k], dt=DT)
            tau = law(x, prev)
            taus.append(tau - inverse_dynamics(x))  # the feedback part, u − u_c
            qd = qd + np.linalg.solve(M, tau + u_d) * DT
            prev = tau
        return np.array(taus)

    pf = PassivityFeedback(a, b)

    def pf_law(x, prev):
        return inverse_dynamics(x) + pf.feedback(x)

    def et_law_with(lam):
        r = MomentumResidual(lam)

        def law(x, prev):
            u_r = r.update(x.M, x.C, x.g, x.qd, prev, x.dt)
            return inverse_dynamics(x) - u_r
        return law

    tau_pf = simulate(pf_law)
    tau_et = simulate(et_law_with(K @ np.linalg.inv(M)))
    tau_et_wrong = simulate(et_law_with(15.0))
    scale = np.abs(tau_pf).max()
    assert scale > 0.1
    assert np.max(np.abs(tau_et - tau_pf)) < 1e-9 * scale
    assert np.max(np.abs(tau_et_wrong - tau_pf)) > 5e-2 * scale


def test_pf_matches_velocity_error_dynamics_eq_12():
    """Eq. 12/14 on the plant: ṡ = −M⁻¹ (C + K) s, checked by finite differences of s."""
    plant, model, task, loop, setup = make_loop("PF")
    st = plant.state()
    loop.pf.qd_c = st.qd + np.array([0.2, -0.1, 0.1, 0.2, -0.2, 0.1, 0.1])
    S, pred = [], []

    def rec(st, out, il):
        S.append(il.s.copy())
        d = out.dyn
        pred.append(-np.linalg.solve(d.M, (d.C + loop.pf.gain(d.M)) @ il.s))

    run(plant, task, loop, 100, rec)
    S = np.array(S)
    sdot = (S[2:] - S[:-2]) / (2 * DT)
    pred = np.array(pred)[1:-1]
    # s decays at up to ~60 /s: a central difference over 2 ms of a 1 ms-integrated signal
    # carries a few % of discretisation error (λ dt ≈ 0.06).
    assert np.max(np.abs(sdot - pred)) < 0.06 * np.abs(pred).max()


@pytest.mark.parametrize("target", ["PF", "ET", "ID"])
def test_switch_while_moving_is_bumpless(target):
    """A switch mid-motion moves the torque no more than the motion itself does per tick."""
    setup = load_setup(overrides={"inner_loop": {"compensator": "PF" if target != "PF" else
                                                 "ET"}})
    plant = MujocoPlant(PlantConfig.from_dict(setup.plant))
    model = RobotModel(armature=setup.model.model_armature)
    task = TaskController(setup.task, setup.reference, model, check=False)
    loop = InnerLoop(setup.inner_loop, model.limits.effort, model)
    plant.reset()
    task.start(0.0, plant.state().q)
    taus = []
    switch_at = 2500  # during the approach move
    for k in range(2600):
        if k == switch_at:
            loop.switch(target)
        st = plant.state()
        out = task.step(st.t, st.q, st.qd)
        il = loop.step(st.q, st.qd, out.qdd_c, st.tau_applied, DT, dyn=out.dyn)
        taus.append(il.tau)
        plant.step(il.tau)
    taus = np.array(taus)
    steps = np.abs(np.diff(taus, axis=0)).max(axis=1)
    normal = np.percentile(steps[switch_at - 500:switch_at - 1], 99)
    assert loop.active == target
    assert steps[switch_at - 1:switch_at + 30].max() < max(5 * normal, 0.2), (
        steps[switch_at - 1:switch_at + 30].max(), normal)
