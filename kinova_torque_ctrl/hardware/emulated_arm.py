"""An emulated Gen3 behind the `KortexArm` calls, on the MuJoCo plant: the one test double.

It speaks Kortex's units and semantics, so that the bridge meets what the real arm does:

- positions in degrees in [0, 360), velocities in deg/s, torques in N m;
- the base starts in SINGLE_LEVEL_SERVOING with every actuator in POSITION mode, and
  `send` (BaseCyclic.Refresh) is refused outside LOW_LEVEL_SERVOING;
- a commanded torque takes effect only for an actuator in TORQUE mode under
  LOW_LEVEL_SERVOING; TORQUE mode is refused before LOW_LEVEL_SERVOING and before the first
  Refresh in it (the Kortex API's safe sequence, as `KortexBridge.start` follows it); an
  actuator in POSITION mode holds the commanded position with a stiff PD on top of the
  plant's own bias forces (the real actuators' position loop holds against gravity);
- the following-error safety: a command position more than 3° from the measured one sets a
  warning bit, more than 5° a fault bit; a fault never clears by itself (`clear_faults`),
  and while one is set every actuator brakes (holds where it was) and ignores torques;
- frame bookkeeping: frame_id must advance by one modulo 65536 and be copied into every
  command_id; the feedback echoes command_id; mistakes are counted in `frame_errors`;
- non-finite command fields are refused and counted in `nonfinite_commands`.

Time is lockstep: each `send` advances the plant by one step (1 ms by default), nothing else
does; while nobody sends, the base "holds" the arm and time stands still. Tests inject
faults (`inject_fault`), dropped replies (`drop_replies`) and exceptions (`fail_next_send`).
`events` logs every mode transition (and ordering violations) for the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.gen3 import NV
from ..sim.plant import MujocoPlant
from ..sim.plant_config import PlantConfig
from .kortex_client import (
    DEVICE_IDS,
    FRAME_ID_MODULO,
    SERVO_ENABLE,
    ControlMode,
    CyclicCommand,
    CyclicFeedback,
    KortexCommandError,
    KortexError,
    ReplyTimeoutError,
    ServoingMode,
)
from .kortex_units import DEG, rad_to_deg360, radps_to_degps, wrap_deg180

#: The emulation's own fault/warning bit for the following error (Kinova's bit numbering is
#: not needed: the bridge treats any non-zero fault bank as a fault).
FOLLOWING_ERROR_BIT = 0x1
#: Bit used by `inject_fault` when the test gives none.
INJECTED_FAULT_BIT = 0x2

SUPPORTED_MODES = (ControlMode.POSITION, ControlMode.TORQUE)


@dataclass(frozen=True)
class EmulationConfig:
    """Emulated actuator behaviour. Angles deg, bandwidth rad/s."""

    following_warning_deg: float = 3.0
    following_error_deg: float = 5.0
    position_bandwidth: float = 100.0  # rad/s: natural frequency of the POSITION-mode PD
    position_damping_ratio: float = 1.0
    measured_torque_sign: float = 1.0  # -1 emulates the reversed torque sign users report


@dataclass(frozen=True)
class ArmEvent:
    """One entry of the emulated arm's log: plant tick, kind, detail."""

    tick: int
    kind: str  # refresh_feedback | servoing | control_mode | send | fault | violation | ...
    detail: str = ""


