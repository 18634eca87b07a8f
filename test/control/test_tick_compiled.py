"""The compiled tick (control/tick_kernels.py) against its oracle, the numpy code.

Two controllers side by side, each with its own TaskQP and InnerLoop state, the one on the
numpy path and the other compiled, fed the same states tick by tick: on the paper's protocol
(a headless run's states, each compensator, a switch, a gain change and a reconfiguration
mid-run) and on random states (hypothesis: non-finite and huge values among them, so that
the QP's OSQP path, the residual's and PF's recoveries and every safe hold are taken). Every
output must agree to 1e-12 relative (the kernels make the same floating-point operations in
the same order, so they agree to the bit in practice; `MAX_REL` records the largest
difference seen). And the processes that do not tick never import numba, and a process
after `ktc warmup` compiles nothing.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
from graph_helpers import FAST_REFERENCE
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kinova_torque_ctrl.apps.config import load_setup
from kinova_torque_ctrl.apps.experiment import HeadlessRun
from kinova_torque_ctrl.control import TaskController
from kinova_torque_ctrl.control.config import COMPENSATORS, InnerLoopConfig, TaskConfig
from kinova_torque_ctrl.control.inner_loop import InnerLoop
from kinova_torque_ctrl.control.task_qp import TaskQP
from kinova_torque_ctrl.interfaces import messages as m
from kinova_torque_ctrl.model import RobotModel

RTOL = 1e-12
MAX_REL: dict[str, float] = {}  # the largest relative difference seen, per output
#: KTC_TICK_EXAMPLES: more examples, drawn at random (else 60, the same each run).
EXAMPLES = int(os.environ.get("KTC_TICK_EXAMPLES", "60"))


def assert_same(name: str, got, want, k: int = -1) -> None:
    """got == want (the output `name` of tick k) to RTOL relative, an absolute floor of RTOL
    times the output's scale (its largest finite entry, at least 1); NaN where NaN, inf
    where inf."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    fin = want[np.isfinite(want)]
    scale = max(1.0, float(np.max(np.abs(fin), initial=0.0)))
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, equal_nan=True,
                               err_msg=f"tick {k}: {name}")
    both = np.isfinite(got) & np.isfinite(want)
    if both.any():
        rel = float(np.max(np.abs(got[both] - want[both]))) / scale
        MAX_REL[name] = max(MAX_REL.get(name, 0.0), rel)


def assert_qp_same(k, got, want) -> None:
    assert (got.ok, got.bound, got.status, got.iterations) == \
        (want.ok, want.bound, want.status, want.iterations), k
    assert_same("q̈c", got.qdd, want.qdd, k)


def assert_loop_same(k, got, want, loop_got: InnerLoop, loop_want: InnerLoop) -> None:
    assert (got.fallback, got.reason, got.saturated, got.compensator) == \
        (want.fallback, want.reason, want.saturated, want.compensator), k
    for name in ("tau", "u_c", "u_fb", "u_r", "s", "V", "s_K_s", "s_u_fb", "blend"):
        assert_same(name, getattr(got, name), getattr(want, name), k)
    assert (loop_got.recoveries, loop_got.last_recovery, loop_got.active, loop_got.ticks) == \
        (loop_want.recoveries, loop_want.last_recovery, loop_want.active, loop_want.ticks), k
    assert_same("β", loop_got.hybrid.beta, loop_want.hybrid.beta, k)
    assert_same("q̇c", np.nan if loop_got.pf.qd_c is None else loop_got.pf.qd_c,
                np.nan if loop_want.pf.qd_c is None else loop_want.pf.qd_c, k)


def test_the_default_tick_is_the_compiled_one():
    setup = load_setup()
    assert setup.tick == "compiled"
    run = HeadlessRun(setup)
    assert run.task.qp._kernel is not None and run.inner._tk is not None
    numpy_run = HeadlessRun(dataclasses.replace(setup, tick="numpy"))
    assert numpy_run.task.qp._kernel is None and numpy_run.inner._tk is None
    # an orientation task: the QP's numpy code (the kernel knows the default two tasks)
    oriented = TaskQP(TaskConfig(orientation_weight=1.0), run.model.limits, compiled=True)
    assert oriented._kernel is None


# -- (i) the paper's protocol ----------------------------------------------------------------
NEXT = {"ID": "PF", "PF": "ET", "ET": "HY", "HY": "PF"}


