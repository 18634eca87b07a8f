"""Pure inverse dynamics: the computed torque u_c = M q̈c + C q̇ + g (eq. 2), u_fb = 0."""

from __future__ import annotations

import numpy as np

from ...core.gen3 import NV
from .base import LoopInput


def inverse_dynamics(x: LoopInput) -> np.ndarray:
    """u_c (7,) N m, eq. 2."""
    return x.M @ x.qdd_c + x.C @ x.qd + x.g


class InverseDynamics:
    name = "ID"

    def feedback(self, x: LoopInput) -> np.ndarray:
        return np.zeros(NV)

    def advance(self, x: LoopInput) -> None:
        pass

    def start(self, x: LoopInput, previous_feedback: np.ndarray) -> None:
        pass
