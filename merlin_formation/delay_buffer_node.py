r"""
``delay_buffer``: republish an Odometry topic with piecewise-constant delays.

Subscribes ``input`` and publishes ``output`` (remap both), holding each
message for its own delay: drawn in ``[delay_min, delay_max]``, held for
``hold_time`` and rounded up to ``N * ts`` (rule 1 of 3.7).  Stamps are left
unchanged (rule 4), so the receiver measures the delay.  Messages can be
dropped with probability ``loss`` (seeded); every drop is counted and
reported on ``/diagnostics``.  One node per link; several can share a
process: give ``--link NAMESPACE:INPUT:OUTPUT`` once per link.

On sim time (``use_sim_time:=true``) each ``/clock`` tick releases
everything due by then.  With ``lockstep: true`` (set by ``merlin scenario``)
the buffer is a *source* of the step protocol (docs/lockstep.md): it needs
no clock at all.  When its input of step ``k - 1`` arrives it releases
everything due at ``t_k = t_(k-1) + ts`` and then acks step ``k`` on
``<output>/lockstep_ack`` (``geometry_msgs/PointStamped``: stamp ``t_k``,
``frame_id`` = this node, ``point.x`` = messages released so far,
``point.y`` = the newest input stamp held [s], ``point.z`` = messages lost
or dropped so far).  Its follower computes step ``k`` only with exactly
those messages, so the result does not depend on scheduling.

    ros2 run merlin delay_buffer --ros-args --params-file config/v_formation.yaml \
        -r __ns:=/merlin2 -r input:=/merlin1/odom -r output:=/merlin2/leader/odom
    ros2 run merlin delay_buffer --link /merlin2:/merlin1/odom:/merlin2/leader/odom \
        --link /merlin3:/merlin1/odom:/merlin3/leader/odom --ros-args --params-file f.yaml
"""
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from merlin.ros_util import (declare_table, diag_array, diag_status, lockstep_qos, node_options,
                             now_sec, run, set_result, SimTimeCheck, stamp_to_sec, StartupError,
                             updated)
from merlin.sim.lockstep import ACK_SUFFIX, next_step_ns, stamp_ns, step_ns
from merlin_formation import params as P
from merlin_formation.delay import DelayLine
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock


