"""kortex_bridge: the real Gen3 (Kortex low-level torque servoing) on the graph.

Same topics as `sim_bridge` (publishes /joint_states every cycle: rad, rad/s, effort = the
arm's measured joint torque, N m, with the bridge's `measured_torque_sign` applied
(`effort_source: commanded` puts the torque sent there instead), stamped when the feedback
came in; takes /effort_command; best-effort depth-1), and /diagnostics
(diagnostic_msgs/DiagnosticArray, at `diagnostics_rate` Hz, what rqt_runtime_monitor and
Foxglove show): one status per actuator ("kortex_bridge: actuator N": temperatures, current,
voltage, measured and commanded torque, fault/warning banks, status flags, jitter_comm;
ERROR on a fault bank or at `temperature_error`, WARN on a warning bank or at
`temperature_warning`) and one for the loop ("kortex_bridge: cyclic loop": the cycle
period's median/p99/max over the window, missed replies, held cycles, the watchdog,
overruns, and why torque control ended once it has; "waiting for commands" while the arm is
in position mode, before the first command or, with `reenter_torque`, after commands
stopped), from the cyclic process's DIAG records.

The arm is in torque mode only while a controller commands: the node starts in position mode
(single-level servoing, Kinova's own controller holds the arm, this node publishes its
feedback), enters torque control with the first valid /effort_command through the safe
sequence, and leaves it `watchdog_exit_timeout` after the last (`hardware.bridge_core`).

`stepping` defaults to realtime here (the arm sets the pace). With the emulated arm,
`stepping: lockstep` (the graph's, as `ktc bringup --kortex --emulated` gives it) makes the
cyclic process step the plant only once the command answering its state has come
(`hardware.cyclic.child`, "Lockstep"): stamps are then the emulation's time and this node
publishes /clock with each state, as the sim bridge does; `wait_for_subscribers` and
`start_delay` hold the start until the graph is there.

The 1 kHz exchange with the arm does not run here: a ROS-free child process
(`hardware.cyclic`) owns the arm client and the `KortexBridge` (safe start, cycle,
watchdog, limits, safe hold, shutdown back to position mode), so that nothing this process
does, a stalled DDS write (rclpy's publish keeps the GIL), a parameter service, a garbage
collection, can delay the arm's exchange. This node only moves records between the child's
pipes and DDS:

- the child's state records are read by the reader thread of `CyclicProcess`, which
  publishes the newest of each read as /joint_states (CDR bytes, `wire.JointStateEncoder`;
  records that came while this side was busy are superseded, not replayed). Publishing there
  rather than waking the executor through a guard condition saves a thread hop: the state
  reaches the controller ~60 µs sooner (median 240 vs 300 µs, benchmarks/bench_kortex.py),
  and a long callback in the executor delays it by one GIL switch interval at most;
- /effort_command (raw CDR, `wire.decode_joint_state`, by joint name) is taken by the
  executor and goes into the commands pipe without blocking.

Ctrl-C (SIGINT to the process group reaches both processes) and SIGTERM to this node: the
child runs the bridge's `shutdown()` (POSITION mode, single-level servoing) and exits; this
node waits for it (`stop_timeout`) and logs its summary (cycles, holds, missed replies,
overruns, dropped records, cycle period and step time figures). The child ending by itself
(a fault, a lost link, an exception, a crash) is logged and the node exits 1; the end of
`duration` is a normal stop (0). This node SIGKILLed: the child sees its commands pipe close,
holds the arm (the watchdog) and after `orphan_timeout` s ends torque control by itself.

    kortex_bridge --ros-args --params-file config/gen3_kortex.yaml -p kortex_bridge:ip:=192.168.1.10
    kortex_bridge --emulated   # or -p kortex_bridge:emulated:=true: the MuJoCo-emulated arm

Without Kinova's kortex_api wheel (and not emulated) it says how to install it and exits 1.
A login the arm refuses (wrong password, unknown user: `KortexLoginError`, the sub code named)
is one error line at start and exit 1 too, the arm untouched; a session the arm no longer
knows (INVALID_SESSION: it expired, or the arm restarted) ends the bridge, which never logs in
again while running (`KortexSessionError`).

One arm per ROS domain (`graph_guard.GraphGuard`, as the sim bridge): before it has any endpoint
or has started the cyclic process, the node refuses to run (one line naming the other
nodes, exit 4) if the domain has another publisher of /joint_states, two of
/effort_command, or another /kortex_bridge; while running it checks every second and stops
the same way (the cyclic process leaves torque control as on any stop).

Test hook (not a parameter): KTC_KORTEX_TEST_STALL="AFTER,SECONDS" makes the publish path,
once, AFTER s after the first /effort_command came, hold the GIL for SECONDS (a C sleep that
keeps the GIL, as a stalled `rcl_publish` does) and log the window, to show that the arm's
cycle is unaffected.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import json
import os
import sys
import time
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..control.reference import PHASES
from ..core.fields import Fields, ParamSpec, param_specs, read_fields
from ..core.gen3 import NV
from ..core.params_file import unflatten
from ..core.paths import default_urdf
from ..core.process_status import EXIT_GRAPH_CONFLICT, describe_exit
from ..hardware.bridge_core import KortexBridgeConfig
from ..hardware.cyclic.config import CyclicConfig, KortexNodeParams
from ..hardware.cyclic.parent import CyclicProcess, CyclicProcessError
from ..hardware.cyclic.records import BRIDGE_STATE_NAMES, EXIT_OK, diag_reason
from ..hardware.cyclic.stats import summary_text
from ..hardware.kortex_api_arm import ConnectionConfig
from ..hardware.kortex_client import KortexError
from ..interfaces import messages as m
from ..interfaces import wire
from ..model.tool_wrench import quaternion_xyzw
from ..sim.plant_config import plant_param_specs
from .common import (
    LATCHED_QOS,
    STREAM_QOS,
    GraphNode,
    common_specs,
    declare_params,
    defaults_of,
    single_loop_guests,
    spin,
)
from .graph_guard import GraphGuard
from .identity import session_id

NODE = "kortex_bridge"
SOURCE = "kortex_bridge parameters"
STALL_ENV = "KTC_KORTEX_TEST_STALL"
_REFUSED = np.full(NV, np.nan)  # an unreadable command: the bridge refuses and counts it


DIAGNOSTICS_QOS = 10  # the ROS convention's: reliable, volatile, keep last 10


def kortex_bridge_specs() -> list[ParamSpec]:
    """Every parameter of the node, each described by its config class (the defaults are
    those of config/gen3_kortex.yaml; `stepping` defaults to realtime: the arm sets the
    pace, lockstep is for the emulated arm)."""
    common = [dataclasses.replace(s, default="realtime") if s.name == "stepping" else s
              for s in common_specs()]
    return [*common, *param_specs(KortexNodeParams), *param_specs(ConnectionConfig),
            *param_specs(KortexBridgeConfig), *plant_param_specs()]


# -- /diagnostics ------------------------------------------------------------------------------
def _kv(key: str, value: object) -> KeyValue:
    return KeyValue(key=key, value=str(value))


def _num(x: float, fmt: str = ".2f") -> str:
    return format(float(x), fmt) if np.isfinite(x) else "n/a"


def _ms(x: float) -> str:
    return _num(float(x) * 1e3, ".3f")


def diagnostic_statuses(rec: np.void, hardware_id: str, temperature_warning: float,
                        temperature_error: float, node: str = NODE) -> list[DiagnosticStatus]:
    """A DIAG record (`hardware.cyclic.records.DIAG`) as the ROS convention's statuses: one
    per actuator, then the loop's, each named "<node>: ..." (`node`: the bridge's name with
    its namespace, "arm1/kortex_bridge": two arms share the one absolute /diagnostics)."""
    out = []
    ok, warn, error = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
    for k in range(NV):
        t_motor, t_core = float(rec["temperature_motor"][k]), float(rec["temperature_core"][k])
        banks = {b: int(rec[b][k]) for b in ("fault_bank_a", "fault_bank_b",
                                             "warning_bank_a", "warning_bank_b")}
        hottest = max((t for t in (t_motor, t_core) if np.isfinite(t)), default=float("nan"))
        problems: list[str] = []
        level = ok
        faults = [f"{b}=0x{v:x}" for b, v in banks.items() if v and b.startswith("fault")]
        warns = [f"{b}=0x{v:x}" for b, v in banks.items() if v and b.startswith("warning")]
        if faults or hottest >= temperature_error:
            level = error
        elif warns or hottest >= temperature_warning:
            level = warn
        problems += faults + warns
        if hottest >= temperature_warning:
            problems.append(f"{hottest:.1f} °C (warning at {temperature_warning:g}, error at "
                            f"{temperature_error:g})")
        out.append(DiagnosticStatus(
            level=level, name=f"{node}: actuator {k + 1}",
            hardware_id=f"{hardware_id}/actuator {k + 1}",
            message="; ".join(problems) if problems else "OK",
            values=[
                _kv("temperature motor (°C)", _num(t_motor, ".1f")),
                _kv("temperature core (°C)", _num(t_core, ".1f")),
                _kv("current (A)", _num(rec["current_motor"][k], ".3f")),
                _kv("voltage (V)", _num(rec["voltage"][k], ".2f")),
                _kv("torque measured (N m)", _num(rec["tau_measured"][k], ".3f")),
                _kv("torque commanded (N m)", _num(rec["tau_command"][k], ".3f")),
                *(_kv(b, f"0x{v:x}") for b, v in banks.items()),
                _kv("status_flags", f"0x{int(rec['status_flags'][k]):x}"),
                _kv("jitter_comm (µs)", int(rec["jitter_comm"][k])),
            ]))
    state = BRIDGE_STATE_NAMES.get(int(rec["state"]), "?")
    reason = diag_reason(rec)
    tripped = bool(rec["watchdog_tripped"])
    if state != "torque" and (rec["fault"] or state == "stopped"):
        level = error if rec["fault"] else warn
        message = f"torque control ended: {reason or '?'}"
    elif state == "waiting" and reason:
        level, message = warn, (f"waiting for commands, position mode (left torque control: "
                                f"{reason})")
    elif state == "waiting":
        level, message = ok, ("waiting for commands: position mode (the arm held by its own "
                              "controller), torque control starts with the first command")
    elif state != "torque":
        level, message = warn, f"not in torque control ({state})"
    elif rec["fault"]:
        level, message = error, "a fault is latched: safe hold"
    elif tripped:
        level, message = warn, "watchdog: no command, safe hold"
    elif rec["window_overruns"]:
        level, message = warn, f"{int(rec['window_overruns'])} overruns in the last window"
    else:
        level, message = ok, "torque control"
    out.append(DiagnosticStatus(
        level=level, name=f"{node}: cyclic loop", hardware_id=hardware_id, message=message,
        values=[
            _kv("state", state),
            _kv("stepping", "lockstep (emulated)" if rec["lockstep"] else "realtime"),
            _kv("window (s)", _num(rec["window"], ".3f")),
            _kv("window cycles", int(rec["window_cycles"])),
            _kv("period median (ms)", _ms(rec["period_median"])),
            _kv("period p99 (ms)", _ms(rec["period_p99"])),
            _kv("period max (ms)", _ms(rec["period_max"])),
            _kv("step max (ms)", _ms(rec["step_max"])),
            _kv("jitter_comm max (µs)", int(np.max(rec["jitter_comm"]))),
            _kv("cycles", int(rec["cycles"])),
            _kv("commanded cycles", int(rec["commanded"])),
            _kv("held cycles", int(rec["held"])),
            _kv("missed replies", int(rec["missed_replies"])),
            _kv("max missed in a row", int(rec["max_missed_in_row"])),
            _kv("watchdog", "tripped: safe hold" if tripped else "ok"),
            _kv("watchdog trips", int(rec["watchdog_trips"])),
            _kv("overruns", int(rec["overruns"])),
            _kv("window overruns", int(rec["window_overruns"])),
            _kv("late cycles", int(rec["late_cycles"])),
            _kv("dropped states", int(rec["dropped_states"])),
            _kv("invalid commands", int(rec["invalid_commands"])),
            _kv("clipped cycles", int(rec["clipped"])),
            _kv("last exit from torque mode", reason or "none (running)"),
        ]))
    return out


def kortex_bridge_defaults() -> dict:
    """The specs' defaults, nested."""
    return defaults_of(kortex_bridge_specs())


