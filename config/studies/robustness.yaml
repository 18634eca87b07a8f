# A robustness map: PF and ET with the paper's gains against a payload the model does not know
# and a delay between command and torque. `ktc sweep config/studies/robustness.yaml`, then
# `ktc report` draws the RMSE norm over the two swept fields, one map a compensator.
description: "PF and ET against an unknown payload and a command delay"
runs:
  - {name: PF, compensator: PF, pf: {k_mass: 15.0, k_identity: 0.0}}
  - {name: ET, compensator: ET, et: {lambda: 15.0}}
base:
  periods: 1
grid:
  payload_kg: [0.0, 0.625, 1.25]
  plant.delay.ticks: [0, 2, 4]
