# The paper's five runs (section V, Tables I and II; config/study.yaml: their gains, payloads
# and published RMSEs in `meta`) on the "paper-like" profile, config/gen3_paper_like.yaml: the
# controller's model without the drives' reflected rotor inertia (the plant has it), friction
# at the mc_kinova figures. `ktc sweep config/studies/paper_like.yaml --jobs 2`, then `ktc
# report` (the table beside the paper's). Table II comes within a few mm of the paper's for
# PF and ET and ID's z error is the paper's; Table I's PF stays 3-4× below the paper's
# 17/26/23 mm in every variant tried (rotor inertia, friction ×0.5-2, inertias ±20 %).
description: "The paper's experiment matrix on the paper-like profile (rotor inertia unknown to the model)"
config: ../gen3_paper_like.yaml
runs_from: ../study.yaml
