"""The whole controller on one reading, where no node runs it: the task QP's answer and the
inner loop's command for a measured (q, q̇), in the order and with the objects the task_qp
and inner_loop nodes use (`TaskController.step`, then `InnerLoop.step` on its q̈c, its model
pass shared), so that the command answers the very state it was computed from.

The Kortex cyclic process's single loop (`hardware.cyclic.child`) runs it each cycle, built
from the same sections the two nodes read (`CycleController.from_sections`); the nodes in the
parent stay the ROS faces: a parameter set on /inner_loop comes here as `reconfigure`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model import RobotModel
from ..model.config import ModelConfig
from ..system.config import GraphConfig
from .config import InnerLoopConfig, ReferenceConfig, TaskConfig
from .inner_loop import InnerLoop, InnerLoopOutput
from .task_controller import TaskController, TaskOutput


@dataclass
class CycleOutput:
    """One cycle's answer: the task QP's (q̈c (7,) rad/s², reference, tool pose) and the
    inner loop's (tau (7,) N m to send, its power logging)."""

    task: TaskOutput
    loop: InnerLoopOutput


class CycleController:
    """`TaskController` + `InnerLoop` on each reading (module docstring)."""

    def __init__(self, task: TaskController, loop: InnerLoop) -> None:
        self.task = task
        self.loop = loop
        # One model for both (the nodes' sections agree): the inner loop reuses the task's
        # model pass, as the headless run does.
        self._shared = loop.model is task.model

    @classmethod
    def from_sections(cls, sections: Mapping[str, Any], dt: float,
                      source: str = "single loop") -> CycleController:
        """From the nodes' parameters: `task_qp` (its `task`, `reference`, `model`) and
        `inner_loop` (the whole section, nested) as the nodes declared them; `dt` s the
        cycle's period. ConfigError (a ValueError) on anything the nodes would refuse."""
        tq, il = sections["task_qp"], sections["inner_loop"]
        task_model = RobotModel.from_config(ModelConfig.from_dict(tq.get("model", {}), source))
        # The tick each node would run (`tick`, the `/**` section's: compiled or numpy).
        task = TaskController(TaskConfig.from_dict(tq.get("task", {}), source),
                              ReferenceConfig.from_dict(tq.get("reference", {}), source),
                              task_model, source=source,
                              compiled=GraphConfig.from_dict(tq, source).tick == "compiled")
        config = InnerLoopConfig.from_dict(il, source, dt=dt)
        same = tq.get("model", {}) == il.get("model", {})
        model = task_model if same else RobotModel.from_config(
            ModelConfig.from_dict(il.get("model", {}), source))
        return cls(task, InnerLoop(config, model.limits.effort, model, dt=dt,
                                   compiled=GraphConfig.from_dict(il, source).tick == "compiled"))

    def cycle(self, t_ns: int, q: np.ndarray, qd: np.ndarray,
              tau_applied: np.ndarray) -> CycleOutput:
        """The answer to the state stamped `t_ns` (ns): q (7,) rad, q̇ (7,) rad/s, the
        torque applied over the last cycle (7,) N m."""
        out = self.task.step(t_ns * 1e-9, q, qd)
        il = self.loop.step(q, qd, out.qdd_c, tau_applied, self.loop.elapsed(t_ns),
                            dyn=out.dyn if self._shared else None)
        return CycleOutput(out, il)

    def reconfigure(self, inner_loop: Mapping[str, Any], source: str = "inner_loop") -> str:
        """A run-time set of the inner loop's section (nested, as the node checked it):
        the new configuration, taken as the node takes it (`InnerLoop.reconfigure`).
        Returns the compensator of the next cycle on (a switch takes effect there)."""
        switched = self.loop.reconfigure(
            InnerLoopConfig.from_dict(inner_loop, source, dt=self.loop.dt))
        return switched or self.loop.active