# ID's and PF's runs visit all four loops (ID -> PF -> HY, PF -> ET -> HY): `make test`
# runs them; the runs that start from ET and HY are `make faults`' (~5 s each here).
@pytest.mark.parametrize("compensator", [
    c if c in ("ID", "PF") else pytest.param(c, marks=pytest.mark.long) for c in COMPENSATORS])
def test_on_the_protocol_the_compiled_tick_is_the_numpy_tick(compensator):
    """A headless run on the numpy path drives the plant; the compiled controller gets the
    same states. A third in, a switch to another loop (a fade); half-way, a gain change (PF
    restarts, Λ re-seeds the residual); at two thirds HY's precision phase (β blends)."""
    setup = load_setup(overrides={
        "inner_loop": {"compensator": compensator},
        "sim_bridge": {"plant": {"payload": {"mass": 0.8}}},
        "task_qp": {"reference": {**FAST_REFERENCE, "periods": 1}}})
    run = HeadlessRun(dataclasses.replace(setup, tick="numpy"))
    model = run.model
    task = TaskController(setup.task, setup.reference, model, compiled=True)
    loop = InnerLoop(setup.inner_loop, model.limits.effort, model, dt=setup.dt, compiled=True)
    n = 1500  # the switch at 0.5 s, the gains at 0.75 s, HY from 1.0 s, tracking from 1.2 s

    def on_tick(k, s, out, il):
        if k == 0:
            task.start(run.task.t0, s.q)
        o = task.step(m.s_to_ns(s.t) * 1e-9, s.q, s.qd)
        assert_qp_same(k, o.qp, out.qp)
        assert_same("q̈c", o.qdd_c, out.qdd_c, k)
        got = loop.step(s.q, s.qd, o.qdd_c, s.tau_applied, setup.dt, dyn=o.dyn)
        assert_loop_same(k, got, il, loop, run.inner)
        for ctl in (loop, run.inner):
            if k == n // 3:
                ctl.switch(NEXT[compensator])
            if k == n // 2:
                ctl.set_gains(k_mass=10.0, k_identity=8.0, et_lambda=np.full(7, 20.0))
            if k == 2 * n // 3:
                ctl.reconfigure(dataclasses.replace(ctl.config, hy_precision=True))
                ctl.switch("HY")

    run.run(None, duration=n * setup.dt, on_tick=on_tick)
    assert loop.active == run.inner.active == "HY" and loop.hybrid.beta == 1.0


# -- (ii) random states ----------------------------------------------------------------------
SPECIAL = [np.nan, np.inf, -np.inf, 1e300, -1e300, 1e30, -1e15, 0.0]


def vectors(n: int, lo: float, hi: float):
    """Mostly plain vectors, some with non-finite or huge entries."""
    plain = arrays(float, n, elements=st.floats(lo, hi))
    wild = arrays(float, n, elements=st.one_of(st.floats(lo, hi), st.sampled_from(SPECIAL)))
    return st.one_of(plain, plain, plain, wild)


TICK = st.fixed_dictionaries({
    "q": vectors(7, -4.0, 4.0),
    "qd": vectors(7, -3.0, 3.0),
    "tau": vectors(7, -200.0, 200.0),
    "target": vectors(3, -1.0, 1.0),
    "qdd": st.one_of(st.none(), st.none(), vectors(7, -50.0, 50.0)),  # None: the QP's
    "age": st.sampled_from([0.0, 0.0, 0.001, 0.5, np.nan]),
    "dt": st.sampled_from([0.001, 0.001, 0.004]),
    "event": st.sampled_from([None] * 6 + ["switch", "gains", "restart", "precision"]),
    "to": st.sampled_from(COMPENSATORS),
})


@pytest.fixture(scope="module")
def model():
    return RobotModel(armature=np.array([0.4] * 4 + [0.22] * 3))


def attempt(f, *args):
    """f's result, or the exception it raised (as text: no state may raise, on either path;
    OSQP's refusal of bounds that huge values make cross, and PF's restart on a matrix that
    is not finite, once did)."""
    try:
        return f(*args)
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"


