"""The controller tick's arithmetic as compiled kernels (numba), beside the numpy path.

Three kernels a tick: `qp_tick` (the task QP's objective, limit rows, Cholesky solve and
limit check: `TaskQP`), `inner_prepare` and `inner_finish` (the inner loop's two halves:
`InnerLoop`). Each computes the very numbers of the numpy code it stands for, operation by
operation in the same order: the matrix products are numba's `np.dot`, which calls the same
BLAS routines on the same layouts as numpy's `@` (test/control/test_tick_compiled.py checks
the equality tick by tick), and the Cholesky solve is LAPACK's own `dposv`, called through
scipy's Cython table as `scipy.linalg.lapack.dposv` calls it. What is rare (switches,
restarts, recoveries of the QP by OSQP, the safe hold, gain changes) stays in Python.

Only a process that ticks imports this module (numba costs ~0.5 s to import): `TaskQP` and
`InnerLoop` import it when built with `compiled=True`. The kernels are cached on disk
(`cache=True`: numba's cache beside this file, in `__pycache__`, or its user-wide cache where
that is not writable); `ktc warmup` compiles every signature a tick uses (`warmup`), so no
node compiles at start.

Buffers: every kernel takes a few preallocated float64 arrays (dispatch costs per argument),
laid out by the offsets below; the Python side makes its views once.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import get_cython_function_address, intrinsic

NV = 7  # (the kernels are written for the Gen3's 7 joints: core.gen3.NV, checked below)

# -- LAPACK's dposv, as scipy.linalg.lapack.dposv calls it ----------------------------------


def dposv_address() -> int:
    """The address of scipy's LAPACK dposv (its Cython table). Passed to the kernel at run
    time, never frozen into it: a cached kernel would otherwise call an address of the
    process that compiled it."""
    return int(get_cython_function_address("scipy.linalg.cython_lapack", "dposv"))


@intrinsic
def _dposv(typingctx, addr, a, b):
    """dposv('U', n, 1, a, n, b, n, info) at `addr`: a (n·n,) the matrix column-major
    (overwritten by its Cholesky factor), b (n,) the right-hand side (overwritten by the
    solution). Returns info (0: solved; > 0: not positive definite)."""
    sig = types.int32(addr, a, b)

    def codegen(context, builder, signature, args):
        addr_v, a_v, b_v = args
        i32, i8, f64 = ir.IntType(32), ir.IntType(8), ir.DoubleType()
        fnty = ir.FunctionType(ir.VoidType(), [
            i8.as_pointer(), i32.as_pointer(), i32.as_pointer(), f64.as_pointer(),
            i32.as_pointer(), f64.as_pointer(), i32.as_pointer(), i32.as_pointer()])
        fn = builder.inttoptr(addr_v, fnty.as_pointer())
        a_arr = context.make_array(signature.args[1])(context, builder, a_v)
        b_arr = context.make_array(signature.args[2])(context, builder, b_v)
        n = builder.trunc(cgutils.unpack_tuple(builder, b_arr.shape, 1)[0], i32)
        uplo = cgutils.alloca_once_value(builder, ir.Constant(i8, ord("U")))
        n_p = cgutils.alloca_once_value(builder, n)
        one = cgutils.alloca_once_value(builder, ir.Constant(i32, 1))
        info = cgutils.alloca_once_value(builder, ir.Constant(i32, 0))
        builder.call(fn, [uplo, n_p, one, a_arr.data, n_p, b_arr.data, n_p, info])
        return builder.load(info)

    return sig, codegen


# -- small helpers with numpy's semantics ---------------------------------------------------


@numba.njit(cache=True, error_model="numpy", inline="always")
def _maximum(a: float, b: float) -> float:
    """np.maximum of two floats (NaN wins)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@numba.njit(cache=True, error_model="numpy", inline="always")
