"""An optional tool orientation task (off by default: section V tracks the position only)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..qp_types import Objective, QPContext


class OrientationTask:
    """‖Jω q̈ + J̇ω q̇ − ω̃̇‖², ω̃̇ = kd (0 − ω) + kp log(Rd Rᵀ) (3,) rad/s², world axes."""

    def __init__(self, kp: float, kd: float, weight: float) -> None:
        self.kp = kp
        self.kd = kd
        self.weight = weight
        self.target: np.ndarray | None = None  # Rd (3, 3); None holds the first pose seen

    def objective(self, ctx: QPContext) -> Objective:
        if self.target is None:
            self.target = ctx.dyn.rotation.copy()
        Jw = ctx.dyn.J[3:]
        err = pin.log3(self.target @ ctx.dyn.rotation.T)
        wd = self.kp * err - self.kd * (Jw @ ctx.qd)
        r0 = ctx.dyn.dJdq[3:] - wd
        return Objective(H=2 * self.weight * Jw.T @ Jw, c=2 * self.weight * Jw.T @ r0)
