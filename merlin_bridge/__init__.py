"""
MERLIN protocol v2 bridge: codec, transports, robot emulator (``docs/protocol.md``).

Layers, each importable on its own:

* :mod:`.protocol` -- the codec (no sockets): frames, CRC-16/CCITT-FALSE,
  HMAC tags with per-direction keys, the serial stream framer, the replay
  window and the receiver's checks.
* :mod:`.link` -- the receive path a node runs for every frame (peer
  check, receiver, link state), on any clock (no sockets, no ROS).
* :mod:`.transport` -- UDP, serial (pyserial) and pty byte transports (no
  mathematics).
* :mod:`.station`, :mod:`.emulator`, :mod:`.params` -- the pure logic of
  the two nodes: cmd_vel -> COMMAND and the watchdog; the emulated robot;
  the parameter tables and their checks.
* :mod:`.bridge_node`, :mod:`.emulator_node` -- the ROS 2 adapters
  (executables ``bridge`` and ``robot_emulator``); :mod:`.ros_link` what
  they share.
* :mod:`.hil` -- ``merlin hil`` (``ros2 run merlin hil``): a scenario with robots
  behind bridge + emulator, compared with the offline simulator.

The MERLIN lab's own byte formats are not public: protocol v2 (v1 with a
direction bit and timestamp bounds, ``docs/security.md``) is this suite's
own, documented and versioned, and kept in one module so that a lab can
adapt it to its firmware.
"""
