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
from ..model import RobotModel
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
    def __init__(self) -> None:
        super().__init__("task_qp")
        p = declare_params(self, task_qp_specs())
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
                                   compiled=GraphConfig.from_dict(p, SOURCE).tick == "compiled")
        self.last_stamp = -1
        self.last_msg: bytes | None = None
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
        self.last_msg = self.acc_enc.encode(t_ns, out.qdd_c)
        self.acc_pub.publish(self.last_msg)
        self.ref_pub.publish(self.pose_enc.encode(t_ns, out.reference.position))
        self.state_pub.publish(self.pose_enc.encode(t_ns, out.position,
                                                    quaternion_xyzw(out.dyn.rotation)))
        markers = self.markers.update(t_ns, out.position, self.task.reference)
        if markers is not None:
            self.marker_pub.publish(markers)
        if out.reference.phase != self.phase:
            self.phase = out.reference.phase
            self.phase_pub.publish(m.phase(t_ns, self.phase))
            self.get_logger().info(f"t = {t_ns * 1e-9:.3f} s: phase {self.phase}")


def main(argv: list[str] | None = None) -> int:
    return spin(TaskQPNode, argv)


if __name__ == "__main__":
    from .common import exit_process  # ends the process without finalisation

    exit_process(main())
