"""Progress of long runs (`ktc study`, `ktc experiment`, `ktc demo`) on stderr.

stdout stays the command's result (tables, --json), byte for byte the same with or without
progress. Two forms, chosen by whether the stream is a terminal:

- not a terminal (CI, a log file): plain lines, no carriage return, one when each run ends
  (``ktc study: run 2/6 free_PF done in 6.1 s, RMSE x 1.2 y 3.4 z 5.6 mm; elapsed 12.3 s,
  ETA 36.9 s``) and, within a long run, a heartbeat at most every `line_interval_s`
  (``ktc study: run 3/6 load_ID: sim 12.0/30.5 s; elapsed 20.1 s, ETA 30.2 s``);
- a terminal: one bar line redrawn in place (``\\r``) at most every `bar_interval_s`, each
  finished run's line printed above it.

Hand-written (tqdm is not among the project's dependencies, and a bar is forty lines).

ETA: the work left over the rate so far, ETA = elapsed · (W − w) / w, with W the total work
(a weight a run, 1 by default; `ktc demo` weighs a run by its protocol's seconds) and w the
work done: the finished runs' weights plus the running run's fraction (sim time reached over
protocol time) where a heartbeat tells it. None (not printed) before any work is done.
"""

from __future__ import annotations

import io
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import TextIO


def seconds(x: float) -> str:
    """A duration for a person: 12.3 s."""
    return f"{x:.1f} s"


