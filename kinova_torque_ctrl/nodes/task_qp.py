"""task_qp: the outer loop (a `control.TaskController`) on the graph.

Takes /joint_states; publishes /commanded_acceleration (stamp = the joint state's),
/task/reference, /task/state (the tool's position and orientation) and /task/phase (on
change, latched), and task/markers (the reference circle and the tool's path, latched, a
few times a second: `interfaces.visualisation`). The reference starts from
the first joint state received. A failed QP gives NaN q̈c, published as is: the inner loop
then holds safe. Parameters: `task.*`, `reference.*` and the `/**` section's `model.*`.
The 1 kHz messages are taken and published as CDR bytes (`wire`).

    task_qp --ros-args --params-file config/gen3_sim.yaml -p use_sim_time:=true
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from ..control import TaskController
from ..control.config import ReferenceConfig, TaskConfig
from ..core.gen3 import NV
from ..interfaces import messages as m
from ..interfaces import wire
from ..interfaces.visualisation import TaskMarkers
from ..model import Dynamics, RobotModel
from ..model.config import ModelConfig
from ..model.tool_wrench import quaternion_xyzw
from ..system.config import GraphConfig
from .common import (
    LATCHED_QOS,
    STREAM_QOS,
    GraphNode,
    Throttled,
    declare_params,
    spin,
    task_qp_specs,
)
from .graph_guard import GraphGuard
from .identity import StateSource, Verdict, restart_text

SOURCE = "task_qp parameters"


class TaskQPNode(GraphNode):
    def __init__(self, linked: bool = False, host: Collection[str] = (),
                 ticks: bool = True) -> None:
        """`linked`: the single loop (`nodes.single_loop`) hands this node each state by a
        direct call (`take_state`) and takes its q̈c from `on_acceleration`; the node takes
        no /joint_states then, and publishes everything as before (for observers). `host`:
        the parameter names of the bridge whose process it shares (`declare_params`).
        `ticks` False: another process runs its controller (the Kortex single loop's face),
        so it loads no compiled tick."""
        super().__init__("task_qp")
        p = declare_params(self, task_qp_specs(), host)
        self.sections = p  # as declared: the Kortex single loop's controller is built from it
        # The only QP of the domain, fed by one bridge (else: one line and exit 4).
        # Topic names relative (`m.relative`): resolved in this node's namespace.
        self.guard = GraphGuard(self, publishes=map(m.relative, (
            m.COMMANDED_ACCELERATION, m.TASK_REFERENCE, m.TASK_STATE, m.TASK_PHASE)),
                                takes=(m.relative(m.JOINT_STATES),))
        self.guard.require()
        self.source = StateSource(self.guard, m.relative(m.JOINT_STATES))
        model = RobotModel.from_config(ModelConfig.from_dict(p["model"], SOURCE))
        self.task = TaskController(TaskConfig.from_dict(p["task"], SOURCE),
                                   ReferenceConfig.from_dict(p["reference"], SOURCE), model,
                                   source=SOURCE,
                                   compiled=ticks and GraphConfig.from_dict(
                                       p, SOURCE).tick == "compiled")
        self.last_stamp = -1
        self.last_msg: bytes | None = None
        self.last_qdd = np.full(NV, np.nan)
        self.last_dynamics: Dynamics | None = None  # the last answer's model terms
        self.invalid = 0
        log = self.get_logger()
        self.warn_invalid = Throttled(log, "error")
        self.warn_shape = Throttled(log, "error")
        self.warn_qp = Throttled(log, "warning")
        self.warn_foreign = Throttled(log, "warning")
        self.phase = ""
        self.acc_enc = wire.JointTrajectoryEncoder()
        self.pose_enc = wire.PoseStampedEncoder(m.FRAME)
        # The reference circle and the tool's path for RViz / Foxglove, a few times a second
        # (latched: a viewer started later gets the last one).
        self.markers = TaskMarkers()
        self.marker_pub = self.create_publisher(MarkerArray, m.TASK_MARKERS, LATCHED_QOS)
        self.acc_pub = self.create_publisher(JointTrajectory, m.relative(m.COMMANDED_ACCELERATION),
                                             STREAM_QOS)
        self.ref_pub = self.create_publisher(PoseStamped, m.relative(m.TASK_REFERENCE), STREAM_QOS)
        self.state_pub = self.create_publisher(PoseStamped, m.relative(m.TASK_STATE), STREAM_QOS)
        self.phase_pub = self.create_publisher(Header, m.relative(m.TASK_PHASE), LATCHED_QOS)
        #: The single loop's link (`linked`): called with each q̈c before it is published.
        self.on_acceleration: Callable[[int, np.ndarray], None] | None = None
        if not linked:
            self.create_subscription(JointState, m.relative(m.JOINT_STATES), self.on_state,
                                     STREAM_QOS, raw=True)
        self.guard.start()

    def on_state(self, data: bytes) -> None:
        try:
            msg = wire.decode_joint_state(data)
        except wire.WireError as exc:
            self.invalid += 1
            self.warn_invalid(f"not a valid message: /joint_states: {exc} "
                              f"({self.invalid} so far)")
            return
        self.take_state(msg)

    def take_state(self, msg: wire.JointStateData) -> None:
        """One joint state: the QP's answer, published (and handed to `on_acceleration`)."""
        t_ns = msg.stamp_ns
        verdict = self.source.admit(msg.frame_id)
        if verdict is Verdict.FOREIGN:
            self.warn_foreign(self.source.foreign_text(msg.frame_id, t_ns))
            return
        if verdict is Verdict.NEW or (t_ns < self.last_stamp - m.RESTART_GAP_NS
                                      and self.source.restart_allowed()):
            new = msg.frame_id if verdict is Verdict.NEW else None
            self.get_logger().warning(
                f"{restart_text(self.last_stamp, t_ns, new)}: the plant restarted; the "
                "reference starts again from its pose")
            self.task.restart()
            self.last_stamp, self.last_msg, self.phase = -1, None, ""
            self.markers.restart()
        elif t_ns <= self.last_stamp:  # a re-sent state: answer it again, don't step again
            if t_ns == self.last_stamp and self.last_msg is not None:
                self.acc_pub.publish(self.last_msg)
                if self.on_acceleration is not None:
                    self.on_acceleration(t_ns, self.last_qdd)
            return
        q, qd, _ = msg.arrays()
        if q.shape != (NV,) or qd.shape != (NV,):
            self.warn_shape(f"joint state with {q.shape} positions and {qd.shape} velocities: "
                            "ignored")
            return
        out = self.task.step(t_ns * 1e-9, q, qd)
        if not out.qp.ok:
            self.warn_qp(f"QP failed at t = {t_ns * 1e-9:.3f} s ({self.task.failures} so far): "
                         "q̈c = NaN")
        self.last_stamp = t_ns
        self.last_qdd = out.qdd_c
        self.last_dynamics = out.dyn
        if self.on_acceleration is not None:
            # The single loop's critical path first (the inner loop, the command); what
            # this node publishes is then for observers only.
            self.on_acceleration(t_ns, out.qdd_c)
        self.publish_answer(t_ns, out.qdd_c, out.reference.position, out.reference.phase,
                            out.position, quaternion_xyzw(out.dyn.rotation))

    def publish_answer(self, t_ns: int, qdd_c: np.ndarray, reference: np.ndarray,
                       phase: str, position: np.ndarray, orientation: np.ndarray) -> None:
        """The answer to the state stamped `t_ns` on this node's topics: q̈c (7,) rad/s²,
        the reference (3,) m and its phase, the tool's position (3,) m and quaternion (x,
        y, z, w). The Kortex single loop's face calls it with its cyclic process's answer."""
        self.last_msg = self.acc_enc.encode(t_ns, qdd_c)
        self.acc_pub.publish(self.last_msg)
        self.ref_pub.publish(self.pose_enc.encode(t_ns, reference))
        self.state_pub.publish(self.pose_enc.encode(t_ns, position, orientation))
        if self.task.reference is not None:
            markers = self.markers.update(t_ns, position, self.task.reference)
            if markers is not None:
                self.marker_pub.publish(markers)
        if phase != self.phase:
            self.phase = phase
            self.phase_pub.publish(m.phase(t_ns, self.phase))
            self.get_logger().info(f"t = {t_ns * 1e-9:.3f} s: phase {self.phase}")


def main(argv: list[str] | None = None) -> int:
    return spin(TaskQPNode, argv)


if __name__ == "__main__":
    from .common import exit_process  # ends the process without finalisation

    exit_process(main())
