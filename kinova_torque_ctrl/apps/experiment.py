"""Section V's protocol, headless: the MuJoCo plant driven by the very objects the ROS nodes
wrap (TaskController, InnerLoop), without ROS transport; the run is written to a bag with
the graph's topics and the tracking error is reported over the tracking phase.

Protocol: settle at home (the reference holds the start pose), a minimum-jerk move to the
circle's start, a ramp of the angular speed, then N periods of the circle; RMSE per axis over
the N periods only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..bag import (
    BEST_EFFORT_QOS,
    BagWriter,
    QosProfile,
    check_bag_dir,
    check_bag_name,
)
from ..control import InnerLoop, TaskController
from ..core.fields import ConfigError
from ..core.params_file import deep_merge
from ..interfaces import messages as m
from ..model import RobotModel
from ..model.tool_wrench import quaternion_xyzw
from ..sim.plant import MujocoPlant
from ..sim.plant_config import PlantConfig
from .config import SetupConfig, load_setup
from .run_description import PROTOCOL_METADATA, RunDescription
from .tick_recorder import TickRecorder

# The latched topics (/task/phase: on change only, late joiners need the last value).
LATCHED_QOS = QosProfile(reliability=m.LATCHED_QOS.reliability,
                         durability=m.LATCHED_QOS.durability, depth=m.LATCHED_QOS.depth)


@dataclass
class RunOptions:
    """What a user sets on the command line (None: the config file's value)."""

    compensator: str | None = None
    payload_kg: float | None = None
    periods: int | None = None
    pf: Mapping[str, float] | None = None
    et_lambda: float | list[float] | None = None
    plant: Mapping[str, Any] | None = None  # extra plant overrides (tests, studies)
    # {node: nested params} merged over all of the above (`ktc sweep`: any config field)
    params: Mapping[str, Mapping[str, Any]] | None = None

    def overrides(self) -> dict[str, dict[str, Any]]:
        inner: dict[str, Any] = {}
        if self.compensator is not None:
            inner["compensator"] = self.compensator
        if self.pf:
            inner["pf"] = dict(self.pf)
        if self.et_lambda is not None:
            inner["et"] = {"lambda": self.et_lambda}
        plant: dict[str, Any] = dict(self.plant or {})
        if self.payload_kg is not None:
            if not np.isfinite(self.payload_kg) or self.payload_kg < 0:
                raise ConfigError(f"--payload: must be >= 0 kg, got {self.payload_kg}")
            plant = deep_merge(plant, {"payload": {"mass": float(self.payload_kg)}})
        qp: dict[str, Any] = {}
        if self.periods is not None:
            if self.periods < 1:
                raise ConfigError(f"--periods: must be >= 1, got {self.periods}")
            qp["reference"] = {"periods": int(self.periods)}
        out = {"inner_loop": inner, "sim_bridge": {"plant": plant}, "task_qp": qp}
        return deep_merge(out, self.params) if self.params else out


@dataclass
class RunResult:
    compensator: str
    payload_kg: float
    rmse_mm: dict[str, float]
    max_error_mm: float
    bag: str | None
    sim_time_s: float
    wall_time_s: float
    fallbacks: int
    qp_failures: int
    saturated_ticks: int
    t: np.ndarray = field(repr=False)
    reference: np.ndarray = field(repr=False)  # (N, 3) m
    position: np.ndarray = field(repr=False)  # (N, 3) m, from the measured joints
    tracking: np.ndarray = field(repr=False)  # (N,) bool
    # What the plant measured that no bag topic holds: the wall's largest force and the energy
    # put into it, the loads' work on the arm (`MujocoPlant.plant_metrics`).
    plant_metrics: dict[str, float] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        return {
            "compensator": self.compensator,
            "payload_kg": self.payload_kg,
            "rmse_mm": self.rmse_mm,
            "max_error_mm": self.max_error_mm,
            "bag": self.bag,
        }


def rmse_mm(reference: np.ndarray, position: np.ndarray) -> tuple[dict[str, float], float]:
    """Per-axis RMSE and the largest error norm, both in mm, of (N, 3) arrays in m."""
    err = position - reference
    rms = np.sqrt(np.mean(err**2, axis=0)) * 1000
    return ({"x": float(rms[0]), "y": float(rms[1]), "z": float(rms[2])},
            float(np.max(np.linalg.norm(err, axis=1)) * 1000))


# Ticks between two heartbeats of a run (0.1 s of sim time at 1 kHz): often enough for a
# bar, rare enough to cost nothing beside a tick's QP.
HEARTBEAT_TICKS = 100


class HeadlessRun:
    """Plant + controller objects, stepped in one process."""

    def __init__(self, setup: SetupConfig) -> None:
        self.setup = setup
        self.plant_config = PlantConfig.from_dict(setup.plant, source=setup.source)
        self.plant = MujocoPlant(self.plant_config)
        self.model = RobotModel.from_config(setup.model)
        compiled = setup.tick == "compiled"
        self.task = TaskController(setup.task, setup.reference, self.model,
                                   source=setup.source, compiled=compiled)
        self.inner = InnerLoop(setup.inner_loop, self.model.limits.effort, self.model,
                               dt=setup.dt, compiled=compiled)
        if abs(self.plant.dt - setup.dt) > 1e-12:
            raise ConfigError(f"{setup.source}: plant.timestep {self.plant.dt} s differs from "
                              f"1/rate_hz = {setup.dt} s")

    def run(self, bag_path: Path | BagWriter | None = None, duration: float | None = None,
            on_tick=None, heartbeat: Callable[[float, float], None] | None = None
            ) -> RunResult:
        """Run the protocol (or `duration` s); record to `bag_path` (a new file: an existing
        one is refused) or to an open `BagWriter`, which is closed at the end.

        `heartbeat(sim_s, protocol_s)`: the sim time reached and the run's whole, every
        `HEARTBEAT_TICKS` ticks (progress: `apps.progress.Progress.beat`).

        A failed write (disk full) raises `BagWriteError` from here, the bag already closed
        with what was whole; Ctrl-C closes the bag too."""
        plant, task, inner, dt = self.plant, self.task, self.inner, self.setup.dt
        plant.reset()
        s0 = plant.state()
        task.start(s0.t, s0.q)
        if duration is None:
            # Every tick that starts before the protocol's end (the last one still tracks):
            # the graph, which runs on past it, has that tick in its tracking window too.
            n = math.floor(task.duration / dt + 1e-9) + 1
        else:
            n = round(duration / dt)
        ts = np.zeros(n)
        ref = np.zeros((n, 3))
        pos = np.zeros((n, 3))
        tracking = np.zeros(n, dtype=bool)
        fallbacks = saturated = 0
        if isinstance(bag_path, BagWriter):
            writer: BagWriter | None = bag_path
            bag_path = bag_path.path
        else:
            writer = BagWriter(bag_path) if bag_path is not None else None
        if writer is not None:
            writer.set_custom_data(self.description())
            for topic, type_name in m.TOPIC_TYPES.items():
                if topic == m.CLOCK:
                    continue
                qos = LATCHED_QOS if topic in m.LATCHED_TOPICS else BEST_EFFORT_QOS
                writer.add_topic(topic, type_name, qos)
            # What a whole run holds, where a reader of a cut bag finds it (the first bytes):
            # the analysis then tells how many tracking samples a damaged bag lost.
            reference = task.reference
            assert reference is not None
            planned = sum(reference.phase(m.s_to_ns(s0.t + k * dt) * 1e-9 - s0.t) == "track"
                          for k in range(n))
            writer.add_metadata(PROTOCOL_METADATA, {"tracking_samples": str(planned),
                                                    "rate_hz": f"{1.0 / dt:g}"})
        phase = ""
        recorder = TickRecorder(writer) if writer is not None else None
        wall0 = time.perf_counter()
        try:
            for k in range(n):
                st = plant.state()
                # Time as the graph sees it: the ns stamp a joint state carries (MuJoCo's
                # summed time drifts by ulps, enough to move a phase boundary by a tick).
                t = m.s_to_ns(st.t) * 1e-9
                out = task.step(t, st.q, st.qd)
                il = inner.step(st.q, st.qd, out.qdd_c, st.tau_applied, dt, dyn=out.dyn)
                plant.step(il.tau)
                ts[k] = st.t
                ref[k] = out.reference.position
                pos[k] = out.position
                tracking[k] = out.reference.phase == "track"
                fallbacks += il.fallback
                saturated += il.saturated
                if recorder is not None:
                    t_ns = m.s_to_ns(st.t)
                    if out.reference.phase != phase:
                        phase = out.reference.phase
                        recorder.write_phase(t_ns, phase)
                    recorder.add(t_ns, st, out, il)
                if on_tick is not None:
                    on_tick(k, st, out, il)
                if heartbeat is not None and k % HEARTBEAT_TICKS == 0:
                    heartbeat(k * dt, n * dt)
        finally:
            if recorder is not None and writer is not None and not writer.closed:
                recorder.flush()  # the ticks of the last block (a failed write: closed)
            if writer is not None and not writer.closed:  # closed: a write failed
                t_end = m.s_to_ns(plant.time)
                writer.write(m.TASK_PHASE, m.phase(t_end, "done"), t_end)
                writer.close()
        wall = time.perf_counter() - wall0
        window = tracking if tracking.any() else np.ones(n, dtype=bool)
        rmse, worst = rmse_mm(ref[window], pos[window])
        return RunResult(
            compensator=inner.active, payload_kg=self.plant_config.payload.mass, rmse_mm=rmse,
            max_error_mm=worst, bag=str(bag_path) if bag_path else None, sim_time_s=n * dt,
            wall_time_s=wall, fallbacks=fallbacks, qp_failures=task.failures,
            saturated_ticks=saturated, t=ts, reference=ref, position=pos, tracking=tracking,
            plant_metrics=plant.plant_metrics(),
        )

    def description(self) -> dict[str, str]:
        """The bag's custom_data (`RunDescription`): the SetupConfig this run uses as
        JSON (rate_hz, model, task, reference, inner_loop and the plant's effective
        PlantConfig, payload included; not the bridge's section, which a headless run does
        not use), stepping "headless", the compensator, the payload and time base "sim"
        (every message is logged at its tick's sim time)."""
        params = {
            "source": self.setup.source,
            "rate_hz": self.setup.rate_hz,
            "model": self.setup.model,
            "task": self.setup.task,
            "reference": self.setup.reference,
            "inner_loop": self.setup.inner_loop,
            "plant": self.plant_config,
        }
        return RunDescription.of_run(params, stepping="headless",
                                     compensator=self.setup.inner_loop.compensator,
                                     payload_kg=self.plant_config.payload.mass,
                                     time_base="sim").to_custom_data()

    @staticmethod
    def _record(writer: BagWriter, st, out, il) -> None:
        """One tick as ROS messages, serialised one at a time: the path `TickRecorder`
        replaced (7x slower), kept as its reference (`test/bag/test_headless_cdr.py`)."""
        t_ns = m.s_to_ns(st.t)
        w = writer.write  # no /clock: headless, the stamps are the sim time
        w(m.JOINT_STATES, m.joint_state(t_ns, st.q, st.qd, st.tau_applied), t_ns)
        w(m.COMMANDED_ACCELERATION, m.commanded_acceleration(t_ns, out.qdd_c), t_ns)
        w(m.TASK_REFERENCE, m.pose_stamped(t_ns, out.reference.position), t_ns)
        w(m.TASK_STATE, m.pose_stamped(t_ns, out.position, quaternion_xyzw(out.dyn.rotation)),
          t_ns)
        w(m.EFFORT_COMMAND, m.joint_state(t_ns, effort=il.tau), t_ns)
        w(m.EXTERNAL_TORQUES, m.joint_state(t_ns, effort=il.u_r), t_ns)
        w(m.DIAGNOSTICS, m.diagnostics(il, t_ns, out.qp.ok), t_ns)


def run_experiment(options: RunOptions, config: Path | str | None = None,
                   out_dir: Path | str | None = "bags", name: str | None = None,
                   heartbeat: Callable[[float, float], None] | None = None) -> RunResult:
    """`ktc experiment`: validate everything first, then run and (optionally) record;
    `heartbeat` as in `HeadlessRun.run`.

    The bag is a new `<out_dir>/<name>_<time>[_<n>].mcap` (never an existing file); the name
    must be a plain file name and `out_dir` a folder (created if missing): `BagError` else.
    """
    setup = load_setup(config, options.overrides())
    label = name or f"headless_{setup.inner_loop.compensator}"
    if out_dir is not None:
        check_bag_name(label)
        check_bag_dir(out_dir)
    run = HeadlessRun(setup)
    writer = BagWriter.new_in(out_dir, label) if out_dir is not None else None
    try:
        return run.run(writer, heartbeat=heartbeat)
    except BaseException:
        if writer is not None and not writer.closed:  # failed before its loop began
            writer.close()
        raise
