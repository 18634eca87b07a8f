"""The wire records between the cyclic child and its parent: their layouts, kinds, sizes and
the child's exit codes, and the few helpers that fill or read them.

Separate because both sides speak it (`child` writes states and events, `parent` writes
commands) and neither should import the other to do so; it needs only numpy and `NV`.

The pipes (one direction each; the parent creates them and hands the child its ends):

- config: the child's stdin, the node's parameters as one JSON document, then EOF;
- commands, parent -> child: `COMMAND` records (kind, seq, the command's stamp, torque (7,)
  N m); kind `CMD_STOP` asks for a clean stop;
- states, child -> parent: `STATE` records (cycle number, stamps, status, q, q̇, measured and
  commanded torque, the cycle's period and step time, drops so far);
- events, child -> parent: framed (`EVENT_HEADER` kind and length, then the payload): log
  lines, "started", a start error, and at the end the summary (UTF-8 text, JSON); and at
  `diagnostics_rate` (1-10 Hz) a `DIAG` record (binary: the bridge's state and counters,
  the cycle period's median/p99/max over the window since the previous one, and each
  actuator's temperatures, current, voltage, torques, fault/warning banks, status flags and
  jitter_comm from the latest feedback), one more as the loop ends (with the reason torque
  control ended): what the node publishes on /diagnostics.

Every record is at most PIPE_BUF (4096 bytes on Linux), so each write is atomic: records never
interleave or tear, and a non-blocking write into a full pipe writes nothing (EAGAIN).
"""

from __future__ import annotations

import math
import select
import struct
from typing import Any

import numpy as np

from ...core.gen3 import NV
from ...interfaces.diagnostics import DIAGNOSTICS_SIZE

CMD_TORQUE = 1
CMD_STOP = 2
COMMAND = np.dtype([
    ("kind", "<u4"),
    ("seq", "<u4"),
    ("stamp_ns", "<i8"),  # the command's stamp (the joint state it answers)
    ("tau", "<f8", (NV,)),  # N m; NaN = a command the node could not read (refused, counted)
])
STATUS_CODES = {"command": 0, "hold": 1, "stopped": 2, "waiting": 3}
STATUS_NAMES = {v: k for k, v in STATUS_CODES.items()}
STATE = np.dtype([
    ("seq", "<u4"),  # cycle number; 0 is the start sequence's feedback
    ("status", "u1"),  # STATUS_CODES
    ("fresh", "u1"),  # 0: this cycle's reply was lost (the state is the previous one)
    ("fault", "u1"),  # 1: a fault is latched (its text came as a log event)
    ("_pad", "u1"),
    ("dropped", "<u4"),  # state records dropped so far (the pipe was full)
    ("_pad2", "<u4"),
    ("stamp_ns", "<i8"),  # CLOCK_REALTIME (the ROS clock) when the feedback came in
    ("t", "<f8"),  # s, CLOCK_MONOTONIC at the cycle's start (the bridge's clock)
    ("cmd_stamp_ns", "<i8"),  # stamp of the newest command received (0: none yet)
    ("period", "<f8"),  # s since the previous cycle's start
    ("step_time", "<f8"),  # s that bridge.step took (the Refresh included)
    ("q", "<f8", (NV,)),  # rad
    ("qd", "<f8", (NV,)),  # rad/s
    ("tau_measured", "<f8", (NV,)),  # N m
    ("tau_command", "<f8", (NV,)),  # N m, what was sent this cycle
    # The single loop's answer to this state (`control.cycle_controller`; `tick` 0: none,
    # the separate nodes answer it): what the task_qp and inner_loop faces publish.
    ("tick", "u1"),  # 1: the controller answered this state
    ("phase", "u1"),  # the reference's phase, `control.reference.PHASES` index
    ("_pad3", "u1", (6,)),
    ("tick_time", "<f8"),  # s the controller took
    ("qdd_c", "<f8", (NV,)),  # rad/s², the task QP's (NaN: it failed)
    ("tau", "<f8", (NV,)),  # N m, the inner loop's command (sent with the next cycle)
    ("u_r", "<f8", (NV,)),  # N m, the momentum residual
    ("reference", "<f8", (3,)),  # m, the reference's tool position
    ("position", "<f8", (3,)),  # m, the tool position at this state
    ("rotation", "<f8", (3, 3)),  # the tool's orientation (its quaternion: the parent's)
    ("wrench", "<f8", (6,)),  # the external wrench from u_r (N, N m; NaN: not this cycle)
    ("diagnostics", "<f8", (DIAGNOSTICS_SIZE,)),  # /inner_loop/diagnostics' data
])
BRIDGE_STATES = {"idle": 0, "torque": 1, "stopped": 2, "waiting": 3}  # BridgeState values
BRIDGE_STATE_NAMES = {v: k for k, v in BRIDGE_STATES.items()}
DIAG_REASON_BYTES = 1024
DIAG = np.dtype([
    ("seq", "<u4"),  # the cycle it was taken after
    ("state", "u1"),  # BRIDGE_STATES
    ("watchdog_tripped", "u1"),  # 1: the safe hold is on (no command for watchdog_timeout)
    ("fault", "u1"),  # 1: a fault is latched
    ("lockstep", "u1"),  # 1: the emulated arm steps in lockstep
    ("stamp_ns", "<i8"),  # the last state's stamp
    ("window", "<f8"),  # s (wall) since the previous record
    ("window_cycles", "<u4"),  # cycles in that window
    ("window_overruns", "<u4"),
    ("period_median", "<f8"),  # s, over the window (NaN: no cycle in it)
    ("period_p99", "<f8"),
    ("period_max", "<f8"),
    ("step_max", "<f8"),  # s, the longest bridge.step in the window
    ("cycles", "<u8"),  # since start: cycles that sent a command
    ("commanded", "<u8"),  # ... the controller's torque
    ("held", "<u8"),  # ... the safe hold
    ("missed_replies", "<u4"),
    ("max_missed_in_row", "<u4"),
    ("watchdog_trips", "<u4"),
    ("overruns", "<u4"),
    ("late_cycles", "<u4"),
    ("dropped_states", "<u4"),
    ("invalid_commands", "<u4"),
    ("clipped", "<u4"),
    ("temperature_motor", "<f8", (NV,)),  # °C, per actuator (the latest feedback)
    ("temperature_core", "<f8", (NV,)),  # °C
    ("current_motor", "<f8", (NV,)),  # A
    ("voltage", "<f8", (NV,)),  # V
    ("tau_measured", "<f8", (NV,)),  # N m (sign-corrected)
    ("tau_command", "<f8", (NV,)),  # N m, sent
    ("fault_bank_a", "<u4", (NV,)),
    ("fault_bank_b", "<u4", (NV,)),
    ("warning_bank_a", "<u4", (NV,)),
    ("warning_bank_b", "<u4", (NV,)),
    ("status_flags", "<u4", (NV,)),
    ("jitter_comm", "<u4", (NV,)),  # µs
    # UTF-8: why torque control ended, or (waiting again, reenter_torque) why it was last
    # left ("": it runs, or it never ran)
    ("stop_reason", f"S{DIAG_REASON_BYTES}"),
])
EVENT_HEADER = struct.Struct("<HH")  # kind, payload length
EV_LOG = 1  # "level\tmessage"
EV_STARTED = 2  # JSON: pid, where, rate, watchdog, real-time settings
EV_ERROR = 3  # the child could not start (the text says why)
EV_SUMMARY = 4  # JSON, the last event
EV_DIAG = 5  # one DIAG record (binary)
PIPE_BUF = select.PIPE_BUF
MAX_EVENT_PAYLOAD = PIPE_BUF - EVENT_HEADER.size
assert COMMAND.itemsize <= PIPE_BUF and STATE.itemsize <= PIPE_BUF
assert DIAG.itemsize <= MAX_EVENT_PAYLOAD

