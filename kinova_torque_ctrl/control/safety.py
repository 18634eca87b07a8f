"""The safe command every layer falls back to: gravity compensation with damping.

u_hold = g(q) − D q̇ (7,) N m, clipped to the effort limits: the arm neither falls nor keeps
moving, and no task torque is applied. Used by the inner loop on a fault and by the bridges
when their command watchdog trips.
"""

from __future__ import annotations

import numpy as np

from ..model import RobotModel


class SafeHold:
    def __init__(self, model: RobotModel, damping: float | np.ndarray) -> None:
        self.model = model
        self.damping = np.broadcast_to(np.asarray(damping, dtype=float), (7,)).copy()
        if np.any(self.damping < 0) or not np.all(np.isfinite(self.damping)):
            raise ValueError(f"hold damping must be finite and >= 0, got {self.damping}")
        self.tau_max = model.limits.effort

    def torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """g(q) − D q̇ within ±τmax; zero torque when the state itself is not finite."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return np.zeros(7)
        tau = self.model.gravity(q) - self.damping * qd
        return np.clip(tau, -self.tau_max, self.tau_max)
