"""The posture task (section V): a weak pull towards the home pose that fixes the null space."""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from ..qp_types import QPContext
from .task import Task, check_gain


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (−π, π]: the continuous joints have no preferred turn."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


class PostureTask(Task):
    """w ‖q̈ − q̈p‖², q̈p = kp (q_home − q) − kd q̇ (7,) rad/s²; w relative to the main task."""

    def __init__(self, home_q: np.ndarray, kp: float, kd: float, weight: float) -> None:
        super().__init__(weight)
        self.home_q = np.asarray(home_q, dtype=float)
        self.kp = check_gain("PostureTask", "kp", kp)
        self.kd = check_gain("PostureTask", "kd", kd)
        self._identity = np.eye(NV)
        w, J = self.weight, self._identity
        self._H = 2 * w * J.T @ J  # the objective's H, computed once: J = I never changes
        self._H.flags.writeable = False
        self._2w = 2 * w

    fixed_H = True

    @property
    def constant_H(self) -> np.ndarray:
        return self._H

    def gradient(self, ctx: QPContext) -> np.ndarray:
        """c = 2 w Iᵀ e = 2 w e: the same numbers as the product with I (each entry is
        2 w e_i plus exact zeros), without the matrix product."""
        return self._2w * self.error(ctx)

    def desired_acceleration(self, ctx: QPContext) -> np.ndarray:
        return self.kp * wrap_angle(self.home_q - ctx.q) - self.kd * ctx.qd

    def jacobian(self, ctx: QPContext) -> np.ndarray:
        return self._identity

    def error(self, ctx: QPContext) -> np.ndarray:
        """−q̈p (7,) rad/s²."""
        return -self.desired_acceleration(ctx)
