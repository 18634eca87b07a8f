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
import os
import signal
import sys
import time
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import uninstall_signal_handlers

from ..bag.qos import QosProfile as BagQos
from ..core.config import (
    REALTIME_KEYS,
    BridgeParams,
    ConfigError,
    GraphConfig,
    InnerLoopConfig,
    ModelConfig,
    ParamSpec,
    RealtimeConfig,
    RecorderConfig,
    ReferenceConfig,
    TaskConfig,
    param_specs,
    unflatten,
)
from ..interfaces import messages as m
from ..sim.plant_config import plant_param_specs
from ..system.dds import choose_transport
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


def sim_bridge_specs() -> list[ParamSpec]:
    return [*common_specs(), *param_specs(BridgeParams), *plant_param_specs()]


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


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """What `ros2 param describe` shows: the description, the constraints, read-only unless
    it may change while running (rclpy then refuses a set with the reason). Typing is
    dynamic: the config classes check the values (an integer 20 is a fine gain)."""
    return ParameterDescriptor(description=spec.description,
                               additional_constraints=spec.constraints,
                               read_only=not spec.dynamic, dynamic_typing=True)


def declare_params(node: Node, specs: list[ParamSpec]) -> dict[str, Any]:
    """Declare `specs` (and the `/**` section's, `common_specs`) with their descriptors, the
    params file's and `-p`'s values over the defaults; return the values, nested by their
    dotted names (`pf.k_mass` -> {"pf": {"k_mass": ...}}) for the config classes to read.
    A name the node does not have is refused (`watchdog_timout`: did you mean ...?)."""
    by_name = {p.name: p for p in [*common_specs(), *specs]}
    overrides = getattr(node, "_parameter_overrides", {})  # what --params-file / -p gave
    unknown = sorted(n for n in overrides if n not in by_name and n != "use_sim_time")
    if unknown:
        near = sorted(by_name, key=lambda k: _distance(k, unknown[0]))[:3]
        raise ConfigError(f"{node.get_name()} parameters: {unknown[0]}: not a parameter of "
                          f"this node (did you mean {' or '.join(near)}?)")
    # An empty list has no ROS type: declared unset, the config class's default applies.
    node.declare_parameters("", [(p.name, p.default if p.default != [] else None,
                                  descriptor(p)) for p in by_name.values()])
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
    teardown that hangs.
    """
    uninstall_signal_handlers()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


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
    # the node's log instead of a bare exit code -11.
    faulthandler.enable()
    try:
        transport = choose_transport(os.environ)  # before the first participant exists
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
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
