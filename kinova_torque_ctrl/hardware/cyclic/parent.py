"""The parent's handle on the cyclic child: `CyclicProcess` spawns it, sends it commands and
reads its states and events; `CyclicProcessError` when it could not start.

Separate because it runs in the node's process and needs none of the child's loop: it is
ROS-free as well (so the node stays a thin wrapper) and imports only the records.

`CyclicProcess` spawns the child with `subprocess` (fork + exec: nothing of the parent's
rclpy survives into the child), sends commands (non-blocking: a stalled child never stalls
the ROS thread), and reads states and events in a thread of its own, which hands them to
callbacks.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ...core.process_status import describe_exit
from ..kortex_client import KortexError
from .records import (
    CMD_STOP,
    CMD_TORQUE,
    COMMAND,
    EV_DIAG,
    EV_ERROR,
    EV_LOG,
    EV_STARTED,
    EV_SUMMARY,
    EVENT_HEADER,
    STATE,
    STATE_PIPE_SIZE,
    decode_diag,
)

#: The child's module, run with `python -m`.
CHILD_MODULE = "kinova_torque_ctrl.hardware.cyclic.child"


class CyclicProcessError(KortexError):
    """The cyclic process could not start (its message says why)."""


StatesFn = Callable[[np.ndarray], None]  # a batch of STATE records, oldest first
DiagFn = Callable[[np.void], None]  # one DIAG record
LogFn = Callable[[str, str], None]  # (level, message)
ExitFn = Callable[[int, dict[str, Any] | None], None]  # (return code, summary or None)


class CyclicProcess:
    """Spawn the cyclic child, send it commands, read its states and events (module
    docstring). Callbacks run in the reader thread: `on_states(records)`, `on_log(level,
    msg)`, `on_exit(returncode, summary)` once, after the child's pipes closed and it was
    reaped (not called for a stop that `stop()` asked for), `on_diagnostics(record)` for
    each DIAG record (the last one is also kept: `diagnostics`)."""

    def __init__(self, params: Mapping[str, Any], on_states: StatesFn, on_log: LogFn,
                 on_exit: ExitFn | None = None, state_pipe_size: int = STATE_PIPE_SIZE,
                 python: str = sys.executable, on_diagnostics: DiagFn | None = None,
                 keep_config: bool = False) -> None:
        """`keep_config`: the child's stdin stays open after the parameters, for
        `send_config` (the single loop's run-time sets)."""
        self.params = dict(params)
        self.keep_config = keep_config
        self._config_fd: int | None = None
        self.on_states = on_states
        self.on_log = on_log
        self.on_exit = on_exit
        self.on_diagnostics = on_diagnostics
        self.diagnostics: np.void | None = None  # the latest DIAG record
        self.diagnostics_read = 0
        self.state_pipe_size = state_pipe_size
        self.python = python
        self.proc: subprocess.Popen | None = None
        self.started: dict[str, Any] | None = None
        self.error: str | None = None
        self.summary: dict[str, Any] | None = None
        self.returncode: int | None = None
        self.commands_sent = 0
        self.commands_dropped = 0  # the commands pipe was full (the child is not reading)
        self.states_read = 0
        self._seq = 0
        self._cmd = np.zeros(1, COMMAND)
        self._cmd_bytes = self._cmd.view(np.uint8).data
        self._cmd_fd: int | None = None
        self._fds: list[int] = []
        self._stopping = False
        self._started = threading.Event()
        self._exited = threading.Event()
        self._reader: threading.Thread | None = None
        self._cmd_lock = threading.Lock()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    # -- start -----------------------------------------------------------------------------
    def spawn(self) -> None:
        """Create the pipes, start the child, hand it the parameters, start the reader."""
        cmd_r, cmd_w = os.pipe()
        st_r, st_w = os.pipe()
        ev_r, ev_w = os.pipe()
        if self.state_pipe_size and hasattr(fcntl, "F_SETPIPE_SZ"):
            try:
                fcntl.fcntl(st_w, fcntl.F_SETPIPE_SZ, self.state_pipe_size)
            except OSError:
                pass  # above /proc/sys/fs/pipe-max-size: keep the default 64 KiB
        os.set_blocking(cmd_w, False)  # never block the ROS thread on a stalled child
        env = dict(os.environ)
        # The child imports this package from where the parent did, installed or not.
        root = os.path.abspath(__file__)
        for _ in range(4):  # hardware/cyclic/parent.py -> the folder holding the package
            root = os.path.dirname(root)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (root, env.get("PYTHONPATH", "")) if p)
        try:
            self.proc = subprocess.Popen(
                [self.python, "-m", CHILD_MODULE,
                 "--commands", str(cmd_r), "--states", str(st_w), "--events", str(ev_w),
                 "--parent", str(os.getpid())],
                stdin=subprocess.PIPE, pass_fds=(cmd_r, st_w, ev_w), env=env)
        finally:
            for fd in (cmd_r, st_w, ev_w):  # the child's ends: ours closed, EOF works
                os.close(fd)
        self._cmd_fd = cmd_w
        self._fds = [st_r, ev_r]
        self._reader = threading.Thread(target=self._read, name="kortex_cyclic_reader",
                                        daemon=True)
        self._reader.start()
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(json.dumps(self.params).encode() + b"\n")
            self.proc.stdin.flush()
            if self.keep_config:
                self._config_fd = self.proc.stdin.fileno()
                os.set_blocking(self._config_fd, False)
            else:
                self.proc.stdin.close()
        except OSError:
            pass  # the child is already gone: the reader reports how

    def send_config(self, doc: Mapping[str, Any]) -> bool:
        """One run-time configuration line to the child (`keep_config`), non-blocking:
        False when it could not be written (the child is gone or not reading)."""
        with self._cmd_lock:
            if self._config_fd is None:
                return False
            try:
                os.write(self._config_fd, json.dumps(doc).encode() + b"\n")
                return True
            except OSError:
                return False

    def wait_started(self, timeout: float,
                     keep_waiting: Callable[[], bool] = lambda: True) -> dict[str, Any]:
        """Until the child says it started (position mode, waiting for commands: torque
        control starts with the first); CyclicProcessError if it could not
        start, exited, or `timeout` s passed; InterruptedError if `keep_waiting()` turned
        False (a Ctrl-C of the node)."""
        deadline = time.monotonic() + timeout
        while not self._started.wait(0.05):
            if self._exited.is_set():
                break
            if not keep_waiting():
                raise InterruptedError("stopped while the cyclic process was starting")
            if time.monotonic() > deadline:
                raise CyclicProcessError(
                    f"the cyclic process did not start within {timeout:g} s")
        if self.started is None:
            self._exited.wait(2.0)
            code = self.returncode
            why = self.error or f"the cyclic process exited ({describe_exit(code)})"
            raise CyclicProcessError(why)
        return self.started

    # -- commands --------------------------------------------------------------------------
    def send_command(self, tau: np.ndarray, stamp_ns: int) -> bool:
        """One command record, non-blocking (False: the pipe was full or is closed)."""
        with self._cmd_lock:
            fd = self._cmd_fd
            if fd is None:
                return False
            c = self._cmd[0]
            self._seq = (self._seq + 1) & 0xFFFFFFFF
            c["kind"] = CMD_TORQUE
            c["seq"] = self._seq
            c["stamp_ns"] = stamp_ns
            c["tau"] = tau
            try:
                os.write(fd, self._cmd_bytes)
            except OSError:  # EAGAIN: the child is not reading; EPIPE: it is gone
                self.commands_dropped += 1
                return False
            self.commands_sent += 1
            return True

    def _send_stop(self) -> bool:
        with self._cmd_lock:
            fd = self._cmd_fd
            if fd is None:
                return False
            rec = np.zeros(1, COMMAND)
            rec["kind"] = CMD_STOP
            rec["tau"] = np.nan
            try:
                os.write(fd, rec.view(np.uint8).data)
                return True
            except OSError:
                return False

    def _close_commands(self) -> None:
        with self._cmd_lock:
            if self._cmd_fd is not None:
                os.close(self._cmd_fd)
                self._cmd_fd = None
            if self._config_fd is not None and self.proc is not None \
                    and self.proc.stdin is not None:
                self.proc.stdin.close()
                self._config_fd = None

    # -- stop ------------------------------------------------------------------------------
    def stop(self, timeout: float = 5.0) -> int | None:
        """Ask the child for a clean stop (a stop record; SIGTERM if that cannot be sent or
        after half the timeout) and wait up to `timeout` s for it to exit. Returns its exit
        code, or None if it is still running (it ends torque control by itself once our
        pipes are gone: never killed from here)."""
        self._stopping = True
        if self.proc is None:
            return None
        deadline = time.monotonic() + timeout
        if self.proc.poll() is None and not self._send_stop():
            self._terminate()
        if not self._exited.wait(max(0.0, timeout / 2)):
            self._terminate()
            self._exited.wait(max(0.0, deadline - time.monotonic()))
        self._close_commands()
        if self._reader is not None:
            self._reader.join(timeout=max(0.1, deadline - time.monotonic()))
        return self.returncode

    def _terminate(self) -> None:
        try:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
        except OSError:
            pass

    # -- the reader thread -----------------------------------------------------------------
    def _read(self) -> None:
        st_fd, ev_fd = self._fds
        poller = select.poll()
        for fd in (st_fd, ev_fd):
            poller.register(fd, select.POLLIN)
        open_fds = {st_fd, ev_fd}
        st_tail = b""
        ev_buf = b""
        size = STATE.itemsize
        try:
            while open_fds:
                for fd, _ in poller.poll():
                    try:
                        data = os.read(fd, 1 << 20)
                    except OSError:
                        data = b""
                    if not data:
                        poller.unregister(fd)
                        open_fds.discard(fd)
                        continue
                    if fd == st_fd:
                        buf = st_tail + data if st_tail else data
                        n = len(buf) // size
                        st_tail = buf[n * size:]
                        if n:
                            self.states_read += n
                            self._safe(self.on_states, np.frombuffer(buf, STATE, n))
                    else:
                        ev_buf = self._events(ev_buf + data)
        finally:
            for fd in (st_fd, ev_fd):
                os.close(fd)
            code = self.proc.wait() if self.proc is not None else None
            self.returncode = code
            self._exited.set()
            if not self._stopping and self.on_exit is not None and code is not None:
                self._safe(self.on_exit, code, self.summary)

    def _events(self, buf: bytes) -> bytes:
        h = EVENT_HEADER.size
        while len(buf) >= h:
            kind, n = EVENT_HEADER.unpack_from(buf)
            if len(buf) < h + n:
                break
            payload = buf[h:h + n]
            buf = buf[h + n:]
            if kind == EV_DIAG:
                rec = decode_diag(payload)
                if rec is not None:
                    self.diagnostics = rec
                    self.diagnostics_read += 1
                    if self.on_diagnostics is not None:
                        self._safe(self.on_diagnostics, rec)
                continue
            text = payload.decode(errors="replace")
            if kind == EV_LOG:
                level, _, msg = text.partition("\t")
                self._safe(self.on_log, level, msg)
            elif kind == EV_STARTED:
                self.started = _json(text)
                self._started.set()
            elif kind == EV_ERROR:
                self.error = text
            elif kind == EV_SUMMARY:
                self.summary = _json(text)
        return buf

    def _safe(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # a callback's bug must not kill the reader
            try:
                self.on_log("error", f"cyclic reader callback {fn!r}: {exc!r}")
            except Exception:
                pass


def _json(text: str) -> dict[str, Any]:
    try:
        d = json.loads(text)
    except ValueError as exc:
        return {"unreadable": f"{exc}: {text[:200]!r}"}
    return d if isinstance(d, dict) else {"unreadable": repr(d)[:200]}
