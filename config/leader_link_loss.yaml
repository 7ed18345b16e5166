# The V-formation of v_formation.yaml (PD (3.19), Thm 3.5 gains, delays
# 0.4-0.8 s) with packet loss on the leader's links: the delay buffers of
# merlin1>merlin2 and merlin1>merlin3 drop each message with probability
# loss = 0.3 (seeded, counted as "lost"); the sub-followers' links lose none.
# docs/reliability_faults.md reports 10 %, 30 % and 50 % (bench/bench_faults.py
# writes the other levels from this file by changing the two loss values).
#
#   merlin scenario leader_link_loss                 (lockstep: equals --offline exactly)
#   merlin scenario leader_link_loss --offline

# Overriding a value: put -p AFTER --params-file (the later one wins), e.g.
#   merlin follower --ros-args --params-file THIS_FILE -r __ns:=/merlin2 -p k_rho:=0.5
# A -p given BEFORE the file is overridden by the file.  (rcl applies the
# params-file keys and -p, which is key "/**", in the order they first appear;
# that is why the shared values below sit under "/**/*", not under "/**".)
# Keys a node does not declare are refused by `merlin scenario` and logged
# as a warning by the node itself.

merlin_scenario:
  ros__parameters:
    description: "V-formation of v_formation with 30 % packet loss on the leader's links (merlin1>merlin2, merlin1>merlin3)"
    duration: 60.0          # [s] of sim time
    settle_time: 20.0       # [s] statistics (Table 3.1 form) start here
    leader: merlin1
    links: ["merlin1>merlin2", "merlin1>merlin3", "merlin3>merlin4", "merlin3>merlin5"]
    delay_buffers: true     # one delay_buffer node per link

/**/*:                      # every node (not "/**": see the header)
  ros__parameters:
    wheelbase: 0.5          # [m] l (not given in the dissertation; set yours)
    v_max: 2.0              # [m/s] Eq. (3.5)
    beta_max: 0.5           # [rad] Eq. (3.5)
    ts: 0.1                 # [s] sampling period Ts

/**/sim:
  ros__parameters:
    robots: [merlin1, merlin2, merlin3, merlin4, merlin5]
    merlin1: {initial_pose: [0.0, 0.0, 0.0]}      # [m, m, rad]
    merlin2: {initial_pose: [-2.0, -1.0, 0.0]}
    merlin3: {initial_pose: [-1.0, 2.0, 0.1]}
    merlin4: {initial_pose: [-4.0, -0.5, 0.0]}
    merlin5: {initial_pose: [-4.5, 3.5, 0.2]}
    cmd_timeout: 0.5        # [s] stale commands stop a robot
    lockstep: true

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
/merlin3/follower:
  ros__parameters: {rho_d: 2.0, alpha_d: -0.7853981633974483}    # -pi/4
/merlin4/follower:
  ros__parameters: {rho_d: 3.5, alpha_d: 0.5235987755982988}     # pi/6
/merlin5/follower:
  ros__parameters: {rho_d: 3.5, alpha_d: -0.5235987755982988}    # -pi/6

/**/delay_buffer:
  ros__parameters:
    delay_min: 0.4          # [s]
    delay_max: 0.8          # [s]
    hold_time: 2.0          # [s] each drawn delay is held this long
/merlin2/delay_buffer: {ros__parameters: {seed: 2, loss: 0.3}}     # the leader's links
/merlin3/delay_buffer: {ros__parameters: {seed: 3, loss: 0.3}}
/merlin4/delay_buffer: {ros__parameters: {seed: 4}}
/merlin5/delay_buffer: {ros__parameters: {seed: 5}}
