"""What RViz and Foxglove draw beside the robot: the reference circle and the tool's recent
path as one visualization_msgs/MarkerArray of two LINE_STRIPs (`wire.encode_line_strips`),
both in every message, so that a late subscriber of the latched topic gets both. No rclpy.

Times are the joint states' stamps (ns), so a lockstep run's markers follow sim time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from . import messages as m
from . import wire

REFERENCE_NS, PATH_NS = "reference_circle", "tool_path"
REFERENCE_RGBA = (0.2, 0.5, 1.0, 1.0)  # blue, as the figures' reference
PATH_RGBA = (1.0, 0.5, 0.0, 1.0)  # orange, as the figures' measured path
REFERENCE_WIDTH, PATH_WIDTH = 0.004, 0.003  # m: the lines' widths (Marker.scale.x)


class HasCircle(Protocol):
    def circle_point(self, theta: float) -> np.ndarray: ...


def circle_points(point: Callable[[float], np.ndarray], n: int = m.CIRCLE_POINTS) -> np.ndarray:
    """(n + 1, 3) m: `point(θ)` (`CircleReference.circle_point`) at n equal steps of θ over
    one turn, the first point repeated last to close the strip."""
    return np.array([point(2.0 * math.pi * k / n) for k in range(n + 1)])


class TaskMarkers:
    """The tool's path, one point every PATH_SAMPLE_PERIOD (the last PATH_POINTS), and the
    MarkerArray every MARKER_PERIOD of stamp time (`update`)."""

    def __init__(self, frame_id: str = m.FRAME) -> None:
        self.frame_id = frame_id
        self.circle = np.zeros((0, 3))
        self._path = np.zeros((m.PATH_POINTS, 3))
        self._n = 0  # points in the ring buffer
        self._head = 0  # where the next one goes
        self.restart()

    def restart(self) -> None:
        """The plant restarted: a new path (and a new circle, set by `set_circle`)."""
        self._n = self._head = 0
        self._next_sample = self._next_publish = -1
        self.circle = np.zeros((0, 3))

    def set_circle(self, points: np.ndarray) -> None:
        self.circle = np.asarray(points, dtype=float).reshape(-1, 3)

    @property
    def path(self) -> np.ndarray:
        """(k, 3) m: the kept points, oldest first."""
        if self._n < m.PATH_POINTS:
            return self._path[:self._n].copy()
        return np.concatenate([self._path[self._head:], self._path[:self._head]])

    def update(self, t_ns: int, position: np.ndarray,
               reference: HasCircle | None = None) -> bytes | None:
        """Take the tool position (3,) m at stamp `t_ns` (and the circle of `reference`, a
        `control.reference.CircleReference`, when none is set yet); the MarkerArray's CDR
        bytes when one is due (the first call, then every MARKER_PERIOD), else None."""
        if not self.circle.size and reference is not None:
            self.set_circle(circle_points(reference.circle_point))
        if t_ns >= self._next_sample:
            self._path[self._head] = position
            self._head = (self._head + 1) % m.PATH_POINTS
            self._n = min(self._n + 1, m.PATH_POINTS)
            self._next_sample = t_ns + m.s_to_ns(m.PATH_SAMPLE_PERIOD)
        if t_ns < self._next_publish:
            return None
        self._next_publish = t_ns + m.s_to_ns(m.MARKER_PERIOD)
        return self.encode(t_ns)

    def encode(self, t_ns: int) -> bytes:
        return wire.encode_line_strips(t_ns, self.frame_id, [
            wire.LineStrip(REFERENCE_NS, 0, self.circle, REFERENCE_WIDTH, REFERENCE_RGBA),
            wire.LineStrip(PATH_NS, 0, self.path, PATH_WIDTH, PATH_RGBA),
        ])
