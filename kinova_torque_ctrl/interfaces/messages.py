"""The graph's ROS messages, built from and read back into numpy (message packages only,
no rclpy: the headless run writes the same messages into its bags as the nodes publish).

Topics and types: README.md, "The ROS graph".
"""

from __future__ import annotations

import array
import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..core.gen3 import JOINT_NAMES
from .diagnostics import (  # the layout's home; re-exported with the message
    COMPENSATOR_CODES,
    DIAGNOSTICS_LAYOUT,
    DIAGNOSTICS_SIZE,
    diagnostics_data,
)

JOINT_STATES = "/joint_states"
COMMANDED_ACCELERATION = "/commanded_acceleration"
EFFORT_COMMAND = "/effort_command"
EFFORT_CONTROLLER_COMMANDS = "/effort_controller/commands"
TASK_REFERENCE = "/task/reference"
TASK_STATE = "/task/state"
EXTERNAL_TORQUES = "/inner_loop/external_joint_torques"
DIAGNOSTICS = "/inner_loop/diagnostics"
CLOCK = "/clock"
TASK_PHASE = "/task/phase"
#: The ROS convention's diagnostics (rqt_runtime_monitor, Foxglove): kortex_bridge's
#: actuators and cyclic loop, 1-10 Hz. Not one of the graph's TOPIC_TYPES (not recorded by
#: default).
ROBOT_DIAGNOSTICS = "/diagnostics"
ROBOT_DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"

# -- names: the constants above are each topic's fully qualified name in the root namespace
# (what a bag of a graph without a namespace holds, what the analysis looks up); a node
# creates its endpoints with `relative(name)`, resolved by rcl in the node's namespace, so
# that `--ros-args -r __ns:=/arm1` moves a whole graph under /arm1 (/arm1/joint_states, ...).
PARAMETER_EVENTS = "/parameter_events"
#: Absolute whatever the node's namespace, as ROS defines them: /parameter_events and
#: /rosout (rcl's own), and /diagnostics, which diagnostic_aggregator, rqt_runtime_monitor
#: and Foxglove read from one place for a whole system (each status names its node and
#: hardware, so two arms stay apart on it: `kortex_bridge.diagnostic_statuses`).
GLOBAL_TOPICS: frozenset[str] = frozenset({PARAMETER_EVENTS, "/rosout", ROBOT_DIAGNOSTICS})
#: The sim clock: absolute in the code, because rclpy's TimeSource subscribes to /clock
#: itself; a namespaced graph's nodes all get the remap rule `/clock:=clock` (`ktc bringup
#: --namespace`, the launch files), so each arm's simulation has its own <ns>/clock: two
#: lockstep plants have two times, which one /clock cannot carry.
CLOCK_REMAP = ("/clock", "clock")
#: The bag's custom_data key that says which namespace its graph ran in ("" or "/arm1").
NAMESPACE_KEY = "ktc.namespace"
_NS_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_namespace(namespace: str | None, what: str = "namespace") -> str:
    """A ROS namespace made absolute without a trailing slash: "arm1", "/arm1/" -> "/arm1";
    "" or "/" -> "" (the root). ValueError naming `what` for anything rcl would refuse
    (tokens of letters, digits and _, not starting with a digit)."""
    text = (namespace or "").strip()
    tokens = [t for t in text.strip("/").split("/")] if text.strip("/") else []
    if any(not _NS_TOKEN.match(t) for t in tokens) or "//" in text:
        raise ValueError(f"{what}: {namespace!r} is not a ROS namespace (names of letters, "
                         "digits and _ between slashes, not starting with a digit)")
    return "".join(f"/{t}" for t in tokens)


def relative(topic: str) -> str:
    """The name a node creates its endpoint with: a graph topic without its leading slash
    ("/task/state" -> "task/state"), so rcl resolves it in the node's namespace; a
    GLOBAL_TOPICS one, and /clock (CLOCK_REMAP moves it), as they are."""
    if topic in GLOBAL_TOPICS or topic == CLOCK:
        return topic
    return topic.lstrip("/")


