"""``sim``: the built-in simulator for running the real nodes without robots.

Simulates every robot named in ``robots`` with the car-like kinematics
(2.20) under the limits (3.5): consumes ``/<robot>/cmd_vel``
(TwistStamped), publishes ``/<robot>/odom`` (Odometry) every ``ts``, and
optionally drives ``/clock`` so that all other nodes (started with
``use_sim_time:=true``) run on sim time.

With ``lockstep`` the simulator publishes step ``k`` and waits until every
robot that has a ``cmd_vel`` publisher has answered it (a command stamped
with that odometry's stamp) before it integrates to step ``k + 1``; that
lets a whole formation run faster than real time and stay correct.  Each
step publishes ``/clock`` first; when delay buffers acknowledge clock ticks
on ``/clock_ack`` (they do on sim time), the step's odometry follows only
once all of them have released what is due, so every follower sees the same
data at every step as in the offline simulator.  A
robot whose command is older than ``cmd_timeout`` (sim time) is stopped,
as MERLIN's on-board safety does.
"""
import random
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from merlin.ros_util import (StartupError, declare, declare_table, diag_array, diag_status,
                             refuse_live_changes, run, sec_to_stamp, stamp_to_sec,
                             state_to_odom)
from merlin_formation import params as P
from merlin_formation.model import State, saturate, steering_from_yaw_rate, step


class Robot:
    __slots__ = ('name', 'state', 'v', 'omega', 'beta', 'cmd_t', 'answered', 'pub',
                 'sub', 'odom', 'stopped')

    def __init__(self, name, pose):
        self.name = name
        self.state = State(0.0, *pose)
        self.v = self.omega = self.beta = 0.0
        self.cmd_t = None        # stamp of the newest command [s]
        self.answered = -1.0     # newest odometry stamp this robot answered [s]
        self.stopped = False
        self.odom = Odometry()


