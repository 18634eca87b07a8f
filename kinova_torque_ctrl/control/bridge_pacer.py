"""One pacer for both bridges, without ROS: how a bridge steps its plant on the commands that
answer its states, in lockstep or in real time, with the watchdog and the safe hold.

`BridgePacer` paces any `PacedPlant`: the sim bridge's (`CommandedArm` over the MuJoCo
plant's `sim.arm.SimArm`, in `sim.stepper.Stepper`) and the Kortex cyclic process's (its
`KortexBridge`, in `hardware.cyclic.child`). The caller passes wall-clock times in seconds
(a monotonic clock), sends the state after each step or re-send and then calls `published`;
the rest is here:

- a command is checked first (`PacedPlant.accept`): an invalid one is counted and is no
  command (it answers no state and feeds no watchdog);
- lockstep: the plant waits at its state for the command answering its stamp, then steps
  (`on_command` returns True); an answer to another stamp is stale (counted). While it
  waits, `poll(now)`, about every millisecond, asks `control.pacing.LockstepPacing` (the
  re-sends, the frozen-process gap, the dead graph) whether to re-send the state, wait, or,
  once the graph counts as gone, step unanswered (on what the plant's watchdog, on the
  plant's own time, leaves in force: the last command, then the safe hold) until an answer
  comes again. Before the first answer nothing steps. So however slow a tick is on a busy
  machine, the run stays the deterministic one;
- real time: `tick(now)`, every period, steps with the latest command (the watchdog on wall
  time). Whole periods that went by with no tick are missed deadlines (counted from the
  first command on) and, with `catch_up` (a simulated plant, whose time must keep up with
  the wall clock), stepped too; a command handled before such a late tick steps them
  first, so that it does not feed the watchdog across that silence. Without `catch_up` (an
  arm: one exchange a cycle, whatever went by) they are only counted. With `refuse_stale`,
  an answer to none of the last `SENT_KEPT` states published is stale (refused, counted);
  without, the latest command is taken whatever it answers. The latency from a state's
  publish to its answer is counted whenever that state is known;
- `stats`: one `PacerStats` for both bridges, and its one summary line.

`CommandHold` is the watchdog wiring and the safe hold: the latest valid command stays in
force until `timeout` goes by without one, then g − D q̇ (`control.safety`) until the next.
`CommandedArm` is the trivial policy over any `ArmInterface` (the sim's): the first command
claims torque mode, itself the first torque, and nothing releases it; before it the plant
does not step (the simulation has no position controller: its time stands still). The
Kortex policy (the safe sequence into and out of torque mode, `watchdog_exit_timeout`,
`reenter_torque`, the limits, lost replies) is `hardware.bridge_core.KortexBridge`'s, on a
`CommandHold` of its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..core.gen3 import NV
from ..core.histogram import Histogram
from .arm_interface import POSITION, TORQUE, ArmInterface, ArmReading
from .pacing import LockstepPacing, PaceAction
from .watchdog import CommandWatchdog, WatchdogEvent

if TYPE_CHECKING:  # the hold is given: this module loads no model (Pinocchio)
    from .safety import SafeHold

#: (level, message), the level one of "info", "warning", "error"
LogFn = Callable[[str, str], None]

#: What a step sent (`PacedPlant.step`): the controller's command, the safe hold, or nothing
#: (position mode: the arm held by its own controller, its feedback read).
COMMAND, HOLD, WAITING = "command", "hold", "waiting"

# The latency histogram's bin (the bag analysis's too): a loaded machine spreads latencies
# over tens of ms, and the bins seen, not the ticks, are what the figures' memory grows with.
LATENCY_BIN_NS = 10_000
# Real time: the states whose publish time is kept for their answer's latency. 64 periods
# (64 ms at 1 kHz) is beyond any answer worth taking: the watchdog holds after 10 ms.
SENT_KEPT = 64


def valid_command(tau: np.ndarray) -> np.ndarray | None:
    """The command as floats if it is a finite (7,) torque (N m), else None."""
    u = np.asarray(tau, dtype=float)
    if u.shape == (NV,) and bool(np.all(np.isfinite(u))):
        return u
    return None


class CommandHold:
    """The command in force (module docstring). `restart` with a claim's first command,
    `feed` each valid command after it, `check` every step, then `torque`. Times are the
    caller's clock (the plant's in lockstep, wall time in real time)."""

    def __init__(self, hold: SafeHold, timeout: float) -> None:
        self.hold = hold
        self.timeout = timeout
        self.watchdog = CommandWatchdog(timeout)  # tripped: nothing commanded yet
        self.tau = np.zeros(NV)  # N m, the latest valid command
        self.trips = 0  # over every claim

    @property
    def tripped(self) -> bool:
        return self.watchdog.tripped

    def restart(self, tau: np.ndarray, t: float) -> None:
        """A claim's first command at t: a new watchdog, fed (nothing to report: it did not
        recover, it starts)."""
        self.watchdog = CommandWatchdog(self.timeout)
        self.watchdog.feed(t)
        self.tau[:] = tau

    def feed(self, tau: np.ndarray, t: float) -> WatchdogEvent | None:
        """A valid command at t; the event when it recovers a tripped watchdog."""
        self.tau[:] = tau
        return self.watchdog.feed(t)

    def check(self, t: float) -> WatchdogEvent | None:
        """Every step, before `torque`; the event when the watchdog trips (counted)."""
        ev = self.watchdog.check(t)
        if ev is not None:
            self.trips += 1
        return ev

    def torque(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, bool]:
        """What to send (N m) and whether it is the hold: the latest command, or g − D q̇
        once the watchdog has tripped."""
        if self.watchdog.tripped:
            return self.hold.torque(q, qd), True
        return self.tau, False


class PacedPlant(Protocol):
    """What a `BridgePacer` steps: a plant under its bridge's policy."""

    #: what its own time is called in the log ("sim time", "emulation time")
    clock: str
    #: s without a command before its watchdog holds (for the log)
    watchdog_timeout: float

    @property
    def trips(self) -> int:
        """Watchdog trips so far."""
        ...

    def time(self) -> float:
        """s, the plant's own clock (lockstep's watchdog runs on it)."""
        ...

    def stamp(self) -> int:
        """ns, the stamp of its state now (what an answer carries)."""
        ...

    def accept(self, tau: np.ndarray) -> np.ndarray | None:
        """The command if it may be sent, else None (refused)."""
        ...

    def command(self, tau: np.ndarray, t: float) -> None:
        """A valid command at t (the plant's clock in lockstep, wall time in real time)."""
        ...

    def step(self, t: float) -> str | None:
        """One step with what is in force at t: what it sent (COMMAND, HOLD, WAITING or
        another status), None when the plant did not step."""
        ...


