"""Joint velocity limits over a short horizon: |q̇ + h q̈| <= v_max.

Written as bounds on q̈ and clamped into the acceleration bounds, so the rows never
contradict them: a joint already beyond its limit is asked to decelerate as hard as allowed.
"""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from ..qp_types import Constraint, QPContext


class VelocityLimit:
    rows = NV
    fixed_G = True  # G = I: TaskQP writes it into A once

    def __init__(self, v_max: np.ndarray, horizon: float, a_max: np.ndarray) -> None:
        self.v_max = np.asarray(v_max, dtype=float)
        self.h = horizon
        self.a_max = np.asarray(a_max, dtype=float)
        self._G = np.eye(NV)

    def constraint(self, ctx: QPContext) -> Constraint:
        # np.clip's numbers (NaN stays NaN), without its Python wrapper's cost (twice a tick).
        lo = np.minimum(np.maximum((-self.v_max - ctx.qd) / self.h, -self.a_max), self.a_max)
        hi = np.minimum(np.maximum((self.v_max - ctx.qd) / self.h, -self.a_max), self.a_max)
        return Constraint(G=self._G, lower=lo, upper=hi)
