# Decentralized convoy protection of a moving target, the four phases of 5.5.2
# (Alg. 3, Figs. 5.8-5.11): 4 car-like agents on a ring around a virtual target.
#
# This file is a ROS 2 params file for every node AND a scenario:
#   merlin scenario convoy_decentralized             (one process per node, lockstep)
#   merlin scenario convoy_decentralized --offline   (the same without ROS)
#   ros2 run merlin convoy_agent --ros-args --params-file config/convoy_decentralized.yaml \
#       -r __ns:=/merlin1 -p ahead:=merlin2 -p behind:=merlin4 -p agents:=4
#
# What the text leaves open (choices documented in docs/convoy.md):
#   target speed 0.05 m/s, headings 0, 90, 180, 270 deg in phases 3a-3c;
#   linear radius ramps of 0.1 m/s (2.5 -> 3.5 m in phase 2, back in phase 4);
#   the wheelbase l = 0.25 m, speed limits [0, 2] m/s.
# Given by the text (5.5.2 / 5.6): t_f = 2 s, dt = 0.01 s, mu = 0.001,
#   steering within +-0.3 rad, weights [5, 10, 1, 30, 8].

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "Decentralized PMPC (Alg. 3), 4 agents, the four phases of 5.5.2"
    duration: 75.0          # [s] of sim time
    agents: 4
    placement: jitter       # balanced angles, each moved by up to jitter * pi / N
    jitter: 0.5
    seed: 0                 # --seed S draws other initial angles
    settle: 5.0             # [s] a settled window starts 5 s after each phase start

/**/*:
  ros__parameters:
    wheelbase: 0.25         # [m] l
    v_max: 2.0              # [m/s] Eq. (3.5) in the sim; the PMPC's upper speed set-point
    beta_max: 0.3           # [rad] Fig. 5.12
    ts: 0.01                # [s] sim, control and horizon step (5.5.2)

/**/sim:
  ros__parameters:
    cmd_timeout: 0.5        # [s]
    lockstep: true

/**/target:
  ros__parameters:
    c0: [0.0, 0.0]          # [m]
    r0: 2.5                 # [m]
    r_min: 0.5              # [m]
    #            1 deploy, 2 move + grow, 3a 90 deg, 3b 180 deg, 3c 270 deg, 4 shrink, 4 still
    phase_t0:     [0.0,  10.0, 20.0,  30.0,  40.0,  50.0, 60.0]    # [s]
    phase_vx:     [0.0,  0.05, 0.0,  -0.05,  0.0,   0.0,  0.0]     # [m/s]
    phase_vy:     [0.0,  0.0,  0.05,  0.0,  -0.05,  0.0,  0.0]     # [m/s]
    phase_r_rate: [0.0,  0.1,  0.0,   0.0,   0.0,  -0.1,  0.0]     # [m/s]
    phase_names: ["1 deploy (static target)", "2 target moves, radius 2.5 -> 3.5",
                  "3a heading 90 deg", "3b heading 180 deg", "3c heading 270 deg",
                  "4 pause, radius 3.5 -> 2.5", "4 still"]

/**/convoy_agent:
  ros__parameters:
    mode: decentralized
    t_f: 2.0                # [s] horizon
    mu: 0.001               # gradient step of (5.37)
    weights: [5.0, 10.0, 1.0, 30.0, 8.0]   # rho1..rho5 (5.6)
    v_min: 0.0              # [m/s]
    balance_cost: gap       # corrected balancing (finding 1); cos = (5.33b) as written
    consensus: none         # finding 2: metropolis freezes the spacing
    target_prediction: constant_velocity
    gamma0: [0.4, 0.0]      # [m/s, rad] 5.5.2
    comm_every: 1           # messages every step
    stale_after: 0.5        # [s]
