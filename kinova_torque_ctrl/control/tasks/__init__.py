"""QP tasks: each yields its quadratic objective (H, c) in q̈."""

from .orientation_task import OrientationTask
from .position_task import PositionTask
from .posture_task import PostureTask

__all__ = ["OrientationTask", "PositionTask", "PostureTask"]
