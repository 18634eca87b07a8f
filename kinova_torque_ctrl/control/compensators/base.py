"""What every inner loop sees each tick, and the one interface they share."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class LoopInput:
    """One tick's input: M (7, 7), C (7, 7), g (7,) at the measured q; q̇ (7,) rad/s;
    q̈c (7,) rad/s² from the task QP; dt (s) the loop's own time step; q (7,) rad the
    measured angles (None: not given, HY then watches no joint limit); position (3,) m the
    tool point in the base frame at q (None: HY watches no workspace)."""

    M: np.ndarray
    C: np.ndarray
    g: np.ndarray
    qd: np.ndarray
    qdd_c: np.ndarray
    dt: float
    q: np.ndarray | None = None
    position: np.ndarray | None = None


class Compensator(Protocol):
    """u_fb, the torque an inner loop adds to the computed torque u_c (eq. 25)."""

    name: str

    def feedback(self, x: LoopInput) -> np.ndarray:
        """u_fb (7,) N m for this tick. It depends on the state and on q̈c up to the last
        tick only, so the inner loop can compute it before this tick's q̈c arrives
        (`x.qdd_c` is not read)."""
        ...

    def advance(self, x: LoopInput) -> None:
        """This tick's q̈c is known (`x.qdd_c`): integrate what depends on it."""
        ...

    def start(self, x: LoopInput, previous_feedback: np.ndarray) -> None:
        """Called when the loop is switched in, with the feedback torque applied until now."""
        ...