class Progress:
    """Progress of `total` runs, on `stream` (stderr by default).

    Serial runs call `begin(name)`, then `beat(done_s, total_s)` as they go, then
    `done(name, rmse_mm)`; parallel runs call `done` as each ends (run i/N counts the runs
    ended), and `ticking()` keeps a terminal's elapsed time moving meanwhile."""

    def __init__(self, label: str, total: int, *, stream: TextIO | None = None,
                 enabled: bool = True, tty: bool | None = None,
                 weights: Sequence[float] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 line_interval_s: float = 10.0, bar_interval_s: float = 0.2) -> None:
        if total < 1:
            raise ValueError(f"progress of {total} runs")
        if weights is not None and (len(weights) != total or min(weights) <= 0):
            raise ValueError("weights: one positive weight a run")
        self.label = label
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty and isatty())
        self.tty = tty
        self.weights = [float(w) for w in weights] if weights is not None else [1.0] * total
        self.clock = clock
        self.line_interval_s = line_interval_s
        self.bar_interval_s = bar_interval_s
        self.t0 = clock()
        self.finished = 0  # runs ended
        self.work_done = 0.0  # the ended runs' weights
        self.index: int | None = None  # the running run (serial), 0-based
        self.name = ""
        self.fraction = 0.0  # of the running run, from its heartbeat
        self.sim: tuple[float, float] | None = None  # (reached, protocol) s
        self.run_t0 = self.t0
        self._last = -float("inf")  # clock of the last heartbeat line or bar drawn
        self._drawn = 0  # characters of the bar on screen (a terminal)
        self._lock = threading.Lock()

    # -- what the runs tell ------------------------------------------------------------------
    def begin(self, name: str, index: int | None = None) -> None:
        """Run `index` (default: the next) named `name` starts."""
        with self._lock:
            self.index = self.finished if index is None else index
            self.name = name
            self.fraction = 0.0
            self.sim = None
            self.run_t0 = self.clock()
            self._last = -float("inf") if self.tty else self.run_t0
            if self.tty:
                self._draw(force=True)

    def beat(self, done_s: float, total_s: float) -> None:
        """The running run reached `done_s` of its `total_s` (sim) seconds. Cheap when
        nothing is due: one clock read."""
        now = self.clock()
        interval = self.bar_interval_s if self.tty else self.line_interval_s
        if not self.enabled or now - self._last < interval:
            return
        with self._lock:
            self.sim = (float(done_s), float(total_s))
            self.fraction = min(1.0, max(0.0, done_s / total_s)) if total_s > 0 else 0.0
            self._last = now
            if self.tty:
                self._draw(force=True)
            else:
                self._line(f"run {self._ordinal()}/{self.total} {self.name}: sim "
                           f"{done_s:.1f}/{total_s:.1f} s; {self._times(now)}")

    def done(self, name: str, rmse_mm: Mapping[str, float] | None = None,
             index: int | None = None, note: str = "") -> None:
        """Run `name` ended (`index`: its place in the list, for the weight; default the
        running one, else the next); its RMSE (mm, x y z) when it has one."""
        with self._lock:
            now = self.clock()
            i = index if index is not None else (
                self.index if self.index is not None else self.finished)
            took = now - self.run_t0 if self.index is not None else None
            self.finished += 1
            self.work_done += self.weights[min(i, self.total - 1)]
            self.index = None
            self.fraction = 0.0
            self.sim = None
            text = f"run {self.finished}/{self.total} {name} done"
            if took is not None:
                text += f" in {seconds(took)}"
            if rmse_mm is not None:
                text += (f", RMSE x {rmse_mm['x']:.1f} y {rmse_mm['y']:.1f} "
                         f"z {rmse_mm['z']:.1f} mm")
            if note:
                text += f", {note}"
            self._line(f"{text}; {self._times(now)}")
            if self.tty and self.finished < self.total:
                self._draw(force=True)

    def tick(self) -> None:
        """Redraw a terminal's bar (elapsed time moves on); nothing on a log."""
        if self.enabled and self.tty:
            with self._lock:
                self._draw(force=False)

    def clear(self) -> None:
        """Take the bar off the terminal's line, for other output (it comes back at the
        next draw)."""
        if self.enabled and self.tty:
            with self._lock:
                self._erase()

    def close(self) -> None:
        self.clear()

    @contextmanager
    def ticking(self, interval_s: float = 1.0,
                probe: Callable[[], tuple[float, float] | None] | None = None
                ) -> Iterator[None]:
        """While the block runs, every `interval_s`: `probe()` (sim time reached, protocol
        time) as a heartbeat if it gives one, else a terminal's bar redrawn. A daemon thread;
        nothing starts when progress is off."""
        if not self.enabled or (probe is None and not self.tty):
            yield
            return
        stop = threading.Event()

        def loop() -> None:
            while not stop.wait(interval_s):
                got = probe() if probe is not None else None
                if got is not None:
                    self.beat(*got)
                else:
                    self.tick()

        thread = threading.Thread(target=loop, name="progress", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    # -- estimates ----------------------------------------------------------------------------
    def eta_s(self, now: float | None = None) -> float | None:
        """Seconds left at the rate so far (None before any work is done)."""
        now = self.clock() if now is None else now
        done = self.work_done
        if self.index is not None:
            done += self.fraction * self.weights[min(self.index, self.total - 1)]
        total = sum(self.weights)
        if done <= 0:
            return None
        return max(0.0, (now - self.t0) * (total - min(done, total)) / done)

    def _ordinal(self) -> int:
        return (self.index if self.index is not None else self.finished) + 1

    def _times(self, now: float) -> str:
        eta = self.eta_s(now)
        text = f"elapsed {seconds(now - self.t0)}"
        return text + (f", ETA {seconds(eta)}" if eta is not None else "")

    # -- output ---------------------------------------------------------------------------------
    def _line(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            self._erase()
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def _columns(self) -> int:
        return _columns_of(self.stream)

    def _erase(self) -> None:
        if self._drawn:
            self.stream.write("\r" + " " * self._drawn + "\r")
            self.stream.flush()
            self._drawn = 0

    def _draw(self, force: bool) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if not force and now - self._last < self.bar_interval_s:
            return
        self._last = now
        total = sum(self.weights)
        done = self.work_done + (self.fraction * self.weights[min(self.index, self.total - 1)]
                                 if self.index is not None else 0.0)
        width = 12
        filled = round(width * min(1.0, done / total))
        head = f"{self.label} [{'#' * filled}{'-' * (width - filled)}] {self.finished}/{self.total}"
        name = f" {self.name}" if self.index is not None else ""
        sim = (f" sim {self.sim[0]:.1f}/{self.sim[1]:.1f} s"
               if self.index is not None and self.sim is not None else "")
        times = f" {self._times(now)}"
        # Never wider than the terminal (a wrapped line cannot be redrawn with \r): the sim
        # time, then the run's name give way first, the times last.
        columns = self._columns() - 1
        for text in (head + name + sim + times, head + sim + times, head + times, head):
            if len(text) <= columns:
                break
        text = text[:max(10, columns)]
        pad = max(0, self._drawn - len(text))
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        self._drawn = len(text)


def _columns_of(stream: TextIO) -> int:
    """The width of the terminal `stream` writes to (its own, not stdout's, which may be a
    pipe); 80 when it cannot be told."""
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return shutil.get_terminal_size((80, 24)).columns


def off() -> Progress:
    """Progress that says nothing (library callers, --quiet)."""
    return Progress("", 1, enabled=False, tty=False)
