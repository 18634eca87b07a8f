"""ROS-free control (layer 3): the task-space QP, references, the ID / PF / ET compensators,
the switchable inner loop, the hold law and the command watchdog. Imports `core`, `model`
and `system` only; never rclpy."""

from .inner_loop import InnerLoop, InnerLoopOutput
from .reference import CircleReference, ReferenceSample, check_reachable
from .task_controller import TaskController, TaskOutput
from .task_qp import QPResult, TaskQP

__all__ = [
    "CircleReference",
    "InnerLoop",
    "InnerLoopOutput",
    "QPResult",
    "ReferenceSample",
    "TaskController",
    "TaskOutput",
    "TaskQP",
    "check_reachable",
]
