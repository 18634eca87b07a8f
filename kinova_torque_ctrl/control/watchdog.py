"""The command watchdog of a bridge (sim or Kortex): no fresh command -> safe hold.

It lives in the control layer beside the hold it leads to (`safety.SafeHold`), so that both
bridges, the sim's and the Kortex one, import it downwards.

Pure bookkeeping on a clock the caller chooses (sim time in lockstep, wall time in real
time): `feed(t)` on every valid command, `check(t)` every tick. It trips once the last
command is older than `timeout` and recovers on the next command; each transition is
reported once so the bridge can log it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class WatchdogEvent:
    tripped: bool  # True: just tripped; False: just recovered
    t: float  # s, when
    silence: float  # s without a command at that moment


class CommandWatchdog:
    def __init__(self, timeout: float) -> None:
        if not (timeout > 0 and math.isfinite(timeout)):  # inf would never trip
            raise ValueError(f"watchdog timeout must be finite and > 0 s, got {timeout}")
        self.timeout = timeout
        self.last_command: float | None = None
        self.tripped = True  # nothing commanded yet: hold until the first command
        self.trips = 0

    def feed(self, t: float) -> WatchdogEvent | None:
        """A valid command arrived at t (s)."""
        self.last_command = t
        if self.tripped:
            self.tripped = False
            return WatchdogEvent(tripped=False, t=t, silence=0.0)
        return None

    def check(self, t: float) -> WatchdogEvent | None:
        """Call each tick; returns an event when the watchdog trips."""
        if self.tripped or self.last_command is None:
            return None
        silence = t - self.last_command
        if silence > self.timeout + 1e-9:  # 1 ns of slack: times are float seconds
            self.tripped = True
            self.trips += 1
            return WatchdogEvent(tripped=True, t=t, silence=silence)
        return None
