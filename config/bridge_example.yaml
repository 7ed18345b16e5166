# Parameters of the `bridge` node (docs/bridge.md), one robot over UDP.
# Fits config/emulator_example.yaml on the same machine:
#   merlin bridge --ros-args --params-file config/bridge_example.yaml
#   ros2 run merlin bridge --ros-args --params-file \
#       $(ros2 pkg prefix merlin)/share/merlin/config/bridge_example.yaml
/**/bridge:
  ros__parameters:
    transport: udp              # udp | serial
    bind_address: 0.0.0.0       # receive on every interface
    bind_port: 5600
    peer_address: 127.0.0.1     # the robot's embedded PC (here: the emulator)
    peer_port: 5601
    serial_device: /dev/ttyUSB0 # transport: serial only (device path or pyserial URL)
    baud: 115200
    robot_id: 1
    key_file: ''                # e.g. /etc/merlin/robot1.key (hex, yours, mode 0600); '' = no authentication
    replay_window: 64
    max_clock_offset: 1.0       # [s] refuse frames stamped further from our clock (chrony/NTP)
    rx_buffer: 1048576          # [B] UDP receive buffer asked for (capped by net.core.rmem_max)
    link_timeout: 0.5           # [s]
    wheelbase: 0.25             # [m] l of Eq. (2.20)
    v_max: 2.0                  # [m/s] Eq. (3.5)
    beta_max: 0.5               # [rad] Eq. (3.5)
    cmd_timeout: 0.5            # [s] watchdog
    max_cmd_age: 0.5            # [s] refuse older (or newer) cmd_vel stamps
    heartbeat_rate: 10.0        # [Hz] >= 1 / cmd_timeout
    v_eps: 0.001                # [m/s] keep the last steering angle below this speed
    stamp_source: frame         # frame: robot timestamp (synchronised clocks) | receive
    frame_id: odom
    child_frame_id: base_link
    diagnostics_period: 1.0     # [s]
