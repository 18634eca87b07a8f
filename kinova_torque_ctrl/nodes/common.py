"""What every node shares: QoS profiles, parameters from the params file, `spin`, executors.

QoS (written down in the README too):
- the 1 kHz streams (/joint_states, /commanded_acceleration, /effort_command, /clock, ...):
  best-effort, keep-last 1, volatile, what rclpy itself uses for /clock; a late sample is
  worth nothing, and a reliable stream would block or queue behind a lost one;
- /task/phase: reliable, transient-local, depth 1 (a latched topic: a late joiner gets the
  current phase);
- the recorder subscribes to the streams best-effort too (it must match) but with a deep
  queue, so that a burst is not overwritten before its callback runs.
"""

from __future__ import annotations

import argparse
import array
import faulthandler
import math
import os
import signal
import sys
import time
from collections.abc import Collection
from typing import Any, NoReturn

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import uninstall_signal_handlers

from ..bag.config import RecorderConfig
from ..bag.qos import QosProfile as BagQos
from ..control.config import InnerLoopConfig, ReferenceConfig, TaskConfig
from ..core.errors import KtcError
from ..core.fields import ConfigError, ParamSpec, param_specs
from ..core.params_file import unflatten
from ..interfaces import messages as m
from ..model.config import ModelConfig
from ..sim.config import SimBridgeConfig
from ..sim.plant_config import plant_param_specs
from ..system.config import REALTIME_KEYS, GraphConfig, RealtimeConfig
from ..system.dds import choose_transport
from ..system.lifetime import end_with_parent
from ..system.realtime import DeferredGC, apply_scheduling
from . import EXECUTORS
from .lean_executor import LeanExecutor

STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)
if os.environ.get("KTC_STREAM_QOS") == "reliable":  # the benchmark's QoS lever only
    STREAM_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
# messages.LATCHED_QOS, as rclpy's profile (one rule: the bag's offered QoS is the same).
#: A stream for reliable subscribers (ros2_control's controllers take SystemDefaultsQoS:
#: reliable): keep-last 1, so a slow reader never blocks the 1 kHz writer.
RELIABLE_STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=m.LATCHED_QOS.depth,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
assert (m.LATCHED_QOS.reliability, m.LATCHED_QOS.durability) == ("reliable", "transient_local")
RECORD_STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)


