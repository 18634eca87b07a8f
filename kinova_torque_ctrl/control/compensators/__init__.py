"""The inner torque loops behind one interface: ID (eq. 2), PF (eq. 4), ET (eq. 9)."""

from .base import Compensator, LoopInput
from .inverse_dynamics import InverseDynamics, inverse_dynamics
from .momentum_residual import MomentumResidual, MomentumResidualCompensation
from .passivity_feedback import PassivityFeedback

__all__ = [
    "Compensator",
    "InverseDynamics",
    "LoopInput",
    "MomentumResidual",
    "MomentumResidualCompensation",
    "PassivityFeedback",
    "inverse_dynamics",
]
