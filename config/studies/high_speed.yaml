# Fast circles (issue 14, "large, high-velocity errors", which the paper's lightweight
# hardware could not run safely): the circle at 2 (the paper's) to 6 rad/s, one period
# each, frictionless and with the plant's friction. `ktc sweep config/studies/high_speed.yaml`,
# then `ktc report` (the robustness map: the RMSE norm over speed and friction).
description: "The circle at 2 to 6 rad/s, with and without friction"
runs:
  - {name: PF, compensator: PF, pf: {k_mass: 15.0, k_identity: 10.0}}
  - {name: ET, compensator: ET, et: {lambda: 15.0}}
  - {name: ID, compensator: ID}
base:
  periods: 1
grid:
  reference.omega: [2.0, 3.0, 4.0, 5.0, 6.0]
  plant.friction.enabled: [false, true]