class GraphNode(Node):
    """A node of the 1 kHz graph: publishers and subscriptions without rclpy's default QoS
    event handlers (incompatible-QoS/type warnings). Each handler is a waitable that the
    executor rebuilds into its wait set on every spin; with ~10 topics a node that cost
    hundreds of µs a tick. Pass `event_callbacks` explicitly to get them back."""

    def __init__(self, *args, **kwargs) -> None:
        # Parameters: rcl declares what the params files and -p give this node, so that
        # `declare_params` sees them through public API (and refuses unknown names).
        kwargs.setdefault("automatically_declare_parameters_from_overrides", True)
        super().__init__(*args, **kwargs)
        self.declares_overrides = bool(kwargs["automatically_declare_parameters_from_overrides"])

    def create_publisher(self, *args, **kwargs):  # type: ignore[override]
        kwargs.setdefault("event_callbacks",
                          PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(*args, **kwargs)

    def create_subscription(self, *args, **kwargs):  # type: ignore[override]
        kwargs.setdefault("event_callbacks",
                          SubscriptionEventCallbacks(use_default_callbacks=False))
        return super().create_subscription(*args, **kwargs)


class Throttled:
    """A log line at most once per `period` s (wall time), nearly free when suppressed.

    rclpy's own `throttle_duration_sec` looks up the caller's frame and source file on every
    call, suppressed or not (about 1 ms here), which a 1 kHz loop cannot afford. The next
    line that gets through says how many were suppressed.
    """

    def __init__(self, logger, level: str = "warning", period: float = 1.0) -> None:
        if level not in ("info", "warning", "error"):
            raise ValueError(f"level: info, warning or error, got {level!r}")
        self.logger, self.level, self.period = logger, level, period
        self._next = 0.0
        self.suppressed = 0

    def __call__(self, text: str) -> None:
        now = time.monotonic()
        if now < self._next:
            self.suppressed += 1
            return
        self._next = now + self.period
        if self.suppressed:
            text += f" ({self.suppressed} more like it in the last {self.period:g} s)"
            self.suppressed = 0
        # One call site per severity: rclpy refuses a call site whose severity changes.
        if self.level == "error":
            self.logger.error(text)
        elif self.level == "warning":
            self.logger.warning(text)
        else:
            self.logger.info(text)


def topic_qos(topic: str) -> QoSProfile:
    """The QoS a graph topic is published with."""
    return LATCHED_QOS if topic in m.LATCHED_TOPICS else STREAM_QOS


def bag_qos(qos: QoSProfile) -> BagQos:
    """An rclpy profile as the bag's `offered_qos_profiles` entry."""
    return BagQos(
        reliability="reliable" if qos.reliability == ReliabilityPolicy.RELIABLE
        else "best_effort",
        durability="transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else "volatile",
        depth=int(qos.depth),
    )


# -- parameters: declared from the config classes, where each is described once --------------
def common_specs() -> list[ParamSpec]:
    """The `/**` section, every node's: rate and stepping, the controller's model, real-time
    scheduling."""
    return [*param_specs(GraphConfig), *param_specs(ModelConfig, "model."),
            *param_specs(RealtimeConfig)]


def inner_loop_specs() -> list[ParamSpec]:
    return [*common_specs(), *param_specs(InnerLoopConfig)]


def task_qp_specs() -> list[ParamSpec]:
    return [*common_specs(), *param_specs(TaskConfig, "task."),
            *param_specs(ReferenceConfig, "reference.")]


def single_loop_guests(node: Node) -> list[str]:
    """A bridge's `host` names for `declare_params` (before it declares): with `single_loop`
    given true, the task_qp and inner_loop parameters, which the nodes in its process take
    (a global `-p compensator:=ET` reaches the bridge too); otherwise none."""
    if not (node.has_parameter("single_loop") and node.get_parameter("single_loop").value):
        return []
    return [spec.name for spec in (*task_qp_specs(), *inner_loop_specs())]


def sim_bridge_specs() -> list[ParamSpec]:
    return [*common_specs(), *param_specs(SimBridgeConfig), *plant_param_specs()]


def recorder_specs() -> list[ParamSpec]:
    return [*common_specs(), *param_specs(RecorderConfig)]


def defaults_of(specs: list[ParamSpec]) -> dict[str, Any]:
    """The specs' defaults, nested (`pf.k_mass` -> {"pf": {"k_mass": ...}})."""
    return unflatten({p.name: p.default for p in specs})


def _distance(a: str, b: str) -> int:
    """Levenshtein distance: which known name a typo was meant to be."""
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def python_value(v: Any) -> Any:
    return list(v) if isinstance(v, array.array | tuple) else v


#: rcl_interfaces/ParameterType of each `config.ROS_TYPES` name.
ROS_TYPE = {"bool": ParameterType.PARAMETER_BOOL, "integer": ParameterType.PARAMETER_INTEGER,
            "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
            "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
            "string_array": ParameterType.PARAMETER_STRING_ARRAY}
#: Parameters rclpy declares on every node itself (the clock's, the type description
#: service's): no config class's, never refused as unknown, left as rclpy declares them.
ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
INT64 = (-(2 ** 63), 2 ** 63 - 1)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """What `ros2 param describe` and rqt_reconfigure show, and what rclpy checks a set
    against before the node's callback (rclpy Node._apply_descriptor): the ROS type (dynamic
    typing only where the field takes two, `ParamSpec`), the description, the constraints in
    words, the range of a scalar with bounds, and read-only unless the field may change
    while running.

    ROS ranges are closed, [from_value, to_value]: an open end (`positive`: > 0) is the
    next double after the bound, a missing end the largest finite double (or int64), so
    that inf and NaN are out of range too."""
    d = ParameterDescriptor(name=spec.name, description=spec.description,
                            additional_constraints=spec.constraints,
                            read_only=not spec.dynamic, dynamic_typing=spec.dynamic_typing)
    if not spec.dynamic_typing:
        d.type = ROS_TYPE[spec.ros_type]
    r = spec.range
    if r is not None and spec.ros_type == "double":
        lo = -sys.float_info.max if r.lo is None else float(r.lo)
        if r.lo_open:
            lo = math.nextafter(lo, math.inf)
        hi = sys.float_info.max if r.hi is None else float(r.hi)
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    elif r is not None and spec.ros_type == "integer":
        d.integer_range = [IntegerRange(from_value=INT64[0] if r.lo is None else int(r.lo),
                                        to_value=INT64[1] if r.hi is None else int(r.hi),
                                        step=1)]
    return d


def typed_value(spec: ParamSpec, value: Any) -> Any:
    """`value` as the parameter's ROS type where rcl typed it otherwise but it means the
    same: an integer for a double (rcl reads `k_mass: 20` as INTEGER, and rclpy refuses
    INTEGER for a DOUBLE parameter), integers in a double array, and a broadcast vector's one
    value for all as its n values (a dynamically typed one keeps the one value: it may be
    set so while running). Anything else unchanged (the descriptor then refuses it, or the
    config class, with the reason)."""
    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool)

    if spec.ros_type == "double" and number(value):
        return float(value)
    if spec.ros_type == "double_array":
        if number(value) and spec.broadcast and spec.length and not spec.dynamic_typing:
            return [float(value)] * spec.length
        if number(value):  # a dynamically typed broadcast field's one value for all
            return float(value)
        if isinstance(value, list | tuple | array.array) and value and all(
                number(v) for v in value):
            return [float(v) for v in value]
    return value