class CommandedArm:
    """Any `ArmInterface` as a `PacedPlant` under the trivial policy (module docstring):
    the sim's. `state` is the arm's latest reading; `to_ns` stamps it from its time (the
    messages' rule, `interfaces.messages.s_to_ns`: given, so that this module, which the
    Kortex cyclic process imports, loads no message type)."""

    clock = "sim time"

    def __init__(self, arm: ArmInterface, hold: CommandHold, log: LogFn,
                 to_ns: Callable[[float], int], mode: str = TORQUE) -> None:
        self.arm = arm
        self.hold = hold
        self.log = log
        self.to_ns = to_ns
        self.mode = mode
        self.watchdog_timeout = hold.timeout
        self.state: ArmReading = arm.read()
        self._claim = False  # a first command came: the next step claims `mode` with it

    @property
    def trips(self) -> int:
        return self.hold.trips

    def time(self) -> float:
        return self.state.t

    def stamp(self) -> int:
        return self.to_ns(self.state.t)

    def accept(self, tau: np.ndarray) -> np.ndarray | None:
        return valid_command(tau)

    def command(self, tau: np.ndarray, t: float) -> None:
        if self.arm.mode == POSITION and not self._claim:
            self.hold.restart(tau, t)
            self._claim = True
        else:
            self._report(self.hold.feed(tau, t))

    def step(self, t: float) -> str | None:
        if self.arm.mode == POSITION and not self._claim:
            return None  # no command yet: the plant's time stands still
        self._report(self.hold.check(t))  # the age of the command this step would apply
        tau, held = self.hold.torque(self.state.q, self.state.qd)
        if self._claim:
            self._claim = False
            self.state = self.arm.claim(self.mode, tau)
        else:
            self.state = self.arm.write(tau)
        return HOLD if held else COMMAND

    def _report(self, ev: WatchdogEvent | None) -> None:
        if ev is None:
            return
        if ev.tripped:
            self.log("warning", f"watchdog tripped at t = {self.state.t:.3f} s: no command "
                     f"for {ev.silence * 1e3:.1f} ms, applying the safe hold (gravity + "
                     "damping)")
        else:
            self.log("info", f"watchdog recovered at t = {self.state.t:.3f} s: commands flow "
                     "again")


