"""Typed, validated configuration read from ROS 2 params files (config/*.yaml).

A params file has one section per node (`sim_bridge`, `task_qp`, `inner_loop`, `recorder`,
`kortex_bridge`) and a wildcard section `/**` that every node gets. The headless run and the
ROS nodes read the same file through `node_params`, so there is one source for every gain;
its scalars are typed as rcl types them (`params_yaml`), so the file means the same to both.
Every check raises `ConfigError` naming the source and the dotted field, before anything
runs: an unknown section or field is refused, not ignored.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from .params_yaml import load_yaml
from .paths import config_file

T = TypeVar("T")
COMPENSATORS = ("ID", "PF", "ET")
HOME_Q = (0.0, 0.26179939, 3.14159265, -2.26892803, 0.0, 0.95993109, 1.57079633)
# Reflected rotor inertia Ir · 100² (kg m²) of the Gen3's drives (reference/README.md): the
# plant's armature and what the controller's model knows, one figure for both.
ROTOR_INERTIA = (0.40,) * 4 + (0.22,) * 3


class ConfigError(ValueError):
    """A configuration value is refused; the message names the source, field and reason."""


def default_config_path() -> Path:
    return config_file("gen3_sim.yaml")


#: The package's nodes: the sections a params file of ours may have, beside `/**`.
NODE_SECTIONS = ("sim_bridge", "task_qp", "inner_loop", "recorder", "kortex_bridge")
DEFAULT_RATE_HZ = 1000.0  # the control and plant rate (`rate_hz`; the plant's 1 ms step)


def load_params_file(path: Path | str | None = None) -> dict[str, dict[str, Any]]:
    """Read a ROS params file: {node name: parameters dict} (wildcard merged in). A section
    that is no node of ours (`inner_lop:`) is refused: its gains would be silently lost. A
    namespaced one (`arm1/inner_loop`) counts as its node."""
    path = Path(path) if path is not None else default_config_path()
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        raw = load_yaml(path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of node names to ros__parameters")
    wildcard = _section(raw.get("/**", {}), path, "/**")
    out: dict[str, dict[str, Any]] = {}
    for name, body in raw.items():
        if name == "/**":
            continue
        node = str(name).strip("/").rsplit("/", 1)[-1]
        if node not in NODE_SECTIONS:
            raise ConfigError(f"{path}: {name}: not a node of this package (known: "
                              f"{', '.join(NODE_SECTIONS)}, and /** for all)")
        out[node] = deep_merge(wildcard, _section(body, path, str(name)))
    out["/**"] = wildcard
    return out


def _section(body: Any, path: Path, name: str) -> dict[str, Any]:
    if not isinstance(body, dict) or not isinstance(body.get("ros__parameters", {}), dict):
        raise ConfigError(f"{path}: {name}: expected a 'ros__parameters' mapping")
    return dict(body.get("ros__parameters", {}))


def node_params(node: str, path: Path | str | None = None) -> dict[str, Any]:
    """The parameters one node gets from a params file (its section over the wildcard)."""
    sections = load_params_file(path)
    return sections.get(node, sections["/**"])


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'pf': {'k_mass': 15}} -> {'pf.k_mass': 15}: the names ROS parameters have."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def unflatten(d: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, v in d.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


# -- field readers ----------------------------------------------------------------------------
class Fields:
    """Reads typed fields from a nested dict, naming `source: dotted.field` in every error."""

    def __init__(self, d: Mapping[str, Any], source: str, prefix: str = "") -> None:
        self.d = d
        self.source = source
        self.prefix = prefix

    @classmethod
    def for_dataclass(cls, dc: type[T], d: Mapping[str, Any], source: str,
                      prefix: str = "") -> tuple[Fields, T]:
        """A reader for a section that holds exactly the dataclass `dc`'s fields (any other
        key is refused), and `dc()` whose values are the defaults."""
        f = cls(d, source, prefix)
        f.known(*(x.name for x in dataclasses.fields(dc)))  # type: ignore[arg-type]
        return f, dc()

    def sub(self, key: str) -> Fields:
        v = self.d.get(key, {})
        if v is None:  # `friction:` alone: the section with its defaults
            v = {}
        if not isinstance(v, Mapping):
            self.fail(key, f"expected a mapping, got {v!r}")
        return Fields(v, self.source, f"{self.prefix}{key}.")

    def fail(self, key: str, reason: str) -> None:
        raise ConfigError(f"{self.source}: {self.prefix}{key}: {reason}")

    def known(self, *keys: str) -> None:
        """Refuse a key that is not one of `keys`: a typo must not silently keep a default."""
        unknown = sorted(set(self.d) - set(keys))
        if unknown:
            self.fail(unknown[0], f"unknown field (known here: {', '.join(sorted(set(keys)))})")

    def number(self, key: str, default: float, *, positive: bool = False,
               nonneg: bool = False, lo: float | None = None, hi: float | None = None) -> float:
        v = self.d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(key, f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(key, f"must be finite, got {v}")
        if positive and v <= 0:
            self.fail(key, f"must be > 0, got {v}")
        if nonneg and v < 0:
            self.fail(key, f"must be >= 0, got {v}")
        if lo is not None and v < lo:
            self.fail(key, f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            self.fail(key, f"must be <= {hi}, got {v}")
        return v

    def integer(self, key: str, default: int, *, nonneg: bool = True,
                lo: int | None = None, hi: int | None = None) -> int:
        v = self.d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"expected an integer, got {v!r}")
        if nonneg and v < 0:
            self.fail(key, f"must be >= 0, got {v}")
        if lo is not None and v < lo:
            self.fail(key, f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            self.fail(key, f"must be <= {hi}, got {v}")
        return int(v)

    def vector(self, key: str, default: Any, n: int, *, positive: bool = False,
               nonneg: bool = False, broadcast: bool = True,
               hi: float | None = None) -> np.ndarray:
        v = self.d.get(key, default)
        items = list(v) if isinstance(v, list | tuple | np.ndarray) else [v]
        # "1.5" or true are no numbers (numpy would convert both)
        if any(isinstance(x, str | bytes | bool | np.bool_) or x is None for x in items):
            self.fail(key, f"expected {'a number or ' if broadcast else ''}a list of {n} "
                      f"numbers, got {v!r}")
        try:
            arr = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            self.fail(key, f"expected a number or a list of {n} numbers, got {v!r}")
        if arr.ndim == 0 and not broadcast:
            self.fail(key, f"expected a list of {n} numbers, got {v!r}")
        if arr.ndim == 0 and broadcast:
            arr = np.full(n, float(arr))
        if arr.shape != (n,):
            self.fail(key, f"expected {n} values, got shape {arr.shape} ({v!r})")
        if not np.all(np.isfinite(arr)):
            self.fail(key, f"must be finite, got {arr.tolist()}")
        if positive and np.any(arr <= 0):
            self.fail(key, f"must be > 0, got {arr.tolist()}")
        if nonneg and np.any(arr < 0):
            self.fail(key, f"must be >= 0, got {arr.tolist()}")
        if hi is not None and np.any(np.abs(arr) > hi):
            self.fail(key, f"must be within ±{hi:g}, got {arr.tolist()}")
        return arr

    def boolean(self, key: str, default: bool) -> bool:
        v = self.d.get(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"expected true or false, got {v!r}")
        return bool(v)

    def choice(self, key: str, default: str, choices: tuple[str, ...]) -> str:
        v = self.d.get(key, default)
        if v not in choices:
            self.fail(key, f"must be one of {list(choices)}, got {v!r}")
        return str(v)


# -- the configurations -------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelConfig:
    """What the controller's model knows: the reflected rotor inertia, or not."""

    rotor_inertia: bool = True
    armature: np.ndarray = field(default_factory=lambda: np.array(ROTOR_INERTIA))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> ModelConfig:
        f, dflt = Fields.for_dataclass(cls, d, source, "model.")
        return cls(
            rotor_inertia=f.boolean("rotor_inertia", dflt.rotor_inertia),
            armature=f.vector("armature", dflt.armature, 7, nonneg=True),
        )

    @property
    def model_armature(self) -> np.ndarray | None:
        return self.armature if self.rotor_inertia else None