class DelayBufferNode(Node):

    def __init__(self, namespace=None, remap=None, **kw):
        if namespace is not None:
            kw = dict(kw, namespace=namespace, cli_args=list(kw.get('cli_args') or [
                '--ros-args']) + [a for src, dst in (remap or {}).items()
                                  for a in ('-r', f'{src}:={dst}')])
        super().__init__('delay_buffer', **kw)
        values = declare_table(self, P.DELAY_BUFFER)
        try:
            cfg = P.delay_config(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        self.line = DelayLine(cfg)
        self.newest_in = 0.0
        self.lockstep = values['lockstep']
        # lockstep: a follower whose reader matched late still gets every message
        # (its ack counts them), so the output keeps its history for late joiners
        self.pub = self.create_publisher(Odometry, 'output', lockstep_qos() if self.lockstep
                                         else 50)
        self.create_subscription(Odometry, 'input', self.on_input, 50)
        self.diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.add_on_set_parameters_callback(self.on_set)
        if self.lockstep:
            if cfg.delay_max <= 0.0:
                raise StartupError(f'{self.get_fully_qualified_name()}: delay_max = 0 s in '
                                   'lockstep: a zero-delay link is a direct link, run no buffer')
            # a follower that matches late still gets the acks it missed (the first one
            # is sent before any input)
            topic = self.resolve_topic_name('output') + ACK_SUFFIX
            self.ack = PointStamped()
            self.ack.header.frame_id = self.get_fully_qualified_name()
            self.ack_pub = self.create_publisher(PointStamped, topic, lockstep_qos())
            self.newest_ns = None
            self.lock_counts = {'input_duplicates': 0, 'input_gaps': 0}
            self.send_ack(step_ns(0, cfg.ts))       # step 0: nothing can be due yet
        elif self.get_parameter('use_sim_time').value:
            # every /clock tick releases (on_clock): no release timer to wake up as well
            self.create_subscription(Clock, '/clock', self.on_clock, 50)
        else:
            self.create_timer(cfg.ts / 2.0, self.release)
            # on wall time a simulation's stamps are long past: everything would go at once
            self.sim_time_check = SimTimeCheck(self)
        self.create_timer(1.0, self.report)
        self.get_logger().info(
            f'delays {cfg.delay_min}-{cfg.delay_max} s drawn (up to {cfg.effective_max:.3f} s '
            f'after rounding up to N*{cfg.ts} s), held {cfg.hold_time} s, loss {cfg.loss}, '
            f'seed {cfg.seed}' + (', lockstep source' if self.lockstep else ''))

    def on_set(self, changes):
        try:
            cfg = P.delay_config(updated(self, P.DELAY_BUFFER, changes))
        except ValueError as exc:
            return set_result(str(exc))
        if (any(c.name == 'lockstep' for c in changes)
                or (self.lockstep and cfg.ts != self.line.cfg.ts)):
            return set_result('lockstep and, in lockstep, ts are fixed at start; restart the '
                              'delay_buffer to change them')
        self.line.reconfigure(cfg)
        return set_result(None)

    def on_input(self, msg):
        if self.lockstep:
            self.on_step_input(msg)
            return
        t = stamp_to_sec(msg.header.stamp)
        self.newest_in = max(self.newest_in, t)
        self.line.push(t, msg)
        self.release()

    def on_step_input(self, msg):
        """Lockstep: the input of step k-1 completes what is due at t_k; release, then ack."""
        t_ns = stamp_ns(msg.header.stamp)
        ts = self.line.cfg.ts
        if self.newest_ns is not None and t_ns <= self.newest_ns:
            self.lock_counts['input_duplicates'] += 1       # the sim's resend of step 0
            return
        if self.newest_ns is not None and t_ns != next_step_ns(self.newest_ns, ts):
            self.lock_counts['input_gaps'] += 1
            self.get_logger().error(f'input stamped {t_ns * 1e-9:.3f} s does not follow '
                                    f'{self.newest_ns * 1e-9:.3f} s: a step was lost')
        self.newest_ns = t_ns
        t = stamp_to_sec(msg.header.stamp)
        self.newest_in = t
        self.line.push(t, msg)
        nxt = next_step_ns(t_ns, ts)
        for out in self.line.pop_due(nxt * 1e-9):
            self.pub.publish(out)
        self.send_ack(nxt)

    def send_ack(self, t_ns):
        self.ack.header.stamp.sec, self.ack.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        c = self.line.counts
        self.ack.point.x = float(c['released'])
        self.ack.point.y = float(self.newest_in)
        self.ack.point.z = float(c['lost'] + c['overflow'])
        self.ack_pub.publish(self.ack)

    def release(self, now=None):
        # The newest input stamp is a lower bound of "now" that does not
        # depend on which of /clock and the input arrived first.
        now = max(now_sec(self) if now is None else now, self.newest_in)
        for msg in self.line.pop_due(now):
            self.pub.publish(msg)

    def on_clock(self, msg):
        self.release(stamp_to_sec(msg.clock))

    def report(self):
        values = dict(self.line.counts, pending=len(self.line), **getattr(self, 'lock_counts', {}))
        self.diag.publish(diag_array(now_sec(self), [diag_status(
            self.get_fully_qualified_name(), DiagnosticStatus.OK, 'delaying', values)]))

    def close(self):
        counts = dict(self.line.counts, **getattr(self, 'lock_counts', {}))
        self.get_logger().info('counts: ' + ', '.join(
            f'{k}={v}' for k, v in counts.items()) + f', pending={len(self.line)}')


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


def compose(argv):
    """Create the nodes for ``merlin compose``: one per ``--link``, or one, with ``argv``."""
    links, rest = parse_links(argv)
    kw = node_options(rest)
    if not links:
        return [DelayBufferNode(**kw)]
    return [DelayBufferNode(ns, {'input': i, 'output': o}, **kw) for ns, i, o in links]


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
