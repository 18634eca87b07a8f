"""The cyclic child: the process that runs the 1 kHz exchange with the arm, imports no rclpy
and shares no GIL with the node (`python -m kinova_torque_ctrl.hardware.cyclic.child`,
`child_main`).

Separate because it is the one module that runs in that process: the parent (`parent`) only
spawns it and speaks the records (`records`) with it.

The child owns the arm client (`KortexApiArm`, or `EmulatedKortexArm` on the MuJoCo plant)
and the `KortexBridge`: the safe start sequence, the cycle with its watchdog and limits, the
safe hold, and `shutdown()` (POSITION mode, single-level servoing) on every exit path. Each
cycle (`CyclicLoop`) reads every command record waiting and keeps the newest, hands it to
the pacer both bridges share (`control.bridge_pacer.BridgePacer`, over the bridge as its
plant, `BridgePlant`), which runs `bridge.step`; the loop writes one state record, then, in
the slack before the next deadline, lets the deferred garbage collector run. It never
blocks on the node: every pipe end it holds is non-blocking, a state record that does not
fit (the node is not reading) is dropped and counted.

Lifecycle (child exit codes `EXIT_*`): "started" once the bridge waits in position mode
(`KortexBridge.start`: single-level servoing, one checked feedback); the cycle then reads the
arm's feedback and publishes states until the first valid command enters torque control (the
safe sequence), and leaves it after `watchdog_exit_timeout` without commands (with
`reenter_torque` it waits again, else it ends, exit 1). A child that never gets a command
waits in position mode until a stop. SIGINT/SIGTERM/SIGHUP or a stop record -> shutdown,
summary, exit 0 (also at the end of `duration`); a fault, a lost link or an exception ->
torque control ends the same way, exit 1; a refused config -> exit 2 before touching the arm.
The parent gone (EOF on the commands pipe, or the parent pid changed): the watchdog holds the
arm (no commands come), and after `orphan_timeout` s the child ends torque control, reports on
stderr (the events pipe is gone) and exits 3.

Lockstep (the emulated arm with the graph's `stepping: lockstep`): the plant steps only when
the command answering the last state has come (its stamp is that state's), paced as the sim
bridge is, by the same `BridgePacer`, so that a run is the same however slow the machine:
stamps are the emulation's time (the plant's, from 0), the bridge's watchdog runs on it;
before the first command nothing steps (the state is re-sent); a late answer makes it
re-send the state at growing intervals; after `dead_graph_timeout` s of wall time without
an answer the graph counts as gone and the plant steps on unanswered (the bridge's watchdog
trips after `watchdog_timeout` of emulation time: the safe hold), until an answer comes
again; a stopped child (SIGSTOP) does not blame the graph; an invalid answer is none (the
state waits, as the sim's does). `duration` is then emulation time. The real arm always
runs in real time: one exchange a cycle on the latest command, whatever state it answers.

Real time: the child applies `realtime.apply_scheduling` with the node's `cpu_affinity` and
SCHED_FIFO one level above the node's `rt_priority` (the cycle must preempt the ROS side, not
queue behind it at equal priority), and with `defer_gc` freezes its start-up objects and
collects only after a cycle's exchange, when at least half a period is left.

Why one module of this length (~700 lines): everything here runs in the child process and on
its one cycle (the loop's state, its pipes, its DIAG records, its summary share one object,
`CyclicLoop`, and one deadline); the parts with a life of their own (the records, the
config, the stats, the pacer, the bridge's policy) are already modules of their own.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import sys
import time
import traceback
from typing import Any

import numpy as np

from ...control.bridge_pacer import BridgePacer, PacerStats
from ...control.pacing import PaceAction
from ...control.reference import PHASES
from ...interfaces.diagnostics import diagnostics_data
from ...model.tool_wrench import external_wrench
from ..kortex_client import KortexError
from .config import SOURCE, CyclicConfig
from .records import (
    BRIDGE_STATES,
    CMD_STOP,
    CMD_TORQUE,
    COMMAND,
    DIAG,
    DIAG_BRIDGE_COUNTERS,
    DIAG_FEEDBACK_FIELDS,
    DIAG_REASON_BYTES,
    EV_DIAG,
    EV_ERROR,
    EV_LOG,
    EV_STARTED,
    EV_SUMMARY,
    EVENT_HEADER,
    EXIT_CONFIG,
    EXIT_FAULT,
    EXIT_OK,
    EXIT_ORPHANED,
    MAX_EVENT_PAYLOAD,
    STATE,
    STATUS_CODES,
    put_field,
    text_field,
)
from .stats import CycleStats, summary_json, summary_text


class StopFlag:
    """Set by a signal handler or a stop record; the loop checks it every cycle."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def set(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def install(self) -> None:
        def handler(signum: int, frame: Any) -> None:
            self.set(f"signal {signal.Signals(signum).name}")

        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, handler)