def in_namespace(topic: str, namespace: str) -> str:
    """The fully qualified name of a root-namespace graph topic in a graph run in
    `namespace` (check_namespace's form): ("/joint_states", "/arm1") -> "/arm1/joint_states";
    /clock too (CLOCK_REMAP); GLOBAL_TOPICS as they are."""
    if topic in GLOBAL_TOPICS or not namespace:
        return topic
    return f"{namespace}/{topic.lstrip('/')}"


def root_name(topic: str, namespace: str) -> str:
    """in_namespace's inverse: a bag topic of a graph run in `namespace` by its root name
    ("/arm1/task/state" -> "/task/state"); a topic outside the namespace as it is."""
    if namespace and topic.startswith(namespace + "/"):
        return topic[len(namespace):]
    return topic


def graph_namespace(custom_data: dict[str, str], topics: Iterable[str]) -> str:
    """The namespace a bag's graph ran in: its custom_data's NAMESPACE_KEY (the recorder
    writes it), else the one namespace under which the bag has graph topics (a bag of
    another recorder, `ros2 bag record` in a namespace), "" when they are at the root or in
    none. ValueError: a NAMESPACE_KEY that is no namespace, or topics of several graphs
    and no NAMESPACE_KEY to choose."""
    if custom_data.get(NAMESPACE_KEY) is not None:
        return check_namespace(custom_data[NAMESPACE_KEY], f"the bag's {NAMESPACE_KEY}")
    names = set(topics)
    graph = [t for t in TOPIC_TYPES if t != CLOCK]
    if any(t in names for t in graph):
        return ""
    found = {t[: -len(g)] for t in names for g in graph
             if t.endswith(g) and len(t) > len(g)}
    found = {ns for ns in found if _valid_namespace(ns)}
    if len(found) > 1:
        raise ValueError(f"the bag holds the topics of graphs in {len(found)} namespaces "
                         f"({', '.join(sorted(found))}) and no {NAMESPACE_KEY} says whose "
                         "run it is")
    return found.pop() if found else ""


def _valid_namespace(ns: str) -> bool:
    try:
        return check_namespace(ns) == ns
    except ValueError:
        return False


# -- interop and visualisation (issue 12, items 2 and 3): relative names, as the nodes create
# them (rcl resolves them in the node's namespace; at the root, "/" + the name). Not among
# TOPIC_TYPES: the recorder leaves them out (each is derived from what it records: the
# wrench from u_r and q, the markers from the reference and /task/state, the description
# from the package's URDF), and the headless run has no graph to publish them on.
#: geometry_msgs/WrenchStamped, by inner_loop: the external wrench at the tool estimated
#: from u_r (`model.tool_wrench`: force N, moment N m about the tool point, base-frame axes,
#: as franka_ros2's external_wrench_in_base_frame), stamped with the joint state answered,
#: frame FRAME; every `wrench_decimation`-th tick.
EXTERNAL_WRENCH = "inner_loop/external_wrench"
#: std_msgs/String, by the bridge: the URDF the package ships, latched (LATCHED_QOS), what
#: robot_state_publisher, RViz's RobotModel and Foxglove's 3D panel read.
ROBOT_DESCRIPTION = "robot_description"
#: visualization_msgs/MarkerArray, by task_qp, latched: the reference circle and the tool's
#: recent path (LINE_STRIPs in FRAME), every MARKER_PERIOD of stamp time.
TASK_MARKERS = "task/markers"
VISUALISATION_TOPIC_TYPES: dict[str, str] = {
    EXTERNAL_WRENCH: "geometry_msgs/msg/WrenchStamped",
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    TASK_MARKERS: "visualization_msgs/msg/MarkerArray",
}
MARKER_PERIOD = 0.25  # s of stamp time between MarkerArrays: 4 Hz, enough for the eye
PATH_SAMPLE_PERIOD = 0.02  # s of stamp time between two points of the tool's path
PATH_POINTS = 200  # the path's last points kept: 4 s, more than one circle at 2 rad/s
CIRCLE_POINTS = 120  # the reference circle's polygon: within 0.1 mm of it at r = 0.25 m


