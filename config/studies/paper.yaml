# The paper's five runs (section V, Tables I and II) as a sweep: `ktc sweep
# config/studies/paper.yaml`. The runs, their gains and the paper's RMSE are config/study.yaml's
# (written once, there); every run uses the base config (config/gen3_sim.yaml) for the rest.
description: "The paper's experiment matrix: free motion (Table I) and a 1.25 kg payload not in the model (Table II)"
runs_from: ../study.yaml
