"""The switchable inner torque loop: u = u_c + u_fb with u_fb from ID, PF, ET or HY.

Every loop's state runs every tick, whichever is active: the momentum residual (so its
estimate is ready when ET is switched in), and PF's q̇c (so s is always a diagnostic). A
switch takes effect at the next tick and is bumpless: PF restarts q̇c so that its feedback
equals the one applied until then, and the feedback term is cross-faded from the one applied
at the switch to the new loop's over `switch_blend_time` (a second switch during a fade
starts from what is applied then). A gain change is bumpless too: PF restarts q̇c under the
new K, the residual is re-seeded under the new Λ. A non-finite input never yields a torque:
the output is then the safe command g − D q̇ (or zero when even that is not finite).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.fields import ConfigError
from ..core.gen3 import NV
from ..model import Dynamics, RobotModel
from .compensators import (
    Compensator,
    HybridCompensation,
    InverseDynamics,
    LoopInput,
    MomentumResidual,
    MomentumResidualCompensation,
    PassivityFeedback,
)
from .compensators.hybrid import VELOCITY_ERROR_LEAVE, WORKSPACE_LEAVE
from .config import COMPENSATORS, InnerLoopConfig, check_loop_gains
from .safety import hold_torque


@dataclass
class InnerLoopOutput:
    """One tick's command and the paper's power-logging diagnostics.

    tau (7,) N m: the torque to send (finite, within the effort limits);
    u_c, u_fb, u_r (7,) N m: computed torque, the active feedback, the residual;
    s (7,) rad/s; V = ½ sᵀ M s (J); s_K_s = sᵀ K s (W, PF's dissipation, eq. 20);
    s_u_fb = sᵀ u_fb (W); fallback: True when tau is the safe command, with the reason;
    qdd_c_age s: how old the q̈c was (0 when it answered this very state).
    """

    tau: np.ndarray
    compensator: str
    u_c: np.ndarray
    u_fb: np.ndarray
    u_r: np.ndarray
    s: np.ndarray
    V: float
    s_K_s: float
    s_u_fb: float
    saturated: bool
    fallback: bool
    reason: str
    blend: float
    qdd_c_age: float = 0.0


@dataclass
class PreparedTick:
    """A tick up to its q̈c (`InnerLoop.prepare`): x the loop input (None when the state was
    not finite: `fault` says why); u_fb (7,) N m the feedback to apply; bias = C q̇ + g (7,)
    N m; s (7,) rad/s, V J, s_K_s W: the power terms; blend the switch's fade."""

    x: LoopInput | None
    qd: np.ndarray
    fault: str
    u_fb: np.ndarray = field(default_factory=lambda: np.zeros(NV))
    blend: float = 1.0
    s: np.ndarray = field(default_factory=lambda: np.zeros(NV))
    V: float = 0.0
    s_K_s: float = 0.0
    bias: np.ndarray = field(default_factory=lambda: np.zeros(NV))
    buf: np.ndarray | None = None  # the compiled tick's buffer (`tick_kernels`), if it made it


APPLIED_LIMIT = 3.0  # of the effort limits: a reported applied torque beyond is not believed
RESIDUAL_LIMIT = 10.0  # of the effort limits: a residual beyond has diverged, re-seed it
_NO_QDD = np.full(NV, np.nan)  # LoopInput.qdd_c before this tick's q̈c is known: never read
_NO_QDD.flags.writeable = False
_QDD_NOT_FINITE = "commanded acceleration not finite (QP failed?)"
_TAU_NOT_FINITE = "computed torque not finite"


def _finite(*arrays: np.ndarray) -> bool:
    """All entries finite (a sum is NaN/inf if any entry is, or if they are absurdly large)."""
    for a in arrays:  # a loop, not all(generator): this runs ~6 times a tick
        if not math.isfinite(a.sum()):
            return False
    return True


class InnerLoop:
    """ID / PF / ET / HY behind one `step`, switchable while running."""

    MAX_STEP_TICKS = 20  # the most periods one tick integrates over (`elapsed`)

    def __init__(self, config: InnerLoopConfig, tau_max: np.ndarray,
                 model: RobotModel | None = None, dt: float = 0.001,
                 compiled: bool = True) -> None:
        """`dt` (s): the loop's period, for what its gains may be (`check_loop_gains`).
        `compiled`: a tick's arithmetic by the compiled kernels (`tick_kernels`: the same
        numbers); the rare ticks (a switch, a gain change) and the numpy path otherwise by
        the numpy code."""
        check_loop_gains(config.k_mass, config.k_identity, config.et_lambda, dt, "inner_loop")
        self.dt = dt
        self.model = model
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.config = config
        self.residual = MomentumResidual(config.et_lambda)
        self.loops: dict[str, Compensator] = {
            "ID": InverseDynamics(),
            "PF": PassivityFeedback(config.k_mass, config.k_identity),
            "ET": MomentumResidualCompensation(self.residual),
        }
        self.pf: PassivityFeedback = self.loops["PF"]  # type: ignore[assignment]
        limits = model.limits if model is not None else None
        self.hybrid = HybridCompensation(
            self.pf, self.residual, config, self.tau_max,
            None if limits is None else limits.lower, None if limits is None else limits.upper)
        self.loops["HY"] = self.hybrid
        self.active = config.compensator
        self._pending: str | None = None
        self._fade_from = np.zeros(NV)  # the feedback applied at the last switch, N m
        self._blend_left = 0.0
        self._restart_pf = False  # K changed: restart PF's q̇c at the next tick
        self.u_fb = np.zeros(NV)  # the feedback applied on the last tick, N m
        self.tau = np.zeros(NV)  # the last command, N m
        self.ticks = 0
        self.recoveries = 0  # the loop's own state restarted because it was not sane
        self.last_recovery = ""
        self._last_stamp_ns = -1  # the last tick's state's stamp (`elapsed`)
        self._tk: Any = None  # the module tick_kernels when compiled
        if compiled:
            self._start_kernels()

    def _start_kernels(self) -> None:
        from . import tick_kernels as tk

        tk.prime()
        self._tk = tk
        self._kjoint = np.zeros((4, NV))
        self._kjoint[tk.J_TMAX] = self.tau_max
        hy = self.hybrid
        if hy.lower is not None and hy.upper is not None:
            self._kjoint[tk.J_LOWER] = hy.lower
            self._kjoint[tk.J_UPPER] = hy.upper
        self._kpar = np.zeros(tk.IL_PAR)
        self._kpar_config: InnerLoopConfig | None = None
        self._kdummy = np.zeros(NV)  # stands for p0 or q̇c not set yet

    def _kernel_config(self) -> None:
        """The kernels' copy of the configuration's scalars (after a `reconfigure`)."""
        tk, c, par = self._tk, self.hybrid.config, self._kpar
        assert tk is not None
        par[[tk.P_PREC, tk.P_T_ENTER, tk.P_T_LEAVE, tk.P_M_ENTER, tk.P_M_LEAVE, tk.P_V_ON,
             tk.P_R_ON, tk.P_HY_BLEND, tk.P_SW_BLEND, tk.P_V_LEAVE, tk.P_R_LEAVE,
             tk.P_R_LIMIT, tk.P_A_LIMIT, tk.P_HAVE_LIMITS]] = (
            c.hy_precision, c.hy_torque_enter, c.hy_torque_leave, c.hy_joint_margin_enter,
            c.hy_joint_margin_leave, c.hy_velocity_error, c.hy_workspace_radius,
            c.hy_blend_time, self.config.switch_blend_time, VELOCITY_ERROR_LEAVE,
            WORKSPACE_LEAVE, RESIDUAL_LIMIT, APPLIED_LIMIT,
            self.hybrid.lower is not None and self.hybrid.upper is not None)
        self._kpar_config = c

    # -- commands ------------------------------------------------------------------------------
    @staticmethod
    def check_compensator(name: object) -> str:
        if name not in COMPENSATORS:
            raise ConfigError(f"compensator: must be one of {list(COMPENSATORS)}, got {name!r}")
        return str(name)

    def switch(self, name: str) -> None:
        """Ask for another loop; it takes over at the next tick."""
        name = self.check_compensator(name)
        # Asking for the active loop cancels a switch not yet taken.
        self._pending = None if name == self.active else name

    def set_gains(self, k_mass: float | None = None, k_identity: float | None = None,
                  et_lambda: np.ndarray | float | None = None) -> None:
        """Change gains while running; all are checked first (`config.check_loop_gains`, at
        this loop's dt) and nothing changes on error."""
        a, b, lam = check_loop_gains(
            self.pf.k_mass if k_mass is None else k_mass,
            self.pf.k_identity if k_identity is None else k_identity,
            np.diag(self.residual.Lambda) if et_lambda is None else et_lambda, self.dt,
            source="inner_loop")
        if (a, b) != (self.pf.k_mass, self.pf.k_identity):
            self.pf.k_mass, self.pf.k_identity = a, b
            self._restart_pf = True
        if et_lambda is not None:
            self.residual.set_gain(np.diag(lam))

    def elapsed(self, stamp_ns: int) -> float:
        """dt (s) of the tick of the state stamped `stamp_ns` (ns): the time since the last
        tick's state, so that q̇c (PF) and the residual (ET) integrate over what really went
        by when states were dropped or late (real time), within 1 to MAX_STEP_TICKS
        periods; one period at the first tick and after a restart. In lockstep, and in the
        headless run, that is always one period."""
        prev, self._last_stamp_ns = self._last_stamp_ns, stamp_ns
        if prev < 0:
            return self.dt
        return min(max((stamp_ns - prev) / 1e9, self.dt), self.MAX_STEP_TICKS * self.dt)

    def reconfigure(self, config: InnerLoopConfig) -> str | None:
        """Take a new configuration while running (a run-time parameter set, checked by
        `InnerLoopConfig.from_dict`): the gains as `set_gains`, a switch of compensator at
        the next tick, the ages and the rest at once. Returns the compensator switched to,
        if any."""
        lam_changed = not np.array_equal(config.et_lambda, np.diag(self.residual.Lambda))
        self.set_gains(config.k_mass, config.k_identity,
                       config.et_lambda if lam_changed else None)
        switched = None
        if config.compensator != self.config.compensator:
            self.switch(config.compensator)
            switched = config.compensator
        self.config = config
        self.hybrid.config = config  # HY's margins, precision flag and blend time: at once
        return switched

    def restart(self) -> None:
        """The plant restarted (its time went back): every integrator starts again from the
        next state (the residual from its momentum, PF's q̇c at q̇); the gains, the active
        compensator and a switch asked for stay."""
        self.residual.reset()
        self.pf.qd_c = None
        self.hybrid.beta = self.hybrid.target = 0.0
        self._last_stamp_ns = -1
        self.u_fb = np.zeros(NV)
        self.tau = np.zeros(NV)
        self._blend_left = 0.0

    # -- the tick ------------------------------------------------------------------------------
    # A tick is prepare() (everything that does not depend on this tick's q̈c: the residual,
    # every loop's feedback, the switch, the power terms) then finish() (u_c = M q̈c + C q̇ + g
    # and the command). The graph's inner loop prepares while the task QP is still solving;
    # step() does both at once.
    def step(self, q: np.ndarray, qd: np.ndarray, qdd_c: np.ndarray,
             tau_applied_prev: np.ndarray, dt: float,
             dyn: Dynamics | None = None, qdd_c_age: float = 0.0) -> InnerLoopOutput:
        """The torque for the measured (q, q̇) and the QP's q̈c; `dyn` skips the model pass.

        `qdd_c_age` (s): in real time the inner loop holds the latest q̈c (zero-order hold of
        the outer loop); one older than `max_acceleration_age` gives the safe command.
        """
        return self.finish(self.prepare(q, qd, tau_applied_prev, dt, dyn), qdd_c, qdd_c_age)

    def prepare(self, q: np.ndarray, qd: np.ndarray, tau_applied_prev: np.ndarray,
                dt: float, dyn: Dynamics | None = None) -> PreparedTick:
        """This tick up to q̈c: q (7,) rad, q̇ (7,) rad/s, the torque applied over the last
        step (7,) N m, dt s. Call finish() with its q̈c next, once."""
        if not _finite(q, qd):
            return PreparedTick(None, qd, "non-finite joint state")
        if dyn is None:
            assert self.model is not None
            dyn = self.model.dynamics(q, qd)
        x = LoopInput(M=dyn.M, C=dyn.C, g=dyn.g, qd=qd, qdd_c=_NO_QDD, dt=dt, q=q,
                      position=dyn.position)
        tau_prev = np.asarray(tau_applied_prev, dtype=float)
        if self._tk is not None and tau_prev.shape == (NV,) and self._kernel_tick(x):
            return self._prepare_kernel(x, tau_prev, True)  # (it checks tau_prev itself)
        if tau_prev.shape != (NV,) or not _finite(tau_prev) \
                or (np.abs(tau_prev) > APPLIED_LIMIT * self.tau_max).any():
            # No (believable) report of the applied torque (a state without `effort`, or one
            # no drive can apply): the residual takes our own last command rather than zero,
            # which it would read as −g.
            tau_prev = self.tau
        return self._prepare(x, tau_prev)

    def compute(self, x: LoopInput, tau_applied_prev: np.ndarray,
                qdd_c_age: float = 0.0) -> InnerLoopOutput:
        """The tick on given dynamics terms (the tests drive this)."""
        return self.finish(self._prepare(x, tau_applied_prev), x.qdd_c, qdd_c_age)

    def _prepare(self, x: LoopInput, tau_applied_prev: np.ndarray) -> PreparedTick:
        if self._tk is not None and isinstance(tau_applied_prev, np.ndarray) \
                and tau_applied_prev.shape == (NV,) and self._kernel_tick(x):
            return self._prepare_kernel(x, tau_applied_prev, False)
        return self._prepare_numpy(x, tau_applied_prev)

    def _kernel_tick(self, x: LoopInput) -> bool:
        """The compiled kernels take this tick: no switch or gain change is pending (those
        ticks run the numpy code below), the state is whole."""
        return (self._pending is None and not self._restart_pf and x.q is not None
                and x.position is not None)

    def _prepare_kernel(self, x: LoopInput, tau_prev: np.ndarray,
                        check_tau: bool) -> PreparedTick:
        """`_prepare_numpy`'s numbers by `tick_kernels.inner_prepare`; `check_tau`: take the
        loop's own last command for a tau_prev not believable (`prepare`'s check)."""
        tk = self._tk
        assert tk is not None
        if self._kpar_config is not self.hybrid.config or self._kpar[tk.P_SW_BLEND] \
                != self.config.switch_blend_time:
            self._kernel_config()
        self.ticks += 1
        res, pf, hy, par = self.residual, self.pf, self.hybrid, self._kpar
        p0, qdc = res.p0, pf.qd_c
        par[tk.P_DT] = x.dt
        par[tk.P_KM] = pf.k_mass
        par[tk.P_KI] = pf.k_identity
        par[tk.P_ACTIVE] = tk.ACTIVE[self.active]
        par[tk.P_CHECK_TAU] = check_tau
        par[tk.P_P0_SET] = p0 is not None
        par[tk.P_QDC_SET] = qdc is not None
        par[tk.P_BETA] = hy.beta
        par[tk.P_TARGET] = hy.target
        par[tk.P_BLEND_LEFT] = self._blend_left
        if self._blend_left > 0:
            self._kjoint[tk.J_FADE] = self._fade_from
        out = np.empty(tk.IL_OUT)
        flags = tk.inner_prepare(
            x.M, x.C, x.g, x.qd, x.q, x.position, tau_prev, self.tau, res.u_r, pf.s,
            self._kdummy if qdc is None else qdc, self._kdummy if p0 is None else p0,
            res.integral, res.Lambda, par, self._kjoint, out)
        p, u_r, s, u_fb, bias, p0_new, qdc_new = out[:tk.O_QDCN].reshape(-1, NV)
        res.p, res.u_r = p, u_r
        if p0 is None or flags & tk.F_RESEEDED:
            res.p0 = p0_new
        if flags & tk.F_RESEEDED:
            self.recoveries += 1
            self.last_recovery = "momentum residual re-seeded (it had diverged)"
        if par[tk.P_QDC_SET] == 0.0:
            if qdc is not None:
                self.recoveries += 1
                self.last_recovery = "PF's q̇c restarted (it was not finite)"
            pf.qd_c = qdc_new
        pf.s = s
        pf.K = out[tk.O_K:tk.O_V].reshape(NV, NV)
        hy.beta = float(par[tk.P_BETA])
        hy.target = float(par[tk.P_TARGET])
        self._blend_left = float(par[tk.P_BLEND_LEFT])
        return PreparedTick(x, x.qd, "", u_fb=u_fb, blend=float(out[tk.O_BLEND]), s=s,
                            V=float(out[tk.O_V]), s_K_s=float(out[tk.O_SKS]), bias=bias,
                            buf=out)

    def _prepare_numpy(self, x: LoopInput, tau_applied_prev: np.ndarray) -> PreparedTick:
        self.ticks += 1
        self.residual.update(x.M, x.C, x.g, x.qd, tau_applied_prev, x.dt)
        u_r = self.residual.u_r
        if not _finite(u_r) or (np.abs(u_r) > RESIDUAL_LIMIT * self.tau_max).any():
            # No external torque the arm could take: the estimate has diverged (an input it
            # should not have had). Start it again from the momentum of now.
            self.residual.reset()
            self.residual.update(x.M, x.C, x.g, x.qd, tau_applied_prev, x.dt)
            self.recoveries += 1
            self.last_recovery = "momentum residual re-seeded (it had diverged)"
        if self.pf.qd_c is not None and not _finite(self.pf.qd_c):
            self.pf.qd_c = None  # feedback() restarts it at q̇: s = 0
            self.recoveries += 1
            self.last_recovery = "PF's q̇c restarted (it was not finite)"
        if self._pending is not None:
            self.active, self._pending = self._pending, None
            self.loops[self.active].start(x, self.u_fb)
            self._fade_from = self.u_fb.copy()
            self._blend_left = self.config.switch_blend_time
            self._restart_pf = False
        elif self._restart_pf:
            self._restart_pf = False
            if self.active == "PF":
                self.pf.start(x, self.u_fb)
        # Every loop runs every tick (PF's integral gives s in any mode, HY's weight follows
        # the margins); the active one's feedback is applied. None reads this tick's q̈c.
        # s: the last tick's (this tick's comes with PF's feedback)
        self.hybrid.observe(x.q, tau_applied_prev, x.dt, self.pf.s, x.position)
        # (HY's feedback only when it is the one applied: its parts are PF's and ET's.)
        fb = {name: loop.feedback(x) for name, loop in self.loops.items()
              if loop is not self.hybrid or self.active == "HY"}
        blend = 1.0
        u_fb = fb[self.active]
        if self._blend_left > 0:
            blend = 1.0 - self._blend_left / self.config.switch_blend_time
            u_fb = blend * u_fb + (1 - blend) * self._fade_from
            self._blend_left -= x.dt
        s = self.pf.s
        return PreparedTick(x, x.qd, "", u_fb=u_fb, blend=blend, s=s.copy(),
                            V=0.5 * float(s @ (x.M @ s)), s_K_s=float(s @ (self.pf.K @ s)),
                            bias=x.C @ x.qd + x.g)

    def finish(self, p: PreparedTick, qdd_c: np.ndarray,
               qdd_c_age: float = 0.0) -> InnerLoopOutput:
        """The command for a prepared tick and its q̈c (7,) rad/s², `qdd_c_age` s old."""
        out = self._finish(p, np.asarray(qdd_c, dtype=float), qdd_c_age)
        out.qdd_c_age = qdd_c_age
        return out

    def _finish(self, p: PreparedTick, qdd_c: np.ndarray, qdd_c_age: float) -> InnerLoopOutput:
        tk, buf, x = self._tk, p.buf, p.x
        if tk is None or buf is None or x is None or qdd_c.shape != (NV,):
            return self._finish_numpy(p, qdd_c, qdd_c_age)
        par = self._kpar
        par[tk.P_DT] = x.dt
        par[tk.P_AGE_OK] = qdd_c_age <= self.config.max_acceleration_age  # NaN too
        code = tk.inner_finish(x.M, qdd_c, par, self._kjoint, buf)
        if code == tk.FINISH_QDD_NOT_FINITE or code == tk.FINISH_TOO_OLD:
            return self._finish_numpy(p, qdd_c, qdd_c_age)  # (nothing changed yet: its hold)
        x.qdd_c = qdd_c
        qdc_next, u_c, tau = buf[tk.O_QDCN:tk.O_TAU + NV].reshape(-1, NV)
        self.pf.qd_c = qdc_next  # PassivityFeedback.advance
        if code == tk.FINISH_TAU_NOT_FINITE:
            return self._safe(x.g, x.qd, _TAU_NOT_FINITE, x.M)
        self.u_fb = p.u_fb
        self.tau = tau
        return InnerLoopOutput(
            tau=tau, compensator=self.active, u_c=u_c, u_fb=p.u_fb, u_r=self.residual.u_r,
            s=p.s, V=p.V, s_K_s=p.s_K_s, s_u_fb=float(buf[tk.O_SUFB]),
            saturated=bool(buf[tk.O_SAT]), fallback=False, reason="", blend=p.blend,
        )

    def _finish_numpy(self, p: PreparedTick, qdd_c: np.ndarray,
                      qdd_c_age: float) -> InnerLoopOutput:
        x = p.x
        if x is None:
            return self._safe(None, p.qd, p.fault)
        if qdd_c.shape != (NV,) or not _finite(qdd_c):
            return self._safe(x.g, x.qd, _QDD_NOT_FINITE, x.M)
        if not qdd_c_age <= self.config.max_acceleration_age:  # NaN too
            return self._safe(x.g, x.qd, f"commanded acceleration {qdd_c_age * 1e3:.1f} ms "
                              f"old (max_acceleration_age "
                              f"{self.config.max_acceleration_age * 1e3:.1f} ms)", x.M)
        x.qdd_c = qdd_c
        for loop in self.loops.values():
            loop.advance(x)
        u_c = x.M @ qdd_c + p.bias  # eq. 2, its q̈c-free part prepared
        tau = u_c + p.u_fb
        if not _finite(tau):
            return self._safe(x.g, x.qd, _TAU_NOT_FINITE, x.M)
        saturated = bool((np.abs(tau) > self.tau_max).any())
        # np.clip's own numbers (tau is finite here), without its Python wrapper's cost.
        tau = np.minimum(np.maximum(tau, -self.tau_max), self.tau_max)
        self.u_fb = p.u_fb
        self.tau = tau
        return InnerLoopOutput(
            tau=tau, compensator=self.active, u_c=u_c, u_fb=p.u_fb,
            u_r=self.residual.u_r.copy(), s=p.s, V=p.V, s_K_s=p.s_K_s,
            s_u_fb=float(p.s @ p.u_fb), saturated=saturated, fallback=False, reason="",
            blend=p.blend,
        )

    def _safe(self, g: np.ndarray | None, qd: np.ndarray, reason: str,
              M: np.ndarray | None = None) -> InnerLoopOutput:
        """The safe hold (`safety.hold_torque`: g − D q̇ within the effort limits); zero
        torque if even that is unknown."""
        z = np.zeros(NV)
        tau = z.copy()
        if g is not None and _finite(g, qd):
            tau = hold_torque(g, qd, self.config.fallback_damping, self.tau_max)
        # Restart PF's integral afterwards: s accumulated through a fault means nothing.
        self.pf.qd_c = None
        self.u_fb = z.copy()
        self.tau = tau
        return InnerLoopOutput(
            tau=tau, compensator=self.active, u_c=z, u_fb=z, u_r=self.residual.u_r.copy(),
            s=z, V=0.0, s_K_s=0.0, s_u_fb=0.0, saturated=False, fallback=True, reason=reason,
            blend=1.0,
        )
