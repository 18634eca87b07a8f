"""The simulated Gen3: MuJoCo built from the controller's own URDF, plus what the model leaves
out (joint friction, reflected rotor inertia, an unmodelled payload, external loads, sensor
noise and a command-to-torque delay), as set by a `PlantConfig`.

Joint coordinates are the 7 angles (rad) the drivers report; MuJoCo treats the continuous
joints as unlimited hinges, so qpos is exactly those 7 angles (no conversion needed).
Torques are N m, time s, positions m, world frame at the robot base, gravity -9.81 z.

Stepping is split (mj_step2 then mj_step1, MuJoCo's documented split of mj_step) so that after
every `step()` the kinematics, mass matrix and bias forces describe the *current* state: the
tool wrench can then be applied at the current tool position, and `tool_position()`,
`mass_matrix()` and `bias_forces()` cost nothing extra.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

# The plant never renders: without this, importing MuJoCo looks for GLFW and asks a child
# Python process for its version (a process and ~0.1 s in every node and run that imports
# the plant). A user who renders sets MUJOCO_GL before importing the package.
os.environ.setdefault("MUJOCO_GL", "disable")

import mujoco
import numpy as np

from ..core.errors import KtcError
from ..core.gen3 import JOINT_NAMES, NV
from ..core.paths import default_urdf
from ..model.robot_model import TOOL_FRAME, ModelError, check_urdf, urdf_limits
from .disturbance import Multisine, load_window
from .plant_config import PlantConfig

TOOL_SITE = "tool_frame"
PAYLOAD_BODY = "payload"
PAYLOAD_RADIUS = 0.02  # m; only sets the payload's (small) inertia and its drawn size
GRAVITY = (0.0, 0.0, -9.81)  # m/s², the value Pinocchio uses too
# MuJoCo's Coulomb friction (frictionloss) is a soft constraint: below the friction level a
# joint still creeps, at a velocity that grows with (1 - impedance) and with the solref time
# constant. With MuJoCo's defaults (impedance 0.9-0.95, 0.02 s) joint 7 creeps ~5 mrad/s at
# 80 % of its Coulomb torque; these settings bring that to < 1 µrad/s (with the armature on),
# i.e. real stiction, and leave the motion above the friction level unchanged. MuJoCo raises
# the time constant to 2 timesteps by itself if the timestep is larger (its "refsafe").
FRICTION_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
FRICTION_SOLREF = (0.005, 1.0)  # s, damping ratio

_INTEGRATORS = {
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
}


@dataclass
class ContactLog:
    """What the wall took: its force now (N), the largest force (N) and depth (m), the time
    in contact (s) and the energy the arm put into it, ∫ F ḋ dt (J; the wall's spring holds
    ½ k d² of it, its damper dissipated the rest)."""

    force: float = 0.0
    peak_force: float = 0.0
    max_depth: float = 0.0
    time: float = 0.0
    energy: float = 0.0

    def add(self, force: float, depth: float, rate: float, dt: float) -> None:
        self.force = force
        self.peak_force = max(self.peak_force, force)
        self.max_depth = max(self.max_depth, depth)
        self.time += dt
        self.energy += force * rate * dt


class PlantDivergedError(KtcError, RuntimeError):
    """MuJoCo reported a non-finite or huge state; the plant must be `reset()`."""


@dataclass(frozen=True)
class PlantState:
    """One sample of the plant.

    t s; q (7,) rad; qd (7,) rad/s (both measured: noisy if noise is on);
    tau_applied (7,) N m, the actuator torque applied over the last step (after the delay
    and the effort-limit clipping; disturbances not included).
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    tau_applied: np.ndarray


@dataclass(frozen=True)
class UrdfFacts:
    """What the plant reads from the URDF besides what MuJoCo parses itself."""

    effort: np.ndarray  # (7,) N m, joint effort limits
    last_link: str  # child link of joint_7 (the last moving body)
    tool_pos: np.ndarray  # (3,) m, tool frame origin in last_link's frame
    tool_quat: np.ndarray  # (4,) w x y z, tool frame orientation in last_link's frame


