# kinova_torque_ctrl: the Kortex low-level torque bridge (real Gen3 or its emulation), in ROS 2
# params-file format:
#   kortex_bridge --ros-args --params-file config/gen3_kortex.yaml -p kortex_bridge:ip:=192.168.1.10
# (an override must name the node: a plain `-p ip:=...` is a /** value, and this file's
# kortex_bridge section wins over /**)
#   kortex_bridge --emulated --ros-args --params-file config/gen3_kortex.yaml   # no robot
# The other nodes take their gains from config/gen3_sim.yaml and, on the arm, this file after
# it (the later file wins): task_qp and inner_loop then run in real time at FIFO priority:
#   inner_loop --ros-args --params-file config/gen3_sim.yaml --params-file config/gen3_kortex.yaml
# The priorities need a real-time-capable account (README, "Real-time priority on a robot PC");
# where they are refused each node says so in one line and runs on.
/**:
  ros__parameters:
    rate_hz: 1000.0                   # cyclic rate; below ~800 Hz the actuators degrade
    stepping: realtime                # the arm sets the pace: answer each state at once
    tick: compiled                    # the tick's arithmetic by numba kernels (`ktc warmup`)
    rt_priority: 80                   # SCHED_FIFO of each node's threads (the cyclic: 81)
    cpu_affinity: ""                  # e.g. "2-3" on a PC with isolcpus=2,3
    defer_gc: true
    model:
      rotor_inertia: true             # the safe hold's gravity model (armature: no effect on g)
      armature: [0.40, 0.40, 0.40, 0.40, 0.22, 0.22, 0.22]  # kg m²

kortex_bridge:
  ros__parameters:
    emulated: false                   # true: the MuJoCo-emulated arm (plant below), no robot
    ip: 192.168.1.10                  # the arm's factory address
    username: admin                   # Kinova's factory credentials: change them on the arm
    password: admin
    tcp_port: 10000                   # configuration router (sessions, modes)
    udp_port: 10001                   # cyclic router (BaseCyclic.Refresh)
    session_inactivity_timeout_ms: 60000
    connection_inactivity_timeout_ms: 2000
    effort_limit: [39.0, 39.0, 39.0, 39.0, 9.0, 9.0, 9.0]   # N m, every torque clipped to it
    velocity_limit: [1.3963, 1.3963, 1.3963, 1.3963, 1.2218, 1.2218, 1.2218]  # rad/s -> ends
    position_soft_margin: 0.05        # rad inside the URDF limits of joints 2, 4, 6 -> ends
    watchdog_timeout: 0.010           # s without /effort_command -> safe hold (gravity + damping)
    watchdog_exit_timeout: 0.100      # s without /effort_command in torque mode -> ends
    reenter_torque: false             # true: commands that return enter torque mode again
    hold_damping: 5.0                 # N m s/rad, damping of the safe hold
    reply_timeout: 0.003              # s, a Refresh's timeout (Kinova's example: 3 ms)
    max_missed_replies: 20            # missed replies in a row -> torque control ends
    move_home: false                  # true: the arm's Home action first, then torque mode
    measured_torque_sign: -1.0        # the Gen3 reports its torque reversed (Kinova's example)
    control_mode: torque              # torque | current (current_motor = tau / (gear x kt))
    gear_ratio: [100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 100.0]  # current mode (mc_kinova)
    torque_constant: [0.11, 0.11, 0.11, 0.11, 0.076, 0.076, 0.076]  # N m/A, current mode
    effort_source: measured           # /joint_states effort: measured (sign-corrected) | commanded
    duration: 0.0                     # s it runs (waiting included), then stops (0: Ctrl-C)
    # The 1 kHz exchange runs in a ROS-free child process (SCHED_FIFO rt_priority + 1):
    orphan_timeout: 1.0               # s it holds the arm after this node died, then stops
    start_timeout: 30.0               # s for it to connect and start (position mode)
    stop_timeout: 5.0                 # s this node waits for its clean stop
    plant:                            # the emulated arm only (same fields as gen3_sim.yaml)
      timestep: 0.001
      integrator: implicitfast
      friction:
        enabled: true
        coulomb: [3.0, 3.0, 3.0, 3.0, 1.25, 1.25, 1.25]     # N m
        viscous: [2.416, 2.416, 2.416, 2.416, 1.1, 1.1, 1.1]  # N m s/rad
      armature:
        enabled: true
        values: [0.40, 0.40, 0.40, 0.40, 0.22, 0.22, 0.22]  # kg m²
      payload:
        mass: 0.0
        offset: [0.0, 0.0, 0.0]
      initial_q: [0.0, 0.26179939, 3.14159265, -2.26892803, 0.0, 0.95993109, 1.57079633]

task_qp:
  ros__parameters:
    rt_priority: 70                   # below the inner loop: the torque path goes first

inner_loop:
  ros__parameters:
    rt_priority: 80

recorder:
  ros__parameters:
    rt_priority: 0                    # an observer: it must yield to the control path
