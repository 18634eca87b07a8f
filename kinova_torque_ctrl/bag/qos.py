"""QoS profiles serialised the way rosbag2 (Jazzy, metadata version 9) stores them.

rosbag2 records each topic's offered QoS profiles as a YAML list, with the policies as
lower-case strings (``keep_last``, ``best_effort``, ...) and durations as ``{sec, nsec}``;
"infinite" is ``sec: 9223372036, nsec: 854775807``. In an MCAP file this YAML is the string
value of the channel metadata key ``offered_qos_profiles``.

No rclpy here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import yaml

__all__ = [
    "BEST_EFFORT_QOS",
    "DURATION_INFINITE",
    "RELIABLE_QOS",
    "Duration",
    "QosProfile",
    "offered_qos_profiles_yaml",
    "profiles_to_yaml",
]

_RELIABILITY = ("reliable", "best_effort", "system_default", "best_available", "unknown")
_DURABILITY = ("volatile", "transient_local", "system_default", "best_available", "unknown")
_HISTORY = ("keep_last", "keep_all", "system_default", "unknown")
_LIVELINESS = ("automatic", "manual_by_topic", "system_default", "best_available", "unknown")


@dataclass(frozen=True)
class Duration:
    """A QoS duration as rosbag2 writes it."""

    sec: int
    nsec: int


DURATION_INFINITE = Duration(sec=9223372036, nsec=854775807)
"""RMW_DURATION_INFINITE, what a recorded publisher with default QoS offers."""


def _check(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"QoS {name} must be one of {', '.join(allowed)}; got {value!r}")


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile (the fields rosbag2 stores).

    Policy values are rosbag2's lower-case names, e.g. ``reliability="best_effort"``.
    """

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 10
    deadline: Duration = field(default=DURATION_INFINITE)
    lifespan: Duration = field(default=DURATION_INFINITE)
    liveliness: str = "automatic"
    liveliness_lease_duration: Duration = field(default=DURATION_INFINITE)
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        _check("reliability", self.reliability, _RELIABILITY)
        _check("durability", self.durability, _DURABILITY)
        _check("history", self.history, _HISTORY)
        _check("liveliness", self.liveliness, _LIVELINESS)
        if int(self.depth) < 0:
            raise ValueError(f"QoS depth must be >= 0; got {self.depth}")

    def to_dict(self) -> dict[str, Any]:
        """The profile as the mapping rosbag2 writes (keys in rosbag2's order)."""
        d = asdict(self)
        return {
            "history": d["history"],
            "depth": int(d["depth"]),
            "reliability": d["reliability"],
            "durability": d["durability"],
            "deadline": d["deadline"],
            "lifespan": d["lifespan"],
            "liveliness": d["liveliness"],
            "liveliness_lease_duration": d["liveliness_lease_duration"],
            "avoid_ros_namespace_conventions": bool(d["avoid_ros_namespace_conventions"]),
        }

    def to_yaml(self) -> str:
        """This profile alone as an ``offered_qos_profiles`` YAML list."""
        return profiles_to_yaml([self])


RELIABLE_QOS = QosProfile()
"""Reliable, volatile, keep-last 10: rclcpp's default publisher profile."""

BEST_EFFORT_QOS = QosProfile(reliability="best_effort", depth=1)
"""Best-effort, depth 1: what the 1 kHz streams and ``/clock`` use."""


def profiles_to_yaml(profiles: list[QosProfile]) -> str:
    """A list of profiles as the YAML text rosbag2 stores (no trailing newline)."""
    data = [p.to_dict() for p in profiles]
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False).strip()


def offered_qos_profiles_yaml(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
) -> str:
    """The ``offered_qos_profiles`` YAML for a single profile with these policies.

    Example:
        >>> print(offered_qos_profiles_yaml("best_effort", depth=1).splitlines()[0])
        - history: keep_last
    """
    return QosProfile(
        reliability=reliability, durability=durability, history=history, depth=depth
    ).to_yaml()
