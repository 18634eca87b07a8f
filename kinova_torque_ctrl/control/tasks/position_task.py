"""The tool position task of section V: track x̃̈ = ẍd + Dd (ẋd − ẋ) + Dp (xd − x)."""

from __future__ import annotations

import numpy as np

from ..qp_types import Objective, QPContext


class PositionTask:
    """‖J q̈ + J̇q̇ − x̃̈‖², J the (3, 7) linear tool Jacobian; Dp (1/s²), Dd (1/s) scalars."""

    def __init__(self, dp: float, dd: float, weight: float = 1.0) -> None:
        self.dp = dp
        self.dd = dd
        self.weight = weight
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

    def objective(self, ctx: QPContext) -> Objective:
        J = ctx.dyn.J[:3]
        r0 = ctx.dyn.dJdq[:3] - self.desired_acceleration(ctx)
        w = self.weight
        # ‖J q̈ + r0‖² = q̈ᵀ JᵀJ q̈ + 2 r0ᵀ J q̈ + const; the ½ of the QP form takes the 2.
        return Objective(H=2 * w * J.T @ J, c=2 * w * J.T @ r0)
