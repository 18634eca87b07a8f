# The paper's experiment matrix (section V, Tables I and II). Each run overrides the base
# config (config/gen3_sim.yaml) with the gains below; everything else comes from there.
runs:
  - name: free_ID
    table: I
    row: ID
    compensator: ID
    payload_kg: 0.0
    paper_rmse_mm: {x: 103.3, y: 45.2, z: 67.3}
  - name: free_PF
    table: I
    row: ID + PF
    compensator: PF
    payload_kg: 0.0
    pf: {k_mass: 15.0, k_identity: 10.0}
    paper_rmse_mm: {x: 17.2, y: 25.5, z: 23.1}
  - name: load_PF
    table: II
    row: PF with Identity Gain
    compensator: PF
    payload_kg: 1.25
    pf: {k_mass: 15.0, k_identity: 0.0}
    paper_rmse_mm: {x: 6.84, y: 20.5, z: 21.1}
  - name: load_ET
    table: II
    row: External Torque Estimation
    compensator: ET
    payload_kg: 1.25
    et: {lambda: 15.0}
    paper_rmse_mm: {x: 8.6, y: 18.0, z: 15.9}
  - name: load_ID
    table: II
    row: Inverse Dynamic without PF
    compensator: ID
    payload_kg: 1.25
    paper_rmse_mm: {x: 103.4, y: 71.1, z: 173.0}
