"""What the simulated Gen3 adds to the controller's rigid-body model, validated.

`PlantConfig.from_dict` reads the `plant` section of a YAML file (scalars or 7-lists for
per-joint values) and refuses bad input with a `PlantConfigError` whose message names the
source and the field, e.g.::

    config/gen3_sim.yaml: plant.friction.coulomb: must be >= 0, got [-1.0, ...]

All values are SI: s, N m, N m s/rad, kg m², kg, m, rad, rad/s.

The default drive-train figures (friction, reflected rotor inertia) are those of the paper's
authors' mc_rtc Kinova integration (`mc_kinova`/`mc_kortex`); Kinova publishes none.
README.md ("The plant, and what the controller's model knows") lists them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..config import (  # one figure each for plant and controller
    DEFAULT_RATE_HZ,
    HOME_Q,
    ROTOR_INERTIA,
    ConfigError,
    Fields,
)
from ..gen3 import NV

#: Kinova's (and MuJoCo Menagerie's) "home" pose, rad.
DEFAULT_COULOMB: tuple[float, ...] = (3.0,) * 4 + (1.25,) * 3  # N m
DEFAULT_VISCOUS: tuple[float, ...] = (2.416,) * 4 + (1.1,) * 3  # N m s/rad
DEFAULT_ARMATURE: tuple[float, ...] = ROTOR_INERTIA  # kg m², Ir * 100²
ZEROS7: tuple[float, ...] = (0.0,) * NV

#: Integrators accepted. RK4 is left out: the plant splits each step (mj_step1/mj_step2) to
#: apply the tool wrench at the current tool position, and MuJoCo's RK4 does not support it.
INTEGRATORS: tuple[str, ...] = ("implicitfast", "implicit", "euler")
PREFILLS: tuple[str, ...] = ("gravity", "zero")


#: A refused plant value: the package's one configuration error (the message names the
#: source and the field).
PlantConfigError = ConfigError


# -- nested sections -----------------------------------------------------------------------
@dataclass(frozen=True)
class FrictionConfig:
    """Joint friction: Coulomb (MuJoCo `frictionloss`) and viscous (joint `damping`)."""

    enabled: bool = True
    coulomb: tuple[float, ...] = DEFAULT_COULOMB  # (7,) N m
    viscous: tuple[float, ...] = DEFAULT_VISCOUS  # (7,) N m s/rad


@dataclass(frozen=True)
class ArmatureConfig:
    """Reflected rotor inertia added to each joint's diagonal of M (MuJoCo `armature`)."""

    enabled: bool = True
    values: tuple[float, ...] = DEFAULT_ARMATURE  # (7,) kg m²


@dataclass(frozen=True)
class PayloadConfig:
    """A point-like mass rigidly held by the tool, left out of the controller's model.

    `offset` is where its centre of mass sits, in the tool frame (m). mass = 0: no payload.
    """

    mass: float = 0.0  # kg
    offset: tuple[float, ...] = (0.0, 0.0, 0.0)  # (3,) m, tool frame

    @property
    def enabled(self) -> bool:
        return self.mass > 0.0


@dataclass(frozen=True)
class DisturbanceConfig:
    """Constant external loads.

    joint_torque (7,) N m is added at the joints; tool_wrench (6,) = [force N; torque N m]
    in world axes acts at the tool point (so it enters the joints as Jᵀ w).
    """

    joint_torque: tuple[float, ...] = ZEROS7
    tool_wrench: tuple[float, ...] = (0.0,) * 6

    @property
    def enabled(self) -> bool:
        return any(self.joint_torque) or any(self.tool_wrench)


@dataclass(frozen=True)
class NoiseConfig:
    """Gaussian noise on the measured state only (the physics never sees it)."""

    position_std: tuple[float, ...] = ZEROS7  # (7,) rad
    velocity_std: tuple[float, ...] = ZEROS7  # (7,) rad/s
    seed: int = 0

    @property
    def enabled(self) -> bool:
        return any(self.position_std) or any(self.velocity_std)


@dataclass(frozen=True)
class DelayConfig:
    """Command-to-torque delay, in plant steps (a real Gen3 answers ~3-5 ms late).

    `prefill` is what the delay line holds after a reset: "gravity" (the torque that holds
    the arm at the reset pose, what the robot's own controller applied before torque mode
    took over) or "zero".
    """

    ticks: int = 0
    prefill: str = "gravity"


