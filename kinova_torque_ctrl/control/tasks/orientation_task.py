"""An optional tool orientation task (off by default: section V tracks the position only)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..qp_types import QPContext
from .task import Task, check_gain


class OrientationTask(Task):
    """‖Jω q̈ + J̇ω q̇ − ω̃̇‖², ω̃̇ = kd (0 − ω) + kp log(Rd Rᵀ) (3,) rad/s², world axes."""

    def __init__(self, kp: float, kd: float, weight: float) -> None:
        super().__init__(weight)
        self.kp = check_gain("OrientationTask", "kp", kp, positive=True)
        self.kd = check_gain("OrientationTask", "kd", kd, positive=True)
        self.target: np.ndarray | None = None  # Rd (3, 3); None holds the first pose seen

    def jacobian(self, ctx: QPContext) -> np.ndarray:
        return ctx.dyn.J[3:]

    def error(self, ctx: QPContext) -> np.ndarray:
        """J̇ω q̇ − ω̃̇ (3,) rad/s²."""
        if self.target is None:
            self.target = ctx.dyn.rotation.copy()
        err = pin.log3(self.target @ ctx.dyn.rotation.T)
        wd = self.kp * err - self.kd * (ctx.dyn.J[3:] @ ctx.qd)
        return ctx.dyn.dJdq[3:] - wd