class EmulatedKortexArm:
    """`KortexArm` on a `MujocoPlant` (default: the full plant with friction and armature)."""

    def __init__(self, plant: MujocoPlant | None = None,
                 config: EmulationConfig | None = None) -> None:
        self.plant = plant if plant is not None else MujocoPlant(PlantConfig())
        self.config = config if config is not None else EmulationConfig()
        self.servoing = ServoingMode.SINGLE_LEVEL_SERVOING
        self.modes = [ControlMode.POSITION] * NV
        self.events: list[ArmEvent] = []
        self.tick = 0  # plant steps taken
        self.sends = 0  # Refresh calls received
        self.frame_errors = 0
        self.nonfinite_commands = 0
        self.violations = 0  # calls out of the safe order
        self.closed = False
        self.fault_bank_a = np.zeros(NV, dtype=np.int64)
        self.fault_bank_b = np.zeros(NV, dtype=np.int64)
        self.warning_bank_a = np.zeros(NV, dtype=np.int64)
        #: per actuator: plant tick at which a commanded torque was first applied (-1: never)
        self.first_torque_tick = np.full(NV, -1, dtype=np.int64)
        #: largest |command position − measured| seen (deg), over all sends
        self.max_following_error_deg = 0.0
        self._last_frame: int | None = None
        self._low_level_sends = 0
        self._last_logged_send: tuple | None = None
        self._command_id = np.zeros(NV, dtype=np.int64)
        self._torque = np.zeros(NV)  # N m, torque held by each actuator in TORQUE mode
        self._tau = np.zeros(NV)
        self._drop = 0
        self._fail: BaseException | None = None
        self._pending_faults: list[tuple[int, int]] = []
        st = self.plant.true_state()
        self._target = st.q.copy()  # rad, position the POSITION-mode PD holds
        # Gains from the inertia at the start pose: one bandwidth for every joint, so the
        # light wrist joints are not driven unstable by gains sized for the shoulder.
        m = np.diag(self.plant.mass_matrix())
        w, z = self.config.position_bandwidth, self.config.position_damping_ratio
        self._kp = m * w * w  # N m/rad
        self._kd = 2.0 * z * m * w  # N m s/rad
        # What the base's own controller applies before low-level servoing: gravity.
        self._measured_torque = self.plant.bias_forces()

    # -- test hooks ------------------------------------------------------------------------
    def inject_fault(self, actuator: int, bits: int = INJECTED_FAULT_BIT) -> None:
        """Set fault_bank_a of device id `actuator` on the next Refresh."""
        self._check_id(actuator)
        self._pending_faults.append((actuator, bits))

    def drop_replies(self, n: int) -> None:
        """The next `n` Refresh calls reach the arm (it steps) but their replies are lost."""
        self._drop = int(n)

    def fail_next_send(self, exc: BaseException) -> None:
        """The next Refresh raises `exc` before reaching the arm."""
        self._fail = exc

    @property
    def faulted(self) -> bool:
        return bool(self.fault_bank_a.any() or self.fault_bank_b.any())

    def _log(self, kind: str, detail: str = "") -> None:
        self.events.append(ArmEvent(self.tick, kind, detail))

    def _violation(self, what: str) -> None:
        self.violations += 1
        self._log("violation", what)

    @staticmethod
    def _check_id(actuator: int) -> None:
        if actuator not in DEVICE_IDS:
            raise KortexCommandError(f"actuator device id must be in 1..{NV}, got {actuator}")

    def _check_open(self) -> None:
        if self.closed:
            raise KortexError("emulated arm: the connection is closed")

    # -- KortexArm -------------------------------------------------------------------------
    def refresh_feedback(self) -> CyclicFeedback:
        self._check_open()
        self._log("refresh_feedback")
        return self._feedback()

    def set_servoing_mode(self, mode: ServoingMode) -> None:
        self._check_open()
        mode = ServoingMode(mode)
        if mode not in (ServoingMode.SINGLE_LEVEL_SERVOING, ServoingMode.LOW_LEVEL_SERVOING):
            raise KortexCommandError(f"emulation supports single- and low-level servoing, "
                                     f"not {mode.name}")
        if mode == ServoingMode.SINGLE_LEVEL_SERVOING and ControlMode.TORQUE in self.modes:
            # The safe exit sets POSITION first; the base then takes the arm over anyway.
            self._violation("SINGLE_LEVEL_SERVOING with actuators still in TORQUE mode")
            self.modes = [ControlMode.POSITION] * NV
        if mode == ServoingMode.LOW_LEVEL_SERVOING:
            self._last_frame = None
            self._low_level_sends = 0
        if mode != self.servoing:
            self._target = self.plant.true_state().q.copy()  # whoever servos holds it here
        self.servoing = mode
        self._log("servoing", mode.name)

    def set_control_mode(self, actuator: int, mode: ControlMode) -> None:
        self._check_open()
        self._check_id(actuator)
        mode = ControlMode(mode)
        if mode not in SUPPORTED_MODES:
            raise KortexCommandError(f"emulation supports POSITION and TORQUE, not {mode.name}")
        if mode == ControlMode.TORQUE:
            if self.servoing != ServoingMode.LOW_LEVEL_SERVOING:
                self._violation(f"TORQUE mode for actuator {actuator} outside LOW_LEVEL")
                raise KortexCommandError("TORQUE mode needs LOW_LEVEL_SERVOING")
            if self._low_level_sends == 0:
                self._violation(f"TORQUE mode for actuator {actuator} before the first Refresh")
                raise KortexCommandError("TORQUE mode before any low-level command")
        k = actuator - 1
        if mode == ControlMode.POSITION:
            self._target[k] = self.plant.true_state().q[k]
        self.modes[k] = mode
        self._log("control_mode", f"{actuator}:{mode.name}")

    def send(self, command: CyclicCommand, timeout: float) -> CyclicFeedback:
        self._check_open()
        self.sends += 1
        if self._fail is not None:
            exc, self._fail = self._fail, None
            raise exc
        if self.servoing != ServoingMode.LOW_LEVEL_SERVOING:
            self._violation("Refresh outside LOW_LEVEL_SERVOING")
            raise KortexCommandError("Refresh needs LOW_LEVEL_SERVOING")
        fields = (command.position, command.velocity, command.torque_joint,
                  command.current_motor)
        if not all(np.all(np.isfinite(f)) for f in fields):
            self.nonfinite_commands += 1
            raise KortexCommandError("command has non-finite fields")
        self._bookkeep_frame(command)
        self._low_level_sends += 1
        state = self.plant.state()  # measured: what the actuators compare the command with
        was_faulted = self.faulted
        self._following_error(command, state.q)
        for actuator, bits in self._pending_faults:
            self.fault_bank_a[actuator - 1] |= bits
            self._log("fault", f"{actuator}:0x{bits:x} injected")
        self._pending_faults.clear()

        servo = command.flags.astype(np.int64) & SERVO_ENABLE != 0
        torque_mode = np.array([m == ControlMode.TORQUE for m in self.modes]) & servo
        if self.faulted:
            torque_mode[:] = False  # brake: every actuator holds where the fault caught it
            if not was_faulted:
                self._target[:] = self.plant.true_state().q
        else:
            self._torque[torque_mode] = command.torque_joint[torque_mode]
            follow = ~torque_mode & servo
            # The PD's target on the commanded degrees, taken the short way round.
            dq = wrap_deg180(command.position - rad_to_deg360(state.q)) * DEG
            self._target[follow] = state.q[follow] + dq[follow]
        self._log_send()
        tau = self._tau
        true = self.plant.true_state()
        hold = self.plant.bias_forces() + self._kp * (self._target - true.q) - self._kd * true.qd
        np.copyto(tau, np.where(torque_mode, self._torque, hold))
        fresh = torque_mode & (self.first_torque_tick < 0)
        self.first_torque_tick[fresh] = self.tick
        self.plant.step(tau)
        self.tick += 1
        self._measured_torque = self.plant.state().tau_applied
        self._command_id = command.command_id.astype(np.int64).copy()
        if self._drop > 0:
            self._drop -= 1
            raise ReplyTimeoutError(f"emulated: reply lost (timeout {timeout * 1e3:.1f} ms)")
        return self._feedback()

    def clear_faults(self) -> None:
        self._check_open()
        self.fault_bank_a[:] = 0
        self.fault_bank_b[:] = 0
        self.warning_bank_a[:] = 0
        self._log("clear_faults")

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._log("close")

    # -- internals -------------------------------------------------------------------------
    def _bookkeep_frame(self, command: CyclicCommand) -> None:
        fid = int(command.frame_id)
        if not 0 <= fid < FRAME_ID_MODULO:
            self.frame_errors += 1
        elif self._last_frame is not None and fid != (self._last_frame + 1) % FRAME_ID_MODULO:
            self.frame_errors += 1
        if np.any(command.command_id != fid):
            self.frame_errors += 1
        self._last_frame = fid

    def _following_error(self, command: CyclicCommand, q: np.ndarray) -> None:
        err = np.abs(wrap_deg180(command.position - rad_to_deg360(q)))
        worst = float(err.max())
        if math.isfinite(worst):
            self.max_following_error_deg = max(self.max_following_error_deg, worst)
        c = self.config
        warn = err > c.following_warning_deg
        self.warning_bank_a[warn] |= FOLLOWING_ERROR_BIT
        trip = err > c.following_error_deg
        for k in np.flatnonzero(trip & (self.fault_bank_a & FOLLOWING_ERROR_BIT == 0)):
            self.fault_bank_a[k] |= FOLLOWING_ERROR_BIT
            self._log("fault", f"{k + 1}:following error {err[k]:.2f} deg")

    def _log_send(self) -> None:
        key = (self.servoing, tuple(self.modes), self.faulted)
        if key != self._last_logged_send:
            self._last_logged_send = key
            modes = ",".join(m.name for m in self.modes)
            self._log("send", f"{self.servoing.name} [{modes}]"
                      + (" faulted" if self.faulted else ""))

    def _feedback(self) -> CyclicFeedback:
        st = self.plant.state()
        return CyclicFeedback(
            position=rad_to_deg360(st.q),
            velocity=radps_to_degps(st.qd),
            torque=self.config.measured_torque_sign * np.asarray(self._measured_torque),
            command_id=self._command_id.copy(),
            fault_bank_a=self.fault_bank_a.copy(),
            fault_bank_b=self.fault_bank_b.copy(),
            warning_bank_a=self.warning_bank_a.copy(),
        )
