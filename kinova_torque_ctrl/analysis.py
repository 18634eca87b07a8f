"""Tracking error from a recorded bag: the same RMSE whoever wrote the bag (headless or graph).

The tracking window is read from the bag itself: `/task/phase` says at which stamp `track`
started and ended; `/task/reference` and `/task/state` are paired by their header stamps
(the task QP stamps both with the joint state it answered). Only stamps are compared, never
receive times: a bag recorded by the graph's recorder has wall-clock log times, a headless
one sim-time log times, and both give the same window.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import messages as m
from .bag import BagError, read_messages
from .experiment import rmse_mm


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


def _stamp(msg) -> int:
    return m.time_to_ns(msg.header.stamp)


def _xyz(msg) -> tuple[float, float, float]:
    p = msg.pose.position
    return (p.x, p.y, p.z)


def analyse_bag(path: Path | str, whole_run: bool = False) -> BagAnalysis:
    """RMSE per axis (mm) of /task/state against /task/reference over the tracking phase."""
    path = Path(path)
    refs: dict[int, tuple[float, float, float]] = {}
    ref_log: dict[int, int] = {}  # reference stamp -> its log time (to place diagnostics)
    states: dict[int, tuple[float, float, float]] = {}
    phases: list[tuple[int, str]] = []
    modes: list[tuple[int, str]] = []
    names = {v: k for k, v in m.COMPENSATOR_CODES.items()}
    for rec in read_messages(path, [m.TASK_REFERENCE, m.TASK_STATE, m.TASK_PHASE,
                                    m.DIAGNOSTICS]):
        if rec.topic == m.TASK_REFERENCE:
            refs[_stamp(rec.message)] = _xyz(rec.message)
            ref_log[_stamp(rec.message)] = rec.log_time_ns
        elif rec.topic == m.TASK_STATE:
            states[_stamp(rec.message)] = _xyz(rec.message)
        elif rec.topic == m.TASK_PHASE:
            phases.append((m.time_to_ns(rec.message.stamp), rec.message.frame_id))
        elif rec.message.data:
            modes.append((rec.log_time_ns, names.get(float(rec.message.data[0]), "?")))
    stamps = np.array(sorted(set(refs) & set(states)), dtype=np.int64)
    if stamps.size == 0:
        raise BagError(f"{path}: no /task/reference and /task/state messages with matching "
                       "stamps: not a run of this package's graph?")
    lo, hi = int(stamps[0]), int(stamps[-1]) + 1
    if not whole_run:
        track = [t for t, p in phases if p == "track"]
        if not track:
            raise BagError(f"{path}: /task/phase never reached 'track': the run ended before "
                           "the tracking phase (use whole_run to measure anyway)")
        lo = track[0]
        after = [t for t, p in phases if t > lo and p != "track"]
        hi = after[0] if after else hi
    sel = stamps[(stamps >= lo) & (stamps < hi)]
    ref = np.array([refs[int(s)] for s in sel])
    pos = np.array([states[int(s)] for s in sel])
    if sel.size == 0:
        raise BagError(f"{path}: no paired /task/reference and /task/state samples in the "
                       f"tracking window [{lo / 1e9:.3f}, {hi / 1e9:.3f}) s")
    rmse, worst = rmse_mm(ref, pos)
    log_lo, log_hi = ref_log[int(sel[0])], ref_log[int(sel[-1])]
    in_window = ([c for t, c in modes if log_lo <= t <= log_hi] or [c for _, c in modes]
                 or ["?"])
    uniq = list(dict.fromkeys(in_window))
    return BagAnalysis(
        bag=str(path), compensator="->".join(uniq), rmse_mm=rmse, max_error_mm=worst,
        samples=len(sel), window_s=(lo / 1e9, hi / 1e9), t=sel / 1e9, reference=ref,
        position=pos,
    )


def plot_bag(path: Path | str, out: Path | str | None = None) -> Path:
    """Fig. 1/2 of the paper for one bag: the y–z path against the circle, and e(t) per axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = analyse_bag(path)
    out = Path(out) if out is not None else Path(path).with_suffix(".png")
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
