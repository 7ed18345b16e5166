"""
``sim``: the built-in simulator for running the real nodes without robots.

Simulates every robot named in ``robots`` with the car-like kinematics
(2.20) under the limits (3.5): consumes ``/<robot>/cmd_vel``
(TwistStamped), publishes ``/<robot>/odom`` (Odometry) every ``ts``, and
optionally drives ``/clock`` so that other nodes (started with
``use_sim_time:=true``) run on sim time.

With ``lockstep`` the simulator follows the step protocol of
docs/lockstep.md (:mod:`merlin.sim.lockstep`): it publishes step ``k``
(``/clock``, then every robot's odometry stamped ``t_k``) and integrates to
step ``k + 1`` only when every controlled robot has answered step ``k``
with a command stamped exactly ``t_k``.  A watchdog stop
(``frame_id: watchdog``) is never an answer.  A controller that does not
answer within ``lockstep_timeout`` (``start_timeout`` for the first step,
which includes discovery) is an error: the sim names it and the step and
exits with code 3, unless ``lockstep_drop_after`` allows dropping the robot.
Without lockstep a robot whose command is older than ``cmd_timeout`` (sim
time) is stopped, as MERLIN's on-board safety does; a watchdog stop sets its
speeds to zero at once but is no fresh command, so a robot whose follower
lost its odometry stays stopped until a real command comes (one stop).
"""
import random
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from merlin.ros_util import (declare, declare_table, diag_array, diag_status, lockstep_qos,
                             node_options, NodeExit, refuse_live_changes, run, sec_to_stamp,
                             stamp_to_sec, StartupError, state_to_odom)
from merlin.sim import params as P
from merlin.sim.lockstep import (AnswerTracker, OBSERVED_TOPIC, ObserverWindow, stamp_ns, step_ns,
                                 WATCHDOG)
from merlin.sim.model import apply_command, State, step
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header


class Robot:
    __slots__ = ('name', 'state', 'v', 'omega', 'beta', 'cmd_t', 'pub', 'sub', 'odom',
                 'stopped', 'timeouts')

    def __init__(self, name, pose):
        self.name = name
        self.state = State(0.0, *pose)
        self.v = self.omega = self.beta = 0.0
        self.cmd_t = None        # stamp of the newest command [s]
        self.stopped = False
        self.timeouts = 0        # consecutive lockstep timeouts
        self.odom = Odometry()


