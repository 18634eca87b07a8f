"""The tool position task of section V: track x̃̈ = ẍd + Dd (ẋd − ẋ) + Dp (xd − x)."""

from __future__ import annotations

import numpy as np

from ..qp_types import QPContext
from .task import Task, check_gain


class PositionTask(Task):
    """‖J q̈ + J̇q̇ − x̃̈‖², J the (3, 7) linear tool Jacobian; Dp (1/s²), Dd (1/s) scalars."""

    def __init__(self, dp: float, dd: float, weight: float = 1.0) -> None:
        super().__init__(weight)
        self.dp = check_gain("PositionTask", "dp", dp, positive=True)
        self.dd = check_gain("PositionTask", "dd", dd, positive=True)
        self.target = np.zeros(3)  # xd, m
        self.target_velocity = np.zeros(3)  # ẋd, m/s
        self.target_acceleration = np.zeros(3)  # ẍd, m/s²

    def set_target(self, position: np.ndarray, velocity: np.ndarray,
                   acceleration: np.ndarray) -> None:
        self.target = position
        self.target_velocity = velocity
        self.target_acceleration = acceleration

    def desired_acceleration(self, ctx: QPContext) -> np.ndarray:
        """x̃̈ (3,) m/s², the task-space PD law (the paper's eq. 23 plus feed-forward)."""
        J = ctx.dyn.J[:3]
        x = ctx.dyn.position
        xd_dot = J @ ctx.qd
        return (self.target_acceleration + self.dd * (self.target_velocity - xd_dot)
                + self.dp * (self.target - x))

    def jacobian(self, ctx: QPContext) -> np.ndarray:
        return ctx.dyn.J[:3]

    def error(self, ctx: QPContext) -> np.ndarray:
        """J̇q̇ − x̃̈ (3,) m/s²."""
        return ctx.dyn.dJdq[:3] - self.desired_acceleration(ctx)
