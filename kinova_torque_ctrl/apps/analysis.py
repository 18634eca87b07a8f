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
"""

from __future__ import annotations

import errno
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bag import BagError, ReadReport, read_messages
from ..interfaces import messages as m
from .experiment import PROTOCOL_METADATA, rmse_mm


@dataclass
class BagAnalysis:
    bag: str
    compensator: str  # the one active over most of the tracking window ("A->B" if switched)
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
        }


def _stamp(msg) -> int:
    return m.time_to_ns(msg.header.stamp)


def _xyz(msg) -> tuple[float, float, float]:
    p = msg.pose.position
    return (p.x, p.y, p.z)


def analyse_bag(path: Path | str, whole_run: bool = False) -> BagAnalysis:
    """RMSE per axis (mm) of /task/state against /task/reference over the tracking phase.

    Raises:
        BagError: not a bag, or no tracking phase in it (the message says when the bag is
            damaged too).
    """
    path = Path(path)
    refs: dict[int, tuple[float, float, float]] = {}
    ref_log: dict[int, int] = {}  # reference stamp -> its log time (to place diagnostics)
    states: dict[int, tuple[float, float, float]] = {}
    phases: list[tuple[int, str]] = []
    modes: list[tuple[int, str]] = []
    names = {v: k for k, v in m.COMPENSATOR_CODES.items()}
    report = ReadReport()
    for rec in read_messages(path, [m.TASK_REFERENCE, m.TASK_STATE, m.TASK_PHASE,
                                    m.DIAGNOSTICS], report=report):
        if rec.topic == m.TASK_REFERENCE:
            refs[_stamp(rec.message)] = _xyz(rec.message)
            ref_log[_stamp(rec.message)] = rec.log_time_ns
        elif rec.topic == m.TASK_STATE:
            states[_stamp(rec.message)] = _xyz(rec.message)
        elif rec.topic == m.TASK_PHASE:
            phases.append((m.time_to_ns(rec.message.stamp), rec.message.frame_id))
        elif rec.message.data:
            modes.append((rec.log_time_ns, names.get(float(rec.message.data[0]), "?")))
    damage = f" (the bag is damaged: {report.describe()})" if report.damaged else ""
    stamps = np.array(sorted(set(refs) & set(states)), dtype=np.int64)
    if stamps.size == 0:
        raise BagError(f"{path}: no /task/reference and /task/state messages with matching "
                       f"stamps: not a run of this package's graph?{damage}")
    lo, hi = int(stamps[0]), int(stamps[-1]) + 1
    window_closed = True
    if not whole_run:
        track = [t for t, p in phases if p == "track"]
        if not track:
            raise BagError(f"{path}: /task/phase never reached 'track': the run ended before "
                           f"the tracking phase (use whole_run to measure anyway){damage}")
        lo = track[0]
        after = [t for t, p in phases if t > lo and p != "track"]
        hi = after[0] if after else hi
        window_closed = bool(after)
    sel = stamps[(stamps >= lo) & (stamps < hi)]
    if sel.size == 0:
        raise BagError(f"{path}: no paired /task/reference and /task/state samples in the "
                       f"tracking window [{lo / 1e9:.3f}, {hi / 1e9:.3f}) s{damage}")
    ref = np.array([refs[int(s)] for s in sel])
    pos = np.array([states[int(s)] for s in sel])
    rmse, worst = rmse_mm(ref, pos)
    log_lo, log_hi = ref_log[int(sel[0])], ref_log[int(sel[-1])]
    in_window = ([c for t, c in modes if log_lo <= t <= log_hi] or [c for _, c in modes]
                 or ["?"])
    uniq = list(dict.fromkeys(in_window))
    # The window's length in samples, at the rate of the stamps (their usual spacing).
    steps = np.diff(stamps)
    dt = int(np.median(steps)) if steps.size else 0
    expected = None
    if dt > 0 and (window_closed or not report.damaged):
        end = hi if window_closed and not whole_run else int(sel[-1]) + dt
        expected = max(int(sel.size), round((end - lo) / dt))
    planned = report.metadata.get(PROTOCOL_METADATA, {}).get("tracking_samples", "")
    if expected is None and not whole_run and planned.isdigit():
        expected = max(int(sel.size), int(planned))  # the headless runner says what it ran
    lost = {t: report.lost(t) for t in (m.TASK_STATE, m.TASK_REFERENCE)}
    result = BagAnalysis(
        bag=str(path), compensator="->".join(uniq), rmse_mm=rmse, max_error_mm=worst,
        samples=len(sel), window_s=(lo / 1e9, hi / 1e9), t=sel / 1e9, reference=ref,
        position=pos, complete=not report.damaged, expected_samples=expected,
        lost_messages=lost, unread_bytes=report.unread_bytes,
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