class SimNode(Node):

    def __init__(self, **kw):
        super().__init__('sim', **kw)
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
        self.drop_after = values['lockstep_drop_after']
        self.rate = values['rate']
        if not self.lockstep and self.rate <= 0.0:
            raise StartupError('sim: rate = 0 (as fast as possible) needs lockstep = true; '
                               'set rate > 0 for a free-running clock')
        self.duration = values['duration']
        expect = list(values['expect_subscribers'])
        self.expect = expect + [0] * (len(values['robots']) - len(expect))
        self.expect_clock = values['expect_clock_subscribers']
        self.start_timeout = values['start_timeout']
        self.created = time.monotonic()
        self.noise = (values['noise_xy'], values['noise_theta'])
        self.rng = random.Random(values['seed'])
        self.robots = []
        for name in values['robots']:
            pose = declare(self, f'{name}.initial_pose', [0.0, 0.0, 0.0],
                           f'initial [x, y, theta] of {name}', 'm, m, rad')
            if len(pose) != 3:
                raise StartupError(f'sim: {name}.initial_pose = {list(pose)} '
                                   'must be [x, y, theta]')
            self.robots.append(Robot(name, [float(c) for c in pose]))
        self.by_name = {r.name: r for r in self.robots}
        qos = QoSProfile(depth=50)
        # lockstep: transient local, so that an observer (monitor) whose reader matches after
        # the first steps still gets each of them; the controllers' readers are volatile and
        # get the resends of step 0 (docs/lockstep.md, invariants 4 and 5)
        odom_qos = lockstep_qos() if self.lockstep else qos
        for r in self.robots:
            r.pub = self.create_publisher(Odometry, f'/{r.name}/odom', odom_qos)
            r.sub = self.create_subscription(TwistStamped, f'/{r.name}/cmd_vel',
                                             lambda m, r=r: self.on_cmd(r, m), qos)
        self.clock_pub = (self.create_publisher(Clock, '/clock', 10)
                          if values['publish_clock'] else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.answers = AnswerTracker([])
        observers = [o for o in values['observers'] if o]
        self.observers = ObserverWindow(observers, step_ns(values['observer_window'], self.ts))
        if observers and self.lockstep:
            self.create_subscription(Header, OBSERVED_TOPIC, self.on_observed, 50)
        # 'idle': before the start; 'wait': step k is out, waiting for the answers
        self.phase = 'idle'
        self.clock = Clock()
        self.t = 0.0
        self.k = 0
        self.waiting_since = None
        self.wall0 = None
        self.counts = {'steps': 0, 'lockstep_timeouts': 0, 'dropped_robots': 0,
                       'odom_resends': 0, 'stale_stops': 0, 'commands': 0, 'commands_old': 0,
                       'commands_after_end': 0, 'observer_waits': 0}
        self.resent = 0.0
        refuse_live_changes(self, 'sim')
        self.create_timer(0.05, self.poll)
        if self.rate > 0.0:
            self.create_timer(self.ts / self.rate, self.tick)
        names = [r.name for r in self.robots]
        self.get_logger().info(
            f'{len(self.robots)} robots {names}, ts {self.ts} s, '
            + (f'lockstep, rate {"as fast as possible" if self.rate == 0 else f"{self.rate}x"}'
               if self.lockstep
               else f'free-running at {self.rate}x'))

    # -- commands ------------------------------------------------------------
    def on_cmd(self, r, msg):
        if self.finished() and msg.header.frame_id == WATCHDOG:
            self.counts['commands_after_end'] += 1    # watchdog stops once odometry ended
            return
        self.counts['commands'] += 1
        if self.lockstep:
            if self.answers.on_command(r.name, stamp_ns(msg.header.stamp), msg.header.frame_id,
                                       None):
                r.cmd_t = stamp_to_sec(msg.header.stamp)
                r.v, r.omega = msg.twist.linear.x, msg.twist.angular.z
                r.timeouts = 0
                if self.phase == 'wait' and self.rate == 0.0 and self.answers.complete():
                    self.advance()
            return
        if msg.header.frame_id == WATCHDOG:
            # free-running: a watchdog stop applies at once (robots first), but it is no
            # fresh command: a robot whose commands are stale stays stopped (one stop)
            self.answers.counts['watchdog_commands'] += 1   # as in lockstep
            r.v = r.omega = 0.0
            return
        t = stamp_to_sec(msg.header.stamp)
        if r.cmd_t is not None and t < r.cmd_t:
            self.counts['commands_old'] += 1
            return
        r.cmd_t = t
        r.v = msg.twist.linear.x
        r.omega = msg.twist.angular.z

    def on_observed(self, msg):
        self.observers.on_progress(msg.frame_id, stamp_ns(msg.stamp))
        if self.phase == 'observers' and not self.observers.lagging(step_ns(self.k, self.ts)):
            self.publish()

    # -- stepping ------------------------------------------------------------
    def poll(self):
        """Start once discovery is complete; enforce the lockstep timeout."""
        if self.phase == 'idle':
            self.try_start()
            return
        if not self.lockstep or self.finished():
            return
        now = time.monotonic()
        if self.k == 0 and now - self.resent > 0.25:
            # the first odometry can reach a reader that matched just after it went out
            # (volatile topic): send it again to the robots that have not answered it;
            # every receiver drops repeated stamps (and counts them); a controller that
            # answered it already answers again (its first answer can be lost the same way)
            self.resent = now
            for name in self.answers.missing():
                self.counts['odom_resends'] += 1
                self.by_name[name].pub.publish(self.by_name[name].odom)
        limit = self.start_timeout if self.k == 0 else self.lock_timeout
        if self.phase == 'observers' and self.observers.unheard():
            # an observer that never reported is still discovering its streams (the monitor
            # starts with the sim, and matching its readers can take seconds): discovery time
            limit = max(limit, self.start_timeout)
        if now - self.waiting_since <= limit:
            return
        if self.phase == 'observers':
            late = self.observers.lagging(step_ns(self.k, self.ts))
            text = (f'lockstep step {self.k} (t = {self.t:.3f} s): observers {late} more than '
                    f'the window behind for {limit} s')
            self.get_logger().error(text)
            raise NodeExit(text + '; a lockstep timeout is an error (docs/lockstep.md)', 3)
        self.on_timeout(limit)

    def on_timeout(self, limit):
        missing = self.answers.missing()
        self.counts['lockstep_timeouts'] += 1
        who = ', '.join(f'{name} ({self.controllers_of(name)})' for name in missing)
        waited = time.monotonic() - self.waiting_since
        text = (f'lockstep step {self.k} (t = {self.t:.3f} s): no answer within {limit} s '
                f'from {who} (waited {waited:.2f} s since the step went out)')
        for name in missing:
            r = self.by_name[name]
            r.timeouts += 1
            if self.drop_after and r.timeouts >= self.drop_after:
                self.answers.drop(name)
                self.counts['dropped_robots'] += 1
                self.get_logger().error(f'{text}: dropping {name} from the lockstep after '
                                        f'{r.timeouts} timeouts (lockstep_drop_after)')
        if self.answers.complete():
            self.advance()
            return
        if self.drop_after:
            self.waiting_since = time.monotonic()
            self.get_logger().warning(text + '; waiting again (' + ', '.join(
                f'{n}: timeout {self.by_name[n].timeouts} of {self.drop_after}'
                for n in self.answers.missing()) + ')')
            return
        self.get_logger().error(text)
        raise NodeExit(text + '; a lockstep timeout is an error (docs/lockstep.md)', 3)

    def controllers_of(self, name):
        infos = self.get_publishers_info_by_topic(f'/{name}/cmd_vel')
        nodes = sorted({(i.node_namespace.rstrip('/') + '/' + i.node_name) for i in infos})
        return 'published by ' + ', '.join(nodes) if nodes else 'no cmd_vel publisher'

    def try_start(self):
        missing = [r.name for r, n in zip(self.robots, self.expect)
                   if r.pub.get_subscription_count() < max(n, 1)
                   or r.sub.get_publisher_count() == 0]
        if self.clock_pub is not None and \
                self.clock_pub.get_subscription_count() < self.expect_clock:
            missing.append('/clock')
        waited = time.monotonic() - self.created
        if missing and waited < self.start_timeout:
            if int(waited / 5.0) != int((waited - 0.05) / 5.0):
                self.get_logger().info(
                    f'waiting for {missing}: each robot needs a cmd_vel publisher and its '
                    'odom subscribers (' + ', '.join(
                        f'{r.name} {r.pub.get_subscription_count()}/{max(n, 1)}'
                        for r, n in zip(self.robots, self.expect)) + ')')
            return
        if missing:
            self.get_logger().warning(f'starting without full discovery of {missing} '
                                      f'after {waited:.1f} s')
        controlled = [r.name for r in self.robots if r.sub.get_publisher_count() > 0]
        self.answers.start(step_ns(0, self.ts), controlled)
        self.wall0 = time.monotonic()
        self.get_logger().info(f'starting the clock; lockstep answers from {controlled}'
                               if self.lockstep else 'starting the clock')
        self.publish()

    def finished(self):
        return bool(self.duration) and self.t >= self.duration - 1e-9

    def tick(self):
        if self.phase == 'wait' and (not self.lockstep or self.answers.complete()):
            self.advance()

    def advance(self):
        if self.finished():
            return
        lim = self.limits
        for r in self.robots:
            stale = r.cmd_t is None or self.t - r.cmd_t > self.cmd_timeout + 1e-9
            if stale:
                v = beta = 0.0
                if not r.stopped and r.cmd_t is not None:
                    self.counts['stale_stops'] += 1
                    self.get_logger().warning(f'{r.name}: command stale '
                                              f'(> cmd_timeout {self.cmd_timeout} s) at t = '
                                              f'{self.t:.2f} s: stopping')
                r.stopped = True
            else:
                r.stopped = False
                r.state, r.beta = apply_command(r.state._replace(t=self.t), r.v, r.omega, r.beta,
                                                lim, self.ts)     # Eqs. (3.5), (2.20)
                continue
            r.state = step(r.state._replace(t=self.t), v, beta, self.ts, lim.wheelbase)  # (2.20)
        self.k += 1
        self.t = self.k * self.ts
        self.counts['steps'] += 1
        self.answers.start(step_ns(self.k, self.ts))
        if self.lockstep and self.observers.lagging(step_ns(self.k, self.ts)):
            # an observer (monitor, recorder) is a window behind: let it catch up so that
            # no queue overflows (docs/lockstep.md)
            self.phase = 'observers'
            self.counts['observer_waits'] += 1
            self.waiting_since = time.monotonic()
            return
        self.publish()

    def publish(self):
        """Step ``k``: ``/clock``, then every robot's odometry stamped ``t_k``."""
        self.phase = 'wait'
        if self.clock_pub is not None:
            sec_to_stamp(self.t, self.clock.clock)
            self.clock_pub.publish(self.clock)
        sxy, sth = self.noise
        for r in self.robots:
            s = r.state._replace(t=self.t)
            if sxy or sth:
                g = self.rng.gauss
                s = s._replace(x=s.x + g(0.0, sxy), y=s.y + g(0.0, sxy),
                               theta=s.theta + g(0.0, sth))
            r.pub.publish(state_to_odom(s, r.odom))
        self.waiting_since = self.resent = time.monotonic()
        if self.k % max(1, int(round(1.0 / self.ts))) == 0:
            wall = time.monotonic() - self.wall0
            values = dict(self.counts, **self.answers.counts, t=self.t,
                          real_time_factor=self.t / wall if wall else 0.0)
            self.diag_pub.publish(diag_array(self.t, [diag_status(
                self.get_fully_qualified_name(), DiagnosticStatus.OK, 'running', values)]))
        if self.finished():
            self.get_logger().info(f'duration {self.duration} s reached after '
                                   f'{time.monotonic() - self.wall0:.1f} s wall time')

    def close(self):
        counts = dict(self.counts, **self.answers.counts)
        self.get_logger().info('counts: ' + ', '.join(f'{k}={v}' for k, v in counts.items()))


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [SimNode(**node_options(argv))]


def main(args=None):
    return run(SimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
