"""QP limits: each yields constraint rows lower <= G q̈ <= upper."""

from .acceleration_limit import AccelerationLimit
from .torque_limit import TorqueLimit
from .velocity_limit import VelocityLimit

__all__ = ["AccelerationLimit", "TorqueLimit", "VelocityLimit"]
