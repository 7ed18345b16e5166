"""
``bridge``: one MERLIN robot <-> ROS 2, over protocol v2 (UDP or serial).

One per robot, on the robot's embedded PC or on the control station.

* STATE frames -> ``odom`` (nav_msgs/Odometry: header.stamp = measurement
  time, yaw in the orientation, twist.linear.x = v, twist.angular.z = yaw
  rate).
* ``cmd_vel`` (geometry_msgs/TwistStamped: linear.x = v, angular.z = yaw
  rate) -> COMMAND frames, ``beta = atan(l omega / v)``, clamped to (3.5);
  stamps too far from the clock are refused.
* Watchdog: while ``cmd_vel`` is silent for more than ``cmd_timeout``,
  every tick sends a stop.
* ``estop`` (std_msgs/Bool): true engages the robot's emergency stop
  (repeated every tick while engaged), false releases it.
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): link state, last
  frame age, and a counter for every kind of refused frame.

Frames are accepted only from the configured peer and robot id, sent by
the robot (direction bit), of a type a robot sends, with a valid tag when
a key is set, stamped within ``max_clock_offset`` of the clock and not
before the bridge started, and not replayed.  See ``docs/bridge.md`` and
``docs/security.md``.
The logic lives in :mod:`merlin_bridge.station` and the codec in
:mod:`merlin_bridge.protocol`; this module only wires them to ROS.
"""
from geometry_msgs.msg import TwistStamped

from merlin.ros_util import now_sec, run, stamp_to_sec, state_to_odom
from merlin.sim.model import State
from merlin_bridge import params
from merlin_bridge.protocol import (CommandFrame, EstopFrame, from_us, HeartbeatFrame, LinkMonitor,
                                    ProtocolError, StateFlags, StateFrame, to_us)
from merlin_bridge.ros_link import Endpoint
from merlin_bridge.station import ESTOP, HEARTBEAT, Station, STOP

from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Bool


