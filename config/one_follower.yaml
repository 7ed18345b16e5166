# One leader and one follower behind a delay buffer: the smallest formation,
# for starting every node by hand (README, "One follower by hand").  merlin1
# drives a circle at 1 m/s, beta_L = 0.05 rad; merlin2 follows at
# rho_d = 2 m, alpha_d = pi/4 with the PD law (3.19), Thm 3.5 gains for
# T = 0.8 s; the leader's odometry reaches it 0.4-0.8 s late (drawn; 0.5-0.8 s
# after rounding up to N*Ts).
#
# This file is a ROS 2 params file for every node AND a scenario:
#   merlin scenario one_follower                         (every node, one per process)
# or by hand, one terminal each (every node but sim on sim time; the sim waits
# for both robots, up to start_timeout, and logs what it waits for):
#   merlin sim --ros-args --params-file config/one_follower.yaml -p rate:=1.0
#   merlin leader --ros-args --params-file config/one_follower.yaml -r __ns:=/merlin1 -p use_sim_time:=true
#   merlin delay_buffer --ros-args --params-file config/one_follower.yaml -r __ns:=/merlin2 -r input:=/merlin1/odom -r output:=/merlin2/leader/odom -p use_sim_time:=true
#   merlin follower --ros-args --params-file config/one_follower.yaml -r __ns:=/merlin2 -p use_sim_time:=true
# (on a ROS install: ros2 run merlin sim ..., and so on).

# Overriding a value: put -p AFTER --params-file (the later one wins), e.g.
#   merlin sim --ros-args --params-file config/one_follower.yaml -p robots:=[merlin1,merlin2]
# A -p given BEFORE the file is overridden by the file.  (rcl applies the
# params-file keys and -p, which is key "/**", in the order they first appear;
# that is why the shared values below sit under "/**/*", not under "/**".)
# Keys a node does not declare are refused by `merlin scenario` and logged
# as a warning by the node itself.

merlin_scenario:
  ros__parameters:
    description: "One follower behind a 0.4-0.8 s delay buffer, PD (3.19) with Thm 3.5 gains (README: by hand)"
    duration: 30.0          # [s] of sim time
    settle_time: 15.0       # [s] statistics (Table 3.1 form) start here
    leader: merlin1
    links: ["merlin1>merlin2"]
    delay_buffers: true     # one delay_buffer node on the link

/**/*:                      # every node (not "/**": see the header)
  ros__parameters:
    wheelbase: 0.5          # [m] l (not given in the dissertation; set yours)
    v_max: 2.0              # [m/s] Eq. (3.5)
    beta_max: 0.5           # [rad] Eq. (3.5)
    ts: 0.1                 # [s] sampling period Ts

/**/sim:
  ros__parameters:
    robots: [merlin1, merlin2]
    merlin1: {initial_pose: [0.0, 0.0, 0.0]}      # [m, m, rad]
    merlin2: {initial_pose: [-2.0, -1.0, 0.0]}
    cmd_timeout: 0.5        # [s] stale commands stop a robot
    lockstep: true          # advance only when both robots answered (sim side only)
    start_timeout: 300.0    # [s] by hand: time to start the other three nodes

/**/leader:
  ros__parameters:
    path: circle
    v: 1.0                  # [m/s] v_L
    beta: 0.05              # [rad] beta_L

/**/follower:
  ros__parameters:
    mode: pd
    k_rho: 0.6766764161830634     # 4 e^-2 / T, Thm 3.5, T = 0.8 s  [1/s]
    k_alpha: 0.6766764161830634
    d_rho: -0.1353352832366127    # -e^-2
    d_alpha: -0.1353352832366127
    delay_max: 0.8          # [s] T: the gains are checked against Eq. (3.23) for it
    leader_timeout: 1.5     # [s]

/merlin2/follower:
  ros__parameters: {rho_d: 2.0, alpha_d: 0.7853981633974483}     # pi/4

/**/delay_buffer:
  ros__parameters:
    delay_min: 0.4          # [s]
    delay_max: 0.8          # [s]
    hold_time: 2.0          # [s] each drawn delay is held this long
/merlin2/delay_buffer: {ros__parameters: {seed: 2}}
