# Delay and sensor noise (issue 14, "model error"): a command-to-torque delay of 0, 2, 5 and
# 10 ms (`plant.delay.ticks`, 1 tick = 1 ms) against Gaussian noise on the measured joint
# velocities (`plant.noise.velocity_std`, rad/s, every joint; the physics never sees it),
# free motion at 2 rad/s, one period. A delay takes phase margin from every feedback: PF's
# (C + K)s acts at K's rates (≥ 15 /s, 1/(15 /s) = 67 ms: 10 ms is 15 % of it), ET's residual
# is a loop at Λ = 15 /s through the same delay. Noise on q̇ enters s = q̇c − q̇ directly: PF
# feeds it back through (C + K) (a torque noise of K σ_q̇), ET through u_r's filter (Λ).
#
#   ktc sweep config/studies/delay_noise.yaml --out runs/delay_noise --jobs 2
#   ktc report runs/delay_noise     # RMSE-norm maps (delay × noise), one per compensator
description: "PF, ET, ID against a command delay of 0-10 ms × velocity noise"
runs:
  - {name: PF, compensator: PF, pf: {k_mass: 15.0, k_identity: 10.0}}
  - {name: ET, compensator: ET, et: {lambda: 15.0}}
  - {name: ID, compensator: ID}
base:
  periods: 1
grid:
  plant.delay.ticks: [0, 2, 5, 10]
  plant.noise.velocity_std: [0.0, 0.01, 0.05]
