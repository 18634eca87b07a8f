"""Tracking error from a recorded bag: the same RMSE whoever wrote the bag (headless or graph).

The tracking window is read from the bag itself: `/task/phase` says at which stamp `track`
started and ended; `/task/reference` and `/task/state` are paired by their header stamps
(the task QP stamps both with the joint state it answered). Only stamps are compared, never
receive times: a bag recorded by the graph's recorder has wall-clock log times, a headless
one sim-time log times, and both give the same window.

A truncated or damaged bag (killed recorder, full disk, a cut or corrupted file) is analysed
from what reads back, with a warning that says so: the samples the RMSE is over, how many of
the tracking window's are missing (its length × the stamps' rate, when its end is in the
bag), how many messages the summary lists but could not be read, how much of the file could
not be read, and whether the bag ends inside the tracking phase. The same is in `as_json()`.

Beside the RMSE: the largest error per axis, and per joint the RMS and peak of the commanded
torque (/effort_command, paired by stamp, over the same window). `window=(start, end)`
measures [start, end) s of the stamps instead of the tracking phase; a window outside the
bag's span of paired stamps is refused with that span. A bag without a topic the analysis
needs is refused naming the topic and what would help (`--whole-run`, `--window`).
"""

from __future__ import annotations

import csv
import errno
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bag import BagError, ReadReport, bag_custom_data, read_messages
from ..bag.writer import KTC_COMPENSATOR
from ..core.gen3 import JOINT_NAMES
from ..interfaces import messages as m
from .experiment import PROTOCOL_METADATA, rmse_mm


@dataclass
class BagAnalysis:
    bag: str
    compensator: str  # the ones active in the window ("A->B" if switched); without
    # /inner_loop/diagnostics the bag's ktc.compensator metadata; "?" if not known
    rmse_mm: dict[str, float]
    max_error_mm: float
    samples: int
    window_s: tuple[float, float]
    t: np.ndarray = field(repr=False)
    reference: np.ndarray = field(repr=False)
    position: np.ndarray = field(repr=False)
    complete: bool = True  # the bag read back whole (no truncation, no damage)
    expected_samples: int | None = None  # the window's length × rate (None: its end is lost)
    lost_messages: dict[str, int | None] = field(default_factory=dict)  # from the summary
    unread_bytes: int = 0
    warnings: list[str] = field(default_factory=list)
    max_axis_error_mm: dict[str, float] = field(default_factory=dict)  # max |e| per axis
    torque_rms_nm: list[float] | None = None  # per joint, /effort_command in the window
    torque_peak_nm: list[float] | None = None  # per joint, max |tau| (None: no torques)
    torque_samples: int = 0

    @property
    def missing_samples(self) -> int | None:
        """Samples of the tracking window that are not in the bag (None: not known)."""
        if self.expected_samples is None:
            return None
        return max(0, self.expected_samples - self.samples)

    def as_json(self) -> dict:
        return {
            "bag": self.bag, "compensator": self.compensator, "rmse_mm": self.rmse_mm,
            "max_error_mm": self.max_error_mm, "samples": self.samples,
            "window_s": list(self.window_s), "complete": self.complete,
            "expected_samples": self.expected_samples,
            "missing_samples": self.missing_samples, "lost_messages": self.lost_messages,
            "unread_bytes": self.unread_bytes, "warnings": self.warnings,
            "max_axis_error_mm": self.max_axis_error_mm,
            "torque_rms_nm": self.torque_rms_nm, "torque_peak_nm": self.torque_peak_nm,
            "torque_samples": self.torque_samples,
        }

    def text(self) -> str:
        """The one line `ktc analyse` prints (the warnings are printed after it)."""
        e, mx = self.rmse_mm, self.max_axis_error_mm
        lo, hi = self.window_s
        line = (f"{self.bag}: {self.compensator}: RMSE x {e['x']:.1f} y {e['y']:.1f} "
                f"z {e['z']:.1f} mm, max {self.max_error_mm:.1f} mm over {self.samples} "
                f"samples in [{lo:.3f}, {hi:.3f}) s; max per axis x {mx['x']:.1f} "
                f"y {mx['y']:.1f} z {mx['z']:.1f} mm")
        if self.torque_rms_nm is None or self.torque_peak_nm is None:
            return line + f"; no {m.EFFORT_COMMAND} in the window"
        rms = " ".join(f"{v:.2f}" for v in self.torque_rms_nm)
        peak = " ".join(f"{v:.2f}" for v in self.torque_peak_nm)
        return line + f"; torque RMS {rms} N m, peak {peak} N m (joints 1-{len(JOINT_NAMES)})"