@dataclass
class PacerStats:
    """A bridge's figures, whichever plant: what each step sent, the commands, the states."""

    ticks: int = 0  # plant steps
    commanded: int = 0  # ... on a controller's command (lockstep: answering their state)
    unanswered: int = 0  # ... lockstep, graph gone: on the last command, before the trip
    held: int = 0  # ... on the safe hold
    waiting: int = 0  # ... in position mode, commanding nothing (an arm's feedback read)
    unanswered_steps: int = 0  # lockstep: every step without an answer, whatever it sent
    trips: int = 0
    missed_deadlines: int = 0  # real time: whole periods that went by with no tick
    stale_commands: int = 0  # answered another stamp than the one waited for
    invalid_commands: int = 0  # wrong length or not finite
    resent: int = 0
    published: int = 0  # states sent (steps + re-sends + the first)
    # commanded steps whose command answers the very state they step from (lockstep: all;
    # real time: the answer came within the period; the rest applied a cycle late or more)
    in_cycle: int = 0
    # ns, state published -> command (real time), in 10 µs bins: bounded however long the
    # run (a list of every latency grew by 32 B a tick, ~2 MB a minute).
    latency: Histogram = field(default_factory=lambda: Histogram(LATENCY_BIN_NS))
    sim_time: float = 0.0  # s, stepped since the first command
    wall_start: float | None = None  # wall time of the first command
    wall_end: float = 0.0  # wall time of the last step

    @property
    def real_time_factor(self) -> float:
        wall = self.wall_end - (self.wall_start or 0.0)
        return self.sim_time / wall if self.wall_start is not None and wall > 0 else 0.0

    def summary(self) -> str:
        waiting = f", {self.waiting} waiting" if self.waiting else ""
        s = (f"{self.ticks} ticks ({self.commanded} commanded, {self.held} held, "
             f"{self.unanswered} unanswered{waiting}), "
             f"{self.trips} watchdog trips, {self.missed_deadlines} missed deadlines, "
             f"{self.stale_commands} stale and {self.invalid_commands} invalid commands, "
             f"{self.published} states published, "
             f"real-time factor {self.real_time_factor:.3f}")
        if self.latency.n:
            s += (f", state->command latency median {self.latency.quantile(0.5) * 1e-6:.3f} "
                  f"ms, p99 {self.latency.quantile(0.99) * 1e-6:.3f} ms")
        if self.commanded:
            s += (f", {self.in_cycle} of the {self.commanded} commanded steps on the "
                  "command answering their own state")
        return s