class BridgeNode(Node):
    """ROS adapter of :class:`~merlin_bridge.station.Station` and the v1 codec."""

    def __init__(self):
        super().__init__('bridge')
        self.end = Endpoint(self, params.BRIDGE, params.BRIDGE_CHOICES, params.BRIDGE_RUNTIME,
                            params.check_bridge, self._apply, from_robot=True,
                            types=(StateFrame, HeartbeatFrame, EstopFrame))
        p = self.params = self.end.params
        self.rx, self.tx, self.transport = self.end.rx, self.end.tx, self.end.transport
        self.link = self.end.link           # updated by accepted frames only
        self.station = Station(params.limits_from(p.values), p['cmd_timeout'],
                               p['max_cmd_age'], 1.0 / p['heartbeat_rate'], p['v_eps'])
        self.counts = {'state_rx': 0, 'heartbeat_rx': 0, 'estop_rx': 0, 'odom_published': 0,
                       'commands_sent': 0, 'stops_sent': 0, 'heartbeats_sent': 0,
                       'estops_sent': 0, 'tx_failed': 0}
        self.robot_flags = None
        self._rejected_reported = 0
        self._odom = Odometry()
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self.create_subscription(TwistStamped, 'cmd_vel', self._on_cmd, 10)
        self.create_subscription(Bool, 'estop', self._on_estop, 10)
        self.create_timer(1.0 / p['heartbeat_rate'], self._on_tick)
        # frames are handled in the reader thread (lowest STATE -> odom latency):
        # _on_frame touches only robot_flags, its counters and the odom
        # publisher, which no executor callback writes
        self.end.start(self._on_frame, self._publish_diagnostics, in_reader_thread=True)
        self.get_logger().info(self.end.describe())

    def _apply(self, values):
        self.station.limits = params.limits_from(values)
        self.station.cmd_timeout = values['cmd_timeout']
        self.station.max_cmd_age = values['max_cmd_age']
        self.station.v_eps = values['v_eps']
        self.link.timeout = values['link_timeout']

    # -- robot -> ROS -------------------------------------------------------

    def _on_frame(self, frame, now):
        # the receive path took only STATE, HEARTBEAT and ESTOP sent by the robot,
        # stamped within max_clock_offset of now: the odom stamp is a possible one
        kind = type(frame)
        if kind is StateFrame:
            self.counts['state_rx'] += 1
            self.robot_flags = frame.flags
            t = from_us(frame.stamp_us) if self.params['stamp_source'] == 'frame' else now
            state = State(t, frame.x, frame.y, frame.theta, frame.v, frame.omega)
            self.odom_pub.publish(state_to_odom(state, self._odom, self.params['frame_id'],
                                                self.params['child_frame_id']))
            self.counts['odom_published'] += 1
        elif kind is HeartbeatFrame:
            self.counts['heartbeat_rx'] += 1
        elif kind is EstopFrame:
            self.counts['estop_rx'] += 1
            self.get_logger().warning(f'robot {frame.robot_id} reports its emergency stop '
                                      f'{"engaged" if frame.engage else "released"}',
                                      throttle_duration_sec=1.0)

    # -- ROS -> robot -------------------------------------------------------

    def _send(self, counter, cls, t, *payload):
        try:
            data = self.tx.pack(cls, to_us(max(t, 0.0)), *payload)
        except ProtocolError as exc:     # cannot happen for clamped finite inputs
            self.counts['tx_failed'] += 1
            self.get_logger().error(f'not sent: {exc}')
            return
        if self.transport.send(data):
            self.counts[counter] += 1
            self.station.sent(now_sec(self))
        else:
            self.counts['tx_failed'] += 1
            self.get_logger().warning(f'send failed: {self.transport.last_tx_error}',
                                      throttle_duration_sec=1.0)

    def _on_cmd(self, msg):
        now = now_sec(self)
        stamp = stamp_to_sec(msg.header.stamp)
        cmd = self.station.on_cmd(now, stamp, msg.twist.linear.x, msg.twist.angular.z)
        if self.station.notice:
            self.get_logger().warning(self.station.notice, throttle_duration_sec=1.0)
        if cmd is not None:
            self._send('commands_sent', CommandFrame, stamp, cmd.v, cmd.beta, cmd.flags)

    def _on_estop(self, msg):
        self.station.estop = bool(msg.data)
        self._send('estops_sent', EstopFrame, now_sec(self), int(self.station.estop))

    def _on_tick(self):
        now = now_sec(self)
        action = self.station.tick(now)
        if self.station.notice:
            self.get_logger().warning(self.station.notice)
        if action == STOP:
            cmd = self.station.stop_command()
            self._send('stops_sent', CommandFrame, now, cmd.v, cmd.beta, cmd.flags)
        elif action == HEARTBEAT:
            self._send('heartbeats_sent', HeartbeatFrame, now)
        elif action == ESTOP:           # repeated while engaged
            self._send('estops_sent', EstopFrame, now, 1)

    # -- diagnostics --------------------------------------------------------

    def _publish_diagnostics(self):
        now = now_sec(self)
        link = self.link.state(now)
        rejected = self.rx.rejected
        values = dict(self.counts)
        values.update(self.station.counts)
        values['watchdog_active'] = self.station.watchdog_active
        values['estop_engaged'] = self.station.estop
        if self.robot_flags is not None:
            values.update({f'robot_{f.name.lower()}': bool(self.robot_flags & f)
                           for f in StateFlags})
        if link != LinkMonitor.UP:
            level, message = 'error', f'link {link}'
        elif rejected > self._rejected_reported or self.station.watchdog_active:
            level, message = 'warn', (f'link up; {rejected} frames refused'
                                      + ('; watchdog holds the robot stopped'
                                         if self.station.watchdog_active else ''))
        else:
            level, message = 'ok', 'link up'
        self._rejected_reported = rejected
        name = f'{self.get_fully_qualified_name()}: MERLIN robot {self.rx.robot_id}'
        self.end.publish_status(name, level, message, self.link, now, values)

    def close(self):
        """Stop the robot (best effort) and release the link; ``run`` calls it."""
        if getattr(self, 'station', None) is None:
            return
        try:
            cmd = self.station.stop_command()
            self._send('stops_sent', CommandFrame, now_sec(self), cmd.v, cmd.beta, cmd.flags)
        except Exception:  # noqa: BLE001 - shutting down: the robot's link-loss stop remains
            pass
        self.end.close()


def main(args=None):
    return run(BridgeNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