@settings(max_examples=EXAMPLES, deadline=None, derandomize=os.environ.get(
              "KTC_TICK_EXAMPLES") is None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(ticks=st.lists(TICK, min_size=1, max_size=12),
       compensator=st.sampled_from(COMPENSATORS))
def test_on_random_states_the_compiled_tick_is_the_numpy_tick(model, ticks, compensator):
    """Same q̈c, torque, diagnostics, fallback and reason on every tick, whatever the state:
    NaN, inf and 1e300 entries (the QP's OSQP path, "problem not finite", the residual's
    re-seeding, PF's restart, the safe holds) and random switches, gain changes, restarts."""
    cfg = InnerLoopConfig(compensator=compensator)
    task = TaskConfig()
    paths = [(TaskQP(task, model.limits, compiled=c),
              InnerLoop(cfg, model.limits.effort, model, compiled=c)) for c in (False, True)]
    with np.errstate(all="ignore"):
        for k, t in enumerate(ticks):
            dyn = model.dynamics(t["q"], t["qd"])
            target = (t["target"] + np.array([0.45, 0.0, 0.45]), np.zeros(3), np.zeros(3))
            res = [attempt(qp.solve, t["q"], t["qd"], dyn, target) for qp, _ in paths]
            assert not any(isinstance(r, str) for r in res), (k, res)
            assert_qp_same(k, res[1], res[0])
            assert paths[0][0].bound_ticks == paths[1][0].bound_ticks
            outs = []
            for (_, loop), r in zip(paths, res, strict=True):
                ok = not isinstance(r, str) and r.ok
                qdd = t["qdd"] if t["qdd"] is not None else (r.qdd if ok  # type: ignore
                                                             else np.full(7, np.nan))
                p = attempt(loop.prepare, t["q"], t["qd"], t["tau"], t["dt"], dyn)
                outs.append(p if isinstance(p, str) else loop.finish(p, qdd, t["age"]))
            assert not any(isinstance(o, str) for o in outs), (k, outs)
            assert_loop_same(k, outs[1], outs[0], paths[1][1], paths[0][1])
            for _, loop in paths:
                if t["event"] == "switch":
                    loop.switch(t["to"])
                elif t["event"] == "gains":
                    loop.set_gains(k_mass=5.0 + k, et_lambda=np.full(7, 10.0 + k))
                elif t["event"] == "restart":
                    loop.restart()
                elif t["event"] == "precision":
                    loop.reconfigure(dataclasses.replace(loop.config, hy_precision=True))


def test_the_largest_difference_seen():
    """(After the tests above, in this module's order: what they saw, for the report.)"""
    print({k: f"{v:.1e}" for k, v in sorted(MAX_REL.items())})
    assert all(v <= RTOL for v in MAX_REL.values())


# -- the processes: no numba where nothing ticks, nothing compiled after the warm-up ---------
def _python(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=300)
    return out.stdout.strip()


@pytest.mark.graph
def test_the_processes_that_do_not_tick_do_not_import_numba():
    code = ("import sys\n"
            "import kinova_torque_ctrl.nodes.recorder, kinova_torque_ctrl.apps.analysis\n"
            "import kinova_torque_ctrl.bag.reader, kinova_torque_ctrl.cli.main\n"
            "from kinova_torque_ctrl.apps.config import load_setup\n"
            "from kinova_torque_ctrl.apps.experiment import HeadlessRun\n"
            "import dataclasses\n"
            "HeadlessRun(dataclasses.replace(load_setup(), tick='numpy'))\n"
            "print('numba' in sys.modules)")
    assert _python(code) == "False"


@pytest.mark.graph
def test_after_the_warmup_a_tick_compiles_nothing():
    """`ktc warmup`, then a fresh process runs the compiled headless tick: every kernel came
    from numba's cache (a hit per kernel, no miss: a miss is a compilation)."""
    subprocess.run([sys.executable, "-m", "kinova_torque_ctrl.cli.main", "warmup"], check=True,
                   capture_output=True, timeout=600)
    code = ("from kinova_torque_ctrl.apps.config import load_setup\n"
            "from kinova_torque_ctrl.apps.experiment import HeadlessRun\n"
            "from kinova_torque_ctrl.control import tick_kernels as tk\n"
            "HeadlessRun(load_setup()).run(None, duration=0.02)\n"
            "print([(sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values()),"
            " len(k.signatures)) for k in tk.KERNELS])")
    assert _python(code) == str([(1, 0, 1)] * 3)
