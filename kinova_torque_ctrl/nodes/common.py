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
import os
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .. import messages as m
from ..bag.qos import QosProfile as BagQos
from ..config import (
    REALTIME_KEYS,
    ConfigError,
    InnerLoopConfig,
    ModelConfig,
    RealtimeConfig,
    ReferenceConfig,
    TaskConfig,
    flatten,
    unflatten,
)
from ..dds import choose_transport
from ..realtime import DeferredGC, apply_scheduling
from ..sim.plant_config import PlantConfig
from ..sim.stepper import BridgeParams
from . import EXECUTORS
from .lean_executor import LeanExecutor

STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)
if os.environ.get("KTC_STREAM_QOS") == "reliable":  # the benchmark's QoS lever only
    STREAM_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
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
    return LATCHED_QOS if topic == m.TASK_PHASE else STREAM_QOS


def bag_qos(qos: QoSProfile) -> BagQos:
    """An rclpy profile as the bag's `offered_qos_profiles` entry."""
    return BagQos(
        reliability="reliable" if qos.reliability == ReliabilityPolicy.RELIABLE
        else "best_effort",
        durability="transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else "volatile",
        depth=int(qos.depth),
    )


# -- parameter defaults: the config dataclasses, under the params-file names ------------------
def _plain(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, np.ndarray | tuple | list):
        return [_plain(v) for v in np.asarray(x).tolist()] if isinstance(x, np.ndarray) \
            else [_plain(v) for v in x]
    return x


def common_defaults() -> dict[str, Any]:
    """The `/**` section: rate, the controller model, real-time scheduling."""
    mc = ModelConfig()
    return {
        "rate_hz": 1.0 / PlantConfig().timestep,
        "model": {"rotor_inertia": mc.rotor_inertia, "armature": _plain(mc.armature)},
        "stepping": BridgeParams.stepping,
        **asdict(RealtimeConfig()),
    }


def inner_loop_defaults() -> dict[str, Any]:
    c = InnerLoopConfig()
    return {
        **common_defaults(),
        "compensator": c.compensator,
        "pf": {"k_mass": c.k_mass, "k_identity": c.k_identity},
        "et": {"lambda": _plain(c.et_lambda)},
        "switch_blend_time": c.switch_blend_time,
        "max_state_age": c.max_state_age,
        "max_acceleration_age": c.max_acceleration_age,
        "fallback_damping": c.fallback_damping,
        "publish_float64_array": True,
    }


def task_qp_defaults() -> dict[str, Any]:
    return {
        **common_defaults(),
        "task": _plain(asdict(TaskConfig())),
        "reference": _plain(asdict(ReferenceConfig())),
    }


def sim_bridge_defaults() -> dict[str, Any]:
    return {**common_defaults(), **asdict(BridgeParams()), "plant": PlantConfig().to_dict()}


def _distance(a: str, b: str) -> int:
    """Levenshtein distance: which known name a typo was meant to be."""
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def _python(v: Any) -> Any:
    return list(v) if isinstance(v, array.array | tuple) else v


