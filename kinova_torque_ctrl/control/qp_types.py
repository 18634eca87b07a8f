"""The pieces every task and limit of the QP exchange (the shapes, in mink's style).

The decision variable is q̈ (7,) rad/s². A task yields the quadratic objective ½ q̈ᵀ H q̈ + cᵀ q̈;
a limit yields constraint rows lower <= G q̈ <= upper. `TaskQP` sums the objectives, stacks the
rows and solves once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..model import Dynamics


@dataclass
class QPContext:
    """The state a tick's QP is built from: measured q (7,) rad, q̇ (7,) rad/s, model terms."""

    q: np.ndarray
    qd: np.ndarray
    dyn: Dynamics


@dataclass
class Objective:
    """½ q̈ᵀ H q̈ + cᵀ q̈, H (7, 7) symmetric positive semi-definite, c (7,)."""

    H: np.ndarray
    c: np.ndarray


@dataclass
class Constraint:
    """lower (m,) <= G (m, 7) q̈ <= upper (m,)."""

    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class Limit(Protocol):
    rows: int  # a fixed row count keeps the constraint matrix's pattern fixed
    # Optional `fixed_G = True`: G is the same every tick (TaskQP then writes it once).

    def constraint(self, ctx: QPContext) -> Constraint: ...