@dataclass(frozen=True)
class TaskConfig:
    """The task-space QP (section V): Dp, Dd, posture task, limits."""

    dp: float = 60.0
    dd: float = 15.5
    posture_weight: float = 1e-4
    posture_kp: float = 10.0
    posture_kd: float = 6.3
    home_q: np.ndarray = field(default_factory=lambda: np.array(HOME_Q))
    orientation_weight: float = 0.0
    orientation_kp: float = 60.0
    orientation_kd: float = 15.5
    acceleration_limit: np.ndarray = field(
        default_factory=lambda: np.array([20.0] * 4 + [30.0] * 3)
    )
    velocity_horizon: float = 0.05
    torque_margin: float = 0.95

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> TaskConfig:
        f, dflt = Fields.for_dataclass(cls, d, source, "task.")
        # Gains bounded by what a 1 ms tick can integrate (Dd dt <= 1, Dp dt² <= 1 at 1 kHz).
        return cls(
            dp=f.number("dp", dflt.dp, positive=True, hi=1e6),
            dd=f.number("dd", dflt.dd, positive=True, hi=1e3),
            posture_weight=f.number("posture_weight", dflt.posture_weight, positive=True,
                                    hi=1e6),
            posture_kp=f.number("posture_kp", dflt.posture_kp, nonneg=True, hi=1e6),
            posture_kd=f.number("posture_kd", dflt.posture_kd, nonneg=True, hi=1e3),
            home_q=f.vector("home_q", dflt.home_q, 7, broadcast=False, hi=100.0),
            orientation_weight=f.number("orientation_weight", dflt.orientation_weight, nonneg=True,
                                        hi=1e6),
            orientation_kp=f.number("orientation_kp", dflt.orientation_kp, positive=True,
                                    hi=1e6),
            orientation_kd=f.number("orientation_kd", dflt.orientation_kd, positive=True,
                                    hi=1e3),
            acceleration_limit=f.vector("acceleration_limit", dflt.acceleration_limit, 7,
                                        positive=True, hi=1e4),
            velocity_horizon=f.number("velocity_horizon", dflt.velocity_horizon, positive=True,
                                      hi=1.0),
            torque_margin=f.number("torque_margin", dflt.torque_margin, positive=True, hi=1.0),
        )


