# The MERLIN experiment of Figs. 3.17/3.18 (dissertation 3.7.2): three robots,
# the leader drives straight, turns around with beta_L = 5 deg and drives
# straight again at 0.5 m/s; followers at rho_d = 1.5 m, alpha_d = +-pi/6;
# PD law with k = 1.2, d = -0.135 (Fig. 3.18, Table 3.1); delays 0.4-0.8 s.
# For the uncompensated run of Fig. 3.17 set mode: uncompensated.
#
# On real robots: one follower per robot,
#   ros2 run merlin follower --ros-args --params-file merlin_experiment.yaml -r __ns:=/merlin2

# Overriding a value: put -p AFTER --params-file (the later one wins), e.g.
#   merlin follower --ros-args --params-file THIS_FILE -r __ns:=/merlin2 -p k_rho:=0.5
# A -p given BEFORE the file is overridden by the file.  (rcl applies the
# params-file keys and -p, which is key "/**", in the order they first appear;
# that is why the shared values below sit under "/**/*", not under "/**".)
# Keys a node does not declare are refused by `merlin scenario` and logged
# as a warning by the node itself.

merlin_scenario:
  ros__parameters:
    description: "MERLIN experiment (Figs. 3.17/3.18): rho = 1.5 m, alpha = +-pi/6, k = 1.2, d = -0.135, 0.5 m/s, 5 deg"
    duration: 70.0
    settle_time: 10.0
    leader: merlin1
    links: ["merlin1>merlin2", "merlin1>merlin3"]
    delay_buffers: true

/**/*:                      # every node (not "/**": see the header)
  ros__parameters:
    wheelbase: 0.5          # [m] l (not given in the dissertation; set yours)
    v_max: 1.0              # [m/s] Eq. (3.5)
    beta_max: 0.5           # [rad] Eq. (3.5)
    ts: 0.1                 # [s] MOS samples at 10 Hz

/**/sim:
  ros__parameters:
    robots: [merlin1, merlin2, merlin3]
    merlin1: {initial_pose: [0.0, 0.0, 0.0]}
    merlin2: {initial_pose: [-1.3, -0.75, 0.0]}
    merlin3: {initial_pose: [-1.3, 0.75, 0.0]}
    cmd_timeout: 0.5
    lockstep: true

/**/leader:
  ros__parameters:
    path: straight_turn_straight
    v: 0.5                  # [m/s]
    beta: 0.0872664626      # [rad] 5 deg
    t_start: 2.0            # [s]
    t_straight: 15.0        # [s]
    turn_angle: 3.14159265  # [rad] turnaround

/**/follower:
  ros__parameters:
    mode: pd
    k_rho: 1.2
    k_alpha: 1.2
    d_rho: -0.135
    d_alpha: -0.135
    delay_max: 0.8          # [s]
    leader_timeout: 1.5     # [s]

/merlin2/follower:
  ros__parameters: {rho_d: 1.5, alpha_d: 0.5235987755982988}     # pi/6
/merlin3/follower:
  ros__parameters: {rho_d: 1.5, alpha_d: -0.5235987755982988}    # -pi/6

/**/delay_buffer:
  ros__parameters:
    delay_min: 0.4
    delay_max: 0.8
    hold_time: 2.0
/merlin2/delay_buffer: {ros__parameters: {seed: 12}}
/merlin3/delay_buffer: {ros__parameters: {seed: 13}}
