"""Joint acceleration bounds |q̈| <= a_max (7,) rad/s²."""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from ..qp_types import Constraint, QPContext


class AccelerationLimit:
    rows = NV
    fixed_G = True  # G = I: TaskQP writes it into A once

    def __init__(self, a_max: np.ndarray) -> None:
        self.a_max = np.asarray(a_max, dtype=float)
        self._c = Constraint(G=np.eye(NV), lower=-self.a_max, upper=self.a_max)

    def constraint(self, ctx: QPContext) -> Constraint:
        return self._c
