"""Everything one run needs, from one params file (`SetupConfig`, `load_setup`): every
section read and checked together, with the rules across them (one rate for the graph, the
plant's timestep = 1 / rate_hz, the gains the inner loop can run at that rate)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..control.config import TASK_QP_KEYS, InnerLoopConfig, ReferenceConfig, TaskConfig
from ..core.fields import ConfigError, Fields
from ..core.params_file import deep_merge, default_config_path, load_params_file
from ..model.config import ModelConfig
from ..sim.config import SimBridgeConfig
from ..system.config import COMMON_KEYS, DEFAULT_RATE_HZ, GraphConfig


@dataclass(frozen=True)
class SetupConfig:
    """Everything one run needs, from one params file."""

    source: str
    rate_hz: float
    model: ModelConfig
    task: TaskConfig
    reference: ReferenceConfig
    inner_loop: InnerLoopConfig
    plant: dict[str, Any]  # validated by sim.PlantConfig.from_dict
    bridge: dict[str, Any]
    tick: str = "compiled"  # the `/**` section's (`GraphConfig.tick`)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


def load_setup(path: Path | str | None = None,
               overrides: Mapping[str, Mapping[str, Any]] | None = None) -> SetupConfig:
    """Load and validate a params file; `overrides` = {node: nested params} merged on top."""
    path = Path(path) if path is not None else default_config_path()
    sections = load_params_file(path)
    for node, over in (overrides or {}).items():
        sections[node] = deep_merge(sections.get(node, sections["/**"]), over)
    src = str(path)
    qp = sections.get("task_qp", sections["/**"])
    il = sections.get("inner_loop", sections["/**"])
    br = sections.get("sim_bridge", sections["/**"])
    common = Fields(sections["/**"], src, "/**.")
    common.known(*COMMON_KEYS)
    Fields(qp, src, "task_qp.").known(*TASK_QP_KEYS)
    graph = GraphConfig.from_dict(sections["/**"], src, "/**.")
    rate_hz = graph.rate_hz
    # Cross-field rules, before any process starts: one rate for the whole graph, and the
    # plant steps at it.
    for name, sec in sections.items():
        if name in ("/**", "recorder", "kortex_bridge"):
            continue
        r = GraphConfig.from_dict({"rate_hz": rate_hz, **sec}, src, f"{name}.").rate_hz
        if r != rate_hz:
            raise ConfigError(f"{src}: {name}.rate_hz: {r:g} Hz, but /** says {rate_hz:g} Hz: "
                              "the graph runs at one rate")
    SimBridgeConfig.from_dict(br, src, "sim_bridge.")
    plant = br.get("plant") or {}
    timestep = plant.get("timestep", 1.0 / DEFAULT_RATE_HZ) if isinstance(plant, Mapping) \
        else None
    if isinstance(timestep, int | float) and not isinstance(timestep, bool) \
            and abs(timestep * rate_hz - 1.0) > 1e-9:
        raise ConfigError(f"{src}: sim_bridge.plant.timestep: {timestep:g} s, but rate_hz is "
                          f"{rate_hz:g} Hz: the plant must step once a tick "
                          f"(timestep = 1 / rate_hz = {1.0 / rate_hz:g} s)")
    return SetupConfig(
        source=src,
        rate_hz=rate_hz,
        model=ModelConfig.from_dict(il.get("model", {}), src),
        task=TaskConfig.from_dict(qp.get("task", {}), src),
        reference=ReferenceConfig.from_dict(qp.get("reference", {}), src),
        inner_loop=InnerLoopConfig.from_dict(il, src, dt=1.0 / rate_hz),
        plant=dict(br.get("plant", {})),
        bridge=br,
        tick=graph.tick,
    )