# -- URDF helpers ---------------------------------------------------------------------------
def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF rpy (fixed-axis X, then Y, then Z): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, cp, cy = np.cos(rpy)
    sr, sp, sy = np.sin(rpy)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(joint: ET.Element) -> tuple[np.ndarray, np.ndarray]:
    o = joint.find("origin")
    xyz = np.fromstring(o.get("xyz", "0 0 0"), sep=" ") if o is not None else np.zeros(3)
    rpy = np.fromstring(o.get("rpy", "0 0 0"), sep=" ") if o is not None else np.zeros(3)
    return xyz, _rpy_matrix(rpy)


def read_urdf_facts(path: Path, root: ET.Element) -> UrdfFacts:
    """Effort limits (the model's: `urdf_limits`) and the tool frame's pose in the last
    moving link, from the URDF.

    MuJoCo fuses the fixed links (end_effector_link, tool_frame) into bracelet_link when it
    compiles, so the tool frame must be re-created as a site from the fixed joints' origins.
    """
    joints = {j.get("name"): j for j in root.iter("joint")}
    effort = urdf_limits(path).effort  # the model layer's limits (ModelError if unusable)
    last_link = joints[JOINT_NAMES[-1]].find("child").get("link")  # type: ignore[union-attr]
    by_child = {j.find("child").get("link"): j for j in root.iter("joint")}  # type: ignore
    # Walk up from the tool frame to the last moving link, through fixed joints only.
    chain: list[ET.Element] = []
    link = TOOL_FRAME
    while link != last_link:
        j = by_child.get(link)
        if j is None or j.get("type") != "fixed":
            raise ModelError(
                f"{path}: field <link name={TOOL_FRAME}>: must hang from {last_link} through "
                f"fixed joints only"
            )
        chain.append(j)
        link = j.find("parent").get("link")  # type: ignore[union-attr,assignment]
    pos, rot = np.zeros(3), np.eye(3)
    for j in reversed(chain):  # compose from the last link downwards
        xyz, r = _origin(j)
        pos, rot = pos + rot @ xyz, rot @ r
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    return UrdfFacts(effort=effort, last_link=last_link, tool_pos=pos, tool_quat=quat)


# -- model building -------------------------------------------------------------------------
def build_spec(
    config: PlantConfig, urdf: Path | str | None = None
) -> tuple[mujoco.MjSpec, UrdfFacts]:
    """The MjSpec of the plant (not compiled), and the URDF facts it used."""
    path = Path(urdf) if urdf is not None else default_urdf()
    root = check_urdf(path)  # missing / unreadable / wrong joints: ModelError naming the file
    facts = read_urdf_facts(path, root)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError and friends
        raise ModelError(f"{path}: MuJoCo cannot load the URDF: {exc}") from exc

    c = spec.compiler
    # Keep the URDF's inertias exactly: never derive them from the geometry (the cylinders are
    # only drawing primitives), never rebalance them, never clamp small masses/inertias.
    c.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    c.balanceinertia = False
    c.boundmass = 0.0
    c.boundinertia = 0.0
    c.settotalmass = -1.0
    c.fusestatic = True  # fixed links are rigid: fusing them changes no dynamics
    c.autolimits = True

    o = spec.option
    o.timestep = config.timestep
    o.integrator = _INTEGRATORS[config.integrator]
    o.gravity = GRAVITY
    # The primitive cylinders overlap at every joint: contacts would be spurious.
    o.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    # MuJoCo silently resets the data on divergence by default; we raise instead.
    o.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    for g in spec.geoms:
        g.contype = 0
        g.conaffinity = 0

    fr, arm = config.friction, config.armature
    for k, name in enumerate(JOINT_NAMES):
        j = spec.joint(name)
        # Overwrite whatever the URDF's <dynamics> said: the config alone sets the extras.
        j.armature = arm.values[k] if arm.enabled else 0.0
        j.frictionloss = fr.coulomb[k] * fr.scale if fr.enabled else 0.0
        j.damping = [fr.viscous[k] * fr.scale if fr.enabled else 0.0, 0.0, 0.0]  # [viscous]
        j.solimp_friction = FRICTION_SOLIMP
        j.solref_friction = FRICTION_SOLREF
        a = spec.add_actuator()
        a.name = f"motor_{k + 1}"
        a.set_to_motor()
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.target = name
        a.gear = [1.0, 0, 0, 0, 0, 0]
        # MuJoCo clamps ctrl itself, so no torque beyond the URDF effort limit is ever applied.
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.ctrlrange = [-facts.effort[k], facts.effort[k]]

    last = spec.body(facts.last_link)
    last.add_site(name=TOOL_SITE, pos=facts.tool_pos, quat=facts.tool_quat, size=[0.01, 0, 0])

    p = config.payload
    if p.enabled:
        body = last.add_body(name=PAYLOAD_BODY, pos=facts.tool_pos, quat=facts.tool_quat)
        body.mass = p.mass
        body.ipos = list(p.offset)  # in the tool frame, since the body's frame is the tool's
        body.iquat = [1.0, 0, 0, 0]
        body.inertia = [0.4 * p.mass * PAYLOAD_RADIUS**2] * 3  # solid sphere
        body.explicitinertial = True
        geom = body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[PAYLOAD_RADIUS, 0, 0],
            pos=list(p.offset),
            rgba=[0.8, 0.3, 0.2, 1],
        )
        geom.contype = 0
        geom.conaffinity = 0
    return spec, facts