class ConfigLines:
    """The child's stdin: the parameters as one JSON line first (then EOF, or with the
    single loop one JSON line per run-time set of the inner loop's parameters: `poll`)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = b""
        self.eof = False

    def first(self) -> str:
        """The first line (blocking: the parent writes it at once)."""
        while b"\n" not in self.buf and not self.eof:
            data = os.read(self.fd, 1 << 16)
            self.eof = not data
            self.buf += data
        line, _, self.buf = self.buf.partition(b"\n")
        os.set_blocking(self.fd, False)
        return line.decode()

    def poll(self) -> list[str]:
        """The complete lines come since (never blocking)."""
        if self.eof:
            return []
        try:
            data = os.read(self.fd, 1 << 16)
        except BlockingIOError:
            return []
        except OSError:
            data = b""
        if not data:
            self.eof = True
        self.buf += data
        *lines, self.buf = self.buf.split(b"\n")
        return [x.decode(errors="replace") for x in lines if x.strip()]


class EventWriter:
    """Framed events to the parent, never blocking inside the loop; the log falls back to
    stderr once the parent is gone (or an event cannot be delivered)."""

    def __init__(self, fd: int | None) -> None:
        self.fd = fd
        self.dropped = 0
        self.broken = fd is None

    def send(self, kind: int, text: str, wait: float = 0.0) -> bool:
        """Write one event; with `wait` > 0, wait that long for room (outside the loop)."""
        return self.send_bytes(kind, text.encode(), wait)

    def send_bytes(self, kind: int, payload: bytes, wait: float = 0.0) -> bool:
        """One event of a binary payload (cut to MAX_EVENT_PAYLOAD)."""
        if self.broken or self.fd is None:
            return False
        data = payload[:MAX_EVENT_PAYLOAD]
        frame = EVENT_HEADER.pack(kind, len(data)) + data
        deadline = time.monotonic() + wait
        while True:
            try:
                os.write(self.fd, frame)
                return True
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.dropped += 1
                    return False
                select.select([], [self.fd], [], left)
            except OSError:  # EPIPE: the parent is gone
                self.broken = True
                return False

    def log(self, level: str, msg: str) -> None:
        if not self.send(EV_LOG, f"{level}\t{msg}"):
            stderr(f"{level}: {msg}")


def stderr(msg: str) -> None:
    try:
        print(f"[kortex_cyclic {os.getpid()}] {msg}", file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def make_arm(cfg: CyclicConfig) -> tuple[Any, str]:
    """The arm client the parameters ask for, and where it is (for the log)."""
    if cfg.emulated:
        from ...sim.plant import MujocoPlant
        from ...sim.plant_config import PlantConfig
        from ..emulated_arm import EmulatedKortexArm

        plant = MujocoPlant(PlantConfig.from_dict(cfg.plant, source=SOURCE))
        return EmulatedKortexArm(plant), "the emulated arm (MuJoCo)"
    from ..kortex_api_arm import KortexApiArm

    return KortexApiArm(cfg.connection), f"the Gen3 at {cfg.connection.ip}"


def arm_report(arm: Any) -> str | None:
    """The emulated arm's own account of its modes (what the tests check); None for the
    real arm (the bridge's events say what it was told)."""
    modes = getattr(arm, "modes", None)
    servoing = getattr(arm, "servoing", None)
    if modes is None or servoing is None:
        return None
    names = sorted({m.name for m in modes})
    return (f"emulated arm after exit: {servoing.name}, actuators "
            f"{'/'.join(names)} ({','.join(m.name for m in modes)}), "
            f"{getattr(arm, 'violations', 0)} order violations, "
            f"{getattr(arm, 'frame_errors', 0)} frame errors")


class BridgePlant:
    """The `KortexBridge` as the pacer's plant (`control.bridge_pacer.PacedPlant`): a
    command is the bridge's to judge (`KortexBridge.valid`, counted there) and goes out with
    the next step, one `KortexBridge.step` (one exchange with the arm) under the bridge's
    policy: the safe sequence with the first, its watchdog and hold, the exit. In lockstep
    the clock and the stamps are the emulated plant's time, else the states are stamped
    CLOCK_REALTIME (the ROS clock)."""

    clock = "emulation time"

    def __init__(self, bridge: Any, lockstep: bool) -> None:
        self.bridge = bridge
        self.lockstep = lockstep
        self.watchdog_timeout = bridge.config.watchdog_timeout
        self.feedback: Any = None  # the last step's JointFeedback
        self._command: np.ndarray | None = None  # for the next step

    @property
    def trips(self) -> int:
        return int(self.bridge.stats.watchdog_trips)

    def time(self) -> float:
        """s: the emulated plant's time in lockstep, else the monotonic clock."""
        if self.lockstep:
            return float(self.bridge.arm.plant.data.time)
        return time.monotonic()

    def stamp(self) -> int:
        return round(self.time() * 1e9) if self.lockstep else time.time_ns()

    def accept(self, tau: np.ndarray) -> np.ndarray | None:
        return self.bridge.valid(tau)

    def command(self, tau: np.ndarray, t: float) -> None:
        self._command = tau

    def step(self, t: float) -> str:
        tau, self._command = self._command, None
        self.feedback = fb = self.bridge.step(tau, t)
        return str(fb.status)


def raw_feedback(bridge: Any) -> Any:
    """The bridge's latest raw feedback (`CyclicFeedback`), or None before the first (the
    record's feedback figures then stay empty)."""
    return bridge.last_raw


class CyclicLoop:
    """The child's cycle over a started-or-not `KortexBridge` (module docstring)."""

    def __init__(self, bridge: Any, cfg: CyclicConfig, cmd_fd: int, state_fd: int | None,
                 events: EventWriter, stop: StopFlag, parent_pid: int | None,
                 controller: Any = None, config_lines: ConfigLines | None = None) -> None:
        """`controller`: the single loop's (`control.cycle_controller.CycleController`),
        which answers each state; its run-time sets come on `config_lines`."""
        self.bridge = bridge
        self.controller = controller
        self.config_lines = config_lines
        self.pending: tuple[int, np.ndarray] | None = None  # the controller's last answer
        self.reconfigured = 0
        self.cfg = cfg
        self.cmd_fd = cmd_fd
        self.state_fd = state_fd
        self.events = events
        self.stop = stop
        self.parent_pid = parent_pid
        period = cfg.bridge.period
        self.stats = CycleStats(period)
        self.overruns = 0
        self.dropped_states = 0
        self.state_pipe_broken = state_fd is None
        self.orphaned_at: float | None = None
        self.cmd_eof = False
        self.stop_reason: str | None = None
        self.last_cmd_stamp = 0
        self._cmd_tail = b""
        self._rec = np.zeros(1, STATE)
        self._rec_bytes = self._rec.view(np.uint8).data
        self.gc: Any = None
        self.gc_deferred = False
        self.t_first = self.t_last = math.nan  # s, monotonic: the first and last cycle
        self.seq = 0  # the last state record's cycle number
        self.last_stamp_ns = 0  # ... and stamp
        self.last_fb: Any = None  # ... and JointFeedback
        self.diag_period = 1.0 / cfg.diagnostics_rate
        self._diag = np.zeros(1, DIAG)
        self._diag_n = 0  # CycleStats.n at the previous DIAG record
        self._diag_overruns = 0
        self._diag_t = math.nan  # s, monotonic: the previous DIAG record
        self._next_diag = -math.inf
        self.diags_sent = 0
        self.plant = BridgePlant(bridge, cfg.lockstep)
        self.pacer: BridgePacer | None = None  # once the bridge has started
        self.t_emulation = math.nan  # s, lockstep: the plant's time at the end

    def _stopped(self, now: float) -> int | None:
        """A stop asked for (EXIT_OK) or the node gone for `orphan_timeout` (EXIT_ORPHANED):
        torque control ended and the exit code; None: the cycle runs on."""
        if self.stop.reason is not None:
            self.stop_reason = self.stop.reason
            self.bridge.shutdown(self.stop.reason)
            return EXIT_OK
        if self.orphaned_at is not None and now - self.orphaned_at >= self.cfg.orphan_timeout:
            held = "safe hold" if self.bridge.in_torque else "position mode, waiting"
            self.stop_reason = (f"the node is gone: torque control ended after "
                                f"{now - self.orphaned_at:.3f} s of {held}")
            self.bridge.shutdown(self.stop_reason)
            return EXIT_ORPHANED
        return None

    # -- the pipes -------------------------------------------------------------------------

    def _orphan(self, now: float, why: str) -> None:
        if self.orphaned_at is None:
            self.orphaned_at = now
            self.events.log("error", f"the node is gone ({why}): no more commands; the "
                            f"watchdog (or, waiting, the arm's position mode) holds the arm, "
                            f"the bridge stops in {self.cfg.orphan_timeout:g} s")

    def read_commands(self, now: float) -> np.ndarray | None:
        """Every command record waiting; the newest torque, or None if none came."""
        if self.parent_pid is not None and self.orphaned_at is None \
                and os.getppid() != self.parent_pid:
            self._orphan(now, f"parent pid {self.parent_pid} replaced by {os.getppid()}")
        if self.cmd_eof:
            return None
        chunks = []
        while True:
            try:
                data = os.read(self.cmd_fd, 1 << 16)
            except BlockingIOError:
                break
            except OSError as exc:
                self.cmd_eof = True
                self._orphan(now, f"commands pipe: {exc}")
                break
            if not data:
                self.cmd_eof = True
                self._orphan(now, "commands pipe closed")
                break
            chunks.append(data)
            if len(data) < 1 << 16:
                break
        if not chunks:
            return None
        buf = self._cmd_tail + b"".join(chunks)
        size = COMMAND.itemsize
        n = len(buf) // size
        self._cmd_tail = buf[n * size:]
        if n == 0:
            return None
        recs = np.frombuffer(buf, COMMAND, n)
        kinds = recs["kind"]
        if np.any(kinds == CMD_STOP):
            self.stats.stop_records += 1
            self.stop.set("stop requested by the node")
        idx = np.flatnonzero(kinds == CMD_TORQUE)
        if idx.size == 0:
            return None
        st = self.stats
        st.commands += int(idx.size)
        st.superseded += int(idx.size) - 1
        last = recs[idx[-1]]
        stamp = int(last["stamp_ns"])
        if stamp != self.last_cmd_stamp:
            age = (time.time_ns() - stamp) * 1e-9
            if 0.0 <= age < 1.0:  # a stamp on our clock (not sim time, not zero)
                st.add_age(age)
        self.last_cmd_stamp = stamp
        return np.array(last["tau"], dtype=float)

    def write_state(self, fb: Any, seq: int, stamp_ns: int, period: float,
                    step_time: float) -> None:
        self.seq, self.last_stamp_ns, self.last_fb = seq, stamp_ns, fb
        if self.state_pipe_broken or self.state_fd is None:
            return
        r = self._rec[0]
        r["seq"] = seq
        r["status"] = STATUS_CODES.get(fb.status, 2)
        r["fresh"] = fb.fresh
        r["fault"] = fb.fault is not None
        r["dropped"] = self.dropped_states
        r["stamp_ns"] = stamp_ns
        r["t"] = fb.t
        r["cmd_stamp_ns"] = self.last_cmd_stamp
        r["period"] = period
        r["step_time"] = step_time
        r["q"] = fb.q
        r["qd"] = fb.qd
        r["tau_measured"] = fb.tau_measured
        r["tau_command"] = fb.tau_command
        try:
            os.write(self.state_fd, self._rec_bytes)
        except BlockingIOError:  # the node is not reading: drop, never wait
            self.dropped_states += 1
        except OSError:
            self.state_pipe_broken = True

    # -- diagnostics -----------------------------------------------------------------------
    def diag_record(self, now: float) -> np.void:
        """The DIAG record of now (`records.DIAG`); starts the next window."""
        b, r = self.bridge, self._diag[0]
        state = getattr(getattr(b, "state", None), "value", "stopped")
        r["seq"] = self.seq
        r["state"] = BRIDGE_STATES.get(state, BRIDGE_STATES["stopped"])
        r["watchdog_tripped"] = bool(getattr(getattr(b, "watchdog", None), "tripped", False))
        r["fault"] = getattr(b, "fault", None) is not None
        r["lockstep"] = self.cfg.lockstep
        r["stamp_ns"] = self.last_stamp_ns
        r["window"] = now - self._diag_t if math.isfinite(self._diag_t) else 0.0
        n, med, p99, mx, smax = self.stats.window(self._diag_n)
        r["window_cycles"] = n
        r["window_overruns"] = self.overruns - self._diag_overruns
        r["period_median"], r["period_p99"], r["period_max"], r["step_max"] = med, p99, mx, smax
        st = getattr(b, "stats", None)
        for name in DIAG_BRIDGE_COUNTERS:
            put_field(r, name, getattr(st, name, 0))
        r["overruns"] = self.overruns
        r["late_cycles"] = self.stats.late_count
        r["dropped_states"] = self.dropped_states
        raw = raw_feedback(b)
        for name in DIAG_FEEDBACK_FIELDS:
            value = getattr(raw, name, None)
            if value is None:
                r[name] = math.nan if r[name].dtype.kind == "f" else 0
            else:
                put_field(r, name, value)
        fb = self.last_fb
        r["tau_measured"] = getattr(fb, "tau_measured", math.nan)
        r["tau_command"] = getattr(fb, "tau_command", math.nan)
        reason = None
        if state != "torque":
            reason = (getattr(b, "stop_reason", None) or self.stop_reason
                      or getattr(b, "left_reason", None))
            fault = getattr(b, "fault", None)
            if fault and fault != reason:
                reason = f"{reason}; fault: {fault}" if reason else fault
        r["stop_reason"] = text_field(reason, DIAG_REASON_BYTES)
        self._diag_n = self.stats.n
        self._diag_overruns = self.overruns
        self._diag_t = now
        return r

    def send_diagnostics(self, now: float, wait: float = 0.0) -> bool:
        """One DIAG record to the parent (never blocking inside the loop: dropped, counted
        with the events, when the pipe is full)."""
        self._next_diag = now + self.diag_period
        ok = self.events.send_bytes(EV_DIAG, self.diag_record(now).tobytes(), wait)
        self.diags_sent += ok
        return ok

    def _maybe_diagnostics(self, now: float) -> None:
        if now >= self._next_diag:
            self.send_diagnostics(now)

    # -- the run ---------------------------------------------------------------------------
    def run(self, where: str) -> int:
        """Start the bridge (position mode: it enters torque control when commands come),
        cycle until a stop, a fault or the orphan timeout, shut down; returns the exit code.
        The bridge is shut down and the arm closed on every path."""
        from ...system.realtime import DeferredGC

        b, log = self.bridge, self.events.log
        self.gc = DeferredGC()
        code = EXIT_FAULT
        try:
            code = self._start_and_cycle(where)
        except KortexError as exc:  # the arm's own refusal (an expired session, the e-stop,
            # a dead link): a reason to report, not a bug to trace
            b.shutdown(f"cyclic process: {exc}")
            self.stop_reason = f"arm error: {exc}"
            log("error", f"cyclic process: {exc}")
            self.events.send(EV_ERROR, str(exc), wait=1.0)
            code = EXIT_FAULT
        except Exception as exc:
            b.shutdown(f"cyclic process: {exc!r}")  # idempotent: step() may have done it
            self.stop_reason = f"exception: {exc!r}"
            log("error", f"cyclic process: {exc!r}")
            stderr(traceback.format_exc())
            code = EXIT_FAULT
        finally:
            self.gc.stop()
            try:
                b.close()  # shutdown (if not done yet) and the arm's sessions closed
            except Exception as exc:
                log("error", f"closing the arm: {exc!r}")
                code = code or EXIT_FAULT
            report = arm_report(b.arm)
            if report is not None:
                log("info", report)
        return code

    def _start_and_cycle(self, where: str) -> int:
        from ...system.realtime import apply_scheduling

        b, cfg, log = self.bridge, self.cfg, self.events.log
        applied = apply_scheduling(cfg.child_realtime(), warn=lambda m: log("warning", m))
        if self.stop.reason is not None:  # stopped before it started: leave the arm be
            self.stop_reason = self.stop.reason
            return EXIT_OK
        if cfg.realtime.defer_gc:  # before torque control: the first collection takes ms
            self.gc.start()
            self.gc_deferred = True
        try:
            fb = b.start(time.monotonic())
        except KortexError as exc:  # the bridge put the arm back in position mode
            self.stop_reason = f"start failed: {exc}"
            self.events.send(EV_ERROR, str(exc), wait=1.0)
            return EXIT_FAULT
        self.events.send(EV_STARTED, json.dumps({
            "pid": os.getpid(), "where": where, "rate_hz": cfg.bridge.rate_hz,
            "watchdog_timeout": cfg.bridge.watchdog_timeout, "realtime": applied,
            "orphan_timeout": cfg.orphan_timeout, "duration": cfg.duration}), wait=1.0)
        self.plant.feedback = fb
        # The one pacer of both bridges: an arm's exchange is one a cycle (no catch-up), and
        # it takes the latest command whatever state it answers, as it always has.
        self.pacer = pacer = BridgePacer(
            self.plant, cfg.bridge.period, cfg.lockstep,
            dead_graph_timeout=cfg.dead_graph_timeout, log=log, catch_up=False,
            refuse_stale=False)
        self._control(pacer)
        self.write_state(fb, 0, pacer.stamp, 0.0, 0.0)
        self._diag_t = time.monotonic()
        self._next_diag = self._diag_t + self.diag_period
        return self._cycle_lockstep(pacer) if cfg.lockstep else self._cycle(pacer)

    def _intake(self, pacer: BridgePacer, now: float) -> tuple[int | None, bool]:
        """A cycle's start, in both loops: the command records read, a stop or the node's
        loss seen (the exit code, torque control ended), the newest torque handed to the
        pacer; whether the plant stepped on it (lockstep: the answer to the last state)."""
        tau = self.read_commands(now)
        code = self._stopped(now)
        if code is not None:
            return code, False
        stamp = self.last_cmd_stamp
        if self.controller is not None:  # the single loop: its own answer, not the node's
            self._reconfigure()
            if self.pending is None or self.orphaned_at is not None:
                # The node gone, no one can switch or stop the loop: its commands stop, so
                # the watchdog holds the arm as it does for the separate nodes' silence.
                return None, False
            (stamp, tau), self.pending = self.pending, None
            self.last_cmd_stamp = stamp
        if tau is None:
            return None, False
        return None, pacer.on_command(stamp, tau, now)

    def _reconfigure(self) -> None:
        """The inner loop's parameters set on its node (one JSON line each)."""
        assert self.config_lines is not None and self.controller is not None
        for line in self.config_lines.poll():
            try:
                active = self.controller.reconfigure(json.loads(line)["inner_loop"])
            except (ValueError, KeyError, TypeError) as exc:  # the node checked it first
                self.events.log("error", f"inner loop parameters refused: {exc}")
                continue
            self.reconfigured += 1
            self.events.log("info", f"inner loop parameters set at t = "
                            f"{self.last_stamp_ns * 1e-9:.3f} s ({active} from the next "
                            "cycle)")

    def _control(self, pacer: BridgePacer) -> None:
        """The single loop, after a cycle's exchange: the controller's answer to the state it
        read, sent with the next (`_intake`), and the state record's `tick` fields."""
        if self.controller is None:
            return
        fb = self.plant.feedback
        t0 = time.perf_counter()
        tau_applied = fb.tau_command if self.cfg.effort_source == "commanded" \
            else fb.tau_measured
        out = self.controller.cycle(pacer.stamp, fb.q, fb.qd, tau_applied)
        self.pending = (pacer.stamp, out.loop.tau)
        r = self._rec[0]
        task, loop = out.task, out.loop
        r["tick"] = 1
        r["phase"] = PHASES.index(task.reference.phase)
        r["qdd_c"] = task.qdd_c
        r["tau"] = loop.tau
        r["u_r"] = loop.u_r
        r["reference"] = task.reference.position
        r["position"] = task.position
        r["rotation"] = task.dyn.rotation
        r["wrench"] = self._wrench(task, loop)
        r["diagnostics"] = diagnostics_data(loop, pacer.stamp, bool(task.qp.ok))
        r["tick_time"] = time.perf_counter() - t0

    def _wrench(self, task: Any, loop: Any) -> Any:
        """F̂ from u_r every `wrench_decimation`-th cycle, as the inner loop's node gives it
        (NaN between, and when it is off)."""
        every = self.controller.loop.config.wrench_decimation
        if not every or (self.controller.loop.ticks % every):
            return math.nan
        return external_wrench(task.dyn.J, loop.u_r)

    def _wait_for_command(self, timeout: float) -> None:
        if self.cmd_eof:
            time.sleep(timeout)
            return
        try:
            select.select([self.cmd_fd], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)

    def _resend(self) -> None:
        self.write_state(self.last_fb, self.seq, self.last_stamp_ns, 0.0, 0.0)

    def _stepped(self, pacer: BridgePacer, seq: int, now: float, prev: float) -> float:
        """After the step of cycle `seq`, begun at `now` (the previous at `prev`): its
        figures, its state record, the pacer told; the time it ended."""
        end = time.monotonic()
        step_time = end - now
        if seq > 1:  # the first cycle has no period
            self.stats.add(now - prev, step_time, now)
        self.write_state(self.plant.feedback, seq, pacer.stamp, now - prev, step_time)
        pacer.published(end)
        self.t_last = now
        return end

    def _ended(self, elapsed: float, duration: float, note: str) -> int | None:
        """After a step: EXIT_FAULT when the bridge has ended by itself, EXIT_OK (after its
        shutdown) once `elapsed` s reach `duration`; None: the cycle runs on."""
        b, cfg = self.bridge, self.cfg
        # A fault bank, a lost link, commands stopped (without reenter_torque), a
        # refused entry: the bridge already shut down. Waiting, it runs on.
        if not b.active:
            self.stop_reason = b.fault or b.stop_reason or "torque control ended"
            return EXIT_FAULT
        if cfg.duration and elapsed >= duration:
            self.stop_reason = f"duration {cfg.duration:g} s reached"
            self.events.log("info", self.stop_reason + note)
            b.shutdown(self.stop_reason)
            return EXIT_OK
        return None

    def _cycle_lockstep(self, pacer: BridgePacer) -> int:
        """The emulated arm in lockstep (module docstring): the pacer steps on the command
        answering the last state, else says what `LockstepPacing` says (wait, re-send the
        state, or, once the graph counts as gone, step unanswered on the bridge's watchdog,
        on emulation time)."""
        cfg = self.cfg
        dt = cfg.bridge.period
        gc = self.gc
        prev = self.t_first = self.t_last = time.monotonic()
        t0 = self.plant.time()
        pacer.published(prev)  # the start sequence's state
        seq = 0
        try:
            while True:
                now = time.monotonic()
                code, answered = self._intake(pacer, now)
                if code is not None:
                    return code
                if not answered:
                    action = pacer.poll(now)
                    if action is PaceAction.RESEND:
                        self._resend()
                        pacer.published(now)
                    if action is not PaceAction.STEP:
                        self._maybe_diagnostics(now)
                        self._wait_for_command(0.001)
                        continue
                seq += 1
                self._control(pacer)
                end = self._stepped(pacer, seq, now, prev)
                prev = now
                code = self._ended(self.plant.time() - t0, cfg.duration - 0.5 * dt,
                                   " (emulation time, lockstep)")
                if code is not None:
                    return code
                self._maybe_diagnostics(end)
                gc.collect()
        finally:
            self.t_emulation = self.plant.time()

    def _cycle(self, pacer: BridgePacer) -> int:
        """Real time: each cycle the pacer's tick, one exchange on the latest command."""
        from ...system.realtime import Deadlines

        cfg = self.cfg
        period = cfg.bridge.period
        gc = self.gc
        t0 = prev = self.t_first = self.t_last = time.monotonic()
        deadlines = Deadlines(period, t0)
        seq = 0
        while True:
            now = time.monotonic()
            code, _ = self._intake(pacer, now)
            if code is not None:
                return code
            pacer.tick(now)
            seq += 1
            self._control(pacer)
            self._stepped(pacer, seq, now, prev)
            prev = now
            self._maybe_diagnostics(now)
            code = self._ended(now - t0, cfg.duration, "")
            if code is not None:
                return code
            # Absolute deadlines (realtime.Deadlines): the mean rate stays at rate_hz.
            if deadlines.advance() > 0.5 * period:
                gc.collect()  # the slack after the exchange, never before it
            if not deadlines.sleep():
                self.overruns += 1

    def summary(self, code: int) -> dict[str, Any]:
        b = self.bridge
        st = b.stats
        d: dict[str, Any] = {
            "pid": os.getpid(), "exit_code": code, "stop_reason": self.stop_reason,
            "fault": b.fault, "bridge": st.summary(), "cycles": st.cycles,
            "commanded": st.commanded, "held": st.held,
            "waiting_cycles": st.waiting_cycles, "torque_entries": st.torque_entries,
            "invalid_commands": st.invalid_commands, "clipped": st.clipped,
            "watchdog_trips": st.watchdog_trips, "missed_replies": st.missed_replies,
            "max_missed_in_row": st.max_missed_in_row, "overruns": self.overruns,
            "dropped_states": self.dropped_states, "dropped_events": self.events.dropped,
            "orphaned": self.orphaned_at is not None,
            "t_first": self.t_first, "t_last": self.t_last,
            "run_time": self.t_last - self.t_first,
            **self.stats.to_dict(),
        }
        d["diagnostics_sent"] = self.diags_sent
        p = self.pacer.stats if self.pacer is not None else PacerStats()
        d.update(pacer=p.summary(), missed_deadlines=p.missed_deadlines,
                 commanded_steps=p.commanded, in_cycle=p.in_cycle,
                 single_loop=self.controller is not None, reconfigured=self.reconfigured)
        if self.cfg.lockstep:
            d.update(lockstep=True, stale_commands=p.stale_commands, resent=p.resent,
                     unanswered=p.unanswered_steps, emulation_time=self.t_emulation)
        if self.gc_deferred:
            d["gc"] = self.gc.summary()
            d["gc_max_pause"] = self.gc.stats.max_pause
        report = arm_report(b.arm)
        if report is not None:
            d["arm"] = report
        return d


def child_main(argv: list[str] | None = None) -> int:
    """The child process: `python -m kinova_torque_ctrl.hardware.cyclic.child --commands FD
    --states FD --events FD --parent PID`, the parameters as JSON on stdin."""
    stop = StopFlag()
    stop.install()  # first: a Ctrl-C during the imports below is a clean stop, no traceback
    ap = argparse.ArgumentParser(prog="kortex_cyclic")
    ap.add_argument("--commands", type=int, required=True)
    ap.add_argument("--states", type=int, required=True)
    ap.add_argument("--events", type=int, required=True)
    ap.add_argument("--parent", type=int, default=None)
    args = ap.parse_args(argv)
    for fd in (args.commands, args.states, args.events):
        os.set_blocking(fd, False)
    events = EventWriter(args.events)
    lines = ConfigLines(sys.stdin.fileno())
    try:
        params = json.loads(lines.first())
        cfg = CyclicConfig.from_params(params)
    except ValueError as exc:  # ConfigError, PlantConfigError, bad JSON
        if not events.send(EV_ERROR, f"error: {exc}", wait=1.0):
            stderr(f"error: {exc}")
        return EXIT_CONFIG
    from ...control.safety import SafeHold
    from ...model import RobotModel
    from ..bridge_core import KortexBridge

    controller = None
    if cfg.controller is not None:
        from ...control.cycle_controller import CycleController

        try:
            controller = CycleController.from_sections(cfg.controller, cfg.bridge.period)
        except ValueError as exc:  # the nodes checked these first; the arm untouched
            if not events.send(EV_ERROR, f"error: {exc}", wait=1.0):
                stderr(f"error: {exc}")
            return EXIT_CONFIG
    try:
        hold = SafeHold(RobotModel.from_config(cfg.model), cfg.hold_damping)
        arm, where = make_arm(cfg)  # KortexUnavailableError without Kinova's wheel
    except KortexError as exc:
        if not events.send(EV_ERROR, str(exc), wait=1.0):
            stderr(str(exc))
        return EXIT_FAULT
    bridge = KortexBridge(arm, hold, cfg.bridge, log=events.log)
    loop = CyclicLoop(bridge, cfg, args.commands, args.states, events, stop, args.parent,
                      controller, lines)
    code = loop.run(where)
    loop.send_diagnostics(time.monotonic(), wait=0.5)  # the last: how torque control ended
    summary = loop.summary(code)
    if not events.send(EV_SUMMARY, summary_json(summary), wait=1.0):
        stderr(f"exit {code}: {summary_text(summary)}")  # the parent is gone: say it here
    return code


if __name__ == "__main__":
    raise SystemExit(child_main())
