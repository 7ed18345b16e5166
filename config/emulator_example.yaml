# Parameters of the `robot_emulator` node (docs/bridge.md): robot 1 on UDP.
# Fits config/bridge_example.yaml on the same machine:
#   merlin robot_emulator --ros-args --params-file config/emulator_example.yaml
#   ros2 run merlin robot_emulator --ros-args --params-file \
#       $(ros2 pkg prefix merlin)/share/merlin/config/emulator_example.yaml
/**/robot_emulator:
  ros__parameters:
    transport: udp              # udp | serial | pty (a new pty; its path is logged)
    bind_address: 0.0.0.0
    bind_port: 5601
    peer_address: 127.0.0.1     # the station running the bridge
    peer_port: 5600             # 0 only with learn_peer: true (answer the last good sender)
    serial_device: /dev/ttyUSB0 # transport: serial only
    baud: 115200
    robot_id: 1
    key_file: ''                # the same key file as the bridge's, or ''
    replay_window: 64
    link_timeout: 0.5           # [s] stop when the station is silent this long (MOS)
    wheelbase: 0.25             # [m]
    v_max: 2.0                  # [m/s]
    beta_max: 0.5               # [rad]
    rate: 10.0                  # [Hz] MOS sampling rate: one STATE frame per sample
    x0: 0.0                     # [m]
    y0: 0.0                     # [m]
    theta0: 0.0                 # [rad]
    diagnostics_period: 1.0     # [s]