def build_model(config: PlantConfig, urdf: Path | str | None = None) -> mujoco.MjModel:
    """Compile the plant's MjModel (see `build_spec`)."""
    spec, _ = build_spec(config, urdf)
    return spec.compile()


# -- the plant ------------------------------------------------------------------------------
class MujocoPlant:
    """The Gen3 in MuJoCo, stepped one `config.timestep` at a time by torque commands.

    >>> plant = MujocoPlant(PlantConfig.ideal())
    >>> plant.reset()
    >>> plant.step(np.zeros(7)); s = plant.state()
    """

    def __init__(self, config: PlantConfig | None = None, urdf: Path | str | None = None) -> None:
        self.config = config if config is not None else PlantConfig()
        self.urdf = Path(urdf) if urdf is not None else default_urdf()
        spec, facts = build_spec(self.config, self.urdf)
        try:
            self.model = spec.compile()
        except Exception as exc:  # whatever MuJoCo's compiler objects to
            raise ModelError(f"{self.urdf}: MuJoCo cannot compile the plant: {exc}") from exc
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        if m.nq != NV or m.nv != NV or m.nu != NV:
            raise ModelError(
                f"{self.urdf}: expected {NV} hinge joints, MuJoCo built nq={m.nq}, nv={m.nv}"
            )
        self.effort_limit = facts.effort.copy()  # (7,) N m
        self._lo = -self.effort_limit
        self._hi = self.effort_limit.copy()
        self._site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, TOOL_SITE)
        self._body = int(m.site_bodyid[self._site])

        # Cached views into MjData (stay valid as long as self.data lives): no per-step lookup.
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._qfrc_applied = d.qfrc_applied
        self._site_xpos = d.site_xpos[self._site]
        self._warnings = [
            d.warning[int(w)]
            for w in (
                mujoco.mjtWarning.mjWARN_BADQPOS,
                mujoco.mjtWarning.mjWARN_BADQVEL,
                mujoco.mjtWarning.mjWARN_BADQACC,
            )
        ]

        cfg = self.config
        self._tau_dist = np.array(cfg.disturbance.joint_torque, dtype=float)
        w = np.array(cfg.disturbance.tool_wrench, dtype=float)
        self._force, self._torque = w[:3].copy(), w[3:].copy()
        self._wrench_on = bool(np.any(w))
        self._start_ns, self._end_ns = load_window(cfg.disturbance)
        self._dist_waiting = False  # the loads' step is still to come (reset sets it)
        self._dist_on = False  # the loads act over this step
        self._multisine = Multisine.of(cfg.disturbance) if cfg.disturbance.multisine_on else None
        c = cfg.contact
        self._contact_on = c.enabled
        n = np.array(c.normal, dtype=float)
        self._normal = n / max(float(np.linalg.norm(n)), 1e-300)
        self._wall = float(np.dot(self._normal, c.point))  # n · p on the face
        self._k_wall, self._c_wall = float(c.stiffness), float(c.damping)
        self._vel6 = np.zeros(6)  # [angular; linear] of the tool site, world axes
        self._zero3 = np.zeros(3)
        self._fwall = np.zeros(3)
        # Anything that changes within a step's loads: computed every step, else set once.
        self._per_step = (self._wrench_on or self._multisine is not None or self._contact_on
                          or self._end_ns is not None)
        self.contact = ContactLog()
        self.load_work = 0.0  # J: the work the loads (not the wall) did on the arm

        # Delay line: row `_head` is the oldest command, i.e. the one applied next.
        self._fifo = np.zeros((cfg.delay.ticks + 1, NV))
        self._nfifo = cfg.delay.ticks + 1
        self._head = 0
        # The torque applied this step is MuJoCo's ctrl itself (a view: clipped into it
        # directly, no copy a step; the actuators are the joints' motors, gear 1).
        self._tau_applied = self._ctrl

        self._noise_on = cfg.noise.enabled
        self._std = np.array([cfg.noise.position_std, cfg.noise.velocity_std], dtype=float)
        self._noise = np.zeros((2, NV))  # row 0 rad, row 1 rad/s; redrawn every step
        self._rng = np.random.default_rng(cfg.noise.seed)
        self._mfull = np.zeros((NV, NV))
        self.reset()

    # -- properties ------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Plant step, s."""
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulated time since the last reset, s."""
        return float(self.data.time)

    # -- lifecycle -------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None, qd: np.ndarray | None = None) -> None:
        """Back to t = 0 at (q, q̇) (default: config.initial_q, at rest). Reseeds the noise
        and refills the delay line (with the gravity torque at q, or zeros: delay.prefill)."""
        m, d = self.model, self.data
        q = np.asarray(self.config.initial_q if q is None else q, dtype=float)
        qd = np.zeros(NV) if qd is None else np.asarray(qd, dtype=float)
        for name, x in (("q", q), ("qd", qd)):
            if x.shape != (NV,) or not np.all(np.isfinite(x)):
                raise ValueError(f"reset: {name} must be {NV} finite values, got {x}")
        mujoco.mj_resetData(m, d)
        self._qpos[:] = q
        mujoco.mj_forward(m, d)  # at rest: qfrc_bias is the gravity torque at q
        prefill = np.zeros(NV)
        if self.config.delay.prefill == "gravity":
            prefill = np.clip(d.qfrc_bias, self._lo, self._hi)
        self._qvel[:] = qd
        self._dist_waiting = self._start_ns > 0
        self._dist_on = not self._dist_waiting
        self._qfrc_applied[:] = self._tau_dist if self._dist_on else 0.0
        self.contact = ContactLog()
        self.load_work = 0.0
        mujoco.mj_forward(m, d)  # everything current at (q, q̇), as after a step
        self._fifo[:] = prefill
        self._head = 0
        self._tau_applied[:] = 0.0
        self._rng = np.random.default_rng(self.config.noise.seed)
        self._draw_noise()

    def _draw_noise(self) -> None:
        if self._noise_on:
            self._rng.standard_normal(out=self._noise)
            self._noise *= self._std

    # -- stepping --------------------------------------------------------------------------
    def step(self, tau: np.ndarray) -> None:
        """Advance one timestep with the joint torque command `tau` (7,) N m.

        The command enters the delay line; the one from `delay.ticks` steps ago is clipped to
        the effort limits and applied, with the disturbances, for this step.
        """
        fifo, head = self._fifo, self._head
        fifo[head] = tau  # raises on a wrong shape
        # A NaN would make MuJoCo diverge steps later, far from the cause: refuse it here. The
        # slot being overwritten held the command applied last step, so nothing is lost.
        if not math.isfinite(fifo[head].sum()):
            raise ValueError(f"step: non-finite torque command {tau}")
        if self._nfifo > 1:  # a delay line: the oldest command is the one applied now
            head += 1
            if head == self._nfifo:
                head = 0
            self._head = head
        applied = self._tau_applied  # MuJoCo's ctrl
        np.minimum(fifo[head], self._hi, out=applied)  # 2x faster than np.clip on 7 values
        np.maximum(applied, self._lo, out=applied)
        m, d = self.model, self.data
        if self._dist_waiting and round(d.time * 1e9) >= self._start_ns:
            # The loads' step: from the first step that starts at or after start_time (to
            # the stamps' ns, as the reference's phases are timed); until then none.
            self._dist_waiting = False
            self._dist_on = True
            self._qfrc_applied[:] = self._tau_dist
        if self._per_step:
            self._loads(m, d)
        mujoco.mj_step2(m, d)  # actuation, acceleration, constraints, integration
        mujoco.mj_step1(m, d)  # kinematics, M, bias forces at the new state
        w = self._warnings
        if w[0].number or w[1].number or w[2].number:
            raise PlantDivergedError(
                f"MuJoCo diverged at t = {d.time:.4f} s (bad qpos/qvel/qacc); reset the plant"
            )
        if self._noise_on:
            self._draw_noise()

    def _loads(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        """This step's qfrc_applied when the loads vary: the window's end, the multisine,
        Jᵀ w at the tool point and the wall, from the current kinematics (left by the last
        mj_step1); the loads' work and the wall's log."""
        if self._dist_on and self._end_ns is not None and round(d.time * 1e9) >= self._end_ns:
            self._dist_on = False
        qa = self._qfrc_applied
        if self._dist_on:
            qa[:] = self._tau_dist
            if self._multisine is not None:
                qa += self._multisine.torque(d.time - self._start_ns * 1e-9)
            if self._wrench_on:
                mujoco.mj_applyFT(m, d, self._force, self._torque, self._site_xpos, self._body,
                                  qa)
            self.load_work += float(qa @ self._qvel) * m.opt.timestep
        else:
            qa[:] = 0.0
        if self._contact_on:
            depth = self._wall - float(self._normal @ self._site_xpos)
            if depth > 0.0:
                mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._site,
                                         self._vel6, 0)
                rate = -float(self._normal @ self._vel6[3:])  # ḋ
                f = max(0.0, self._k_wall * depth + self._c_wall * rate)  # pushes, never pulls
                np.multiply(self._normal, f, out=self._fwall)
                mujoco.mj_applyFT(m, d, self._fwall, self._zero3, self._site_xpos, self._body,
                                  qa)
                self.contact.add(f, depth, rate, m.opt.timestep)
            else:
                self.contact.force = 0.0

    # -- reading ---------------------------------------------------------------------------
    def state(self) -> PlantState:
        """The measured state (with sensor noise if configured), copies."""
        if self._noise_on:
            q = self._qpos + self._noise[0]
            qd = self._qvel + self._noise[1]
        else:
            q, qd = self._qpos.copy(), self._qvel.copy()
        return PlantState(float(self.data.time), q, qd, self._tau_applied.copy())

    def true_state(self) -> PlantState:
        """The simulated state itself, without sensor noise, copies."""
        return PlantState(
            float(self.data.time), self._qpos.copy(), self._qvel.copy(), self._tau_applied.copy()
        )

    def tool_position(self) -> np.ndarray:
        """True tool-frame origin (3,) m, world frame."""
        return self._site_xpos.copy()

    def tool_rotation(self) -> np.ndarray:
        """True tool-frame orientation (3, 3), world frame."""
        return self.data.site_xmat[self._site].reshape(3, 3).copy()

    def mass_matrix(self) -> np.ndarray:
        """Full joint-space inertia (7, 7) kg m² at the current state (armature included)."""
        mujoco.mj_fullM(self.model, self.data, self._mfull)
        return self._mfull.copy()

    def bias_forces(self) -> np.ndarray:
        """C(q, q̇) q̇ + g(q) (7,) N m at the current state (payload included, friction and
        damping not)."""
        return self.data.qfrc_bias.copy()

    def plant_metrics(self) -> dict[str, float]:
        """Since the reset: the wall's log (when there is a wall) and the loads' work (when
        there are loads that vary), SI units in the keys' names."""
        out: dict[str, float] = {}
        if self._contact_on:
            c = self.contact
            out.update(contact_peak_force_n=c.peak_force, contact_energy_j=c.energy,
                       contact_max_depth_m=c.max_depth, contact_time_s=c.time)
        if self._per_step and self.config.disturbance.enabled:
            out["load_work_j"] = self.load_work
        return out

    def applied_forces(self) -> np.ndarray:
        """External torque (7,) N m applied over the last step: joint_torque, the multisine,
        Jᵀ w and the wall's Jᵀ F."""
        return self._qfrc_applied.copy()
