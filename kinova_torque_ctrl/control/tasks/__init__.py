"""QP tasks: each gives its Jacobian and error; the `Task` base makes its objective (H, c)."""

from .orientation_task import OrientationTask
from .position_task import PositionTask
from .posture_task import PostureTask
from .task import Task

__all__ = ["OrientationTask", "PositionTask", "PostureTask", "Task"]
