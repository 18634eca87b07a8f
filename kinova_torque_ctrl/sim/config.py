"""The sim bridge's own parameters (`SimBridgeConfig`, the `sim_bridge` section but its
`plant`, which is `plant_config`'s), read by `stepper` and nodes/sim_bridge.py."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..control.config import InnerLoopConfig
from ..core.fields import Fields, param, param_names, read_fields
from ..system.config import COMMON_KEYS, GraphConfig


@dataclass(frozen=True)
class SimBridgeConfig:
    """The sim bridge's own parameters (the `sim_bridge` section), validated."""

    watchdog_timeout: float = param(0.010, positive=True, hi=10.0,
                                    doc="s without an answering command -> the safe hold")
    dead_graph_timeout: float = param(0.5, positive=True, hi=60.0,
                                      doc="s (wall), lockstep: no answer that long -> the "
                                          "graph is gone, and the plant steps on unanswered "
                                          "(the watchdog counts those steps)")
    hold_damping: float = param(InnerLoopConfig.fallback_damping, nonneg=True,
                                doc="N m s/rad: D of the safe hold g − D q̇")
    duration: float = param(0.0, nonneg=True, doc="s of sim time, then stop; 0: until stopped")
    wait_for_subscribers: int = param(0, doc="/joint_states subscribers to wait for before "
                                             "the first state")
    start_delay: float = param(0.0, nonneg=True, doc="s (wall) to wait after that")
    stats_period: float = param(10.0, nonneg=True, hi=3600.0,
                                doc="s (wall): the running figures (ticks, missed deadlines, "
                                    "latency) logged this often; 0: only at the end")
    single_loop: bool = param(False, doc="the task QP and the inner loop in this process, "
                                         "called directly each cycle (read -> QP -> inner "
                                         "loop -> write: each command in the cycle of its "
                                         "state); their nodes' parameters and topics as "
                                         "before; false: separate nodes over DDS")
    stepping: str = GraphConfig.stepping  # the graph's (`GraphConfig`), not a field of ours

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>",
                  prefix: str = "") -> SimBridgeConfig:
        """The `sim_bridge` section (its `plant` is `sim.PlantConfig`'s); unknown keys are
        refused."""
        f = Fields(d, source, prefix)
        f.known(*COMMON_KEYS, "plant", *param_names(cls))
        return cls(stepping=GraphConfig.from_dict(d, source, prefix).stepping,
                   **read_fields(cls, f))


