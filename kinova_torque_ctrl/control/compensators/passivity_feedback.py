"""Passivity-based integral feedback: u_p = u_c + (C + K) s (eq. 4), K = a M + b I (eq. 36).

s = q̇c − q̇ (eq. 3), with q̇c the loop's own integral of q̈c. Under u_p and no disturbance,
M ṡ + (C + K) s = 0 (eq. 12), so V = ½ sᵀ M s decays with V̇ = −sᵀ K s (eq. 13).
"""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from .base import LoopInput


class PassivityFeedback:
    name = "PF"

    def __init__(self, k_mass: float, k_identity: float) -> None:
        self.k_mass = k_mass  # a, 1/s
        self.k_identity = k_identity  # b, N m s/rad
        self.qd_c: np.ndarray | None = None  # q̇c (7,) rad/s
        self.s = np.zeros(NV)  # last s (7,) rad/s
        self._eye = np.eye(NV)
        self.K = np.zeros((NV, NV))  # the last K used

    def gain(self, M: np.ndarray) -> np.ndarray:
        """K (7, 7) = a M + b I."""
        return self.k_mass * M + self.k_identity * self._eye

    def start(self, x: LoopInput, previous_feedback: np.ndarray) -> None:
        """Restart q̇c so that (C + K) s equals the feedback applied until now: bumpless.

        From ID (no feedback) this is q̇c = q̇, s = 0; from ET it takes over −u_r.
        """
        L = x.C + self.gain(x.M)
        try:
            self.qd_c = x.qd + np.linalg.solve(L, previous_feedback)
        except np.linalg.LinAlgError:  # L singular or not finite: no bumpless q̇c exists
            self.qd_c = x.qd.copy()  # s = 0: the switch's cross-fade still smooths u_fb

    def feedback(self, x: LoopInput) -> np.ndarray:
        """(C + K) s (7,) N m with s = q̇c − q̇ (eqs. 3, 4). Keeps K for diagnostics."""
        if self.qd_c is None:
            self.qd_c = x.qd.copy()
        self.s = self.qd_c - x.qd
        self.K = K = self.gain(x.M)
        return (x.C + K) @ self.s

    def advance(self, x: LoopInput) -> None:
        """q̇c ← q̇c + q̈c dt (eq. 3, explicit Euler: this tick's q̈c acts from the next)."""
        if self.qd_c is not None:
            self.qd_c = self.qd_c + x.qdd_c * x.dt