@dataclass(frozen=True)
class PlantConfig:
    """Everything the MuJoCo plant needs beyond the URDF. Frozen: build a new one to change.

    Use `dataclasses.replace` (nested) or `from_dict` to derive variants.
    """

    timestep: float = 1.0 / DEFAULT_RATE_HZ  # s
    integrator: str = "implicitfast"  # viscous damping is then integrated implicitly
    friction: FrictionConfig = field(default_factory=FrictionConfig)
    armature: ArmatureConfig = field(default_factory=ArmatureConfig)
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    delay: DelayConfig = field(default_factory=DelayConfig)
    initial_q: tuple[float, ...] = HOME_Q  # (7,) rad

    # -- constructors ----------------------------------------------------------------------
    @classmethod
    def ideal(cls, **overrides: Any) -> PlantConfig:
        """The rigid-body plant alone: no friction, armature, payload, disturbance, noise or
        delay. It must then match the controller's model exactly (the cross-check)."""
        base = cls(
            friction=FrictionConfig(enabled=False),
            armature=ArmatureConfig(enabled=False),
            payload=PayloadConfig(),
            disturbance=DisturbanceConfig(),
            noise=NoiseConfig(),
            delay=DelayConfig(ticks=0, prefill="zero"),
        )
        return replace_config(base, **overrides) if overrides else base

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, source: str = "<config>") -> PlantConfig:
        """Validate the `plant` section `d` (missing keys take the defaults; unknown ones are
        refused; every figure within physical bounds)."""
        if d is None:
            d = {}
        if not isinstance(d, Mapping):
            raise PlantConfigError(f"{source}: plant: expected a mapping, got {d!r}")
        f, dflt = Fields.for_dataclass(cls, d, source, "plant.")

        def section(name: str, dc: type) -> Fields:
            sub = f.sub(name)
            sub.known(*(x.name for x in dataclasses.fields(dc)))
            return sub

        fr, ar = section("friction", FrictionConfig), section("armature", ArmatureConfig)
        pl, di = section("payload", PayloadConfig), section("disturbance", DisturbanceConfig)
        no, de = section("noise", NoiseConfig), section("delay", DelayConfig)
        vec = _vector
        return cls(
            timestep=f.number("timestep", dflt.timestep, positive=True, hi=0.1),
            integrator=f.choice("integrator", dflt.integrator, INTEGRATORS),
            friction=FrictionConfig(
                enabled=fr.boolean("enabled", dflt.friction.enabled),
                coulomb=vec(fr, "coulomb", dflt.friction.coulomb, nonneg=True, hi=100.0),
                viscous=vec(fr, "viscous", dflt.friction.viscous, nonneg=True, hi=1000.0)),
            armature=ArmatureConfig(
                enabled=ar.boolean("enabled", dflt.armature.enabled),
                values=vec(ar, "values", dflt.armature.values, nonneg=True, hi=100.0)),
            payload=PayloadConfig(
                mass=pl.number("mass", dflt.payload.mass, nonneg=True, hi=MAX_PAYLOAD),
                offset=vec(pl, "offset", dflt.payload.offset, n=3, broadcast=False, hi=1.0)),
            disturbance=DisturbanceConfig(
                joint_torque=vec(di, "joint_torque", dflt.disturbance.joint_torque,
                                 hi=1000.0),
                tool_wrench=vec(di, "tool_wrench", dflt.disturbance.tool_wrench, n=6,
                                broadcast=False, hi=1e4)),
            noise=NoiseConfig(
                position_std=vec(no, "position_std", dflt.noise.position_std, nonneg=True,
                                 hi=1.0),
                velocity_std=vec(no, "velocity_std", dflt.noise.velocity_std, nonneg=True,
                                 hi=10.0),
                seed=no.integer("seed", dflt.noise.seed)),
            delay=DelayConfig(
                ticks=de.integer("ticks", dflt.delay.ticks, hi=1000),
                prefill=de.choice("prefill", dflt.delay.prefill, PREFILLS)),
            initial_q=vec(f, "initial_q", dflt.initial_q, broadcast=False, hi=100.0),
        )

    @classmethod
    def from_yaml(cls, path: Path | str, section: str = "plant") -> PlantConfig:
        """Read `section` from a YAML file, at the top level or under a ROS params-file node
        (`<node>: ros__parameters: plant: ...`)."""
        import yaml  # lazy: only file loading needs it

        from ..params_yaml import load_yaml

        path = Path(path)
        try:
            doc = load_yaml(path) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise PlantConfigError(f"{path}: cannot read the plant config: {exc}") from exc
        if not isinstance(doc, Mapping):
            raise PlantConfigError(f"{path}: expected a mapping at the top level")
        if section in doc:
            return cls.from_dict(doc[section], source=str(path))
        for node in doc.values():
            params = node.get("ros__parameters") if isinstance(node, Mapping) else None
            if isinstance(params, Mapping) and section in params:
                return cls.from_dict(params[section], source=str(path))
        raise PlantConfigError(f"{path}: {section}: section missing")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists, not tuples) that `from_dict` accepts back."""

        def plain(x: Any) -> Any:
            if isinstance(x, dict):
                return {k: plain(v) for k, v in x.items()}
            if isinstance(x, tuple):
                return [plain(v) for v in x]
            return x

        return plain(asdict(self))


def replace_config(cfg: PlantConfig, **overrides: Any) -> PlantConfig:
    """`from_dict(cfg.to_dict() | overrides)`, with nested dicts merged and all checks run.

    Example: ``replace_config(PlantConfig.ideal(), payload={"mass": 1.25})``.
    """

    def merge(a: dict, b: Mapping) -> dict:
        out = dict(a)
        for k, v in b.items():
            out[k] = (
                merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
            )
        return out

    return PlantConfig.from_dict(merge(cfg.to_dict(), overrides), source="<replace_config>")


# -- validation: the package's one field reader (config.Fields), with physical bounds ------------
MAX_PAYLOAD = 20.0  # kg: a Gen3 carries 4 (2 at full speed); more is allowed in simulation only


def _vector(f: Fields, key: str, default: tuple[float, ...], n: int = NV,
            **bounds: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in f.vector(key, default, n, **bounds))
