# Model error (issue 14, "model error"): the controller's model's link masses and inertias
# off by ±20 % (`model.inertia_scale`; the plant keeps the URDF's) against the plant's
# friction at half, once and twice the mc_kinova figures (`plant.friction.scale`), free
# motion at the paper's 2 rad/s, one period. Both are torques the model does not predict:
# the inertia error is u_d = (σ − 1)(M q̈ + C q̇ + g) in the model's frame (gravity mostly:
# the arm moves slowly), friction is −τ_f(q̇). ET's residual takes both in (eq. 7); PF's K
# only resists what they do to s (eq. 33); ID has nothing but the task loop's Dp.
#
#   ktc sweep config/studies/model_error.yaml --out runs/model_error --jobs 2
#   ktc report runs/model_error      # the RMSE-norm heat map (σ × friction), one per run entry
description: "PF, ET, ID with the model's inertias ×0.8/1/1.2 against friction ×0.5/1/2"
runs:
  - {name: PF, compensator: PF, pf: {k_mass: 15.0, k_identity: 10.0}}
  - {name: ET, compensator: ET, et: {lambda: 15.0}}
  - {name: ID, compensator: ID}
base:
  periods: 1
grid:
  model.inertia_scale: [0.8, 1.0, 1.2]
  plant.friction.scale: [0.5, 1.0, 2.0]