def _minimum(a: float, b: float) -> float:
    """np.minimum of two floats (NaN wins)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sum_finite(v: np.ndarray) -> bool:
    """math.isfinite(v.sum()) for a (7,) array, in numpy's order (the first entry plus the
    rest summed left to right): an overflowing sum is not finite there either."""
    rest = 0.0
    for i in range(1, v.shape[0]):
        rest += v[i]
    return math.isfinite(v[0] + rest)


# -- the task QP (control/task_qp.py) -------------------------------------------------------

# qp_par: the QP's constants (from the tasks' and limits' objects, `TaskQP`).
QP_DP, QP_DD, QP_WPOS, QP_2W, QP_KP, QP_KD, QP_H = 0, 1, 2, 3, 4, 5, 6
QP_HOME = 7  # home_q (7,) rad
QP_AMAX = QP_HOME + NV  # the acceleration limit's a_max (7,) rad/s²
QP_VMAX = QP_AMAX + NV  # the velocity limit's v_max (7,) rad/s
QP_VAMAX = QP_VMAX + NV  # the velocity limit's a_max (7,) rad/s²
QP_TMAX = QP_VAMAX + NV  # the torque limit's τmax (7,) N m
QP_PH = QP_TMAX + NV  # the posture task's constant H (7, 7)
QP_PAR = QP_PH + NV * NV
# qp_work: H (7, 7) row-major, c (7,), l (21,), u (21,), A (21, 7) column-major, and the
# column-major copy of H that LAPACK factors.
QP_ROWS = 3 * NV
W_H = 0
W_C = W_H + NV * NV
W_L = W_C + NV
W_U = W_L + QP_ROWS
W_A = W_U + QP_ROWS
W_F = W_A + QP_ROWS * NV
QP_WORK = W_F + NV * NV


# error_model "numpy": a division by zero gives inf or NaN, as in the numpy code (never an
# exception).
KERNEL = numba.njit(cache=True, error_model="numpy")


@KERNEL
def qp_tick(q, qd, M, C, g, J, dJdq, position, xd, vd, ad, par, work, x, lapack):
    """One tick of `TaskQP.solve` up to OSQP: the objective, the rows, the unconstrained
    minimiser and whether it meets every limit.

    In: q (7,) rad, q̇ (7,) rad/s; the model terms M, C (7, 7), g (7,) N m, J (6, 7), J̇q̇
    (6,), the tool position (3,) m; the target xd (3,) m, ẋd (3,) m/s, ẍd (3,) m/s²; par
    (QP_PAR,) the constants (offsets QP_*); lapack the address of dposv.
    Out: work (QP_WORK,): H, c of Σ_tasks ½ q̈ᵀHq̈ + cᵀq̈ (position task: H = 2w JᵀJ,
    c = 2w Jᵀe, e = J̇q̇ − x̃̈, x̃̈ = ẍd + Dd (ẋd − J q̇) + Dp (xd − x), eq. 27; posture task:
    H constant, c = 2w (−kp wrap(q_home − q) + kd q̇)); the limit rows l <= A q̈ <= u
    (|q̈| <= a_max; |q̇ + h q̈| <= v_max clamped into it; −τmax <= M q̈ + C q̇ + g <= τmax);
    x (7,) rad/s² the minimiser q̈* = −H⁻¹c (LAPACK dposv).
    Returns 0: q̈* meets every limit (the QP's solution); 1: H not positive definite;
    2: a limit binds (or q̈* is not finite): OSQP is to solve H, c, A, l, u.
    """
    H = work[W_H:W_H + NV * NV].reshape((NV, NV))
    c = work[W_C:W_C + NV]
    lo = work[W_L:W_L + QP_ROWS]
    hi = work[W_U:W_U + QP_ROWS]
    A = work[W_A:W_A + QP_ROWS * NV].reshape((NV, QP_ROWS)).T  # (21, 7), column-major
    # The position task (PositionTask.desired_acceleration, Task.objective).
    J3 = J[:3]
    xdot = np.dot(J3, qd)
    dp, dd = par[QP_DP], par[QP_DD]
    e = np.empty(3)
    for i in range(3):
        e[i] = dJdq[i] - ((ad[i] + dd * (vd[i] - xdot[i])) + dp * (xd[i] - position[i]))
    Jt = (2 * par[QP_WPOS]) * J3.T
    Hp = np.dot(Jt, J3)
    cp = np.dot(Jt, e)
    # The posture task (PostureTask.gradient, wrap_angle), summed after the position task's.
    w2, kp, kd = par[QP_2W], par[QP_KP], par[QP_KD]
    for i in range(NV):
        for j in range(NV):
            H[i, j] = (0.0 + Hp[i, j]) + par[QP_PH + i * NV + j]
        a = par[QP_HOME + i] - q[i]
        wrapped = np.pi - np.mod(np.pi - a, 2 * np.pi)
        c[i] = (0.0 + cp[i]) + w2 * -(kp * wrapped - kd * qd[i])
    # The limits' rows (AccelerationLimit, VelocityLimit, TorqueLimit), in that order.
    h = par[QP_H]
    bias = np.dot(C, qd)
    for i in range(NV):
        am = par[QP_AMAX + i]
        lo[i] = -am
        hi[i] = am
        vm, va = par[QP_VMAX + i], par[QP_VAMAX + i]
        lo[NV + i] = _minimum(_maximum((-vm - qd[i]) / h, -va), va)
        hi[NV + i] = _minimum(_maximum((vm - qd[i]) / h, -va), va)
        b = bias[i] + g[i]
        tm = par[QP_TMAX + i]
        lo[2 * NV + i] = -tm - b
        hi[2 * NV + i] = tm - b
        for j in range(NV):
            A[i, j] = 1.0 if i == j else 0.0
            A[NV + i, j] = 1.0 if i == j else 0.0
            A[2 * NV + i, j] = M[i, j]
    # The unconstrained minimiser (dposv of H, column-major as f2py hands it) and the check.
    F = work[W_F:W_F + NV * NV]
    for j in range(NV):
        for i in range(NV):
            F[j * NV + i] = H[i, j]
        x[j] = -c[j]
    if _dposv(lapack, F, x) != 0:
        return 1
    Ax = np.dot(A, x)
    for i in range(QP_ROWS):
        if not (lo[i] <= Ax[i] and Ax[i] <= hi[i]):
            return 2
    return 0


# -- the inner loop (control/inner_loop.py, control/compensators/) ---------------------------

# il_par: the tick's scalars. In: the first block; the kernels write the second back.
P_DT, P_KM, P_KI, P_ACTIVE, P_CHECK_TAU, P_HAVE_LIMITS, P_AGE_OK = 0, 1, 2, 3, 4, 5, 6
P_PREC, P_T_ENTER, P_T_LEAVE, P_M_ENTER, P_M_LEAVE, P_V_ON, P_R_ON = 7, 8, 9, 10, 11, 12, 13
P_HY_BLEND, P_SW_BLEND, P_V_LEAVE, P_R_LEAVE, P_R_LIMIT, P_A_LIMIT = 14, 15, 16, 17, 18, 19
P_P0_SET, P_QDC_SET, P_BETA, P_TARGET, P_BLEND_LEFT = 20, 21, 22, 23, 24  # in and out
IL_PAR = 25
ACTIVE = {"ID": 0, "PF": 1, "ET": 2, "HY": 3}
# il_joint (4, 7): τmax N m, the position limits lower, upper rad, the feedback faded from.
J_TMAX, J_LOWER, J_UPPER, J_FADE = 0, 1, 2, 3
# il_out: one tick's results, a fresh buffer each tick (the arrays handed out are its views).
O_P, O_UR, O_S, O_UFB, O_BIAS, O_P0, O_QDC, O_QDCN, O_UC, O_TAU = (
    k * NV for k in range(10))
O_K = 10 * NV  # K (7, 7)
O_V = O_K + NV * NV
O_SKS, O_BLEND, O_SUFB, O_SAT = O_V + 1, O_V + 2, O_V + 3, O_V + 4
IL_OUT = O_V + 5
# inner_prepare's flags
F_RESEEDED, F_OWN_TAU = 1, 2
# inner_finish's codes
FINISH_OK, FINISH_QDD_NOT_FINITE, FINISH_TAU_NOT_FINITE, FINISH_TOO_OLD = 0, 1, 2, 3


@KERNEL
def inner_prepare(M, C, g, qd, q, position, tau_applied, tau_own, u_r_prev, s_prev, qd_c, p0,
                  integral, Lam, par, joint, out):
    """`InnerLoop._prepare` on a tick with no switch and no gain change pending: the
    momentum residual (eq. 6), its recovery, HY's margins (`HybridCompensation.observe`),
    PF's s = q̇c − q̇ (eq. 3), K = a M + b I (eq. 36) and feedback (C + K) s (eq. 4), the
    applied feedback (ID 0, PF, ET −u_r (eq. 9), HY (1 − β) (C + K) s − β u_r) and the
    switch's fade, and the power terms V = ½ sᵀMs J, sᵀKs W, the bias C q̇ + g N m.

    In: M, C (7, 7), g (7,) N m, q̇ (7,) rad/s, q (7,) rad, the tool position (3,) m; the
    torque applied over the last step and the loop's own last command (7,) N m (the first
    unless par[P_CHECK_TAU] finds it not believable); the last u_r (7,) N m and s (7,)
    rad/s; q̇c (7,) rad/s and p0 (7,) N m s (read if set: P_QDC_SET, P_P0_SET); the
    residual's integral (7,) N m s (updated in place); Λ (7, 7) 1/s; par (IL_PAR,) and
    joint (4, 7) as laid out above.
    Out: out (IL_OUT,) p, u_r, s, K, u_fb, bias, V, sᵀKs, blend (and p0, q̇c when set here);
    par's P_P0_SET, P_QDC_SET, P_BETA, P_TARGET, P_BLEND_LEFT. Returns flags: F_RESEEDED the
    residual was re-seeded (it had diverged), F_OWN_TAU the loop's own command stood for the
    applied torque.
    """
    flags = 0
    dt = par[P_DT]
    tmax = joint[J_TMAX]
    tau_prev = tau_applied
    if par[P_CHECK_TAU] != 0.0:
        ok = True
        for i in range(NV):
            t = tau_applied[i]
            if not math.isfinite(t) or abs(t) > par[P_A_LIMIT] * tmax[i]:
                ok = False
        if not ok or not _sum_finite(tau_applied):
            tau_prev = tau_own
            flags |= F_OWN_TAU
    # The momentum residual (MomentumResidual.update).
    p = out[O_P:O_P + NV]
    p[:] = np.dot(M, qd)
    u_r = out[O_UR:O_UR + NV]
    if par[P_P0_SET] == 0.0:
        out[O_P0:O_P0 + NV] = p
        par[P_P0_SET] = 1.0
        u_r[:] = u_r_prev
    else:
        ctq = np.dot(C.T, qd)
        for i in range(NV):
            integral[i] += (((tau_prev[i] + ctq[i]) - g[i]) + u_r_prev[i]) * dt
        d = np.empty(NV)
        for i in range(NV):
            d[i] = (p[i] - p0[i]) - integral[i]
        u_r[:] = np.dot(Lam, d)
    diverged = not _sum_finite(u_r)
    for i in range(NV):
        if abs(u_r[i]) > par[P_R_LIMIT] * tmax[i]:
            diverged = True
    if diverged:  # reset() then update(): p0 = p, the estimate 0
        out[O_P0:O_P0 + NV] = p
        integral[:] = 0.0
        u_r[:] = 0.0
        flags |= F_RESEEDED
    # PF's q̇c: one that is not finite restarts at q̇ (as one not set yet).
    qdc = out[O_QDC:O_QDC + NV]
    if par[P_QDC_SET] != 0.0 and _sum_finite(qd_c):
        qdc[:] = qd_c
    else:
        qdc[:] = qd
        par[P_QDC_SET] = 0.0  # (the caller tells the two apart by its own check)
    # HY's margins (HybridCompensation.observe), s the last tick's.
    torque = 0.0
    for i in range(NV):
        r = abs(tau_prev[i]) / tmax[i]
        torque = r if i == 0 else _maximum(torque, r)
    margin = np.inf
    if par[P_HAVE_LIMITS] != 0.0:
        for i in range(NV):
            m = _minimum(q[i] - joint[J_LOWER, i], joint[J_UPPER, i] - q[i])
            margin = m if i == 0 else _minimum(margin, m)
    v_on, r_on = par[P_V_ON], par[P_R_ON]
    speed = math.sqrt(np.dot(s_prev, s_prev)) if v_on > 0 else 0.0
    reach = math.sqrt(np.dot(position, position)) if r_on > 0 else 0.0
    beta, target = par[P_BETA], par[P_TARGET]
    if (par[P_PREC] != 0.0 or torque >= par[P_T_ENTER] or margin <= par[P_M_ENTER]
            or (v_on > 0 and speed >= v_on) or (r_on > 0 and reach >= r_on)):
        target = 1.0
    elif (torque < par[P_T_LEAVE] and margin > par[P_M_LEAVE]
          and speed < par[P_V_LEAVE] * v_on + (1.0 if v_on == 0 else 0.0)
          and reach < par[P_R_LEAVE] * r_on + (1.0 if r_on == 0 else 0.0)):
        target = 0.0
    step = dt / par[P_HY_BLEND]
    if target > beta:
        beta = beta + step
        if target < beta:
            beta = target
    else:
        beta = beta - step
        if target > beta:
            beta = target
    par[P_BETA], par[P_TARGET] = beta, target
    # PF (PassivityFeedback.feedback): s, K, (C + K) s.
    s = out[O_S:O_S + NV]
    for i in range(NV):
        s[i] = qdc[i] - qd[i]
    K = out[O_K:O_K + NV * NV].reshape((NV, NV))
    km, ki = par[P_KM], par[P_KI]
    L = np.empty((NV, NV))
    for i in range(NV):
        for j in range(NV):
            K[i, j] = km * M[i, j] + ki * (1.0 if i == j else 0.0)
            L[i, j] = C[i, j] + K[i, j]
    u_pf = np.dot(L, s)
    # The applied feedback, faded from the last switch's.
    u_fb = out[O_UFB:O_UFB + NV]
    active = par[P_ACTIVE]
    for i in range(NV):
        if active == 0:
            u_fb[i] = 0.0
        elif active == 1:
            u_fb[i] = u_pf[i]
        elif active == 2 or beta == 1.0:
            u_fb[i] = -u_r[i]
        elif beta == 0.0:
            u_fb[i] = u_pf[i]
        else:
            u_fb[i] = (1.0 - beta) * u_pf[i] - beta * u_r[i]
    blend = 1.0
    left = par[P_BLEND_LEFT]
    if left > 0:
        blend = 1.0 - left / par[P_SW_BLEND]
        for i in range(NV):
            u_fb[i] = blend * u_fb[i] + (1 - blend) * joint[J_FADE, i]
        par[P_BLEND_LEFT] = left - dt
    out[O_BLEND] = blend
    # The power terms and the bias.
    out[O_V] = 0.5 * np.dot(s, np.dot(M, s))
    out[O_SKS] = np.dot(s, np.dot(K, s))
    bias = np.dot(C, qd)
    for i in range(NV):
        out[O_BIAS + i] = bias[i] + g[i]
    return flags


@KERNEL
def inner_finish(M, qdd_c, par, joint, out):
    """`InnerLoop._finish` of a tick `inner_prepare` made: q̇c ← q̇c + q̈c dt (eq. 3), the
    computed torque u_c = M q̈c + C q̇ + g (eq. 2), τ = u_c + u_fb (eq. 25), the saturation
    flag, τ clipped to ±τmax, and sᵀu_fb W.

    In: M (7, 7), q̈c (7,) rad/s², par (IL_PAR: dt, P_AGE_OK), joint (4, 7: τmax), out the
    tick's buffer (q̇c, bias, u_fb, s as inner_prepare left them).
    Out: out's q̇c next, u_c, τ (N m), saturated, sᵀu_fb. Returns FINISH_OK, or why the safe
    command is due (FINISH_QDD_NOT_FINITE, FINISH_TOO_OLD, FINISH_TAU_NOT_FINITE).
    """
    if not _sum_finite(qdd_c):
        return FINISH_QDD_NOT_FINITE
    if par[P_AGE_OK] == 0.0:
        return FINISH_TOO_OLD
    dt = par[P_DT]
    for i in range(NV):
        out[O_QDCN + i] = out[O_QDC + i] + qdd_c[i] * dt
    mq = np.dot(M, qdd_c)
    u_c = out[O_UC:O_UC + NV]
    tau = out[O_TAU:O_TAU + NV]
    for i in range(NV):
        u_c[i] = mq[i] + out[O_BIAS + i]
        tau[i] = u_c[i] + out[O_UFB + i]
    if not _sum_finite(tau):
        return FINISH_TAU_NOT_FINITE
    sat = False
    tmax = joint[J_TMAX]
    for i in range(NV):
        if abs(tau[i]) > tmax[i]:
            sat = True
        tau[i] = min(max(tau[i], -tmax[i]), tmax[i])
    out[O_SAT] = 1.0 if sat else 0.0
    out[O_SUFB] = np.dot(out[O_S:O_S + NV], out[O_UFB:O_UFB + NV])
    return FINISH_OK


KERNELS = (qp_tick, inner_prepare, inner_finish)
_primed = False


def prime() -> None:
    """Each kernel called once on dummy buffers of the tick's very types (float64 arrays,
    C-contiguous and writable, as the model, the plant and the wire decoder give them): a
    process loads them from the cache (or, the first time, compiles them) here, when a
    controller is built, rather than at its first tick."""
    global _primed
    if _primed:
        return
    z, eye = np.zeros, np.eye(NV)
    par = z(QP_PAR)
    par[QP_H] = 1.0
    qp_tick(z(NV), z(NV), eye, z((NV, NV)), z(NV), z((6, NV)), z(6), z(3), z(3), z(3), z(3),
            par, z(QP_WORK), z(NV), dposv_address())
    ipar = z(IL_PAR)
    ipar[[P_HY_BLEND, P_SW_BLEND]] = 1.0
    joint = z((4, NV))
    joint[J_TMAX] = 1.0
    out = z(IL_OUT)
    inner_prepare(eye, z((NV, NV)), z(NV), z(NV), z(NV), z(3), z(NV), z(NV), z(NV), z(NV),
                  z(NV), z(NV), z(NV), eye, ipar, joint, out)
    inner_finish(eye, z(NV), ipar, joint, out)
    _primed = True


def cache_locations() -> list[str]:
    """Where numba keeps each kernel's cache (index and object files): `__pycache__` beside
    this file (an editable install's source tree), or numba's user-wide cache where that is
    not writable; NUMBA_CACHE_DIR, where set, overrides both."""
    return sorted({getattr(k, "_cache")._cache_path for k in KERNELS})  # noqa: B009


def warmup() -> dict[str, int]:
    """Compile every kernel for the tick's types, or load it from the cache: how many
    signatures each took from the cache ("hits") and compiled ("compiled")."""
    prime()
    return {"hits": sum(sum(k.stats.cache_hits.values()) for k in KERNELS),
            "compiled": sum(sum(k.stats.cache_misses.values()) for k in KERNELS)}
