"""
``leader``: a virtual leader driving a predefined path through ``cmd_vel``.

On every own ``odom`` message it publishes the path's ``(v_L, beta_L)`` at
that stamp as ``cmd_vel`` (TwistStamped, angular.z = v tan(beta)/l):
``straight``, ``circle`` (constant beta) or ``straight_turn_straight``
(Sec. 3.7.2).  With ``path: teleop`` it relays ``teleop/cmd_vel``
(TwistStamped, e.g. teleop_twist_keyboard with ``stamped:=true``) instead,
clamped to (3.5), and stops when the teleop commands go stale.

    ros2 run merlin leader --ros-args --params-file config/v_formation.yaml -r __ns:=/merlin1
"""
from geometry_msgs.msg import TwistStamped
from merlin.ros_util import (declare_table, fill_cmd, node_options, now_sec, run, set_result,
                             SimTimeCheck, stamp_to_sec, StartupError, updated)
from merlin_formation import params as P
from merlin_formation.model import saturate, steering_from_yaw_rate, yaw_rate
from nav_msgs.msg import Odometry
from rclpy.node import Node


class LeaderNode(Node):

    def __init__(self, **kw):
        super().__init__('leader', **kw)
        values = declare_table(self, P.LEADER)
        try:
            self.path = P.leader_path(values)
            self.limits = P.limits_from(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        self.teleop_timeout = values['teleop_timeout']
        self.teleop = None          # (receive time [s], v, beta)
        self.teleop_beta = 0.0
        self.stale_stops = 0
        self.cmd = TwistStamped()
        self.pub = self.create_publisher(TwistStamped, 'cmd_vel', 10)
        self.create_subscription(Odometry, 'odom', self.on_odom, 50)
        self.create_subscription(TwistStamped, 'teleop/cmd_vel', self.on_teleop, 10)
        self.add_on_set_parameters_callback(self.on_set)
        self.sim_time_check = SimTimeCheck(self)     # teleop_timeout is on the node clock
        self.get_logger().info('teleop relay' if self.path is None else
                               f'path {self.path.kind}: v {self.path.v} m/s, beta '
                               f'{self.path.beta} rad')

    def on_set(self, changes):
        try:
            values = updated(self, P.LEADER, changes)
            path, limits = P.leader_path(values), P.limits_from(values)
        except ValueError as exc:
            return set_result(str(exc))
        self.path, self.limits = path, limits
        self.teleop_timeout = values['teleop_timeout']
        return set_result(None)

    def on_teleop(self, msg):
        lim = self.limits
        self.teleop_beta = steering_from_yaw_rate(msg.twist.linear.x, msg.twist.angular.z,
                                                  lim.wheelbase, self.teleop_beta)
        self.teleop = (now_sec(self), msg.twist.linear.x, self.teleop_beta)

    def on_odom(self, msg):
        t = stamp_to_sec(msg.header.stamp)
        if self.path is not None:
            v, beta = self.path.inputs(t)
        elif self.teleop is not None and now_sec(self) - self.teleop[0] <= self.teleop_timeout:
            v, beta = self.teleop[1], self.teleop[2]
        else:
            if self.teleop is not None:
                self.stale_stops += 1
                self.get_logger().warning(f'teleop commands older than teleop_timeout '
                                          f'{self.teleop_timeout} s: stopping')
                self.teleop = None
            v, beta = 0.0, 0.0
        v, beta = saturate(v, beta, self.limits)   # Eq. (3.5)
        self.pub.publish(fill_cmd(self.cmd, t, v, yaw_rate(v, beta, self.limits.wheelbase)))


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [LeaderNode(**node_options(argv))]


def main(args=None):
    return run(LeaderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
