"""Time series of a bag kept in bounded memory, for figures: what an analysis hands a plot.

The analysis streams a bag once and sums what its figures need exactly (RMSE, peaks); the
series beside them are for the eye, so each keeps at most `capacity` rows however long the
bag is: when full, every other row is dropped and from then on only every other row is
kept (the stride doubles), so a series of n rows holds between capacity/2 and capacity of
them, evenly spaced in the order they came. An hour at 1 kHz (3.6 million ticks) costs the
same memory as a minute.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Rows a series keeps at most (a figure is at most a few thousand pixels wide).
DEFAULT_CAPACITY = 8192


class DecimatedSeries:
    """Rows (t, values) appended in order; at most `capacity` kept, evenly strided."""

    def __init__(self, width: int, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 2 or capacity % 2:
            raise ValueError(f"capacity must be an even number ≥ 2, got {capacity}")
        self.width = width
        self.capacity = capacity
        self._t = np.empty(capacity)
        self._v = np.empty((capacity, width))
        self._n = 0  # rows held
        self._stride = 1  # keep one row in `stride`
        self._seen = 0  # rows offered

    def append(self, t: float, values) -> None:
        """Offer one row: `t` (s), `values` (width,)."""
        self.extend(np.array([t], dtype=float), np.asarray(values, dtype=float).reshape(1, -1))

    def extend(self, t: np.ndarray, values: np.ndarray) -> None:
        """Offer rows in order: `t` (k,) s, `values` (k, width)."""
        i, k = 0, len(t)
        while i < k:
            first = i + (-self._seen) % self._stride  # the next row kept (offer index)
            if first >= k:
                break
            if self._n == self.capacity:  # full: keep every other, from now on half as many
                half = self.capacity // 2
                self._t[:half] = self._t[0::2]
                self._v[:half] = self._v[0::2]
                self._n = half
                self._stride *= 2
                continue
            count = min(self.capacity - self._n, (k - 1 - first) // self._stride + 1)
            rows = first + self._stride * np.arange(count)
            self._t[self._n:self._n + count] = t[rows]
            self._v[self._n:self._n + count] = values[rows]
            self._n += count
            self._seen += int(rows[-1]) + 1 - i
            i = int(rows[-1]) + 1
        self._seen += k - i

    def __len__(self) -> int:
        return self._n

    @property
    def seen(self) -> int:
        """Rows offered in all (held or dropped)."""
        return self._seen

    @property
    def t(self) -> np.ndarray:
        """(n,) s, the held rows' times."""
        return self._t[: self._n].copy()

    @property
    def values(self) -> np.ndarray:
        """(n, width), the held rows."""
        return self._v[: self._n].copy()


@dataclass
class Switch:
    """A change of compensator: at `t_s` (s of the stamps), `before` -> `after`."""

    t_s: float
    before: str
    after: str


@dataclass
class RunSeries:
    """What the figures of one bag draw (each array's rows evenly decimated, see module doc).

    Times are seconds of the bag's stamps (the graph's clock: sim time in simulation). An
    array with no rows means the bag does not have that topic (the figure is skipped).
    """

    label: str  # the legend entry: the bag's name, compensator and payload
    window_s: tuple[float, float]  # the analysed window [start, end) s
    t: np.ndarray = field(default_factory=lambda: np.empty(0))  # (n,) s
    reference: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # (n, 3) m
    position: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # (n, 3) m
    t_torque: np.ndarray = field(default_factory=lambda: np.empty(0))  # (k,) s
    torque: np.ndarray = field(default_factory=lambda: np.empty((0, 7)))  # (k, 7) N m
    t_diag: np.ndarray = field(default_factory=lambda: np.empty(0))  # (d,) s
    V: np.ndarray = field(default_factory=lambda: np.empty(0))  # (d,) J, eq. 13
    s_K_s: np.ndarray = field(default_factory=lambda: np.empty(0))  # (d,) W, sᵀKs
    #: (d,) W, sᵀu_fb: the applied feedback's power on s (PF: sᵀ(C + K)s; ET: −sᵀu_r)
    s_u_fb: np.ndarray = field(default_factory=lambda: np.empty(0))
    u_r: np.ndarray = field(default_factory=lambda: np.empty((0, 7)))  # (d, 7) N m
    #: (d, 7) N m, the payload's known external torque Jᵀ(q) F at the diagnostics' stamps
    #: (no rows: no payload in the metadata, or no joint states to take J from)
    tau_ext: np.ndarray = field(default_factory=lambda: np.empty((0, 7)))
    switches: list[Switch] = field(default_factory=list)

    @property
    def error_mm(self) -> np.ndarray:
        """(n, 3) mm, position − reference."""
        return (self.position - self.reference) * 1000.0