class SimNode(Node):

    def __init__(self):
        super().__init__('sim')
        values = declare_table(self, P.SIM)
        try:
            self.limits = P.limits_from(values)
            errors = P.check_ranges(P.SIM, values)
            if errors:
                raise ValueError('; '.join(errors))
        except ValueError as exc:
            raise StartupError(f'sim: {exc}') from None
        self.ts = values['ts']
        self.cmd_timeout = values['cmd_timeout']
        self.lockstep = values['lockstep']
        self.lock_timeout = values['lockstep_timeout']
        self.rate = values['rate']
        if not self.lockstep and self.rate <= 0.0:
            raise StartupError('sim: rate = 0 (as fast as possible) needs lockstep = true; '
                               'set rate > 0 for a free-running clock')
        self.duration = values['duration']
        expect = list(values['expect_subscribers'])
        self.expect = expect + [0] * (len(values['robots']) - len(expect))
        self.start_timeout = values['start_timeout']
        self.expect_acks = values['expect_acks']
        self.created = time.monotonic()
        self.noise = (values['noise_xy'], values['noise_theta'])
        self.rng = random.Random(values['seed'])
        self.robots = []
        for name in values['robots']:
            pose = declare(self, f'{name}.initial_pose', [0.0, 0.0, 0.0],
                           f'initial [x, y, theta] of {name}', 'm, m, rad')
            if len(pose) != 3:
                raise StartupError(f'sim: {name}.initial_pose = {list(pose)} must be [x, y, theta]')
            self.robots.append(Robot(name, [float(c) for c in pose]))
        qos = QoSProfile(depth=50)
        for r in self.robots:
            r.pub = self.create_publisher(Odometry, f'/{r.name}/odom', qos)
            r.sub = self.create_subscription(TwistStamped, f'/{r.name}/cmd_vel',
                                             lambda m, r=r: self.on_cmd(r, m), qos)
        self.clock_pub = (self.create_publisher(Clock, '/clock', 10)
                          if values['publish_clock'] else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.acks = {}           # delay buffer -> newest acknowledged clock stamp [s]
        self.ack_sub = (self.create_subscription(Header, '/clock_ack', self.on_ack, 50)
                        if self.lockstep and self.clock_pub is not None else None)
        # 'idle': before the start; 'acks': clock out, waiting for acks; 'odom': odometry out
        self.phase = 'idle'
        self.clock = Clock()
        self.t = 0.0
        self.k = 0
        self.waiting_since = None
        self.wall0 = None
        self.counts = {'steps': 0, 'lockstep_timeouts': 0, 'ack_timeouts': 0, 'clock_resends': 0,
                       'odom_resends': 0,
                       'stale_stops': 0, 'commands': 0, 'commands_old': 0}
        self.clock_sent = 0.0
        refuse_live_changes(self, 'sim')
        self.create_timer(0.05, self.poll)
        if self.rate > 0.0:
            self.create_timer(self.ts / self.rate, self.tick)
        self.get_logger().info(
            f'{len(self.robots)} robots, ts {self.ts} s, '
            + (f'lockstep, rate {"max" if self.rate == 0 else self.rate}x' if self.lockstep
               else f'free-running at {self.rate}x'))

    # -- commands ------------------------------------------------------------
    def on_cmd(self, r, msg):
        t = stamp_to_sec(msg.header.stamp)
        self.counts['commands'] += 1
        if r.cmd_t is not None and t < r.cmd_t:
            self.counts['commands_old'] += 1
            return
        r.cmd_t = t
        r.v = msg.twist.linear.x
        r.omega = msg.twist.angular.z
        r.answered = max(r.answered, t)
        if self.lockstep and self.phase == 'odom' and self.rate == 0.0 and self.all_answered():
            self.advance()

    def on_ack(self, msg):
        self.acks[msg.frame_id] = max(self.acks.get(msg.frame_id, -1.0), stamp_to_sec(msg.stamp))
        if self.phase == 'acks' and self.all_acked():
            self.publish_odom()

    def all_acked(self):
        n = sum(1 for t in self.acks.values() if t >= self.t - 1e-9)
        return n >= self.ack_sub.get_publisher_count()

    def controlled(self):
        return [r for r in self.robots if r.sub.get_publisher_count() > 0]

    def all_answered(self):
        return all(r.answered >= self.t - 1e-9 for r in self.controlled())

    # -- stepping ------------------------------------------------------------
    def poll(self):
        """Start once discovery is complete; enforce the lockstep timeout."""
        if self.phase == 'idle':
            missing = [r.name for r, n in zip(self.robots, self.expect)
                       if r.pub.get_subscription_count() < max(n, 1)
                       or r.sub.get_publisher_count() == 0]
            if self.ack_sub is not None and \
                    self.ack_sub.get_publisher_count() < self.expect_acks:
                missing.append(f'{self.expect_acks} /clock_ack publishers')
            waited = time.monotonic() - self.created
            if missing and waited < self.start_timeout:
                return
            if missing:
                self.get_logger().warning(f'starting without full discovery of {missing} '
                                          f'after {waited:.1f} s')
            self.wall0 = time.monotonic()
            self.get_logger().info('starting the clock')
            self.publish()
            return
        if self.phase == 'odom' and self.duration and self.t >= self.duration - 1e-9:
            return                 # finished: the last odometry is out, nothing to wait for
        if self.phase == 'acks' and time.monotonic() - self.clock_sent > 0.1:
            # a buffer whose /clock subscription matched after the tick went out (volatile
            # topic) never saw it: send the same tick again; releasing twice is harmless
            self.counts['clock_resends'] += 1
            self.clock_sent = time.monotonic()
            self.clock_pub.publish(self.clock)
        if self.phase == 'acks' and time.monotonic() - self.waiting_since > self.lock_timeout:
            late = [n for n, t in self.acks.items() if t < self.t - 1e-9]
            self.counts['ack_timeouts'] += 1
            self.get_logger().warning(f't = {self.t:.1f} s: no /clock_ack from '
                                      f'{late or "a delay buffer"} within {self.lock_timeout} s; '
                                      'publishing the odometry anyway')
            self.publish_odom()
            return
        if self.lockstep and self.phase == 'odom' and self.k == 0 and \
                time.monotonic() - self.clock_sent > 0.25:
            # the first odometry can reach a reader that matched just after it went out
            # (volatile topic): send it again to the robots that have not answered it
            self.clock_sent = time.monotonic()
            for r in self.controlled():
                if r.answered < self.t - 1e-9:
                    self.counts['odom_resends'] += 1
                    r.pub.publish(r.odom)
        if self.lockstep and self.phase == 'odom' and \
                time.monotonic() - self.waiting_since > self.lock_timeout:
            late = [r.name for r in self.controlled() if r.answered < self.t - 1e-9]
            self.counts['lockstep_timeouts'] += 1
            self.get_logger().warning(f't = {self.t:.1f} s: no answer from {late} within '
                                      f'{self.lock_timeout} s; stepping anyway')
            self.advance(force=True)

    def tick(self):
        if self.phase == 'odom' and (not self.lockstep or self.all_answered()):
            self.advance()

    def advance(self, force=False):
        if self.duration and self.t >= self.duration - 1e-9:
            return
        lim = self.limits
        for r in self.robots:
            stale = r.cmd_t is None or self.t - r.cmd_t > self.cmd_timeout + 1e-9
            if stale:
                v = beta = 0.0
                if not r.stopped and r.cmd_t is not None:
                    self.counts['stale_stops'] += 1
                    self.get_logger().warning(f'{r.name}: command stale '
                                              f'(> cmd_timeout {self.cmd_timeout} s): stopping')
                r.stopped = True
            else:
                r.stopped = False
                r.beta = steering_from_yaw_rate(r.v, r.omega, lim.wheelbase, r.beta)
                v, beta = saturate(r.v, r.beta, lim)                          # Eq. (3.5)
            r.state = step(r.state._replace(t=self.t), v, beta, self.ts, lim.wheelbase)  # (2.20)
        self.k += 1
        self.t = self.k * self.ts
        self.counts['steps'] += 1
        self.publish()

    def publish(self):
        """Step ``k``: ``/clock``, then (after the delay buffers' acks) the odometry."""
        if self.clock_pub is not None:
            sec_to_stamp(self.t, self.clock.clock)
            self.clock_pub.publish(self.clock)
        self.waiting_since = self.clock_sent = time.monotonic()
        if self.ack_sub is not None and self.ack_sub.get_publisher_count() > 0 \
                and not self.all_acked():
            self.phase = 'acks'
            return
        self.publish_odom()

    def publish_odom(self):
        self.phase = 'odom'
        sxy, sth = self.noise
        for r in self.robots:
            s = r.state._replace(t=self.t)
            if sxy or sth:
                g = self.rng.gauss
                s = s._replace(x=s.x + g(0.0, sxy), y=s.y + g(0.0, sxy), theta=s.theta + g(0.0, sth))
            r.pub.publish(state_to_odom(s, r.odom))
        self.waiting_since = time.monotonic()
        if self.k % max(1, int(round(1.0 / self.ts))) == 0:
            wall = time.monotonic() - self.wall0
            values = dict(self.counts, t=self.t, real_time_factor=self.t / wall if wall else 0.0)
            self.diag_pub.publish(diag_array(self.t, [diag_status(
                'sim', DiagnosticStatus.OK, 'running', values)]))
        if self.duration and self.t >= self.duration - 1e-9:
            self.get_logger().info(f'duration {self.duration} s reached after '
                                   f'{time.monotonic() - self.wall0:.1f} s wall time')

    def close(self):
        self.get_logger().info('counts: ' + ', '.join(f'{k}={v}' for k, v in self.counts.items()))


def main(args=None):
    return run(SimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
