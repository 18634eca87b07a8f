"""The single loop: the controller manager's shape, read -> task QP -> inner loop -> write in
one cycle of one process, by direct calls.

`sim_bridge` with `single_loop: true` (`ktc bringup --single-loop`, the launch argument
`single_loop:=true`) builds this: the task_qp and inner_loop nodes in the bridge's process,
`linked` (they take no /joint_states or /commanded_acceleration, and the bridge no
/effort_command). Each cycle the bridge hands its state to `SingleLoop.cycle`: the task QP's
node answers it (`TaskQPNode.take_state`), its q̈c goes straight to the inner loop's node
(`InnerLoopNode.take_acceleration`), which answers the same state (`take_state`), and the
command comes back to the bridge's pacer in the same call: in real time it is applied by the
next step, the one from this very state (`PacerStats.in_cycle`); in lockstep the plant steps
on it at once and the next cycle follows.

Only the critical path leaves DDS. The two nodes are the ones the separate graph runs, with
the same objects: their parameters (`ros2 param set /inner_loop compensator ET` switches the
running loop), their diagnostics and observer topics, and so the recorder's bags, are as
before.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node

from ..core.params_file import unflatten
from ..interfaces import wire
from .common import inner_loop_specs, sim_bridge_specs, task_qp_specs
from .inner_loop import InnerLoopNode
from .sim_bridge import SimBridgeNode
from .task_qp import TaskQPNode


class SingleLoop:
    """The bridge's controller, called each cycle (`sim_bridge.ControllerLink`)."""

    def __init__(self, bridge: SimBridgeNode) -> None:
        self.bridge = bridge
        # Each node leaves the others' parameters to them (a global -p reaches all three).
        host = [spec.name for spec in (*sim_bridge_specs(), *task_qp_specs(),
                                       *inner_loop_specs())]
        self.inner = InnerLoopNode(linked=True, host=host)
        self.task = TaskQPNode(linked=True, host=host)
        self.task.on_acceleration = self.inner.take_acceleration
        self.inner.on_command = self._command
        # One model pass a cycle when both nodes' models are the same (the headless run's
        # sharing): the inner loop takes the task QP's terms of the state.
        self.share_dynamics = \
            self.task.sections.get("model") == unflatten(self.inner.params).get("model")
        self._out: tuple[int, np.ndarray] | None = None
        bridge.link = self

    def _command(self, stamp_ns: int, tau: np.ndarray) -> None:
        self._out = (stamp_ns, tau)

    def cycle(self, state: wire.JointStateData) -> tuple[int, np.ndarray] | None:
        """The command (stamp ns, torque (7,) N m) answering `state`: the QP's q̈c first,
        then the inner loop's tick on it; None when the inner loop did not answer (a state
        it refuses, as in the graph)."""
        self._out = None
        self.task.last_dynamics = None
        self.task.take_state(state)
        if self.share_dynamics:
            self.inner.given_dynamics = self.task.last_dynamics
        self.inner.take_state(state)
        self.inner.given_dynamics = None  # (a state it refused left them unused)
        return self._out

    @property
    def nodes(self) -> list[Node]:
        """The process's nodes, the bridge first (its real-time settings are the process's:
        `common.spin`)."""
        return [self.bridge, self.inner, self.task]
