"""Generalized-momentum residual u_r (eqs. 5–7) and the compensation u_b = u_c − u_r (eq. 9).

Discrete form of eq. 6 with the loop's time step dt:
    I_k = I_{k−1} + (u_{k−1} + Cᵀ q̇ − g + u_r,k−1) dt,   u_r,k = Λ (p_k − p_0 − I_k),
p = M q̇, u_{k−1} the torque actually applied on the previous tick (the plant's or the arm's
report, not the command). It follows u̇_r = Λ (u_d − u_r) (eq. 7): a first-order filter of the
external joint torque u_d with time constant 1/Λ. Λ is a scalar, a diagonal (7,) or a (7, 7).
"""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from .base import LoopInput


class MomentumResidual:
    """The estimator alone: runs every tick, whatever loop is active."""

    def __init__(self, gain: np.ndarray | float) -> None:
        g = np.asarray(gain, dtype=float)
        self.Lambda = np.diag(np.broadcast_to(g, (NV,))) if g.ndim < 2 else g.copy()
        self.reset()

    def reset(self) -> None:
        self.p0: np.ndarray | None = None
        self.p = np.zeros(NV)  # the last momentum M q̇, N m s
        self.integral = np.zeros(NV)
        self.u_r = np.zeros(NV)  # N m

    def set_gain(self, gain: np.ndarray) -> None:
        """A new Λ (7, 7) while running, without a jump: the integral is re-seeded so that
        u_r = Λ_new (p − p0 − I) still equals the current estimate (it then converges at
        the new rate)."""
        self.Lambda = np.asarray(gain, dtype=float).copy()
        if self.p0 is not None:
            self.integral = self.p - self.p0 - np.linalg.solve(self.Lambda, self.u_r)

    def update(self, M: np.ndarray, C: np.ndarray, g: np.ndarray, qd: np.ndarray,
               tau_applied_prev: np.ndarray, dt: float) -> np.ndarray:
        """u_r (7,) N m after this tick's measurement (eq. 6)."""
        self.p = p = M @ qd
        if self.p0 is None:
            self.p0 = p.copy()
            return self.u_r
        self.integral += (tau_applied_prev + C.T @ qd - g + self.u_r) * dt
        self.u_r = self.Lambda @ (p - self.p0 - self.integral)
        return self.u_r


class MomentumResidualCompensation:
    """ET: u_fb = −u_r (eq. 9); the residual itself is updated by the owner every tick."""

    name = "ET"

    def __init__(self, residual: MomentumResidual) -> None:
        self.residual = residual

    def feedback(self, x: LoopInput) -> np.ndarray:
        return -self.residual.u_r

    def advance(self, x: LoopInput) -> None:
        pass

    def start(self, x: LoopInput, previous_feedback: np.ndarray) -> None:
        pass
