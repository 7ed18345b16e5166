# Fig. 3.14: delay-compensated outputs (3.10) with the P law (3.11),
# k_rho = 1.5, k_alpha = 2, constant delay 0.6 s: no steady-state error, but it oscillates.
#
# Runs with: merlin scenario p_type   (or ros2 launch merlin scenario.launch.py scenario:=p_type)

# Overriding a value: put -p AFTER --params-file (the later one wins), e.g.
#   merlin follower --ros-args --params-file THIS_FILE -r __ns:=/merlin2 -p k_rho:=0.5
# A -p given BEFORE the file is overridden by the file.  (rcl applies the
# params-file keys and -p, which is key "/**", in the order they first appear;
# that is why the shared values below sit under "/**/*", not under "/**".)
# Keys a node does not declare are refused by `merlin scenario` and logged
# as a warning by the node itself.

merlin_scenario:
  ros__parameters:
    description: "Delay-compensated P law (3.11), k_rho = 1.5, k_alpha = 2, delay 0.6 s: oscillates (Fig. 3.14)"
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
    mode: p
    k_rho: 1.5
    k_alpha: 2.0
    d_rho: 0.0
    d_alpha: 0.0
    delay_max: 0.6          # [s] T the gains are checked for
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
    delay_min: 0.6          # [s]
    delay_max: 0.6          # [s]
    hold_time: 2.0          # [s] each drawn delay is held this long
/merlin2/delay_buffer: {ros__parameters: {seed: 2}}
/merlin3/delay_buffer: {ros__parameters: {seed: 3}}
/merlin4/delay_buffer: {ros__parameters: {seed: 4}}
/merlin5/delay_buffer: {ros__parameters: {seed: 5}}