@dataclass(frozen=True)
class ReferenceConfig:
    """Section V's vertical circle in the y–z plane, and how the run reaches it."""

    center: np.ndarray = field(default_factory=lambda: np.array([0.45, 0.0, 0.45]))
    radius: float = 0.25
    omega: float = 2.0
    settle_time: float = 0.5
    approach_time: float = 2.0
    ramp_time: float = 1.5
    periods: int = 2

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> ReferenceConfig:
        f, dflt = Fields.for_dataclass(cls, d, source, "reference.")
        return cls(
            center=f.vector("center", dflt.center, 3, broadcast=False, hi=2.0),
            radius=f.number("radius", dflt.radius, positive=True, hi=1.0),
            omega=f.number("omega", dflt.omega, positive=True, hi=50.0),
            settle_time=f.number("settle_time", dflt.settle_time, nonneg=True, hi=3600.0),
            approach_time=f.number("approach_time", dflt.approach_time, positive=True,
                                   hi=3600.0),
            ramp_time=f.number("ramp_time", dflt.ramp_time, positive=True, hi=3600.0),
            periods=f.integer("periods", dflt.periods, lo=1, hi=100_000),
        )


@dataclass(frozen=True)
class RealtimeConfig:
    """How a 1 kHz node's process is scheduled (`rt_priority`, `cpu_affinity`, `defer_gc`:
    parameters of every node, README "Real-time priority on a robot PC").

    rt_priority: SCHED_FIFO priority 1..99 of the node's threads, 0 for the normal
    scheduler; cpu_affinity: the CPUs they may run on, a Linux CPU list ("2", "2,3", "1-3"),
    "" for any; defer_gc: the garbage collector frozen after start-up and run only between
    ticks, never inside one.
    """

    rt_priority: int = 0
    cpu_affinity: str = ""
    defer_gc: bool = True

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> RealtimeConfig:
        f = Fields(d, source)
        dflt = cls()
        prio = f.integer("rt_priority", dflt.rt_priority)
        if prio > 99:
            f.fail("rt_priority", f"SCHED_FIFO priorities are 1..99 (0: off), got {prio}")
        cpus = d.get("cpu_affinity", dflt.cpu_affinity)
        if not isinstance(cpus, str):
            f.fail("cpu_affinity", f"expected a CPU list such as \"1\" or \"2-3\", got {cpus!r}")
        try:
            parse_cpu_list(cpus)
        except ValueError as exc:
            f.fail("cpu_affinity", str(exc))
        return cls(rt_priority=prio, cpu_affinity=cpus.strip(),
                   defer_gc=f.boolean("defer_gc", dflt.defer_gc))

    @property
    def cpus(self) -> set[int]:
        return parse_cpu_list(self.cpu_affinity)


def parse_cpu_list(text: str) -> set[int]:
    """A Linux CPU list ("0", "1,3", "2-3", "0-1,4") as a set; "" is the empty set."""
    out: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        if not (lo.isdigit() and (not sep or hi.isdigit())):
            raise ValueError(f"not a CPU list: {text!r} (expected e.g. \"1\", \"0,2\", \"2-3\")")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"not a CPU list: {text!r} ({part}: the range runs backwards)")
        out.update(range(a, b + 1))
    return out