def _stall_spec() -> tuple[float, float] | None:
    spec = os.environ.get(STALL_ENV, "")
    if not spec:
        return None
    after, _, seconds = spec.partition(",")
    return float(after), float(seconds)


def _sleep_holding_the_gil(seconds: float) -> None:
    """libc usleep through ctypes.PyDLL, which does not release the GIL."""
    ctypes.PyDLL(None).usleep(ctypes.c_uint(int(seconds * 1e6)))


class KortexBridgeNode(GraphNode):
    def __init__(self, emulated: bool = False) -> None:
        super().__init__(NODE)
        p = declare_params(self, kortex_bridge_specs(), single_loop_guests(self))
        # After the context is shut down, /rosout is gone: log through a logger not bound to it.
        self.exit_log = rclpy.logging.get_logger(f"{NODE}.exit")
        if emulated:
            p["emulated"] = True
        own = KortexNodeParams(**read_fields(KortexNodeParams, Fields(p, SOURCE)))
        # The single loop: the task QP and the inner loop run in the cyclic process; their
        # nodes here are the ROS faces (parameters, topics), built first so that the
        # controller is made from what they declared (and refused as they refuse it).
        self.faces: tuple[Any, Any] | None = None
        if own.single_loop:
            from .inner_loop import InnerLoopNode
            from .task_qp import TaskQPNode

            # Each node leaves the others' parameters to them (a global -p reaches all).
            host = [*(spec.name for spec in kortex_bridge_specs()), *single_loop_guests(self)]
            self.faces = (TaskQPNode(linked=True, host=host, ticks=False),
                          InnerLoopNode(linked=True, host=host, ticks=False))
            # (declare_params' values are JSON's types, as the node's own `p`)
            p["controller"] = {"task_qp": self.faces[0].sections,
                               "inner_loop": unflatten(self.faces[1].params)}
        config = CyclicConfig.from_params(p, SOURCE)  # refused here (exit 2), not in the child
        self.lockstep = config.lockstep
        if p.get("stepping") == "lockstep" and not config.emulated:
            self.get_logger().warning("stepping lockstep: the real arm sets the pace, it runs "
                                      "in real time")
        # Topic names relative (`m.relative`): resolved in this node's namespace.
        states = m.relative(m.JOINT_STATES)
        publishes = (states, m.CLOCK) if self.lockstep else (states,)
        self.guard = GraphGuard(self, publishes=publishes,
                                takes=(m.relative(m.EFFORT_COMMAND),))
        self.effort_source = own.effort_source
        self.start_timeout = own.start_timeout
        self.stop_timeout = own.stop_timeout
        self.temperature_warning = own.temperature_warning
        self.temperature_error = own.temperature_error
        self.hardware_id = ("kinova_gen3 (emulated)" if config.emulated
                            else f"kinova_gen3@{config.connection.ip}")
        self.diagnostics_published = 0
        self.exit_code = 0
        self.states_published = 0
        self.states_superseded = 0
        self.invalid_messages = 0
        self._stall = _stall_spec()
        self._stall_t0: float | None = None
        self._stall_window: tuple[float, float, int, float] | None = None
        self._stall_reported = False
        self.guard.require()  # alone in the domain, or exit 4 before the arm is touched
        # Every state carries this process's session: the graph's nodes answer only it.
        self.state_enc = wire.JointStateEncoder(frame_id=session_id(self.guard))
        self.state_pub = self.create_publisher(JointState, states, STREAM_QOS)
        self.clock_enc = wire.ClockEncoder()
        self.clock_pub = (self.create_publisher(ClockMsg, m.CLOCK, STREAM_QOS)
                          if self.lockstep else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, m.ROBOT_DIAGNOSTICS,
                                              DIAGNOSTICS_QOS)
        # The package's URDF for robot_state_publisher, RViz and Foxglove: latched, sent once.
        self.description_pub = self.create_publisher(String, m.ROBOT_DESCRIPTION, LATCHED_QOS)
        self.description_pub.publish(String(data=default_urdf().read_text()))
        if self.faces is None:  # else the commands are the cyclic process's own
            self.create_subscription(JointState, m.relative(m.EFFORT_COMMAND),
                                     self.on_command, STREAM_QOS, raw=True)
        self.link = CyclicProcess(p, on_states=self._on_states, on_log=self._child_log,
                                  on_exit=self._on_child_exit,
                                  on_diagnostics=self._on_diagnostics,
                                  keep_config=self.faces is not None)
        if self.faces is not None:
            self.faces[1].on_config = self.link.send_config
        self._wait_for_graph(own.wait_for_subscribers, own.start_delay)
        # Once more before the arm is touched: the graph's subscribers have matched, so a
        # bridge that a loaded machine's discovery had not shown at start shows now.
        if not self.guard.confirm():
            raise SystemExit(EXIT_GRAPH_CONFLICT)
        try:
            self.link.spawn()
            info = self.link.wait_started(self.start_timeout, keep_waiting=rclpy.ok)
        except InterruptedError:  # Ctrl-C while starting: the child got it too
            self._stop_child()
            raise ExternalShutdownException() from None
        except BaseException:
            self._stop_child()
            raise
        self.guard.start()
        rt = info.get("realtime") or []
        b = config.bridge
        self.log.info(
            f"torque control of {info['where']} at {b.rate_hz:.0f} Hz"
            f"{' in lockstep (emulation time)' if self.lockstep else ''}, on demand: position "
            f"mode, "
            + ("waiting for commands on /effort_command" if self.faces is None else
               "the single loop's task QP and inner loop in the cyclic process commanding")
            + f" (torque control starts with the first "
            f"and ends {b.watchdog_exit_timeout * 1e3:.0f} ms after the last"
            f"{', then waits again' if b.reenter_torque else ''}), watchdog "
            f"{b.watchdog_timeout * 1e3:.1f} ms, in the cyclic process (pid "
            f"{self.link.pid}{', ' + ', '.join(rt) if rt else ''}), which ends torque "
            f"control {config.orphan_timeout:g} s after this node is gone"
            + (f", for {config.duration} s" if config.duration else ""))

    def _wait_for_graph(self, subscribers: int, delay: float) -> None:
        """Before the arm is touched: `subscribers` on /joint_states (the graph's nodes, a
        recorder), then `delay` s, so that a recorder sees the run from its start."""
        if subscribers <= 0 and delay <= 0:
            return
        t0 = time.monotonic()
        warned = False
        while rclpy.ok() and self.state_pub.get_subscription_count() < subscribers:
            if not warned and time.monotonic() - t0 > 10.0:
                warned = True
                self.log.warning(f"waiting for {subscribers} /joint_states subscribers "
                                 f"before starting: {self.state_pub.get_subscription_count()}"
                                 " after 10 s (a node of the graph is missing?)")
            time.sleep(0.01)
        end = time.monotonic() + delay
        while rclpy.ok() and time.monotonic() < end:
            time.sleep(0.01)
        if not rclpy.ok():
            raise ExternalShutdownException()

    @property
    def log(self):
        return self.get_logger() if rclpy.ok() else self.exit_log

    def _child_log(self, level: str, msg: str) -> None:
        # One call site per severity: rclpy refuses a call site whose severity changes.
        log = self.log
        if level == "error":
            log.error(msg)
        elif level == "warning":
            log.warning(msg)
        else:
            log.info(msg)

    # -- the reader thread (CyclicProcess) -------------------------------------------------
    def _on_states(self, records: np.ndarray) -> None:
        """A batch of state records (oldest first): the newest goes out as /joint_states
        (the single loop: every one, with its answer on the faces' topics, for observers:
        the arm already has the command)."""
        if self.faces is not None:
            for rec in records:
                self._publish_state(rec)
                if rec["tick"]:
                    self._publish_answer(rec)
            return
        self.states_superseded += len(records) - 1
        self._publish_state(records[-1])

    def _publish_answer(self, rec: np.void) -> None:
        """The single loop's answer in a state record, on the task_qp and inner_loop faces'
        topics."""
        assert self.faces is not None
        task, inner = self.faces
        t_ns = int(rec["stamp_ns"])
        if task.task.reference is None:  # the circle for the markers, as the child's
            task.task.start(t_ns * 1e-9, np.array(rec["q"]))
        wrench = np.array(rec["wrench"])
        try:
            task.publish_answer(t_ns, np.array(rec["qdd_c"]), np.array(rec["reference"]),
                                PHASES[int(rec["phase"])], np.array(rec["position"]),
                                quaternion_xyzw(np.array(rec["rotation"])))
            inner.publish_command(t_ns, np.array(rec["tau"]), np.array(rec["u_r"]),
                                  np.array(rec["diagnostics"]),
                                  wrench if np.isfinite(wrench).all() else None)
        except Exception:
            if rclpy.ok():
                raise

    def _publish_state(self, rec: np.void) -> None:
        if self._stall is not None:
            self._test_stall(rec)
        effort = rec["tau_command"] if self.effort_source == "commanded" else rec["tau_measured"]
        stamp = int(rec["stamp_ns"])
        data = self.state_enc.encode(stamp, rec["q"], rec["qd"], effort)
        try:
            self.state_pub.publish(data)
            if self.clock_pub is not None:  # lockstep: the emulation's time is the graph's
                self.clock_pub.publish(self.clock_enc.encode(stamp))
        except Exception:
            if rclpy.ok():
                raise
            return  # Ctrl-C: the context went first
        self.states_published += 1

    def _on_diagnostics(self, rec: np.void) -> None:
        """A DIAG record of the cyclic process: /diagnostics."""
        msg = DiagnosticArray()
        msg.header.stamp = m.ns_to_time(int(rec["stamp_ns"]))
        msg.status = diagnostic_statuses(rec, self.hardware_id, self.temperature_warning,
                                         self.temperature_error,
                                         self.get_fully_qualified_name().lstrip("/"))
        try:
            self.diag_pub.publish(msg)
        except Exception:
            if rclpy.ok():
                raise
            return
        self.diagnostics_published += 1

    def _on_child_exit(self, code: int, summary: dict | None) -> None:
        """The child ended without our asking."""
        reason = (summary or {}).get("stop_reason") or "no summary: it crashed"
        if code == EXIT_OK and str(reason).startswith("signal"):
            # A Ctrl-C of the process group reaches us too, a moment later: then it is ours.
            deadline = time.monotonic() + 0.5
            while rclpy.ok() and time.monotonic() < deadline:
                time.sleep(0.01)
        clean = code == EXIT_OK and (str(reason).startswith("duration") or not rclpy.ok())
        if clean:
            self.log.info(f"the cyclic process stopped: {reason}")
        else:
            self.exit_code = 1
            self.log.error(f"the cyclic process (pid {self.link.pid}) ended by itself "
                           f"({describe_exit(code)}): {reason}")
        rclpy.try_shutdown()

    # -- the ROS side ----------------------------------------------------------------------
    def on_command(self, data: bytes) -> None:
        try:
            msg = wire.decode_joint_state(data)
        except wire.WireError as exc:
            self.invalid_messages += 1
            self.get_logger().error(f"not a valid message: /effort_command: {exc}",
                                    throttle_duration_sec=1.0)
            return
        _, _, effort = msg.arrays()  # by joint name
        if self._stall is not None and self._stall_t0 is None:
            self._stall_t0 = time.monotonic()
        self.link.send_command(effort if effort.shape == (NV,) else _REFUSED, msg.stamp_ns)

    def _test_stall(self, rec: np.void) -> None:
        assert self._stall is not None
        after, seconds = self._stall
        now = time.monotonic()
        if self._stall_t0 is None:  # no command yet: the graph is not up
            return
        if self._stall_window is None and now - self._stall_t0 >= after:
            _sleep_holding_the_gil(seconds)
            end = time.monotonic()
            self._stall_window = (now, end, int(rec["seq"]), float(rec["t"]))
            self.log.warning(f"test stall: the ROS thread held the GIL for "
                             f"{(end - now) * 1e3:.1f} ms (monotonic {now:.6f} to {end:.6f})")
        elif self._stall_window is not None and not self._stall_reported \
                and float(rec["t"]) >= self._stall_window[1]:
            self._stall_reported = True
            _, _, seq0, t0 = self._stall_window
            self.log.warning(f"test stall: the cyclic process ran {int(rec['seq']) - seq0} "
                             f"cycles in the {float(rec['t']) - t0:.6f} s from the stall's "
                             "start to its first state after it")

    # -- exit ------------------------------------------------------------------------------
    def _stop_child(self) -> int | None:
        code = self.link.stop(self.stop_timeout)
        if code is None and self.link.proc is not None:
            self.exit_code = 1
            self.log.error(f"the cyclic process (pid {self.link.pid}) did not exit within "
                           f"{self.stop_timeout:g} s; it ends torque control by itself once "
                           "this node is gone")
        return code

    def on_shutdown(self) -> None:
        code = self._stop_child()
        if code is not None and code != EXIT_OK:
            self.exit_code = 1
        s = self.link.summary
        log = self.log
        if s is not None:
            log.info(f"cyclic process (pid {self.link.pid}, {describe_exit(code)}): "
                     f"{summary_text(s)}")
            log.info("cyclic process summary (json): " + json.dumps(s))
            if s.get("fault"):
                log.warning(f"fault: {s['fault']}")
        elif code is not None:
            log.error(f"the cyclic process ({describe_exit(code)}) sent no summary")
        log.info(f"ROS side: {self.link.states_read} state records read, "
                 f"{self.states_published} published ({self.states_superseded} superseded "
                 f"while this side was busy), {self.link.commands_sent} commands forwarded, "
                 f"{self.link.commands_dropped} dropped (commands pipe full), "
                 f"{self.invalid_messages} unreadable /effort_command messages, "
                 f"{self.diagnostics_published} /diagnostics published")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--emulated", action="store_true")
    ours, _ = parser.parse_known_args(rclpy.utilities.remove_ros_args(argv)[1:])
    def make() -> list[Any]:
        bridge = KortexBridgeNode(emulated=ours.emulated)
        return [bridge, *(bridge.faces or ())]

    try:
        return spin(make, argv)
    except (KortexError, CyclicProcessError) as exc:  # no kortex_api, no connection, refused
        print(f"{NODE}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
