"""Torque limits: −τmax <= M q̈ + C q̇ + g <= τmax, τmax (7,) N m (eq. 2 within the limits)."""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from ..qp_types import Constraint, QPContext


class TorqueLimit:
    rows = NV

    def __init__(self, tau_max: np.ndarray) -> None:
        self.tau_max = np.asarray(tau_max, dtype=float)

    def constraint(self, ctx: QPContext) -> Constraint:
        d = ctx.dyn
        bias = d.C @ ctx.qd + d.g
        return Constraint(G=d.M, lower=-self.tau_max - bias, upper=self.tau_max - bias)