#: What a value of each ROS type is, in the config readers' words (`fields.Fields`).
TYPE_WORDS = {"bool": "true or false", "integer": "an integer", "double": "a number",
              "string": "a string", "double_array": "a list of numbers",
              "string_array": "a list of strings"}


def refusal(spec: ParamSpec, value: Any, exc: Exception) -> str:
    """Why a given value does not fit its descriptor, as the config class would say it (the
    range's own words, `NumericRange.refusal`), else rclpy's reason."""
    if not Parameter.Type(ROS_TYPE[spec.ros_type]).check(value):
        return f"expected {TYPE_WORDS[spec.ros_type]}, got {value!r}"
    why = spec.range.refusal(value) if spec.range is not None else None
    if why:
        return why
    text = str(exc).split("Reason: ", 1)[-1]
    return text.removesuffix(f": {spec.name}")


def declare_params(node: Node, specs: list[ParamSpec],
                   host: Collection[str] = ()) -> dict[str, Any]:
    """Declare `specs` (and the `/**` section's, `common_specs`) with their typed
    descriptors, the params file's and `-p`'s values over the defaults; return the values,
    nested by their dotted names (`pf.k_mass` -> {"pf": {"k_mass": ...}}) for the config
    classes to read. A name the node does not have is refused (`watchdog_timout`: did you
    mean ...?), and so is a value of the wrong type or out of range, with rclpy's reason.

    Only public rclpy API: the node is built with `automatically_declare_parameters_from_
    overrides` (GraphNode), so rcl itself has matched the params files and `-p` to this node
    (node sections, `/**`, namespaces, remapped names) and declared each override, dynamically
    typed. What was declared before this call is thus what was given (beside rclpy's own,
    ROS_OWN_PARAMETERS); each known one then gets its descriptor (`Node.set_descriptor`, its
    value converted to the declared type: `typed_value`), and the rest is declared with its
    default. Call it before the node declares anything else.

    `host`: for a node that shares its process with another (the single loop's, in the
    bridge's process: a global `-p single_loop:=true` reaches every node there), the other
    node's parameter names, which this node leaves to it (undeclared) instead of refusing."""
    if not getattr(node, "declares_overrides", False):
        raise TypeError(f"{node.get_name()}: declare_params needs a node built with "
                        "automatically_declare_parameters_from_overrides=True (a GraphNode)")
    by_name = {p.name: p for p in [*common_specs(), *specs]}
    given = [n for n in node.list_parameters([], 0).names if n not in ROS_OWN_PARAMETERS]
    for name in [n for n in given if n not in by_name and n in host]:
        node.undeclare_parameter(name)
        given.remove(name)
    unknown = sorted(n for n in given if n not in by_name)
    if unknown:
        near = sorted(by_name, key=lambda k: _distance(k, unknown[0]))[:3]
        raise ConfigError(f"{node.get_name()} parameters: {unknown[0]}: not a parameter of "
                          f"this node (did you mean {' or '.join(near)}?)")
    for name in given:
        spec = by_name[name]
        value = python_value(node.get_parameter(name).value)
        converted = Parameter(name, value=typed_value(spec, value)).get_parameter_value()
        try:
            node.set_descriptor(name, descriptor(spec), alternative_value=converted)
        except ParameterException as exc:
            raise ConfigError(f"{node.get_name()} parameters: {name}: "
                              f"{refusal(spec, typed_value(spec, value), exc)}") from None
    # An optional list's empty default has no ROS type: declared unset (dynamic typing), the
    # config class's default applies.
    node.declare_parameters("", [(p.name, p.default if p.default != [] else None,
                                  descriptor(p)) for p in by_name.values()
                                 if p.name not in given])
    values = {n: python_value(node.get_parameter(n).value) for n in by_name}
    return unflatten({n: v for n, v in values.items() if v is not None})