class BridgePacer:
    """Lockstep or real-time pacing of a `PacedPlant` (module docstring). `dt` s is the
    plant's step and the bridge's period; `duration` s of the plant's time ends the run
    (`done`; 0: never); `dead_graph_timeout` s of wall time unanswered, in lockstep, and
    the graph counts as gone."""

    def __init__(self, plant: PacedPlant, dt: float, lockstep: bool, *,
                 dead_graph_timeout: float, duration: float = 0.0,
                 log: LogFn | None = None, catch_up: bool = True,
                 refuse_stale: bool = True) -> None:
        if not (math.isfinite(duration) and duration >= 0):
            raise ValueError(f"duration: must be >= 0 s, got {duration}")
        self.plant = plant
        self.dt = dt
        self.lockstep = lockstep
        self.duration = duration
        self.log: LogFn = log if log is not None else (lambda level, msg: print(msg))
        self.catch_up = catch_up
        self.refuse_stale = refuse_stale
        self.stats = PacerStats()
        self.pacing = LockstepPacing(dead_graph_timeout, on_gone=self._gone)  # lockstep
        self.started = False  # a first valid command came
        self.stamp = plant.stamp()  # ns, the state's: what its answer carries
        self._t0 = plant.time()
        self._sent_stamp = -1
        self._next: float | None = None  # real time: when the next tick is due
        self._sent: dict[int, float] = {}  # real time: stamp -> wall time published
        self._answers = -1  # the stamp the command in force answers

    @property
    def done(self) -> bool:
        """`duration` of the plant's time has been stepped."""
        return self.duration > 0 and \
            self.plant.time() - self._t0 >= self.duration - 0.5 * self.dt

    def published(self, now: float) -> None:
        """The bridge has just sent the state (a step's, a re-send, the first)."""
        self.pacing.sent(now, new_state=self.stamp != self._sent_stamp)
        self._sent_stamp = self.stamp
        self.stats.published += 1
        if not self.lockstep:
            self._sent[self.stamp] = now
            if len(self._sent) > SENT_KEPT:
                self._sent.pop(next(iter(self._sent)))

    # -- commands ------------------------------------------------------------------------------
    def on_command(self, stamp: int, tau: np.ndarray, now: float,
                   same_cycle: bool = False) -> bool:
        """A command answering the state stamped `stamp` (ns) arrived; True when the plant
        stepped on it (lockstep). `same_cycle`: it was computed in the cycle that published
        that state (the single loop), so no silence went by without a tick since: a cycle
        that overran is caught up by the next tick, from that state on this command."""
        if self.done:
            return False  # the run is over: a late answer must not step past its duration
        u = self.plant.accept(tau)
        if u is None:
            self.stats.invalid_commands += 1
            return False
        if not self.lockstep:
            t_sent = self._sent.pop(stamp, None)
            if t_sent is not None:
                self.stats.latency.add_one(round((now - t_sent) * 1e9))
            elif self.refuse_stale:
                self.stats.stale_commands += 1
                return False
            if self.catch_up and not same_cycle and self._next is not None \
                    and now - self._next >= self.dt:
                # Periods went by with no tick (this process was stopped, or starved): they
                # are stepped first, as the timer would have, on what was in force then (the
                # hold once the watchdog trips). A command taken before the late tick must
                # not feed the watchdog across that silence, or the plant would run the
                # whole gap on the stale command with no trip.
                self.tick(now)
            self._take(u, now, stamp)
            return False
        if stamp != self.stamp:
            self.stats.stale_commands += 1
            return False
        if self.pacing.answered():
            self.log("info", f"the graph answers again at t = {self.plant.time():.3f} s")
        self._take(u, now, stamp)
        self._step(now)
        return True

    def _take(self, u: np.ndarray, now: float, stamp: int) -> None:
        self.plant.command(u, self.plant.time() if self.lockstep else now)
        self._answers = stamp
        if not self.started:
            self.started = True
            self.stats.wall_start = now
            self.stats.sim_time = 0.0

    # -- lockstep ------------------------------------------------------------------------------
    def poll(self, now: float) -> PaceAction:
        """Lockstep, while waiting for the answer (about every ms): RESEND (send the state
        again), STEP (stepped unanswered: send the new state) or WAIT; true unless WAIT."""
        action = self.pacing.poll(now)
        self.stats.resent = self.pacing.resent
        if action is PaceAction.STEP:
            self._step(now, answered=False)
        return action

    def _gone(self, waited: float) -> None:
        p = self.plant
        self.log("warning", f"no answer for {waited * 1e3:.0f} ms of wall time at t = "
                 f"{p.time():.3f} s: the graph counts as gone; stepping on unanswered (the "
                 f"watchdog, {p.watchdog_timeout * 1e3:.1f} ms of {p.clock}, then the safe "
                 "hold)")

    # -- real time -----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Real time, every period: one step with what is in force (with `catch_up`, one
        more for each period missed). Before the first command no deadline counts and the
        plant steps as its policy has it before a command (an arm reads its feedback; a
        simulated plant's time stands still)."""
        if not self.started:
            self._step(now)
            return
        if self._next is None:
            self._next = now
        late = int((now - self._next) // self.dt)  # whole periods with no tick
        if late > 0:
            self.stats.missed_deadlines += late
        self._next += (late + 1) * self.dt if late > 0 else self.dt
        for _ in range(1 + late if self.catch_up and late > 0 else 1):
            self._step(now)

    # -- stepping ------------------------------------------------------------------------------
    def _step(self, now: float, answered: bool = True) -> None:
        status = self.plant.step(self.plant.time() if self.lockstep else now)
        if status is None:
            return
        st = self.stats
        st.ticks += 1
        st.sim_time += self.dt
        st.wall_end = now
        if status == HOLD:
            st.held += 1
        elif status == WAITING:
            st.waiting += 1
        elif status == COMMAND:
            if answered:
                st.commanded += 1
                if self._answers == self.stamp:
                    st.in_cycle += 1
            else:
                st.unanswered += 1
        if not answered:
            st.unanswered_steps += 1
        st.trips = self.plant.trips
        self.stamp = self.plant.stamp()
