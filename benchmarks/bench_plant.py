"""Time MujocoPlant.step() + state(), and the simulated/wall-time speed of 10 s of sim.

Run: python benchmarks/bench_plant.py   (prints only; not a test)
"""

from __future__ import annotations

import time

import numpy as np

from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig, replace_config


def bench(name: str, cfg: PlantConfig, sim_seconds: float = 10.0) -> None:
    plant = MujocoPlant(cfg)
    plant.reset()
    tau = plant.bias_forces()  # hold the home pose (roughly, for the realistic plant)
    n = round(sim_seconds / plant.dt)
    for _ in range(1000):  # warm up
        plant.step(tau)
        plant.state()
    plant.reset()
    ticks = np.empty(n)
    clock = time.perf_counter
    wall0 = clock()
    for k in range(n):
        t0 = clock()
        plant.step(tau)
        plant.state()
        ticks[k] = clock() - t0
    wall = clock() - wall0
    us = ticks * 1e6
    print(
        f"{name:<32} step()+state(): median {np.median(us):5.1f} µs, p99 "
        f"{np.percentile(us, 99):5.1f} µs, max {us.max():6.1f} µs | "
        f"{plant.time:.1f} s simulated in {wall:.3f} s wall = {plant.time / wall:5.1f}x real time"
    )


def main() -> None:
    ideal = PlantConfig.ideal()
    bench("ideal", ideal)
    bench("default (friction, armature)", PlantConfig())
    bench(
        "paper (+1.25 kg, delay 4, noise)",
        replace_config(
            PlantConfig(),
            payload={"mass": 1.25},
            delay={"ticks": 4},
            noise={"position_std": 1e-4, "velocity_std": 1e-3},
        ),
    )
    bench(
        "+ tool wrench",
        replace_config(PlantConfig(), disturbance={"tool_wrench": [1, 0, -2, 0, 0, 0.1]}),
    )


if __name__ == "__main__":
    main()
