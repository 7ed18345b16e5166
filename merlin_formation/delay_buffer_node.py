"""``delay_buffer``: republish an Odometry topic with piecewise-constant delays.

Subscribes ``input`` and publishes ``output`` (remap both), holding each
message for its own delay: drawn in ``[delay_min, delay_max]``, held for
``hold_time`` and rounded up to ``N * ts`` (rule 1 of 3.7).  Stamps are left
unchanged (rule 4), so the receiver measures the delay.  Messages can be
dropped with probability ``loss`` (seeded); every drop is counted and
reported on ``/diagnostics``.  One node per link; several can share a
process: give ``--link NAMESPACE:INPUT:OUTPUT`` once per link.

On sim time (``use_sim_time:=true``) each ``/clock`` tick first releases
everything due by then, and then says so on ``/clock_ack``
(``std_msgs/Header``: the tick's stamp, ``frame_id`` = this node).  The
lockstep ``sim`` publishes a step's odometry only after every delay buffer
has acknowledged the step's clock, so a follower always has the leader data
due at that step before its own odometry, however loaded the machine is.

    ros2 run merlin delay_buffer --ros-args --params-file config/v_formation.yaml \\
        -r __ns:=/merlin2 -r input:=/merlin1/odom -r output:=/merlin2/leader/odom
    ros2 run merlin delay_buffer --link /merlin2:/merlin1/odom:/merlin2/leader/odom \\
        --link /merlin3:/merlin1/odom:/merlin3/leader/odom --ros-args --params-file f.yaml
"""
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from merlin.ros_util import (StartupError, declare_table, diag_array, diag_status, now_sec,
                             run, set_result, stamp_to_sec, updated)
from merlin_formation import params as P
from merlin_formation.delay import DelayLine


class DelayBufferNode(Node):

    def __init__(self, namespace=None, remap=None):
        kw = {}
        if namespace is not None:
            kw = {'namespace': namespace, 'cli_args': ['--ros-args'] + [
                a for src, dst in (remap or {}).items() for a in ('-r', f'{src}:={dst}')]}
        super().__init__('delay_buffer', **kw)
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
        if self.get_parameter('use_sim_time').value:
            # every /clock tick releases (on_clock): no release timer to wake up as well
            self.ack = Header(frame_id=self.get_fully_qualified_name())
            self.ack_pub = self.create_publisher(Header, '/clock_ack', 50)
            self.create_subscription(Clock, '/clock', self.on_clock, 50)
        else:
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

    def release(self, now=None):
        # The newest input stamp is a lower bound of "now" that does not
        # depend on which of /clock and the input arrived first.
        now = max(now_sec(self) if now is None else now, self.newest_in)
        for msg in self.line.pop_due(now):
            self.pub.publish(msg)

    def on_clock(self, msg):
        self.release(stamp_to_sec(msg.clock))
        self.ack.stamp = msg.clock
        self.ack_pub.publish(self.ack)

    def report(self):
        values = dict(self.line.counts, pending=len(self.line))
        self.diag.publish(diag_array(now_sec(self), [diag_status(
            self.get_fully_qualified_name(), DiagnosticStatus.OK, 'delaying', values)]))

    def close(self):
        self.get_logger().info('counts: ' + ', '.join(
            f'{k}={v}' for k, v in self.line.counts.items()) + f', pending={len(self.line)}')


def parse_links(argv):
    """Split ``--link NS:INPUT:OUTPUT`` options off ``argv``; ``ValueError`` names a bad one."""
    links, rest, it = [], [], iter(argv)
    for a in it:
        if a == '--ros-args':
            rest.append(a)
            rest.extend(it)
            break
        if a != '--link':
            rest.append(a)
            continue
        spec = next(it, '')
        parts = spec.split(':')
        if len(parts) != 3 or not all(parts):
            raise ValueError(f"--link '{spec}' must be NAMESPACE:INPUT:OUTPUT")
        links.append(tuple(parts))
    return links, rest


def main(args=None):
    argv = list(sys.argv if args is None else args)
    try:
        links, argv = parse_links(argv)
    except ValueError as exc:
        sys.stderr.write(f'delay_buffer: {exc}\n')
        return 2
    if not links:
        return run(DelayBufferNode, argv)
    return run(lambda: [DelayBufferNode(ns, {'input': i, 'output': o}) for ns, i, o in links],
               argv)


if __name__ == '__main__':
    raise SystemExit(main())
