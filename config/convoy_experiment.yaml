# The MERLIN convoy experiment of 5.6 (Fig. 5.12): 3 robots on a 6 m x 6 m
# field around a virtual target, 5 Hz communication (every 20 steps of 0.01 s).
#
#   merlin scenario convoy_experiment             (one process per node, lockstep)
#   merlin scenario convoy_experiment --offline
#
# Choices the text leaves open (docs/convoy.md): the target rests at the field
# centre, the radius shrinks 2.0 -> 1.5 m at 0.05 m/s from 10 s, then the target
# moves at 0.05 m/s along x while the radius grows back, and stops at 30 s.

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "MERLIN experiment of 5.6: 3 robots, 5 Hz communication, 6 m x 6 m field"
    duration: 40.0          # [s]
    agents: 3
    placement: jitter
    jitter: 0.5
    seed: 0
    settle: 5.0

/**/*:
  ros__parameters:
    wheelbase: 0.25         # [m]
    v_max: 2.0              # [m/s]
    beta_max: 0.3           # [rad]
    ts: 0.01                # [s]

/**/sim:
  ros__parameters:
    cmd_timeout: 0.5
    lockstep: true

/**/target:
  ros__parameters:
    c0: [0.0, 0.0]
    r0: 2.0
    r_min: 0.5
    phase_t0:     [0.0, 10.0, 20.0, 30.0]
    phase_vx:     [0.0, 0.0, 0.05, 0.0]
    phase_vy:     [0.0, 0.0, 0.0, 0.0]
    phase_r_rate: [0.0, -0.05, 0.05, 0.0]
    phase_names: ["1 balanced deployment", "2 shrink 2.0 -> 1.5 while static",
                  "3 target moves, radius 1.5 -> 2.0", "3 target stops, convoy settles"]

/**/convoy_agent:
  ros__parameters:
    mode: decentralized
    t_f: 2.0
    mu: 0.001
    weights: [5.0, 10.0, 1.0, 30.0, 8.0]
    balance_cost: gap
    consensus: none
    target_prediction: constant_velocity
    gamma0: [0.4, 0.0]
    comm_every: 20          # 5 Hz at ts = 0.01 s (5.6)
    stale_after: 0.5        # [s]
