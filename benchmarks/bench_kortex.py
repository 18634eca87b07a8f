"""Cycle time of the Kortex bridge core against the emulated arm (prints only).

    .venv/bin/python benchmarks/bench_kortex.py [cycles]

Three figures, each median and p99 in µs over `cycles` 1 kHz cycles of gravity compensation:
the whole `KortexBridge.step` (bridge + emulated arm, i.e. + MuJoCo step and Kortex-unit
conversions), the emulated arm's `send` alone, and so the bridge's own share. On the real arm
`send` is a blocking UDP Refresh that Kinova puts at 1–2 ms from Python.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from kinova_torque_ctrl.control.safety import SafeHold
from kinova_torque_ctrl.hardware.emulated_arm import EmulatedKortexArm
from kinova_torque_ctrl.hardware.kortex_bridge import BridgeConfig, KortexBridge
from kinova_torque_ctrl.model import RobotModel
from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig


class TimedArm(EmulatedKortexArm):
    """The emulated arm, timing its own `send`."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.send_times: list[float] = []

    def send(self, command, timeout):
        t0 = time.perf_counter()
        try:
            return super().send(command, timeout)
        finally:
            self.send_times.append(time.perf_counter() - t0)


def stats(x: np.ndarray) -> str:
    us = np.asarray(x) * 1e6
    return f"median {np.median(us):7.1f} µs, p99 {np.percentile(us, 99):7.1f} µs"


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 5000
    model = RobotModel()
    arm = TimedArm(MujocoPlant(PlantConfig()))
    bridge = KortexBridge(arm, SafeHold(model, 5.0), BridgeConfig(), log=lambda lv, msg: None)
    fb = bridge.start(0.0)
    arm.send_times.clear()
    tau = model.gravity(fb.q)
    step = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fb = bridge.step(tau, (i + 1) * 1e-3)
        step[i] = time.perf_counter() - t0
        tau = model.gravity(fb.q)  # the controller's share: not timed
    send = np.asarray(arm.send_times[-n:])
    bridge.close()
    print(f"KortexBridge.step, {n} cycles against the emulated arm")
    print(f"  step (bridge + emulated arm): {stats(step)}")
    print(f"  emulated arm send alone:      {stats(send)}")
    print(f"  bridge core share:            {stats(step - send)}")
    print(f"  {bridge.stats.summary()}")


if __name__ == "__main__":
    main()
