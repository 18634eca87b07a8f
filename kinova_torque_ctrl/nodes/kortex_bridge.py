"""kortex_bridge: the real Gen3 (Kortex low-level torque servoing) on the graph.

Same topics as `sim_bridge` (publishes /joint_states every cycle: rad, rad/s, effort = the
torque sent or the measured one, N m, stamped when the feedback came in; takes
/effort_command; best-effort depth-1). The 1 kHz exchange with the arm does not run here: a
ROS-free child process (`hardware.cyclic_process`) owns the arm client and the
`KortexBridge` (safe start, cycle, watchdog, limits, safe hold, shutdown back to position
mode), so that nothing this process does, a stalled DDS write (rclpy's publish keeps the GIL),
a parameter service, a garbage collection, can delay the arm's exchange. This node only moves
records between the child's pipes and DDS:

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

    kortex_bridge --ros-args --params-file config/gen3_kortex.yaml -p ip:=192.168.1.10
    kortex_bridge --emulated        # or -p emulated:=true: the MuJoCo-emulated arm, no robot

Without Kinova's kortex_api wheel (and not emulated) it says how to install it and exits 1.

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
import json
import os
import sys
import time

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import JointState

from ..core.config import Fields, ParamSpec, param_specs, read_fields
from ..core.gen3 import NV
from ..core.process_status import describe_exit
from ..hardware.bridge_core import BridgeConfig
from ..hardware.cyclic_process import (
    EXIT_OK,
    CyclicConfig,
    CyclicProcess,
    CyclicProcessError,
    KortexNodeParams,
    summary_text,
)
from ..hardware.kortex_client import ConnectionConfig, KortexError
from ..interfaces import messages as m
from ..interfaces import wire
from ..sim.plant_config import plant_param_specs
from .common import (
    STREAM_QOS,
    GraphNode,
    common_specs,
    declare_params,
    defaults_of,
    spin,
)
from .graph_guard import GraphGuard

NODE = "kortex_bridge"
SOURCE = "kortex_bridge parameters"
STALL_ENV = "KTC_KORTEX_TEST_STALL"
_REFUSED = np.full(NV, np.nan)  # an unreadable command: the bridge refuses and counts it


def kortex_bridge_specs() -> list[ParamSpec]:
    """Every parameter of the node, each described by its config class (the defaults are
    those of config/gen3_kortex.yaml)."""
    return [*common_specs(), *param_specs(KortexNodeParams), *param_specs(ConnectionConfig),
            *param_specs(BridgeConfig), *plant_param_specs()]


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
        self.guard = GraphGuard(self, publishes=(m.JOINT_STATES,), takes=(m.EFFORT_COMMAND,))
        p = declare_params(self, kortex_bridge_specs())
        # After the context is shut down, /rosout is gone: log through a logger not bound to it.
        self.exit_log = rclpy.logging.get_logger(f"{NODE}.exit")
        if emulated:
            p["emulated"] = True
        config = CyclicConfig.from_params(p, SOURCE)  # refused here (exit 2), not in the child
        own = KortexNodeParams(**read_fields(KortexNodeParams, Fields(p, SOURCE)))
        self.effort_source = own.effort_source
        self.start_timeout = own.start_timeout
        self.stop_timeout = own.stop_timeout
        self.exit_code = 0
        self.states_published = 0
        self.states_superseded = 0
        self.invalid_messages = 0
        self._stall = _stall_spec()
        self._stall_t0: float | None = None
        self._stall_window: tuple[float, float, int, float] | None = None
        self._stall_reported = False
        self.state_enc = wire.JointStateEncoder()
        self.guard.require()  # alone in the domain, or exit 4 before the arm is touched
        self.state_pub = self.create_publisher(JointState, m.JOINT_STATES, STREAM_QOS)
        self.create_subscription(JointState, m.EFFORT_COMMAND, self.on_command, STREAM_QOS,
                                 raw=True)
        self.link = CyclicProcess(p, on_states=self._on_states, on_log=self._child_log,
                                  on_exit=self._on_child_exit)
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
        self.log.info(
            f"torque control of {info['where']} at {config.bridge.rate_hz:.0f} Hz, watchdog "
            f"{config.bridge.watchdog_timeout * 1e3:.1f} ms, in the cyclic process (pid "
            f"{self.link.pid}{', ' + ', '.join(rt) if rt else ''}), which ends torque "
            f"control {config.orphan_timeout:g} s after this node is gone"
            + (f", for {config.duration} s" if config.duration else ""))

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
        """A batch of state records (oldest first): the newest goes out as /joint_states."""
        self.states_superseded += len(records) - 1
        rec = records[-1]
        if self._stall is not None:
            self._test_stall(rec)
        effort = rec["tau_command"] if self.effort_source == "commanded" else rec["tau_measured"]
        data = self.state_enc.encode(int(rec["stamp_ns"]), rec["q"], rec["qd"], effort)
        try:
            self.state_pub.publish(data)
        except Exception:
            if rclpy.ok():
                raise
            return  # Ctrl-C: the context went first
        self.states_published += 1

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
                 f"{self.invalid_messages} unreadable /effort_command messages")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--emulated", action="store_true")
    ours, _ = parser.parse_known_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        return spin(lambda: KortexBridgeNode(emulated=ours.emulated), argv)
    except (KortexError, CyclicProcessError) as exc:  # no kortex_api, no connection, refused
        print(f"{NODE}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