# -- executors and spinning -------------------------------------------------------------------


def quiet_logger(node: Node):
    """The node's logger without /rosout: usable after the context has shut down."""
    return rclpy.logging.get_logger(f"{node.get_name()}_summary")


def make_executor(name: str | None = None):
    """The `LeanExecutor` (default), or rclpy's SingleThreadedExecutor, MultiThreadedExecutor
    or experimental EventsExecutor for comparison: `--executor NAME` or KTC_EXECUTOR=NAME."""
    name = name or os.environ.get("KTC_EXECUTOR", "lean")
    if name == "lean":
        return LeanExecutor()
    if name == "single":
        return rclpy.executors.SingleThreadedExecutor()
    if name == "multi":
        return rclpy.executors.MultiThreadedExecutor()
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    raise SystemExit(f"--executor: must be one of {list(EXECUTORS)}, got {name!r}")


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    """Our own options (before --ros-args) and the full argv for rclpy.init."""
    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--executor", choices=EXECUTORS, default=None)
    ours, _ = parser.parse_known_args(rclpy.utilities.remove_ros_args(argv)[1:])
    return ours, argv


def realtime_config(node: Node) -> RealtimeConfig:
    """The node's `rt_priority`, `cpu_affinity` and `defer_gc` parameters, validated."""
    values = {k: node.get_parameter(k).value for k in REALTIME_KEYS if node.has_parameter(k)}
    return RealtimeConfig.from_dict(values, f"{node.get_name()} parameters")


def end_signal_handling() -> None:
    """From here on the process is tearing down: no signal handler runs concurrently with it.

    rclpy handles SIGINT and SIGTERM in a thread of its own, which triggers every registered
    signal guard condition and shuts the contexts down. A second signal during teardown (a
    stopper's SIGTERM after its SIGINT) would have that thread trigger guard conditions the
    executor is destroying: a use-after-free in native code. rclpy's handlers are removed
    (which joins that thread) and further SIGINT/SIGTERM ignored; SIGKILL still ends a
    teardown that hangs. rclpy restores the handlers it found when it installed its own:
    `StopSignals` made those a note, so no signal finds the default action (death by
    SIGTERM) at any moment of the teardown.
    """
    uninstall_signal_handlers()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


class StopSignals:
    """SIGINT and SIGTERM noted, not acted on: set before `rclpy.init`, this is the handler
    rclpy chains to and restores (`end_signal_handling`). A stop then only shuts the context
    down (the spin loop ends within its 0.1 s wait), never raises KeyboardInterrupt in the
    middle of a callback, and one that comes while `rclpy.init` creates the context (before
    rclpy's own handler is in place) is not lost: `requested` says so."""

    requested = False

    @classmethod
    def note(cls, signum: int, frame: Any) -> None:
        cls.requested = True

    @classmethod
    def install(cls) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, cls.note)