TOPIC_TYPES: dict[str, str] = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    COMMANDED_ACCELERATION: "trajectory_msgs/msg/JointTrajectory",
    EFFORT_COMMAND: "sensor_msgs/msg/JointState",
    TASK_REFERENCE: "geometry_msgs/msg/PoseStamped",
    TASK_STATE: "geometry_msgs/msg/PoseStamped",
    EXTERNAL_TORQUES: "sensor_msgs/msg/JointState",
    DIAGNOSTICS: "std_msgs/msg/Float64MultiArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
    TASK_PHASE: "std_msgs/msg/Header",
}


@dataclass(frozen=True)
class TopicQos:
    """A topic's QoS policies, by rosbag2's lower-case names (no rclpy)."""

    reliability: str
    durability: str
    depth: int


#: The latched-topic rule, for the nodes (their rclpy profiles) and the headless run (its
#: bag's QoS) alike: these topics are published on change only, reliable, transient-local,
#: keep-last 1, so that a late joiner gets the last value; every other topic is a stream.
LATCHED_TOPICS: frozenset[str] = frozenset({TASK_PHASE})
LATCHED_QOS = TopicQos(reliability="reliable", durability="transient_local", depth=1)
FRAME = "base_link"
#: A joint state stamped this much (ns) earlier than the last one is a new run: the plant
#: (its bridge) restarted, and the nodes downstream start again. Less than that: out of order.
RESTART_GAP_NS = 50_000_000