REALTIME_KEYS = tuple(f.name for f in dataclasses.fields(RealtimeConfig))
# What the inner loop's section may hold: its own fields, the wildcard's, and ROS's own.
COMMON_KEYS = ("use_sim_time", "rate_hz", "model", "stepping", *REALTIME_KEYS)
INNER_LOOP_KEYS = (*COMMON_KEYS, "compensator", "pf", "et", "switch_blend_time",
                   "max_state_age", "max_acceleration_age", "fallback_damping",
                   "publish_float64_array")
#: lockstep: the bridge waits for the command answering each state (deterministic); realtime:
#: a 1 kHz wall clock, and the inner loop answers each state at once with the latest q̈c.
STEPPINGS = ("lockstep", "realtime")
TASK_QP_KEYS = (*COMMON_KEYS, "task", "reference")


#: The joint-space inertia of a Gen3 is at least its smallest reflected rotor inertia on every
#: axis (the drives are there whether the model knows them or not), kg m²: what bounds PF's
#: rate per tick below.
M_MIN_EIGENVALUE = min(ROTOR_INERTIA)
#: The most a gain may change its loop's error in one tick (1: a first-order decay that never
#: overshoots; 2 is the edge of divergence).
MAX_TICK_GAIN = 1.0


def check_loop_gains(k_mass: Any, k_identity: Any, et_lambda: Any, dt: float | None,
                     source: str = "<config>") -> tuple[float, float, np.ndarray]:
    """PF's K = k_mass M + k_identity I (eq. 36) and ET's Λ (eq. 6), checked for what the
    loop can run at its period dt (s; None: sign and finiteness only). Returns (a, b, Λ (7,)).

    ET: the residual's error follows e_k = (1 − Λ dt) e_(k−1) (eq. 7 with the tick's explicit
    step), so Λ_i dt ≤ 1. PF: s_(k+1) = (I − dt M⁻¹ (C + K)) s_k (eq. 12, C aside), and
    M⁻¹ K = a I + b M⁻¹ has rates up to a + b / λmin(M), so dt (a + b / λmin(M)) ≤ 1 with
    λmin(M) ≥ M_MIN_EIGENVALUE. Both are MAX_TICK_GAIN; the paper's gains use 1.5 % and 6 % of
    it at 1 kHz.
    """
    def fail(field: str, why: str) -> None:
        raise ConfigError(f"{source}: {field}: {why}")

    vals = {}
    for name, v in (("pf.k_mass", k_mass), ("pf.k_identity", k_identity)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            fail(name, f"expected a finite number, got {v!r}")
        if v < 0:
            fail(name, f"must be >= 0, got {v}")
        vals[name] = float(v)
    a, b = vals["pf.k_mass"], vals["pf.k_identity"]
    if a <= 0 and b <= 0:
        fail("pf.k_mass", "K = k_mass M + k_identity I must be positive definite (not both 0): "
             f"got k_mass={a}, k_identity={b}")
    if isinstance(et_lambda, str | bool) or (isinstance(et_lambda, list | tuple) and any(
            isinstance(x, str | bool) for x in et_lambda)):
        fail("et.lambda", f"expected numbers, got {et_lambda!r}")
    try:
        lam = np.asarray(et_lambda, dtype=float)
    except (TypeError, ValueError):
        fail("et.lambda", f"expected 1 or 7 numbers, got {et_lambda!r}")
    if lam.ndim == 0:
        lam = np.full(7, float(lam))
    if lam.shape != (7,):
        fail("et.lambda", f"expected 1 or 7 values, got shape {lam.shape}")
    if not np.all(np.isfinite(lam)) or np.any(lam <= 0):
        fail("et.lambda", f"every entry must be > 0 and finite, got {lam.tolist()}")
    if dt is not None:
        if float(lam.max()) * dt > MAX_TICK_GAIN:
            fail("et.lambda", f"Λ dt must be <= {MAX_TICK_GAIN:g} at the loop's {1 / dt:g} Hz "
                 f"(the residual's discrete filter, eq. 7), so Λ <= {MAX_TICK_GAIN / dt:g} 1/s;"
                 f" got {float(lam.max()):g}")
        rate = a + b / M_MIN_EIGENVALUE
        if rate * dt > MAX_TICK_GAIN:
            fail("pf.k_mass", f"dt (k_mass + k_identity / {M_MIN_EIGENVALUE:g} kg m²) must be "
                 f"<= {MAX_TICK_GAIN:g} at {1 / dt:g} Hz (PF's s decays by that per tick, eq. "
                 f"12): got {rate * dt:.3g} with k_mass={a:g}, k_identity={b:g}")
    return a, b, lam


@dataclass(frozen=True)
class InnerLoopConfig:
    """The inner torque loop: which compensator, and the gains of each (eqs. 4, 6, 36, 37)."""

    compensator: str = "PF"
    k_mass: float = 15.0
    k_identity: float = 10.0
    et_lambda: np.ndarray = field(default_factory=lambda: np.full(7, 15.0))
    switch_blend_time: float = 0.02
    max_state_age: float = 0.005  # s: an older joint state is not answered
    max_acceleration_age: float = 0.020  # s: real time, an older q̈c gives the safe command
    fallback_damping: float = 5.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>",
                  dt: float | None = None) -> InnerLoopConfig:
        """The `inner_loop` section; with the loop's period dt (s) the gains are checked for
        what it can run (`check_loop_gains`)."""
        f = Fields(d, source)
        dflt = cls()
        f.known(*INNER_LOOP_KEYS)
        pf = f.sub("pf")
        pf.known("k_mass", "k_identity")
        et = f.sub("et")
        et.known("lambda")
        k_mass, k_identity, lam = check_loop_gains(
            pf.d.get("k_mass", dflt.k_mass), pf.d.get("k_identity", dflt.k_identity),
            et.d.get("lambda", dflt.et_lambda), dt, source)
        return cls(
            compensator=f.choice("compensator", dflt.compensator, COMPENSATORS),
            k_mass=k_mass,
            k_identity=k_identity,
            et_lambda=lam,
            switch_blend_time=f.number("switch_blend_time", dflt.switch_blend_time, nonneg=True,
                                       hi=10.0),
            max_state_age=f.number("max_state_age", dflt.max_state_age, positive=True,
                                   hi=1.0),
            max_acceleration_age=f.number("max_acceleration_age", dflt.max_acceleration_age,
                                          nonneg=True, hi=1.0),
            fallback_damping=f.number("fallback_damping", dflt.fallback_damping, nonneg=True,
                                      hi=1000.0),
        )