def exit_process(code: int) -> NoReturn:
    """End a node's process with `code` once `spin` has torn it down (its files closed, its
    nodes destroyed): streams flushed, then at once, without the interpreter's finalisation,
    which takes 0.5-1.5 s with MuJoCo and Pinocchio loaded (measured on a loaded machine) for
    nothing: a stop (its parent's death included) then ends the node well within a second."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def spin(make_node, argv: list[str] | None = None) -> int:
    """rclpy.init, build the node(s), spin until shutdown; a normal stop prints no traceback.

    `make_node()` returns a node or a list of nodes (one executor for all: the composed
    mode). Each node may have `on_shutdown()`, called after spinning, `exit_code`, and
    `spin_period` (s): then the process is woken at most once a period (a batch consumer:
    the recorder; lean executor only).
    After start-up the process gets the real-time settings of its first node (`rt_priority`,
    `cpu_affinity`) and, with `defer_gc`, the garbage collector runs only between spins.
    """
    ours, argv = parse_args(argv)
    # A crash in native code (rmw, Pinocchio, MuJoCo) leaves every thread's Python stack in
    # the node's log instead of a bare exit code -11; `kill -USR1 PID` prints them from a
    # node that hangs.
    faulthandler.enable()
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        transport = choose_transport(os.environ)  # before the first participant exists
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    StopSignals.install()
    # Started by `ktc bringup`: a parent that dies (SIGKILL included) stops this node as a
    # SIGTERM does, down the clean path below (the recorder finishes its bag).
    end_with_parent(signal.SIGTERM)
    rclpy.init(args=argv)
    if StopSignals.requested:  # stopped before rclpy's handler was there to see it
        rclpy.try_shutdown()
        return 0
    nodes: list[Node] = []
    code = 0
    deferred = DeferredGC()
    try:
        made = make_node()
        nodes = list(made) if isinstance(made, list | tuple) else [made]
        executor = make_executor(ours.executor)
        for n in nodes:
            executor.add_node(n)
        rt = realtime_config(nodes[0])
        log = nodes[0].get_logger()
        log.info(f"DDS: {transport}; executor: {type(executor).__name__}")
        apply_scheduling(rt, warn=log.warning, info=log.info)
        if rt.defer_gc:
            deferred.start()
        # Batches need a spin that takes everything waiting: the lean one (the stock
        # executors handle one callback a spin, so they keep waking per message).
        period = (min(float(getattr(n, "spin_period", 0.0)) for n in nodes)
                  if isinstance(executor, LeanExecutor) else 0.0)
        try:
            # spin() would block in its wait forever if the shutdown's wake-up is missed
            # (seen when another thread shuts the context down during the wait): a bounded
            # wait re-checks rclpy.ok() every 0.1 s at no cost to the hot path.
            while rclpy.ok():
                t0 = time.monotonic()
                executor.spin_once(timeout_sec=0.1)
                deferred.collect()  # nothing is being handled now: between ticks
                if period > 0:
                    time.sleep(max(0.0, period - (time.monotonic() - t0)))
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:  # a signal shut the context down under the executor's feet
            if rclpy.ok():
                raise
        finally:
            end_signal_handling()
            executor.shutdown(timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # ConfigError, PlantConfigError, ModelError: a refused config
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except Exception as exc:
        # A stop during start-up: the context went down under a constructor (rclpy's own
        # errors). The package's errors say something (the node's main reports them).
        if rclpy.ok() or isinstance(exc, KtcError):
            raise
    finally:
        end_signal_handling()
        deferred.stop()
        for n in nodes:
            hook = getattr(n, "on_shutdown", None)
            if hook is not None:
                hook()
            code = code or int(getattr(n, "exit_code", 0))
        if nodes and deferred.stats.total > 0:
            quiet_logger(nodes[0]).info(deferred.summary())
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return code
