"""What every node's section holds beside its own fields: the graph's rate and stepping
(`GraphConfig`, the `/**` section's own fields), how the node's process is scheduled
(`RealtimeConfig`, read by `realtime`), and the keys any section may have for them
(`COMMON_KEYS`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..core.fields import Fields, param, param_names, read_fields

DEFAULT_RATE_HZ = 1000.0  # the control and plant rate (`rate_hz`; the plant's 1 ms step)

#: lockstep: the bridge waits for the command answering each state (deterministic); realtime:
#: a 1 kHz wall clock, and the inner loop answers each state at once with the latest q̈c.
STEPPINGS = ("lockstep", "realtime")
#: compiled: a controller tick's arithmetic by numba kernels (control/tick_kernels.py, the
#: same numbers); numpy: by the numpy code, their oracle.
TICKS = ("compiled", "numpy")


@dataclass(frozen=True)
class GraphConfig:
    """What every node of the graph shares: the `/**` section's own fields."""

    rate_hz: float = param(DEFAULT_RATE_HZ, lo=100.0, hi=10000.0,
                           doc="Hz: the control and plant rate (the plant steps once a tick)")
    stepping: str = param("lockstep", choices=STEPPINGS,
                          doc="lockstep: the bridge steps once the command answering its state "
                              "is there (deterministic); realtime: a wall-clock tick, the "
                              "inner loop answering each state at once with the latest q̈c")
    tick: str = param("compiled", choices=TICKS,
                      doc="how the task QP and the inner loop compute a tick: compiled "
                          "(numba kernels, compiled once by `ktc warmup`) or numpy (the plain "
                          "code they are checked against; the same numbers)")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>",
                  prefix: str = "") -> GraphConfig:
        """The fields from a node's section (other keys are the node's own)."""
        return cls(**read_fields(cls, Fields(d, source, prefix)))


@dataclass(frozen=True)
class RealtimeConfig:
    """How a 1 kHz node's process is scheduled (parameters of every node, README "Real
    time: spin path, scheduling, transport")."""

    rt_priority: int = param(0, custom=True, lo=0, hi=99,
                             doc="SCHED_FIFO priority 1..99 of the node's threads, 0 for the "
                                 "normal scheduler")
    cpu_affinity: str = param("", custom=True,
                              doc="the CPUs the node's threads may run on, a Linux CPU list "
                                  "(\"2\", \"2,3\", \"1-3\"); \"\" for any")
    defer_gc: bool = param(True, doc="the garbage collector frozen after start-up and run "
                                     "only between ticks, never inside one")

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
        return cls(rt_priority=prio, cpu_affinity=cpus.strip(), **read_fields(cls, f))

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


REALTIME_KEYS = param_names(RealtimeConfig)
# What every node's section may hold beside its own fields: the wildcard's, and ROS's own.
COMMON_KEYS = ("use_sim_time", *param_names(GraphConfig), "model", *REALTIME_KEYS)
