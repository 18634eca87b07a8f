"""The inner torque loops behind one interface: ID (eq. 2), PF (eq. 4), ET (eq. 9), and HY,
PF blended to ET near a limit (§VI)."""

from .base import Compensator, LoopInput
from .hybrid import HybridCompensation
from .inverse_dynamics import InverseDynamics, inverse_dynamics
from .momentum_residual import MomentumResidual, MomentumResidualCompensation
from .passivity_feedback import PassivityFeedback

__all__ = [
    "Compensator",
    "HybridCompensation",
    "InverseDynamics",
    "LoopInput",
    "MomentumResidual",
    "MomentumResidualCompensation",
    "PassivityFeedback",
    "inverse_dynamics",
]
