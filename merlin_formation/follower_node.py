"""``follower``: one robot's delay-compensating formation controller.

Subscribes ``leader/odom`` (the leader's odometry, possibly delayed) and
``odom`` (its own); on every own odometry message it runs
:class:`merlin_formation.control.Follower` and publishes ``cmd_vel``
(``geometry_msgs/TwistStamped``: linear.x = v, angular.z = v tan(beta)/l)
and ``formation`` (``diagnostic_msgs/DiagnosticArray``: rho, alpha, phi,
their desired values, the measured delay, the mode and the counters).

    ros2 run merlin follower --ros-args --params-file config/v_formation.yaml -r __ns:=/merlin2
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from merlin.ros_util import (DiagReport, StartupError, declare_table, fill_cmd, now_sec,
                             odom_to_state, run, set_result, updated)
from merlin_formation import params as P
from merlin_formation.control import Follower

WHY = {'no_own_state': 'no own odometry yet', 'no_leader': 'no leader data yet',
       'stale': 'leader data too old', 'no_history': 'own state at the leader stamp not stored',
       'too_close': 'closer to the leader than rho_min'}


def configure(values):
    """Pure check of the follower parameters: ``(cfg, warnings)`` or ``ValueError``.

    Refuses gains outside the stability region (3.15)/(3.23) for
    ``delay_max`` with a message that names the bound.
    """
    cfg = P.follower_config(values)
    errors, warnings, _ = P.gain_errors(cfg)
    if errors:
        raise ValueError('; '.join(errors))
    return cfg, warnings


class FollowerNode(Node):

    def __init__(self):
        super().__init__('follower')
        values = declare_table(self, P.FOLLOWER)
        try:
            cfg, warnings = configure(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        for w in warnings:
            self.get_logger().warning(f'gains stable but oscillatory: {w}')
        self.get_logger().info(
            f'mode {cfg.mode}, rho_d {cfg.rho_d} m, alpha_d {cfg.alpha_d} rad, gains '
            f'k_rho {cfg.gains.k_rho} k_alpha {cfg.gains.k_alpha} d_rho {cfg.gains.d_rho} '
            f'd_alpha {cfg.gains.d_alpha}, certified for delays up to {cfg.delay_max} s')
        self.own_timeout = values['own_timeout']
        self.follower = Follower(cfg)
        self.last_status = None
        self.last_own_wall = None
        self.watchdog_stopped = False
        self.cmd = TwistStamped()
        self.diag = DiagReport(self.get_fully_qualified_name(), self.get_namespace())
        self.pub_cmd = self.create_publisher(TwistStamped, 'cmd_vel', 10)
        self.pub_form = self.create_publisher(DiagnosticArray, 'formation', 10)
        self.create_subscription(Odometry, 'leader/odom', self.on_leader, 50)
        self.create_subscription(Odometry, 'odom', self.on_own, 50)
        self.add_on_set_parameters_callback(self.on_set)
        self.create_timer(max(self.own_timeout / 2.0, 0.05), self.watchdog)

    def on_set(self, changes):
        try:
            cfg, warnings = configure(updated(self, P.FOLLOWER, changes))
        except ValueError as exc:
            return set_result(str(exc))
        for w in warnings:
            self.get_logger().warning(f'gains stable but oscillatory: {w}')
        self.follower.cfg = cfg
        for c in changes:
            if c.name == 'own_timeout':
                self.own_timeout = c.value
        return set_result(None)

    def on_leader(self, msg):
        self.follower.on_leader(odom_to_state(msg))

    def on_own(self, msg):
        self.last_own_wall = now_sec(self)
        self.watchdog_stopped = False
        self.follower.on_own(odom_to_state(msg))
        cmd = self.follower.command()
        self.pub_cmd.publish(fill_cmd(self.cmd, cmd.t, cmd.v, cmd.omega))
        self.report(cmd)

    def watchdog(self):
        """Own odometry silent for own_timeout (node clock): command a stop, say so once."""
        if self.last_own_wall is None or self.watchdog_stopped:
            return
        age = now_sec(self) - self.last_own_wall
        if age > self.own_timeout:
            self.watchdog_stopped = True
            self.pub_cmd.publish(fill_cmd(self.cmd, now_sec(self), 0.0, 0.0))
            self.get_logger().warning(f'own odometry silent for {age:.2f} s > own_timeout '
                                      f'{self.own_timeout} s: stopping the robot')

    def report(self, cmd):
        cfg = self.follower.cfg
        if cmd.status != self.last_status:
            if cmd.status == 'ok':
                if self.last_status is not None:
                    self.get_logger().info(f'tracking resumed (delay {cmd.delay:.2f} s)')
            elif cmd.status == 'stale':
                self.get_logger().warning(
                    f'leader data {cmd.delay:.2f} s old > leader_timeout {cfg.leader_timeout} s: '
                    'stopping the robot until fresh data arrives')
            else:
                self.get_logger().warning(f'stopped: {WHY[cmd.status]}')
            self.last_status = cmd.status
        level = DiagnosticStatus.OK if cmd.status == 'ok' else DiagnosticStatus.WARN
        values = {'rho': cmd.rho, 'alpha': cmd.alpha, 'phi': cmd.phi,
                  'rho_d': cfg.rho_d, 'alpha_d': cfg.alpha_d,
                  'e_rho': cmd.rho - cfg.rho_d, 'e_alpha': cmd.alpha - cfg.alpha_d,
                  'delay': cmd.delay, 'mode': cfg.mode, 'status': cmd.status,
                  'v': cmd.v, 'beta': cmd.beta, 'saturated': cmd.saturated}
        values.update(self.follower.counts)
        values['own_out_of_order'] = self.follower.history.out_of_order
        text = 'tracking' if cmd.status == 'ok' else 'stopped: ' + WHY[cmd.status]
        self.pub_form.publish(self.diag.update(cmd.t, level, text, values))

    def close(self):
        c = self.follower.counts
        self.get_logger().info('counts: ' + ', '.join(f'{k}={v}' for k, v in c.items()))


def main(args=None):
    return run(FollowerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