def declare_params(node: Node, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """Declare `defaults` (nested; ROS names are dotted: `pf.k_mass`) and every parameter the
    params file or `-p` gave this node; return all their values, nested again.

    Typing is dynamic: the config classes validate (an integer 20 is a fine gain).
    """
    flat = flatten(defaults)
    overrides = getattr(node, "_parameter_overrides", {})  # what --params-file / -p gave
    # A name this node does not have is a typo (`watchdog_timout`, `plant.friction.coloumb`):
    # refused, not declared and ignored. The wildcard section's names every node may get.
    known = set(flat) | set(flatten(common_defaults())) | {"use_sim_time"}
    unknown = sorted(n for n in overrides if n not in known)
    if unknown:
        near = sorted(known, key=lambda k: _distance(k, unknown[0]))[:3]
        raise ConfigError(f"{node.get_name()} parameters: {unknown[0]}: not a parameter of "
                          f"this node (did you mean {' or '.join(near)}?)")
    names = list(flat) + [n for n in overrides if n not in flat and n != "use_sim_time"]
    dyn = ParameterDescriptor(dynamic_typing=True)
    node.declare_parameters("", [(n, flat.get(n), dyn) for n in names])
    return unflatten({n: _python(node.get_parameter(n).value) for n in names})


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
            executor.shutdown(timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # ConfigError, PlantConfigError, ModelError: a refused config
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    finally:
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


# -- graph integrity: one graph per ROS domain ------------------------------------------------
# Two graphs in one domain drive one plant from two controllers and record each other. A node
# that must be alone in its role refuses to run beside a second one: `GraphGuard`.

EXIT_GRAPH_CONFLICT = 4  # the exit code of a node (or `ktc bringup`) refusing a second graph
_PB, _DG, _PG, _D1, _D3 = 7400, 250, 2, 10, 11  # the RTPS standard port mapping


def rtps_participants(domain: int) -> list[int]:
    """The indices i of the DDS participants of `domain` on this host: those whose unicast
    port pair (metatraffic 7410 + 250 d + 2 i, user 7411 + 250 d + 2 i) is bound, on any
    address, in /proc/net/udp{,6}. A pair, not a port: a random ephemeral socket in the
    range (domains above 101 overlap Linux's 32768-60999) is not a participant. Empty
    where /proc cannot be read."""
    base = _PB + _DG * domain
    bound: set[int] = set()
    for name in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) > 1 and ":" in parts[1]:
                port = int(parts[1].rsplit(":", 1)[1], 16)
                if base <= port < base + _DG:
                    bound.add(port - base)
    return sorted(i for i in range((_DG - _D3) // _PG + 1)
                  if _D1 + _PG * i in bound and _D3 + _PG * i in bound)


SETTLE_TIMEOUT = 4.0  # s: discovery has found every participant by then (SPDP: 3 s period)
SETTLE_QUIET = 0.25  # s with no new participant, all found: their endpoints have come too
CHECK_PERIOD = 1.0  # s between the checks while running (steady clock)
NAME_GRACE = 10.0  # s a second node of our name gets to leave (ours refuse within 5 s)
_EPROSIMA = b"\x01\x0f"
_BUILTIN_TOPICS = ("/rosout", "/parameter_events")  # every rclpy node publishes them
_UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw's name before the node's discovery info came


@dataclass(frozen=True)
class Peer:
    """A node of the graph as discovery shows it: its name ("" when not known yet), its
    participant's GUID prefix and, on this host, its process id."""

    node: str
    prefix: bytes
    pid: int | None = None

    def __str__(self) -> str:
        who = self.node or "a node (name not discovered yet)"
        return f"{who} (pid {self.pid})" if self.pid else who


def _fqn(name: str, namespace: str) -> str:
    if name == _UNKNOWN_NODE:
        return ""
    return f"{namespace.rstrip('/')}/{name}"


def _pid16(prefix: bytes) -> int | None:
    """Fast DDS (2.x) GUID prefix: vendor 01.0f, host id (2 bytes), the process id's low 16
    bits (little endian), 2 random bytes, the participant id (4 bytes)."""
    return int.from_bytes(prefix[4:6], "little") if prefix[:2] == _EPROSIMA else None


def _running(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] not in (["Z"], ["X"])  # a zombie is dead


def _pid_max() -> int:
    try:
        return int(Path("/proc/sys/kernel/pid_max").read_text())
    except (OSError, ValueError):
        return 1 << 22


class _Liveness:
    """Whether a participant's process still runs: the endpoints of a SIGKILLed node stay in
    the graph until their lease ends (20 s), and a restarted node must not be refused
    because of its dead predecessor. Known for Fast DDS participants of this host (the GUID
    holds the process id); any other counts as alive."""

    def __init__(self, own: bytes | None) -> None:
        self.own = own
        self._cache: dict[bytes, tuple[bool, int | None]] = {}
        self._proc = Path("/proc/self/stat").exists()

    def __call__(self, prefix: bytes) -> tuple[bool, int | None]:
        """(alive, pid if known)."""
        if prefix in self._cache:
            return self._cache[prefix]
        pid16 = _pid16(prefix)
        out: tuple[bool, int | None] = (True, None)
        if pid16 is not None and self._proc and self.own is not None \
                and prefix[2:4] == self.own[2:4]:
            pids = [p for p in range(pid16, _pid_max() + 1, 1 << 16) if p > 0 and _running(p)]
            out = (bool(pids), pids[0] if len(pids) == 1 else None)
        self._cache[prefix] = out
        return out


class GraphGuard:
    """One graph per ROS domain, from one node's side: refuses to run beside a second
    publisher of the topics this node alone publishes (`publishes`), a second source of the
    topics it takes from exactly one node (`takes`), or a second node of its own name.

    - `require()`, at start, before this node creates its own endpoints (so that a second
      graph's node has done nothing when it leaves): waits until discovery has found the
      participants this host has in the domain (their ports tell how many: usually 0.3 s,
      at most `SETTLE_TIMEOUT`), then on any conflict logs one line naming the other nodes
      and raises SystemExit(EXIT_GRAPH_CONFLICT): `spin()` lets it through, the process
      exits with that code and no traceback;
    - `start()`: then every `CHECK_PERIOD` s (a steady timer: three publisher counts and the
      node list, ~40 µs; the endpoint details only when a count is too high): a second
      publisher or source stops this node at once (one line, `exit_code` =
      EXIT_GRAPH_CONFLICT, the context shut down: the node's normal exit path); a second node
      of our name is warned about and gets `NAME_GRACE` s to leave (one of ours refuses in
      `require()`) before this node stops too.

    Dead peers do not count (`_Liveness`: a SIGKILLed node's endpoints linger for 20 s).

    Usage, in a node's __init__:

        guard = GraphGuard(self, publishes=[m.JOINT_STATES], takes=[m.EFFORT_COMMAND])
        guard.require()                      # before create_publisher/create_subscription
        ...                                  # the node's endpoints
        guard.start()
    """

    def __init__(self, node: Node, publishes: Iterable[str] = (), takes: Iterable[str] = (),
                 *, settle_timeout: float = SETTLE_TIMEOUT, grace: float = NAME_GRACE) -> None:
        self.node = node
        self.publishes = tuple(publishes)
        self.takes = tuple(takes)
        self.settle_timeout = settle_timeout
        self.grace = grace
        self.created = time.monotonic()
        self.domain = node.context.get_domain_id()
        self.name = node.get_fully_qualified_name()
        self.refused: str | None = None  # the reason, once refused
        self.settled: tuple[int, float] | None = None  # (participants found, s waited)
        self.timer: Any = None
        self._own: bytes | None = None
        self._namesakes_since: dict[bytes, float] = {}

    # -- what the graph holds ------------------------------------------------------------
    def own_prefix(self) -> bytes | None:
        """Our participant's GUID prefix (from our own /rosout or /parameter_events
        publisher)."""
        if self._own is None:
            n = self.node
            pid16 = os.getpid() & 0xFFFF
            for topic in _BUILTIN_TOPICS:
                for info in n.get_publishers_info_by_topic(topic):
                    gid = bytes(info.endpoint_gid)[:12]
                    if info.node_name == n.get_name() \
                            and info.node_namespace == n.get_namespace() \
                            and _pid16(gid) in (pid16, None):
                        self._own = gid
                        return gid
        return self._own

    def _publishers(self, topic: str, live: _Liveness) -> list[Peer]:
        """The live publishers of `topic`, one per node."""
        out: dict[tuple[bytes, str], Peer] = {}
        for info in self.node.get_publishers_info_by_topic(topic):
            prefix = bytes(info.endpoint_gid)[:12]
            alive, pid = live(prefix)
            if alive:
                name = _fqn(info.node_name, info.node_namespace)
                out.setdefault((prefix, name), Peer(name, prefix, pid))
        return list(out.values())

    def _namesakes(self, live: _Liveness, starting: bool = False) -> list[Peer]:
        """Other live nodes named like this one. One listed whose endpoints have not been
        discovered yet counts at start; while running it is looked at again next time."""
        names = self.node.get_node_names_and_namespaces()
        if sum(1 for n, ns in names if _fqn(n, ns) == self.name) <= 1:
            return []
        own = self.own_prefix()
        found: dict[bytes, Peer] = {}
        dead = 0
        for topic in (*_BUILTIN_TOPICS, *self.publishes):
            for info in self.node.get_publishers_info_by_topic(topic):
                prefix = bytes(info.endpoint_gid)[:12]
                if prefix == own or _fqn(info.node_name, info.node_namespace) != self.name \
                        or prefix in found:
                    continue
                alive, pid = live(prefix)
                if alive:
                    found[prefix] = Peer(self.name, prefix, pid)
                else:
                    dead += 1
        if found or dead or not starting:
            return list(found.values())
        return [Peer(self.name, b"")]  # listed, none of its endpoints seen yet: there

    def conflicts(self, starting: bool = False) -> list[str]:
        """What is wrong, one phrase each (empty: nothing). While running, a namesake counts
        only after `grace` s."""
        own = self.own_prefix()
        live = _Liveness(own)
        out = []
        for topic in self.publishes:
            others = [p for p in self._publishers(topic, live)
                      if not (p.prefix == own and p.node == self.name)]
            if others:
                out.append(f"another publisher of {topic}: {', '.join(map(str, others))}")
        for topic in self.takes:
            peers = self._publishers(topic, live)
            if len(peers) > 1:
                out.append(f"{len(peers)} publishers of {topic}: "
                           f"{', '.join(map(str, peers))}")
        namesakes = self._namesakes(live, starting)
        now = time.monotonic()
        seen = {p.prefix for p in namesakes}
        for k in [k for k in self._namesakes_since if k not in seen]:
            del self._namesakes_since[k]
            self.node.get_logger().info(f"the other node named {self.name} has gone")
        due = []
        for p in namesakes:
            if starting:
                due.append(p)
                continue
            since = self._namesakes_since.get(p.prefix)
            if since is None:
                self._namesakes_since[p.prefix] = now
                self.node.get_logger().warning(
                    f"another node named {p} appeared in ROS domain {self.domain}: a node of "
                    f"ours refuses to run beside this one; if it is still there in "
                    f"{self.grace:g} s, this node stops")
            elif now - since >= self.grace:
                due.append(p)
        if due:
            out.append(f"another node named {self.name}: {', '.join(map(str, due))}")
        return out

    def suspect(self) -> bool:
        """The cheap test, every period: could anything be wrong (a count too high)?"""
        n = self.node
        for t in self.publishes:
            if n.count_publishers(t) > sum(1 for p in n.publishers if p.topic_name == t):
                return True
        for t in self.takes:
            if n.count_publishers(t) > 1:
                return True
        names = n.get_node_names_and_namespaces()
        return sum(1 for a, ns in names if _fqn(a, ns) == self.name) > 1 \
            or bool(self._namesakes_since)

    # -- at start ------------------------------------------------------------------------
    def settle(self) -> tuple[int, float]:
        """Wait until discovery has shown every participant this host has in the domain (or
        `settle_timeout` s from this guard's creation): (participants found, s waited)."""
        readable = Path("/proc/net/udp").exists()
        expected = max(len(rtps_participants(self.domain)) - 1, 0) if readable else None
        end = self.created + self.settle_timeout
        found, last_new = 0, time.monotonic()
        while True:
            if not rclpy.ok(context=self.node.context):
                raise ExternalShutdownException()
            now = time.monotonic()
            own = self.own_prefix()
            prefixes = {bytes(i.endpoint_gid)[:12] for t in _BUILTIN_TOPICS
                        for i in self.node.get_publishers_info_by_topic(t)} - {own}
            if len(prefixes) > found:
                found, last_new = len(prefixes), now
            if expected is not None and found >= expected and now - last_new >= SETTLE_QUIET:
                break
            if now >= end:
                break
            time.sleep(0.02)
        self.settled = (found, now - self.created)
        return self.settled

    def require(self) -> None:
        """The check at start (see the class docstring): returns, or exits the process."""
        found, waited = self.settle()
        problems = self.conflicts(starting=True)
        if problems:
            self.refused = (f"refusing to run beside another graph in ROS domain "
                            f"{self.domain}: {'; '.join(problems)}: stop it, or use another "
                            f"ROS_DOMAIN_ID (exit {EXIT_GRAPH_CONFLICT})")
            self.node.get_logger().error(self.refused)
            raise SystemExit(EXIT_GRAPH_CONFLICT)
        self.node.get_logger().info(f"ROS domain {self.domain}: alone in its role ("
                                    f"{found} other participants found in {waited:.2f} s)")

    # -- while running -------------------------------------------------------------------
    def start(self, period: float = CHECK_PERIOD) -> None:
        self.timer = self.node.create_timer(period, self.check,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))

    def check(self) -> None:
        if self.refused is not None or not self.suspect():
            return
        problems = self.conflicts()
        if problems:
            self.refuse(f"stopping: a second graph in ROS domain {self.domain}: "
                        f"{'; '.join(problems)} (exit {EXIT_GRAPH_CONFLICT})")

    def refuse(self, text: str) -> None:
        """Stop the node through its normal exit path, with EXIT_GRAPH_CONFLICT."""
        self.refused = text
        self.node.get_logger().error(text)
        setattr(self.node, "exit_code", EXIT_GRAPH_CONFLICT)  # noqa: B010 (spin reads it)
        if self.timer is not None:
            self.timer.cancel()
        rclpy.try_shutdown(context=self.node.context)


def survey_domain(domain: int, names: Iterable[str], topics: Iterable[str],
                  timeout: float = SETTLE_TIMEOUT) -> tuple[list[str], list[str]]:
    """What a short-lived node of its own (own context, no signal handlers) finds in
    `domain` once discovery has settled: (the conflicts, one phrase each: live nodes named
    one of `names`, live publishers of `topics`), (every live node found). The caller has
    chosen the DDS transport (`dds.choose_transport`) before."""
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = rclpy.create_node(f"ktc_domain_survey_{os.getpid()}", context=ctx,
                                 start_parameter_services=False, enable_rosout=False)
        guard = GraphGuard(node, settle_timeout=timeout)
        guard.settle()
        own = guard.own_prefix()
        live = _Liveness(own)
        everyone: dict[tuple[bytes, str], Peer] = {}
        for t in _BUILTIN_TOPICS:
            for p in guard._publishers(t, live):
                if p.prefix != own:
                    everyone.setdefault((p.prefix, p.node), p)
        wanted = set(names)
        conflicts = [f"a node named {p}" for p in everyone.values()
                     if p.node.rpartition("/")[2] in wanted]
        for t in topics:
            peers = [p for p in guard._publishers(t, live) if p.prefix != own]
            if peers:
                conflicts.append(f"publishers of {t}: {', '.join(map(str, peers))}")
        return conflicts, sorted(str(p) for p in everyone.values())
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
