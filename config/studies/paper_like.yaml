# The "paper-like" profile (issue 14): the paper's five runs (section V, Tables I and II;
# config/study.yaml: their gains, payloads and published RMSEs in `meta`) with the
# controller's model leaving the drives' reflected rotor inertia out (`model.rotor_inertia:
# false`; the plant has it, as the real Gen3 has), everything else config/gen3_sim.yaml's
# (friction at the mc_kinova figures). Of the variants config/studies/rotor_inertia.yaml and
# model_error.yaml map (rotor inertia, friction ×0.5-2, inertias ±20 %), the closest to the
# paper's Tables I-II. The graph takes the same profile with one parameter:
# `ros2 run kinova_torque_ctrl inner_loop --ros-args --params-file config/gen3_sim.yaml
# -p model.rotor_inertia:=false` (and the same for task_qp), or `model.rotor_inertia: false`
# in a copy of the params file.
#
#   ktc sweep config/studies/paper_like.yaml --out runs/paper_like
#   ktc report runs/paper_like      # the table beside the paper's
#
# Table II comes within a few mm of the paper's for PF and ET and ID's z error is near the
# paper's; Table I's PF stays 3-4× below the paper's 17/26/23 mm in every variant tried.
description: "The paper's experiment matrix on the paper-like profile (rotor inertia unknown to the model)"
runs_from: ../study.yaml
base:
  model.rotor_inertia: false