CSV_FIELDS = (
    ["bag", "compensator", "window_start_s", "window_end_s"]
    + [f"rmse_{a}_mm" for a in "xyz"] + [f"max_{a}_mm" for a in "xyz"]
    + ["max_error_mm", "samples"]
    + [f"torque_rms_{j}_nm" for j in JOINT_NAMES] + [f"torque_peak_{j}_nm" for j in JOINT_NAMES]
    + ["complete"]
)


def csv_text(results: list[BagAnalysis]) -> str:
    """One header row, then one row per bag (CSV_FIELDS; a compensator not known and
    torques not recorded are empty cells)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for r in results:
        no_tau = [""] * len(JOINT_NAMES)
        w.writerow(
            [r.bag, "" if r.compensator == "?" else r.compensator,
             repr(r.window_s[0]), repr(r.window_s[1])]
            + [repr(r.rmse_mm[a]) for a in "xyz"] + [repr(r.max_axis_error_mm[a]) for a in "xyz"]
            + [repr(r.max_error_mm), r.samples]
            + ([repr(v) for v in r.torque_rms_nm] if r.torque_rms_nm is not None else no_tau)
            + ([repr(v) for v in r.torque_peak_nm] if r.torque_peak_nm is not None else no_tau)
            + [int(r.complete)]
        )
    return buf.getvalue()


def parse_window(text: str) -> tuple[float, float]:
    """`START:END` (s) as two finite numbers, START < END.

    Raises:
        ValueError: otherwise (the message says why).
    """
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"--window {text!r} is not START:END")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"--window {text!r}: START and END must be numbers (s)") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"--window {text!r}: START and END must be finite numbers (s)")
    if lo >= hi:
        raise ValueError(f"--window {text!r}: START must be less than END")
    return lo, hi


def _stamp(msg) -> int:
    return m.time_to_ns(msg.header.stamp)


def _xyz(msg) -> tuple[float, float, float]:
    p = msg.pose.position
    return (p.x, p.y, p.z)


def analyse_bag(path: Path | str, whole_run: bool = False,
                window: tuple[float, float] | str | None = None) -> BagAnalysis:
    """RMSE per axis (mm) of /task/state against /task/reference over the tracking phase
    (the whole run with `whole_run`, [start, end) s of the stamps with `window`: a pair or
    the `START:END` text, checked against the bag's span once it is read).

    Raises:
        BagError: not a bag, a topic it needs missing, no tracking phase in it, a window
            not in it (the message says when the bag is damaged too).
    """
    path = Path(path)
    efforts: dict[int, np.ndarray] = {}
    refs: dict[int, tuple[float, float, float]] = {}
    ref_log: dict[int, int] = {}  # reference stamp -> its log time (to place diagnostics)
    states: dict[int, tuple[float, float, float]] = {}
    phases: list[tuple[int, str]] = []
    modes: list[tuple[int, str]] = []
    names = {v: k for k, v in m.COMPENSATOR_CODES.items()}
    report = ReadReport()
    for rec in read_messages(path, [m.TASK_REFERENCE, m.TASK_STATE, m.TASK_PHASE,
                                    m.DIAGNOSTICS, m.EFFORT_COMMAND], report=report):
        if rec.topic == m.EFFORT_COMMAND:
            effort = np.asarray(m.joint_arrays(rec.message)[2], dtype=float)
            if effort.shape == (len(JOINT_NAMES),):
                efforts[_stamp(rec.message)] = effort
        elif rec.topic == m.TASK_REFERENCE:
            refs[_stamp(rec.message)] = _xyz(rec.message)
            ref_log[_stamp(rec.message)] = rec.log_time_ns
        elif rec.topic == m.TASK_STATE:
            states[_stamp(rec.message)] = _xyz(rec.message)
        elif rec.topic == m.TASK_PHASE:
            phases.append((m.time_to_ns(rec.message.stamp), rec.message.frame_id))
        elif rec.message.data:
            modes.append((rec.log_time_ns, names.get(float(rec.message.data[0]), "?")))
    damage = f" (the bag is damaged: {report.describe()})" if report.damaged else ""
    for topic, got in ((m.TASK_REFERENCE, refs), (m.TASK_STATE, states)):
        if not got:
            raise BagError(f"{path}: no {topic} in the bag: the analysis needs "
                           f"{m.TASK_REFERENCE} and {m.TASK_STATE} (record both){damage}")
    stamps = np.array(sorted(set(refs) & set(states)), dtype=np.int64)
    if stamps.size == 0:
        raise BagError(f"{path}: no /task/reference and /task/state messages with matching "
                       f"stamps: not a run of this package's graph?{damage}")
    lo, hi = int(stamps[0]), int(stamps[-1]) + 1
    window_closed = True
    span = f"the bag's paired samples span [{stamps[0] / 1e9:.3f}, {stamps[-1] / 1e9:.3f}] s"
    what = "tracking window"
    if window is not None:
        try:
            w_lo, w_hi = parse_window(window) if isinstance(window, str) else window
            if not (math.isfinite(w_lo) and math.isfinite(w_hi) and w_lo < w_hi):
                raise ValueError(f"--window {w_lo}:{w_hi}: START must be less than END")
        except ValueError as exc:
            raise BagError(f"{path}: {exc}; {span}") from None
        lo, hi = m.s_to_ns(w_lo), m.s_to_ns(w_hi)
        steps0 = np.diff(stamps)
        tol = int(np.median(steps0)) if steps0.size else 0
        if lo < int(stamps[0]) - tol or hi > int(stamps[-1]) + tol + 1:
            raise BagError(f"{path}: --window {w_lo:g}:{w_hi:g} s is outside the bag: "
                           f"{span}{damage}")
        what = f"--window {w_lo:g}:{w_hi:g}"
    elif not whole_run:
        track = [t for t, p in phases if p == "track"]
        if not track:
            seen = "no /task/phase in the bag" if not phases else \
                "/task/phase never reached 'track': the run ended before the tracking phase"
            raise BagError(f"{path}: {seen}: try --whole-run or --window START:END "
                           f"({span}){damage}")
        lo = track[0]
        after = [t for t, p in phases if t > lo and p != "track"]
        # No end in the bag: the phase runs to the last stamp of either topic.
        hi = after[0] if after else max(max(refs), max(states)) + 1
        window_closed = bool(after)
    sel = stamps[(stamps >= lo) & (stamps < hi)]
    if sel.size == 0:
        hint = "" if window is not None else ": try --whole-run"
        missing = [t for t, got in ((m.TASK_REFERENCE, refs), (m.TASK_STATE, states))
                   if not any(lo <= s < hi for s in got)]
        topics = " and ".join(missing) or "paired /task/reference and /task/state samples"
        raise BagError(f"{path}: no {topics} in the {what} [{lo / 1e9:.3f}, {hi / 1e9:.3f}) "
                       f"s{hint} ({span}){damage}")
    ref = np.array([refs[int(s)] for s in sel])
    pos = np.array([states[int(s)] for s in sel])
    rmse, worst = rmse_mm(ref, pos)
    peak_err = np.max(np.abs(pos - ref), axis=0) * 1000
    tau_stamps = [t for t in efforts if lo <= t < hi]
    tau = np.array([efforts[t] for t in tau_stamps]) if tau_stamps else None
    log_lo, log_hi = ref_log[int(sel[0])], ref_log[int(sel[-1])]
    in_window = ([c for t, c in modes if log_lo <= t <= log_hi] or [c for _, c in modes]
                 or ["?"])
    uniq = list(dict.fromkeys(in_window))
    if uniq == ["?"]:  # no diagnostics: the one the run started with, if the bag says
        try:
            uniq = [bag_custom_data(path).get(KTC_COMPENSATOR) or "?"]
        except BagError:  # damaged metadata: the figures stand without it
            pass
    # The window's length in samples, at the rate of the stamps (their usual spacing).
    steps = np.diff(stamps)
    dt = int(np.median(steps)) if steps.size else 0
    expected = None
    if dt > 0 and (window_closed or not report.damaged):
        closed = window is not None or (window_closed and not whole_run)
        end = hi if closed else int(sel[-1]) + dt
        expected = max(int(sel.size), round((end - lo) / dt))
    planned = report.metadata.get(PROTOCOL_METADATA, {}).get("tracking_samples", "")
    if expected is None and not whole_run and window is None and planned.isdigit():
        expected = max(int(sel.size), int(planned))  # the headless runner says what it ran
    lost = {t: report.lost(t) for t in (m.TASK_STATE, m.TASK_REFERENCE)}
    result = BagAnalysis(
        bag=str(path), compensator="->".join(uniq), rmse_mm=rmse, max_error_mm=worst,
        samples=len(sel), window_s=(lo / 1e9, hi / 1e9), t=sel / 1e9, reference=ref,
        position=pos, complete=not report.damaged, expected_samples=expected,
        lost_messages=lost, unread_bytes=report.unread_bytes,
        max_axis_error_mm={a: float(v) for a, v in zip("xyz", peak_err, strict=True)},
        torque_rms_nm=None if tau is None else np.sqrt(np.mean(tau**2, axis=0)).tolist(),
        torque_peak_nm=None if tau is None else np.max(np.abs(tau), axis=0).tolist(),
        torque_samples=0 if tau is None else len(tau),
    )
    if report.damaged:
        parts = [f"{path}: damaged bag: {report.describe()}",
                 f"the RMSE is over the {result.samples} samples read"]
        if result.missing_samples:
            parts.append(f"{result.missing_samples} of the tracking window's {expected} "
                         "samples are missing")
        known = {t: n for t, n in lost.items() if n}
        if known:
            parts.append(", ".join(f"{n} {t}" for t, n in known.items())
                         + " messages that the summary lists could not be read")
        if not window_closed:
            parts.append(f"the bag ends {(int(sel[-1]) - lo) / 1e9:.3f} s into the tracking "
                         "phase, whose end is not in it: the rest of the phase is lost")
        result.warnings.append("; ".join(parts))
    return result


def plot_bag(path: Path | str, out: Path | str | None = None, overwrite: bool = False,
             analysis: BagAnalysis | None = None) -> Path:
    """Fig. 1/2 of the paper for one bag: the y–z path against the circle, and e(t) per axis.

    Written to `out` (default: the bag's name with .png); an existing file is replaced only
    with `overwrite` (FileExistsError otherwise, before anything is drawn).
    """
    out = Path(out) if out is not None else Path(path).with_suffix(".png")
    if out.exists() and not overwrite:
        raise FileExistsError(errno.EEXIST, "exists; --force replaces it", str(out))
    a = analysis if analysis is not None else analyse_bag(path)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax1.plot(a.reference[:, 1], a.reference[:, 2], "k--", label="reference")
    ax1.plot(a.position[:, 1], a.position[:, 2], label=a.compensator)
    ax1.set_xlabel("y (m)")
    ax1.set_ylabel("z (m)")
    ax1.set_aspect("equal")
    ax1.legend()
    err = (a.position - a.reference) * 1000
    for i, axis in enumerate("xyz"):
        ax2.plot(a.t - a.t[0], err[:, i], label=f"{axis}: RMSE {a.rmse_mm[axis]:.1f} mm")
    ax2.set_xlabel("t in tracking (s)")
    ax2.set_ylabel("error (mm)")
    ax2.legend()
    fig.suptitle(Path(path).name)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
