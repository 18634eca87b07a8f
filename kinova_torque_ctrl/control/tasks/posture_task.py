"""The posture task (section V): a weak pull towards the home pose that fixes the null space."""

from __future__ import annotations

import numpy as np

from ...gen3 import NV
from ..qp_types import Objective, QPContext


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (−π, π]: the continuous joints have no preferred turn."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


class PostureTask:
    """w ‖q̈ − q̈p‖², q̈p = kp (q_home − q) − kd q̇ (7,) rad/s²; w relative to the main task."""

    def __init__(self, home_q: np.ndarray, kp: float, kd: float, weight: float) -> None:
        self.home_q = np.asarray(home_q, dtype=float)
        self.kp = kp
        self.kd = kd
        self.weight = weight
        self._H = 2 * weight * np.eye(NV)

    def desired_acceleration(self, ctx: QPContext) -> np.ndarray:
        return self.kp * wrap_angle(self.home_q - ctx.q) - self.kd * ctx.qd

    def objective(self, ctx: QPContext) -> Objective:
        return Objective(H=self._H, c=-2 * self.weight * self.desired_acceleration(ctx))
