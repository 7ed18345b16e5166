# Non-cooperative tracking from a camera-style relative pose (dissertation 3.7.3,
# Figs. 3.21/3.22, Table 3.2).  No communication: each follower sees the
# target merlin1 only through its own camera node, which turns the sim's
# odometry of target and follower into the target's pose in the follower's
# base frame (range, bearing, heading), 0.4-0.6 s late (drawn per frame,
# rounded up to N*Ts: 0.5 or 0.6 s), with noise, a field of view, range limits
# and dropouts; the follower runs source: relative.  rho_d = 1.5 m,
# alpha_d = 0, k = 1.5; the target drives at 0.3 m/s, straight, then an arc
# with 5 deg steering, then straight.  Two followers track the same target
# independently: merlin_p with the P law (3.11) (Fig. 3.21) and merlin_pd with
# the PD law (3.19), d = -0.135 (Fig. 3.22).  The sim does not model
# collisions, so both start at the same pose.
#
#   merlin scenario visual_tracking [--offline] [--json]
#
# The camera noise assumed here (stated in docs/visual_tracking.md):
# range 0.02 m, bearing 1 deg, relative heading 2 deg (std), 5 % dropouts.

# Overriding a value: put -p AFTER --params-file (the later one wins), e.g.
#   merlin follower --ros-args --params-file THIS_FILE -r __ns:=/merlin_pd -p k_rho:=1.2
# A -p given BEFORE the file is overridden by the file.  (rcl applies the
# params-file keys and -p, which is key "/**", in the order they first appear;
# that is why the shared values below sit under "/**/*", not under "/**".)

merlin_scenario:
  ros__parameters:
    description: "Camera tracking (Figs. 3.21/3.22): rho_d = 1.5 m, alpha_d = 0, k = 1.5, P vs PD (d = -0.135), 0.4-0.6 s, 0.3 m/s, 5 deg"
    duration: 70.0          # [s] of sim time
    settle_time: 10.0       # [s] Table 3.2: from about 10 s to the end
    leader: merlin1
    links: ["merlin1>merlin_p", "merlin1>merlin_pd"]
    cameras: ["merlin_p", "merlin_pd"]   # these followers see merlin1 through a camera node

/**/*:                      # every node (not "/**": see the header)
  ros__parameters:
    wheelbase: 0.5          # [m] l (not given in the dissertation; set yours)
    v_max: 1.0              # [m/s] Eq. (3.5)
    beta_max: 0.5           # [rad] Eq. (3.5)
    ts: 0.1                 # [s] sampling period; one camera frame per period

/**/sim:
  ros__parameters:
    robots: [merlin1, merlin_p, merlin_pd]
    merlin1: {initial_pose: [0.0, 0.0, 0.0]}        # [m, m, rad] the target
    merlin_p: {initial_pose: [-1.6, 0.0, 0.0]}      # 1.6 m behind it (Fig. 3.22)
    merlin_pd: {initial_pose: [-1.6, 0.0, 0.0]}
    cmd_timeout: 0.5        # [s]
    lockstep: true

/**/leader:
  ros__parameters:
    path: straight_turn_straight
    v: 0.3                  # [m/s] target speed
    beta: 0.0872664626      # [rad] 5 deg on the arc
    t_start: 5.0            # [s] both robots start moving after about 5 s
    t_straight: 10.0        # [s]
    turn_angle: 1.5707963268  # [rad] a quarter turn (about 30 s on the arc)

/**/follower:
  ros__parameters:
    source: relative        # the target's pose from target/pose (the camera)
    speed_window: 1.0       # [s] baseline of the target speed estimator
    rho_d: 1.5              # [m]
    alpha_d: 0.0            # [rad]
    k_rho: 1.5
    k_alpha: 1.5
    delay_max: 0.6          # [s] the camera's worst delay (0.6 s after rounding)
    leader_timeout: 1.5     # [s] an older newest frame stops the robot

/merlin_p/follower:
  ros__parameters: {mode: p, d_rho: 0.0, d_alpha: 0.0}
/merlin_pd/follower:
  ros__parameters: {mode: pd, d_rho: -0.135, d_alpha: -0.135}

/**/camera:
  ros__parameters:
    delay_min: 0.4          # [s] capture to result, drawn per frame
    delay_max: 0.6          # [s]
    noise_rho: 0.02         # [m] std of the range
    noise_alpha: 0.0174532925  # [rad] 1 deg std of the bearing
    noise_yaw: 0.0349065850    # [rad] 2 deg std of the relative heading
    fov: 1.2217304764       # [rad] 70 deg
    range_min: 0.3          # [m]
    range_max: 5.0          # [m]
    dropout: 0.05           # probability that a frame is lost
/merlin_p/camera: {ros__parameters: {seed: 1}}
/merlin_pd/camera: {ros__parameters: {seed: 2}}