def f64(values) -> array.array:
    """A float64[] field value: array('d') skips the generated setter's per-item checks."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def ns_to_time(t_ns: int) -> Time:
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def time_to_ns(t: Time) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def s_to_ns(t: float) -> int:
    """A time (s, e.g. the plant's) as the integer ns stamp every message carries."""
    return round(t * 1e9)


def joint_state(t_ns: int, q=None, qd=None, effort=None) -> JointState:
    """sensor_msgs/JointState, names joint_1..joint_7, rad, rad/s, N m."""
    msg = JointState()
    msg.header.stamp = ns_to_time(t_ns)
    msg.name = list(JOINT_NAMES)
    if q is not None:
        msg.position = f64(q)
    if qd is not None:
        msg.velocity = f64(qd)
    if effort is not None:
        msg.effort = f64(effort)
    return msg


_ORDER = list(JOINT_NAMES)


def joint_arrays(msg: JointState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, effort) in joint_1..joint_7 order, whatever order the names came in (a
    ros2_control broadcaster need not keep ours). A missing field or joint gives arrays of
    another shape, which the callers refuse."""
    q, qd, effort = np.asarray(msg.position), np.asarray(msg.velocity), np.asarray(msg.effort)
    names = list(msg.name)
    if names == _ORDER or not names:
        return q, qd, effort
    try:
        idx = [names.index(n) for n in _ORDER]
    except ValueError:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    n = len(names)
    return tuple(a[idx] if a.shape == (n,) else a for a in (q, qd, effort))  # type: ignore


def commanded_acceleration(t_ns: int, qdd) -> JointTrajectory:
    """One point whose accelerations are q̈c; the stamp is the answered joint state's."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_time(t_ns)
    msg.joint_names = list(JOINT_NAMES)
    point = JointTrajectoryPoint()
    point.accelerations = f64(qdd)
    msg.points = [point]
    return msg


def pose_stamped(t_ns: int, position, orientation=(0.0, 0.0, 0.0, 1.0)) -> PoseStamped:
    """geometry_msgs/PoseStamped in FRAME: position (3,) m, orientation the quaternion (x, y,
    z, w) (`model.tool_wrench.quaternion_xyzw`; the identity for a reference, which fixes
    no orientation: the task is a position task)."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_time(t_ns)
    msg.header.frame_id = FRAME
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in orientation)
    return msg


def phase(t_ns: int, name: str) -> Header:
    """The reference phase (settle, approach, ramp, track, done) in `frame_id`, stamped with
    the joint state at which it began; published on change. A stamp, not the receive time,
    marks the tracking window, so a bag recorded on wall time gives the headless window."""
    return Header(stamp=ns_to_time(t_ns), frame_id=name)


def clock(t_ns: int) -> Clock:
    return Clock(clock=ns_to_time(t_ns))


def float_array(values) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.data = f64(values)
    return msg


def diagnostics(out, stamp_ns: int, qp_ok: bool = True) -> Float64MultiArray:
    """The inner loop's power logging as a labelled Float64MultiArray (`diagnostics_data`)."""
    data = diagnostics_data(out, stamp_ns, qp_ok)
    msg = float_array(data)
    msg.layout.dim = [MultiArrayDimension(label=DIAGNOSTICS_LAYOUT, size=len(data),
                                          stride=len(data))]
    return msg


@dataclass
class Diagnostics:
    """A decoded /inner_loop/diagnostics message."""

    stamp_ns: int  # the joint state the tick answered
    compensator: str
    V: float
    s_K_s: float
    s_u_fb: float
    fallback: bool
    blend: float
    saturated: bool
    s: np.ndarray
    u_fb: np.ndarray
    u_r: np.ndarray
    qp_ok: bool
    qdd_c_age: float  # s


#: The values after the stamp: all a bag written before diagnostics had a stamp holds.
DIAGNOSTICS_VALUES = DIAGNOSTICS_SIZE - 2
_COMPENSATOR_NAMES = {v: k for k, v in COMPENSATOR_CODES.items()}


def diagnostics_stamp(d: np.ndarray) -> int:
    """The stamp (ns) in data[0:2] of a DIAGNOSTICS_SIZE array.

    Raises ValueError: another size, or a stamp that is not two exact integers."""
    if d.shape != (DIAGNOSTICS_SIZE,):
        raise ValueError(f"diagnostics: expected {DIAGNOSTICS_SIZE} values, got {d.shape}")
    sec, nanosec = float(d[0]), float(d[1])
    if not (sec.is_integer() and nanosec.is_integer() and 0 <= nanosec < 1e9):
        raise ValueError(f"diagnostics: the stamp ({sec}, {nanosec}) is not sec, nanosec")
    return int(sec) * 1_000_000_000 + int(nanosec)


def diagnostics_values(stamp_ns: int, d: np.ndarray) -> Diagnostics:
    """The DIAGNOSTICS_VALUES values after the stamp, decoded (ValueError: another size or
    an unknown compensator code)."""
    if d.shape != (DIAGNOSTICS_VALUES,):
        raise ValueError(f"diagnostics: expected {DIAGNOSTICS_VALUES} values, got {d.shape}")
    try:
        compensator = _COMPENSATOR_NAMES[float(d[0])]
    except KeyError:
        raise ValueError(f"diagnostics: unknown compensator code {d[0]}") from None
    return Diagnostics(
        stamp_ns=stamp_ns, compensator=compensator, V=float(d[1]), s_K_s=float(d[2]),
        s_u_fb=float(d[3]), fallback=bool(d[4]), blend=float(d[5]), saturated=bool(d[6]),
        s=d[7:14], u_fb=d[14:21], u_r=d[21:28], qp_ok=bool(d[28]), qdd_c_age=float(d[29]),
    )


def read_diagnostics(msg: Float64MultiArray) -> Diagnostics:
    """Raises ValueError: not DIAGNOSTICS_SIZE values (another layout), or a stamp that is
    not two exact integers."""
    d = np.asarray(msg.data, dtype=float)
    return diagnostics_values(diagnostics_stamp(d), d[2:])
