"""The outer loop: reference + task QP, from the measured (q, q̇) to q̈c. No ROS here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.gen3 import NV
from ..model import Dynamics, RobotModel
from .config import ReferenceConfig, TaskConfig
from .reference import CircleReference, ReferenceSample, check_reachable
from .task_qp import QPResult, TaskQP


@dataclass
class TaskOutput:
    """q̈c (7,) rad/s² (NaN when the QP failed: the inner loop then holds safe), the reference
    and the measured tool position (3,) m, and the QP's report."""

    qdd_c: np.ndarray
    reference: ReferenceSample
    position: np.ndarray
    qp: QPResult
    dyn: Dynamics


class TaskController:
    """Tracks the circle of section V with the task QP."""

    def __init__(self, task: TaskConfig, reference: ReferenceConfig, model: RobotModel,
                 check: bool = True, source: str = "<config>", compiled: bool = True) -> None:
        """`compiled`: the QP's tick by the compiled kernel (`TaskQP`)."""
        self.model = model
        self.task_config = task
        self.reference_config = reference
        if check:
            check_reachable(reference, model, task.home_q, source=source)
        self.qp = TaskQP(task, model.limits, compiled=compiled)
        self.reference: CircleReference | None = None
        self.t0 = 0.0
        self.failures = 0

    def start(self, t0: float, q0: np.ndarray) -> None:
        """The reference starts from the tool pose at q0, at time t0 (s)."""
        self.t0 = t0
        self.reference = CircleReference(self.reference_config, self.model.tool_position(q0))

    def restart(self) -> None:
        """The plant restarted: the next step starts the reference again from its pose."""
        self.reference = None

    @property
    def duration(self) -> float:
        assert self.reference is not None
        return self.reference.duration

    def step(self, t: float, q: np.ndarray, qd: np.ndarray) -> TaskOutput:
        if self.reference is None:
            self.start(t, q)
        assert self.reference is not None
        ref = self.reference.sample(t - self.t0)
        dyn = self.model.dynamics(q, qd)
        res = self.qp.solve(q, qd, dyn, (ref.position, ref.velocity, ref.acceleration))
        qdd = res.qdd
        if not res.ok:
            self.failures += 1
            qdd = np.full(NV, np.nan)
        return TaskOutput(qdd_c=qdd, reference=ref, position=dyn.position, qp=res, dyn=dyn)
