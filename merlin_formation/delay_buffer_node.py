"""``delay_buffer``: republish an Odometry topic with piecewise-constant delays.

Subscribes ``input`` and publishes ``output`` (remap both), holding each
message for its own delay: drawn in ``[delay_min, delay_max]``, held for
``hold_time`` and rounded up to ``N * ts`` (rule 1 of 3.7).  Stamps are left
unchanged (rule 4), so the receiver measures the delay.  Messages can be
dropped with probability ``loss`` (seeded); every drop is counted and
reported on ``/diagnostics``.  One node per link; several can share a
process.

    ros2 run merlin delay_buffer --ros-args --params-file config/v_formation.yaml \\
        -r __ns:=/merlin2 -r input:=/merlin1/odom -r output:=/merlin2/leader/odom
"""
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node

from merlin.ros_util import (StartupError, declare_table, diag_array, diag_status, now_sec,
                             run, set_result, stamp_to_sec, updated)
from merlin_formation import params as P
from merlin_formation.delay import DelayLine


class DelayBufferNode(Node):

    def __init__(self):
        super().__init__('delay_buffer')
        values = declare_table(self, P.DELAY_BUFFER)
        try:
            cfg = P.delay_config(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        self.line = DelayLine(cfg)
        self.newest_in = 0.0
        self.pub = self.create_publisher(Odometry, 'output', 50)
        self.create_subscription(Odometry, 'input', self.on_input, 50)
        self.diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.add_on_set_parameters_callback(self.on_set)
        self.create_timer(cfg.ts / 2.0, self.release)
        self.create_timer(1.0, self.report)
        self.get_logger().info(
            f'delays {cfg.delay_min}-{cfg.delay_max} s (up to {cfg.effective_max:.3f} s after '
            f'rounding to N*{cfg.ts} s), held {cfg.hold_time} s, loss {cfg.loss}, seed {cfg.seed}')

    def on_set(self, changes):
        try:
            cfg = P.delay_config(updated(self, P.DELAY_BUFFER, changes))
        except ValueError as exc:
            return set_result(str(exc))
        self.line.reconfigure(cfg)
        return set_result(None)

    def on_input(self, msg):
        t = stamp_to_sec(msg.header.stamp)
        self.newest_in = max(self.newest_in, t)
        self.line.push(t, msg)
        self.release()

    def release(self):
        # The newest input stamp is a lower bound of "now" that does not
        # depend on which of /clock and the input arrived first.
        now = max(now_sec(self), self.newest_in)
        for msg in self.line.pop_due(now):
            self.pub.publish(msg)

    def report(self):
        values = dict(self.line.counts, pending=len(self.line))
        self.diag.publish(diag_array(now_sec(self), [diag_status(
            self.get_fully_qualified_name(), DiagnosticStatus.OK, 'delaying', values)]))

    def close(self):
        self.get_logger().info('counts: ' + ', '.join(
            f'{k}={v}' for k, v in self.line.counts.items()) + f', pending={len(self.line)}')


def main(args=None):
    return run(DelayBufferNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