EXIT_OK = 0  # stopped on request (signal, stop record) or at the end of `duration`
EXIT_FAULT = 1  # a fault, a lost link, an exception, a refused start
EXIT_CONFIG = 2  # refused parameters (the arm was not touched)
EXIT_ORPHANED = 3  # the parent went away; torque control ended after `orphan_timeout`

STATE_PIPE_SIZE = 1 << 20  # bytes: ~3.7 s of states before a stalled reader costs a drop

#: The per-actuator figures of a DIAG record taken from the raw feedback (CyclicFeedback).
DIAG_FEEDBACK_FIELDS = ("temperature_motor", "temperature_core", "current_motor", "voltage",
                        "fault_bank_a", "fault_bank_b", "warning_bank_a", "warning_bank_b",
                        "status_flags", "jitter_comm")
#: ... and the bridge's counters (BridgeStats).
DIAG_BRIDGE_COUNTERS = ("cycles", "commanded", "held", "missed_replies", "max_missed_in_row",
                        "watchdog_trips", "invalid_commands", "clipped")


def put_field(rec: np.void, name: str, value: Any) -> None:
    """One field of a record; a value that does not fit (a NaN into a bank, a field the
    arm's feedback lacks) leaves it zero (NaN for floats) instead of failing the cycle."""
    try:
        v = np.asarray(value)
        if rec[name].dtype.kind == "u" and v.dtype.kind == "f":
            v = np.where(np.isfinite(v), v, 0).astype(np.int64)
        rec[name] = v
    except (TypeError, ValueError, OverflowError):
        rec[name] = math.nan if rec[name].dtype.kind == "f" else 0


def text_field(text: str | None, size: int) -> bytes:
    """UTF-8 of `text` cut to `size` bytes on a character boundary."""
    data = (text or "").encode()
    if len(data) <= size:
        return data
    return data[:size].decode(errors="ignore").encode()


def diag_reason(rec: np.void) -> str:
    """A DIAG record's stop reason as text."""
    return bytes(rec["stop_reason"]).rstrip(b"\0").decode(errors="replace")


def decode_diag(payload: bytes) -> np.void | None:
    """A DIAG event's payload as a record (a copy), or None if it is not one."""
    if len(payload) != DIAG.itemsize:
        return None
    return np.frombuffer(payload, DIAG, 1).copy()[0]
