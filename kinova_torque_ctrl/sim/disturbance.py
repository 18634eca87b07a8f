"""The plant's time-varying external loads, as functions of time alone (the analysis
rebuilds the very signal a run applied from the run's `PlantConfig`).

- `load_window`: when the loads act, [start_time, start_time + duration) (duration 0: for
  ever), in ns of sim time, as the phases are timed;
- `Multisine`: u(τ) = rms · √(2/L) Σₖ cos(2π k f₀ τ + φₖ), k = 1..L, τ = t − start_time,
  with Schroeder's phases φₖ = −π k (k − 1) / L (a low crest factor, so a small RMS still
  excites every line); period 1/f₀, and every line falls on a bin of a 1/f₀ window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plant_config import DisturbanceConfig


def load_window(config: DisturbanceConfig) -> tuple[int, int | None]:
    """[start, end) in ns of sim time (end None: the loads never end)."""
    start = round(config.start_time * 1e9)
    return start, (start + round(config.duration * 1e9)) if config.duration > 0 else None


@dataclass(frozen=True)
class Multisine:
    """The multisine joint torque of a `DisturbanceConfig` (eq. in the module docstring)."""

    rms: np.ndarray  # (7,) N m
    frequencies: np.ndarray  # (L,) Hz: k · f_min
    phases: np.ndarray  # (L,) rad, Schroeder's

    @classmethod
    def of(cls, config: DisturbanceConfig) -> Multisine:
        lines = int(config.multisine_lines)
        k = np.arange(1, lines + 1, dtype=float)
        return cls(rms=np.asarray(config.multisine_rms, dtype=float),
                   frequencies=k * float(config.multisine_f_min),
                   phases=-math.pi * k * (k - 1) / lines)

    @property
    def period(self) -> float:
        """s: 1 / f_min, the signal's period."""
        return 1.0 / float(self.frequencies[0])

    def shape(self, tau: np.ndarray | float) -> np.ndarray:
        """The unit-RMS waveform at τ s after the start: (N,) for τ (N,), a scalar for one."""
        tau = np.asarray(tau, dtype=float)
        arg = 2 * math.pi * np.multiply.outer(tau, self.frequencies) + self.phases
        return math.sqrt(2.0 / self.frequencies.size) * np.cos(arg).sum(axis=-1)

    def torque(self, tau: np.ndarray | float) -> np.ndarray:
        """N m: (7,) at one τ, (N, 7) at τ (N,)."""
        return np.multiply.outer(self.shape(tau), self.rms)
