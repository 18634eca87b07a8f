"""The cyclic child's configuration: the Kortex bridge node's own parameters
(`KortexNodeParams`) and `CyclicConfig`, everything the child needs, validated from the
node's parameters.

Separate because the node reads it to declare and refuse parameters before any process
starts, and the child reads it from its stdin: neither needs the other's code for that. It
stays light for the parent: `KortexBridgeConfig`, `PlantConfig` and the graph's config are
imported only when a config is read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from ...control.config import InnerLoopConfig
from ...core.fields import param
from ...model.config import ModelConfig
from ...system.config import RealtimeConfig
from ..kortex_api_arm import ConnectionConfig

SOURCE = "kortex_bridge parameters"
EFFORT_SOURCES = ("commanded", "measured")


@dataclass(frozen=True)
class KortexNodeParams:
    """The Kortex bridge node's own parameters (beside `KortexBridgeConfig`'s and
    `ConnectionConfig`'s)."""

    emulated: bool = param(False, doc="true: the MuJoCo-emulated arm (`plant`), no robot")
    effort_source: str = param("measured", choices=EFFORT_SOURCES,
                               doc="what /joint_states' effort holds: the arm's measured "
                                   "joint torque (sign-corrected, measured_torque_sign) or "
                                   "the torque commanded (also on /diagnostics)")
    diagnostics_rate: float = param(2.0, lo=1.0, hi=10.0,
                                    doc="Hz: /diagnostics (each actuator, the loop)")
    temperature_warning: float = param(65.0, hi=200.0,
                                       doc="°C: an actuator's motor or core temperature at "
                                           "or above it is a WARN on /diagnostics")
    temperature_error: float = param(80.0, hi=200.0,
                                     doc="°C: ... an ERROR")
    dead_graph_timeout: float = param(0.5, positive=True, hi=60.0,
                                      doc="s (wall), lockstep (emulated): no answer that "
                                          "long -> the graph is gone, and the plant steps on "
                                          "unanswered (the watchdog counts those steps)")
    wait_for_subscribers: int = param(0, lo=0, doc="lockstep (emulated): /joint_states "
                                                   "subscribers to wait for before the "
                                                   "first state")
    start_delay: float = param(0.0, nonneg=True, hi=60.0,
                               doc="s (wall) to wait after that")
    hold_damping: float = param(InnerLoopConfig.fallback_damping, nonneg=True,
                                doc="N m s/rad: D of the safe hold g − D q̇")
    duration: float = param(0.0, nonneg=True,
                            doc="s the bridge runs (waiting for commands included), then a "
                                "clean stop (0: until stopped)")
    orphan_timeout: float = param(1.0, nonneg=True, hi=60.0,
                                  doc="s the cyclic process holds the arm after this node "
                                      "died, then ends torque control (or stops waiting)")
    start_timeout: float = param(30.0, positive=True,
                                 doc="s for the cyclic process to connect and start (position "
                                     "mode, waiting for commands)")
    stop_timeout: float = param(5.0, positive=True,
                                doc="s this node waits for the cyclic process's clean stop")
    single_loop: bool = param(False, doc="the task QP and the inner loop in the cyclic "
                                         "process, called each cycle (read -> QP -> inner "
                                         "loop -> write); the task_qp and inner_loop nodes "
                                         "in this process are their ROS faces (parameters, "
                                         "topics); false: separate nodes over DDS")


DEAD_GRAPH_TIMEOUT = KortexNodeParams.dead_graph_timeout  # s, its default


@dataclass(frozen=True)
class CyclicConfig:
    """What the child needs, validated from the node's parameters (`from_params`)."""

    bridge: Any  # KortexBridgeConfig (imported lazily: keep this module light for the parent)
    connection: ConnectionConfig
    emulated: bool
    plant: Mapping[str, Any]  # the emulated arm's PlantConfig, as a dict (validated)
    model: ModelConfig
    hold_damping: float
    realtime: RealtimeConfig
    duration: float  # s the bridge runs, then a clean stop (0: until stopped)
    orphan_timeout: float  # s the child holds the arm after its parent went away
    lockstep: bool = False  # the emulated arm steps in lockstep (child.py: Lockstep)
    diagnostics_rate: float = KortexNodeParams.diagnostics_rate  # Hz, DIAG records
    dead_graph_timeout: float = KortexNodeParams.dead_graph_timeout  # s (wall), lockstep
    #: The single loop's controller (`control.cycle_controller`): the task_qp and inner_loop
    #: nodes' parameters as they declared them ({"task_qp": ..., "inner_loop": ...}, built
    #: in the child); None: the separate nodes command the arm.
    controller: Mapping[str, Any] | None = None
    effort_source: str = KortexNodeParams.effort_source  # the torque the residual is told

    @classmethod
    def from_params(cls, p: Mapping[str, Any], source: str = SOURCE) -> CyclicConfig:
        """ConfigError (a ValueError) on anything refused."""
        from ...core.fields import Fields, read_fields
        from ...sim.plant_config import PlantConfig
        from ...system.config import REALTIME_KEYS, GraphConfig
        from ..bridge_core import KortexBridgeConfig

        f = Fields(p, source)
        plant = p.get("plant", {})
        PlantConfig.from_dict(plant, source=source)  # validated here, built in the child
        node = KortexNodeParams(**read_fields(KortexNodeParams, f))
        return cls(
            bridge=KortexBridgeConfig.from_dict(p, source),
            connection=ConnectionConfig(**read_fields(ConnectionConfig, f)),
            emulated=node.emulated,
            plant=plant,
            model=ModelConfig.from_dict(p.get("model", {}), source),
            hold_damping=node.hold_damping,
            realtime=RealtimeConfig.from_dict({k: p[k] for k in REALTIME_KEYS if k in p},
                                              source),
            duration=node.duration,
            orphan_timeout=node.orphan_timeout,
            # The real arm sets the pace: lockstep is the emulation's alone.
            lockstep=node.emulated and GraphConfig.from_dict(
                {"stepping": p.get("stepping", "realtime")}, source).stepping == "lockstep",
            diagnostics_rate=node.diagnostics_rate,
            dead_graph_timeout=node.dead_graph_timeout,
            controller=p.get("controller") if node.single_loop else None,
            effort_source=node.effort_source,
        )

    def child_realtime(self) -> RealtimeConfig:
        """The node's settings, SCHED_FIFO one level above the node's own."""
        rt = self.realtime
        return replace(rt, rt_priority=min(99, rt.rt_priority + 1) if rt.rt_priority else 0)
