"""ROS-free control: the task-space QP, references, and the ID / PF / ET inner loops."""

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
