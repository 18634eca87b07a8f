"""The task-space QP: from the measured (q, q̇), the commanded acceleration q̈c (section V).

min_q̈  Σ_tasks ½ q̈ᵀ H q̈ + cᵀ q̈   s.t.  lower <= G q̈ <= upper for every limit,

H is positive definite (the posture task's weight is > 0: H >= 2 w I), so the unconstrained
minimiser q̈* = −H⁻¹ c is the QP's unique solution whenever it meets every limit: the KKT
conditions hold with all multipliers zero. That is taken first, each tick (a 7×7 solve,
exact where OSQP's answer is within its tolerances; in the paper's protocol no limit binds
on any tick), and OSQP solves only the ticks where a limit does bind. The sparsity pattern
(full upper triangle of P, dense A) is set up once and only the values are updated each
tick, warm-started from the last solution: OSQP refuses an in-place update whose pattern
differs from the set-up one, and the tool Jacobian's zero last column would otherwise change
the pattern.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg.lapack import dposv

from ..core.gen3 import NV
from ..model import Dynamics, JointLimits
from .config import TaskConfig
from .limits import AccelerationLimit, TorqueLimit, VelocityLimit
from .qp_types import Limit, QPContext
from .tasks import OrientationTask, PositionTask, PostureTask, Task

OSQP_INFTY = osqp.constant("OSQP_INFTY")  # OSQP's infinity: a bound beyond is clamped to it


@dataclass
class QPResult:
    """q̈c (7,) rad/s²; ok False when OSQP did not solve (q̈c is then zeros, not to be used);
    bound: a limit binds (OSQP solved it), False when the unconstrained minimiser was it."""

    qdd: np.ndarray
    ok: bool
    status: str
    iterations: int
    solve_time_us: float
    bound: bool = True


class TaskQP:
    """Sum of tasks (position, posture, optional orientation) under acceleration, velocity and
    torque limits."""

    def __init__(self, config: TaskConfig, limits: JointLimits, compiled: bool = True) -> None:
        """`compiled`: the tick's arithmetic by the compiled kernel (`tick_kernels.qp_tick`,
        the same numbers), where the tasks are the default two (no orientation task); the
        numpy code below otherwise."""
        self.config = config
        self.position = PositionTask(config.dp, config.dd)
        self.posture = PostureTask(config.home_q, config.posture_kp, config.posture_kd,
                                   config.posture_weight)
        self.tasks: list[Task] = [self.position, self.posture]
        if config.orientation_weight > 0:
            self.tasks.append(OrientationTask(config.orientation_kp, config.orientation_kd,
                                              config.orientation_weight))
        a_max = config.acceleration_limit
        self.limits: list[Limit] = [
            AccelerationLimit(a_max),
            VelocityLimit(limits.velocity, config.velocity_horizon, a_max),
            TorqueLimit(config.torque_margin * limits.effort),
        ]
        self.m = sum(lim.rows for lim in self.limits)
        # Fixed patterns: P's full upper triangle (column-major), A dense (column-major).
        self._pr, self._pc = np.triu_indices(NV)
        order = np.lexsort((self._pr, self._pc))
        self._pr, self._pc = self._pr[order], self._pc[order]
        self._p_flat = self._pr * NV + self._pc  # P's entries in H.ravel()
        # Column-major: A_x for OSQP is then a view, not a copy a tick.
        self._A = np.zeros((self.m, NV), order="F")
        self._l = np.zeros(self.m)
        self._u = np.zeros(self.m)
        self._solver: osqp.OSQP | None = None
        # A limit whose G never changes (`fixed_G`) is written into A once; a task with a
        # constant Hessian (`fixed_H`) gives it once, its c alone per tick.
        self._rows: list[tuple[Limit, int, bool]] = []
        row = 0
        for lim in self.limits:
            self._rows.append((lim, row, getattr(lim, "fixed_G", False)))
            row += lim.rows
        self._A_started = False
        # H >= 2 w I with the posture task's w > 0 (TaskConfig refuses 0): the unconstrained
        # shortcut of `solve` needs H positive definite.
        self._strictly_convex = self.posture.weight > 0
        self.bound_ticks = 0  # ticks OSQP solved (a limit bound): the rest took the shortcut
        self._kernel: Any = None  # tick_kernels.qp_tick when compiled
        if compiled and len(self.tasks) == 2:
            self._start_kernel()

    def _start_kernel(self) -> None:
        """The compiled tick's buffers: its constants from the tasks and limits (their one
        home), H, c, A, l, u as views of one work array (OSQP is handed these very arrays)."""
        from . import tick_kernels as tk

        acc, vel, tor = self.limits
        assert isinstance(acc, AccelerationLimit) and isinstance(vel, VelocityLimit) \
            and isinstance(tor, TorqueLimit)
        par = np.zeros(tk.QP_PAR)
        par[[tk.QP_DP, tk.QP_DD, tk.QP_WPOS, tk.QP_2W, tk.QP_KP, tk.QP_KD, tk.QP_H]] = (
            self.position.dp, self.position.dd, self.position.weight, self.posture._2w,
            self.posture.kp, self.posture.kd, vel.h)
        for off, v in ((tk.QP_HOME, self.posture.home_q), (tk.QP_AMAX, acc.a_max),
                       (tk.QP_VMAX, vel.v_max), (tk.QP_VAMAX, vel.a_max),
                       (tk.QP_TMAX, tor.tau_max), (tk.QP_PH, self.posture.constant_H.ravel())):
            par[off:off + v.size] = v
        work = np.zeros(tk.QP_WORK)
        self._kpar, self._work = par, work
        self._kH = work[tk.W_H:tk.W_C].reshape(NV, NV)
        self._kc = work[tk.W_C:tk.W_L]
        self._l = work[tk.W_L:tk.W_U]
        self._u = work[tk.W_U:tk.W_A]
        self._A = work[tk.W_A:tk.W_F].reshape(NV, self.m).T  # column-major, as above
        self._lapack = tk.dposv_address()
        tk.prime()
        self._kernel = tk.qp_tick

    # -- assembly --------------------------------------------------------------------------
    def _assemble(self, ctx: QPContext) -> tuple[np.ndarray, np.ndarray]:
        """H (7, 7) and c (7,) summed over the tasks in their order (the same sums, bit for
        bit, as adding each task's objective to zeros), A, l, u filled in place."""
        H = np.zeros((NV, NV))
        c = np.zeros(NV)
        for task in self.tasks:
            if task.fixed_H:
                H += task.constant_H
                c += task.gradient(ctx)
            else:
                obj = task.objective(ctx)
                H += obj.H
                c += obj.c
        for lim, row, fixed in self._rows:
            n = lim.rows
            con = lim.constraint(ctx)
            if not fixed or not self._A_started:
                self._A[row:row + n] = con.G
            self._l[row:row + n] = con.lower
            self._u[row:row + n] = con.upper
        self._A_started = True
        return H, c

    def _setup(self, H: np.ndarray, c: np.ndarray) -> None:
        P = sp.csc_matrix((H[self._pr, self._pc], (self._pr, self._pc)), shape=(NV, NV))
        ar, ac = np.meshgrid(np.arange(self.m), np.arange(NV), indexing="ij")
        A = sp.csc_matrix((self._A.ravel(), (ar.ravel(), ac.ravel())), shape=(self.m, NV))
        # Guard: the matrices must keep every structural entry, zeros included.
        assert P.nnz == len(self._pr) and A.nnz == self.m * NV
        self._solver = osqp.OSQP()
        self._solver.setup(P, c, A, self._l, self._u, verbose=False, warm_starting=True,
                           polishing=False, eps_abs=1e-6, eps_rel=1e-6, max_iter=4000,
                           check_termination=10, adaptive_rho=True)

    def solve(self, q: np.ndarray, qd: np.ndarray, dyn: Dynamics,
              target: tuple[np.ndarray, np.ndarray, np.ndarray]) -> QPResult:
        """One tick: set the position target (xd, ẋd, ẍd) and solve for q̈c."""
        self.position.set_target(*target)
        if self._kernel is not None:
            x = np.empty(NV)
            code = self._kernel(q, qd, dyn.M, dyn.C, dyn.g, dyn.J, dyn.dJdq, dyn.position,
                                target[0], target[1], target[2], self._kpar, self._work, x,
                                self._lapack)
            if code == 0 and self._strictly_convex:
                return QPResult(qdd=x, ok=True, status="solved (no limit binds)",
                                iterations=0, solve_time_us=0.0, bound=False)
            return self._solve_bound(self._kH, self._kc)
        ctx = QPContext(q=q, qd=qd, dyn=dyn)
        H, c = self._assemble(ctx)
        if self._strictly_convex:
            # LAPACK's Cholesky solve, called directly: np.linalg.solve's checks and
            # conversions cost three times the solve itself on a 7×7.
            _, x, info = dposv(H, -c)
            if info == 0:  # (> 0: not positive definite after all, e.g. not finite)
                Ax = self._A @ x
                # (NaN fails the comparison: OSQP then reports the failure as before.)
                if ((self._l <= Ax) & (Ax <= self._u)).all():
                    return QPResult(qdd=x, ok=True, status="solved (no limit binds)",
                                    iterations=0, solve_time_us=0.0, bound=False)
        return self._solve_bound(H, c)

    def _solve_bound(self, H: np.ndarray, c: np.ndarray) -> QPResult:
        """The tick OSQP solves (a limit binds, or the shortcut failed): H, c and the rows
        as assembled."""
        self.bound_ticks += 1
        if not (math.isfinite(float(c.sum() + H.sum() + self._l.sum() + self._u.sum()))
                and math.isfinite(float(self._A.sum()))):
            # Not a problem OSQP can solve (it would run to max_iter): the failure at once.
            return QPResult(qdd=np.zeros(NV), ok=False, status="problem not finite",
                            iterations=0, solve_time_us=0.0)
        if max(-float(self._l.min()), float(self._u.max())) >= OSQP_INFTY:
            # A state so far out (q̇ ~1e20 rad/s) that a torque row's bounds pass OSQP's
            # infinity: OSQP would clamp them to ±1e30, crossing l > u, and refuse the data
            # by raising. The tick fails instead (q̈c NaN: the inner loop holds safe).
            return QPResult(qdd=np.zeros(NV), ok=False, status="bounds beyond OSQP's infinity",
                            iterations=0, solve_time_us=0.0)
        try:
            if self._solver is None:
                self._setup(H, c)
        except (osqp.OSQPException, ValueError) as exc:  # data it refuses (H not convex)
            self._solver = None
            return QPResult(qdd=np.zeros(NV), ok=False, status=f"refused by OSQP: {exc}",
                            iterations=0, solve_time_us=0.0)
        assert self._solver is not None
        # The compiled solver is driven directly: osqp's Python wrapper spends ~50 µs a tick
        # on bookkeeping (derivative caches, namespaces) that a 1 kHz loop does not need.
        # Our bounds are finite and within ±OSQP_INFTY (above), so its clamp is not needed.
        core = self._solver._solver
        try:
            core.update_data_vec(q=c, l=self._l, u=self._u)
            core.update_data_mat(P_x=H.ravel().take(self._p_flat), P_i=None,
                                 A_x=self._A.ravel(order="F"), A_i=None)
        except (osqp.OSQPException, ValueError) as exc:  # data it refuses: no solve
            return QPResult(qdd=np.zeros(NV), ok=False, status=f"refused by OSQP: {exc}",
                            iterations=0, solve_time_us=0.0)
        core.solve()
        info = core.info
        x = core.solution.x
        ok = info.status_val == osqp.SolverStatus.OSQP_SOLVED and math.isfinite(float(x.sum()))
        qdd = np.array(x) if ok else np.zeros(NV)
        return QPResult(qdd=qdd, ok=ok, status=str(info.status), iterations=int(info.iter),
                        solve_time_us=info.solve_time * 1e6)
