"""The safe command every layer falls back to: gravity compensation with damping.

u_hold = g(q) − D q̇ (7,) N m, clipped to the effort limits: the arm neither falls nor keeps
moving, and no task torque is applied. Used by the inner loop on a fault and by the bridges
when their command watchdog trips (`hold_torque` is the law; `SafeHold` computes g itself).
"""

from __future__ import annotations

import numpy as np

from ..core.gen3 import NV
from ..model import RobotModel


def hold_torque(g: np.ndarray, qd: np.ndarray, damping: float | np.ndarray,
                tau_max: np.ndarray) -> np.ndarray:
    """The hold law: g − D q̇ (N m) within ±τmax, for a gravity torque g already known."""
    return np.clip(g - damping * qd, -tau_max, tau_max)


class SafeHold:
    def __init__(self, model: RobotModel, damping: float | np.ndarray) -> None:
        self.model = model
        self.damping = np.broadcast_to(np.asarray(damping, dtype=float), (NV,)).copy()
        if np.any(self.damping < 0) or not np.all(np.isfinite(self.damping)):
            raise ValueError(f"hold damping must be finite and >= 0, got {self.damping}")
        self.tau_max = model.limits.effort

    def torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """g(q) − D q̇ within ±τmax; zero torque when the state itself is not finite."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return np.zeros(NV)
        return hold_torque(self.model.gravity(q), qd, self.damping, self.tau_max)