@dataclass(frozen=True)
class BridgeParams:
    """The sim bridge's own parameters (the `sim_bridge` section), validated."""

    stepping: str = "lockstep"
    watchdog_timeout: float = 0.010  # s without an answering command -> safe hold
    dead_graph_timeout: float = 0.5  # s (wall), lockstep: no answer that long -> the graph
    #   is gone, and the plant steps on unanswered (the watchdog counts those steps)
    hold_damping: float = InnerLoopConfig.fallback_damping  # N m s/rad, the safe command's
    duration: float = 0.0  # s of sim time, 0: until stopped
    wait_for_subscribers: int = 0  # /joint_states subscribers before the first state
    start_delay: float = 0.0  # s (wall) after that

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>",
                  prefix: str = "") -> BridgeParams:
        """The `sim_bridge` section (its `plant` is `sim.PlantConfig`'s); unknown keys are
        refused."""
        f = Fields(d, source, prefix)
        f.known(*COMMON_KEYS, "plant", *(x.name for x in dataclasses.fields(cls)))
        return cls(
            stepping=f.choice("stepping", "lockstep", STEPPINGS),
            watchdog_timeout=f.number("watchdog_timeout", cls.watchdog_timeout, positive=True,
                                      hi=10.0),
            dead_graph_timeout=f.number("dead_graph_timeout", cls.dead_graph_timeout,
                                        positive=True, hi=60.0),
            hold_damping=f.number("hold_damping", cls.hold_damping, nonneg=True),
            duration=f.number("duration", 0.0, nonneg=True),
            wait_for_subscribers=f.integer("wait_for_subscribers", 0),
            start_delay=f.number("start_delay", 0.0, nonneg=True),
        )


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
    rate_hz = common.number("rate_hz", DEFAULT_RATE_HZ, lo=100.0, hi=10000.0)
    # Cross-field rules, before any process starts: one rate for the whole graph, and the
    # plant steps at it.
    for name, sec in sections.items():
        if name in ("/**", "recorder", "kortex_bridge"):
            continue
        r = Fields(sec, src, f"{name}.").number("rate_hz", rate_hz, lo=100.0, hi=10000.0)
        if r != rate_hz:
            raise ConfigError(f"{src}: {name}.rate_hz: {r:g} Hz, but /** says {rate_hz:g} Hz: "
                              "the graph runs at one rate")
    BridgeParams.from_dict(br, src, "sim_bridge.")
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
    )
