# kinova_torque_ctrl: every gain and figure of the simulated Gen3 set-up, in ROS 2
# params-file format (ros2 run ... --ros-args --params-file config/gen3_sim.yaml).
# The headless `ktc experiment` reads this same file: one source for every gain.
/**:
  ros__parameters:
    use_sim_time: false
    rate_hz: 1000.0                   # control and plant rate
    stepping: lockstep                # lockstep: the bridge waits for each state's answer
                                      #   (deterministic); realtime: a 1 kHz wall clock, and
                                      #   the inner loop answers each state with the latest q̈c
    tick: compiled                    # compiled: the tick's arithmetic by numba kernels
                                      #   (`ktc warmup` compiles them); numpy: the plain code
    rt_priority: 0                    # SCHED_FIFO 1..99 for each node's threads; 0: off (a
                                      #   simulation on a shared machine)
    cpu_affinity: ""                  # CPUs the nodes may use ("2", "2-3"); "": any
    defer_gc: true                    # garbage collector only between ticks
    model:
      rotor_inertia: true             # the controller's model knows the reflected rotor inertia
      armature: [0.40, 0.40, 0.40, 0.40, 0.22, 0.22, 0.22]  # kg m², same figures as the plant

sim_bridge:
  ros__parameters:
    watchdog_timeout: 0.010           # s without a command -> safe hold (lockstep: sim time)
    dead_graph_timeout: 0.5           # s (wall), lockstep: no answer that long -> the graph
                                      #   is gone; the plant steps on, the watchdog counts
    hold_damping: 5.0                 # N m s/rad, damping of the safe hold (gravity + damping)
    stats_period: 10.0                # s (wall): the running figures logged this often (0: at the end)
    plant:
      timestep: 0.001
      integrator: implicitfast
      friction:                       # mc_kinova figures (README.md, "The plant"); unknown to the model
        enabled: true
        coulomb: [3.0, 3.0, 3.0, 3.0, 1.25, 1.25, 1.25]     # N m
        viscous: [2.416, 2.416, 2.416, 2.416, 1.1, 1.1, 1.1]  # N m s/rad
      armature:
        enabled: true
        values: [0.40, 0.40, 0.40, 0.40, 0.22, 0.22, 0.22]  # kg m²
      payload:
        mass: 0.0                     # kg at the tool frame; the paper's load is 1.25
        offset: [0.0, 0.0, 0.0]       # m, payload centre in the tool frame
      disturbance:
        joint_torque: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # N m
        tool_wrench: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]         # N, N m (world axes, at the tool)
      noise:
        position_std: 0.0
        velocity_std: 0.0
        seed: 0
      delay:
        ticks: 0                      # command-to-torque delay in plant steps
      initial_q: [0.0, 0.26179939, 3.14159265, -2.26892803, 0.0, 0.95993109, 1.57079633]

task_qp:
  ros__parameters:
    task:
      dp: 60.0                        # 1/s², position stiffness Dp (section V)
      dd: 15.5                        # 1/s, position damping Dd
      posture_weight: 1.0e-4          # relative to the position task (section V)
      posture_kp: 10.0                # 1/s², posture task towards home
      posture_kd: 6.3                 # 1/s
      home_q: [0.0, 0.26179939, 3.14159265, -2.26892803, 0.0, 0.95993109, 1.57079633]
      orientation_weight: 0.0         # 0: orientation task off
      orientation_kp: 60.0
      orientation_kd: 15.5
      acceleration_limit: [20.0, 20.0, 20.0, 20.0, 30.0, 30.0, 30.0]  # rad/s²
      velocity_horizon: 0.05          # s: q̇ + q̈·h must stay within the velocity limits
      torque_margin: 0.95             # fraction of the peak effort the QP may plan with
    reference:
      center: [0.45, 0.0, 0.45]       # m, base frame; circle in the y–z plane
      radius: 0.25                    # m
      omega: 2.0                      # rad/s
      settle_time: 0.5                # s holding the start pose
      approach_time: 2.0              # s, minimum-jerk move to the circle's start
      ramp_time: 1.5                  # s, angular speed ramp 0 -> omega
      periods: 2                      # circles tracked after the ramp

inner_loop:
  ros__parameters:
    compensator: PF                   # ID | PF | ET
    pf:
      k_mass: 15.0                    # K = k_mass M + k_identity I  (eq. 36)
      k_identity: 10.0
    et:
      lambda: [15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 15.0]    # 1/s, Λ (eq. 6), scalar or 7
    switch_blend_time: 0.02           # s, cross-fade of the feedback term on a switch
    max_state_age: 0.005              # s: an older joint state is not answered
    max_acceleration_age: 0.020       # s, realtime: an older q̈c gives the safe command (the QP
                                      #   may miss a few states on a busy machine; a q̈c 20 ms
                                      #   old lags the task loop's ~8 rad/s by 0.15 rad)
    fallback_damping: 5.0             # N m s/rad, safe command = g − D q̇
    publish_float64_array: true       # mirror /effort_command on /effort_controller/commands
    effort_controller_reliability: reliable  # its QoS: reliable, as ros2_control subscribes
