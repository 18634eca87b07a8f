"""What the simulated Gen3 adds to the controller's rigid-body model, validated.

`PlantConfig.from_dict` reads the `plant` section of a YAML file (scalars or 7-lists for
per-joint values) and refuses bad input with a `PlantConfigError` whose message names the
source and the field, e.g.::

    config/gen3_sim.yaml: plant.friction.coulomb: must be >= 0, got [-1.0, ...]

All values are SI: s, N m, N m s/rad, kg m², kg, m, rad, rad/s.

The default drive-train figures (friction, reflected rotor inertia) are those of the paper's
authors' mc_rtc Kinova integration (`mc_kinova`/`mc_kortex`); Kinova publishes none.
See /work/shared/reference/README.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..config import HOME_Q, ROTOR_INERTIA  # one figure each for plant and controller

NV = 7

#: Kinova's (and MuJoCo Menagerie's) "home" pose, rad.
DEFAULT_COULOMB: tuple[float, ...] = (3.0,) * 4 + (1.25,) * 3  # N m
DEFAULT_VISCOUS: tuple[float, ...] = (2.416,) * 4 + (1.1,) * 3  # N m s/rad
DEFAULT_ARMATURE: tuple[float, ...] = ROTOR_INERTIA  # kg m², Ir * 100²
ZEROS7: tuple[float, ...] = (0.0,) * NV

#: Integrators accepted. RK4 is left out: the plant splits each step (mj_step1/mj_step2) to
#: apply the tool wrench at the current tool position, and MuJoCo's RK4 does not support it.
INTEGRATORS: tuple[str, ...] = ("implicitfast", "implicit", "euler")
PREFILLS: tuple[str, ...] = ("gravity", "zero")


class PlantConfigError(ValueError):
    """A plant configuration value is refused; the message names the source and the field."""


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

    timestep: float = 0.001  # s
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
        """Validate the `plant` section `d` (missing keys take the defaults)."""
        r = _Reader(source, "plant")
        d = r.mapping(d if d is not None else {}, "")
        r.known(d, "", _SCHEMA)
        return _build(cls, d, r, defaults=cls())

    @classmethod
    def from_yaml(cls, path: Path | str, section: str = "plant") -> PlantConfig:
        """Read `section` from a YAML file, at the top level or under a ROS params-file node
        (`<node>: ros__parameters: plant: ...`)."""
        import yaml  # lazy: only file loading needs it

        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text()) or {}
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


# -- validation ----------------------------------------------------------------------------
# Each leaf: (kind, extra). Kinds: "float" scalar, "vec" n-vector (scalar broadcast if
# per_joint), "bool", "int", "choice".
_SCHEMA: dict[str, Any] = {
    "timestep": ("float", {"gt": 0.0, "le": 0.1}),
    "integrator": ("choice", INTEGRATORS),
    "friction": {
        "enabled": ("bool", None),
        "coulomb": ("vec", {"n": NV, "ge": 0.0}),
        "viscous": ("vec", {"n": NV, "ge": 0.0}),
    },
    "armature": {
        "enabled": ("bool", None),
        "values": ("vec", {"n": NV, "ge": 0.0}),
    },
    "payload": {
        "mass": ("float", {"ge": 0.0}),
        "offset": ("vec", {"n": 3, "broadcast": False}),
    },
    "disturbance": {
        "joint_torque": ("vec", {"n": NV}),
        "tool_wrench": ("vec", {"n": 6, "broadcast": False}),
    },
    "noise": {
        "position_std": ("vec", {"n": NV, "ge": 0.0}),
        "velocity_std": ("vec", {"n": NV, "ge": 0.0}),
        "seed": ("int", {"ge": 0}),
    },
    "delay": {
        "ticks": ("int", {"ge": 0, "le": 1000}),
        "prefill": ("choice", PREFILLS),
    },
    "initial_q": ("vec", {"n": NV, "broadcast": False}),
}


class _Reader:
    """Checks values and formats errors as '<source>: <dotted field>: <reason>'."""

    def __init__(self, source: str, root: str) -> None:
        self.source = source
        self.root = root

    def path(self, key: str) -> str:
        return f"{self.root}.{key}" if key else self.root

    def fail(self, key: str, why: str) -> PlantConfigError:
        return PlantConfigError(f"{self.source}: {self.path(key)}: {why}")

    def mapping(self, value: Any, key: str) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a mapping, got {value!r}")
        return value

    def known(self, d: Mapping[str, Any], key: str, schema: Mapping[str, Any]) -> None:
        # Refuse unknown keys: a typo ("coloumb") would otherwise silently keep the default.
        unknown = sorted(str(k) for k in d if k not in schema)
        if unknown:
            prefix = f"{key}." if key else ""
            raise self.fail(
                prefix + unknown[0], f"unknown field (known: {', '.join(sorted(schema))})"
            )

    def real(self, value: Any, key: str) -> float:
        # bool is an int in Python: `true` for a mass is a mistake, not 1.0.
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {value!r}")
        return x

    def check_bounds(
        self, xs: tuple[float, ...], key: str, opts: Mapping[str, Any], shown: Any
    ) -> None:
        if "ge" in opts and any(x < opts["ge"] for x in xs):
            raise self.fail(key, f"must be >= {opts['ge']:g}, got {shown}")
        if "gt" in opts and any(x <= opts["gt"] for x in xs):
            raise self.fail(key, f"must be > {opts['gt']:g}, got {shown}")
        if "le" in opts and any(x > opts["le"] for x in xs):
            raise self.fail(key, f"must be <= {opts['le']:g}, got {shown}")

    def leaf(self, value: Any, key: str, spec: tuple[str, Any]) -> Any:
        kind, opts = spec
        if kind == "bool":
            if not isinstance(value, bool):
                raise self.fail(key, f"must be true or false, got {value!r}")
            return value
        if kind == "choice":
            if value not in opts:
                raise self.fail(key, f"must be one of {list(opts)}, got {value!r}")
            return value
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(key, f"must be an integer, got {value!r}")
            self.check_bounds((value,), key, opts, value)
            return int(value)
        if kind == "float":
            x = self.real(value, key)
            self.check_bounds((x,), key, opts, value)
            return x
        # vec
        n = opts["n"]
        if isinstance(value, (list, tuple)):
            if len(value) != n:
                raise self.fail(key, f"must have {n} entries, got {len(value)}: {list(value)}")
            xs = tuple(self.real(v, f"{key}[{i}]") for i, v in enumerate(value))
        elif opts.get("broadcast", True) and not isinstance(value, (str, bytes, Mapping)):
            xs = (self.real(value, key),) * n  # a scalar means "the same on every joint"
        else:
            raise self.fail(key, f"must be a list of {n} numbers, got {value!r}")
        self.check_bounds(xs, key, opts, list(value) if isinstance(value, (list, tuple)) else value)
        return xs


def _build(cls: type, d: Mapping[str, Any], r: _Reader, defaults: Any, key: str = "") -> Any:
    """Instantiate dataclass `cls` from `d`, recursing into nested sections."""
    schema = _SCHEMA
    for part in filter(None, key.split(".")):
        schema = schema[part]
    kwargs: dict[str, Any] = {}
    for name, spec in schema.items():
        sub = f"{key}.{name}" if key else name
        if isinstance(spec, dict):
            default = getattr(defaults, name)
            value = d.get(name)
            value = r.mapping({} if value is None else value, sub)  # `friction:` alone = {}
            r.known(value, sub, spec)
            kwargs[name] = _build(type(default), value, r, default, sub)
        elif name in d:
            kwargs[name] = r.leaf(d[name], sub, spec)
    return cls(**kwargs)
