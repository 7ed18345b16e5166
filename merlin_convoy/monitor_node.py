r"""
``convoy_monitor``: the convoy's metrics of a run, and its summary file.

Subscribes every agent's ``odom``, ``cmd_vel`` and ``convoy`` report, and
``/target/odom`` and ``/target/radius``.  Once every stream reached
``duration`` it builds the per-step arrays that the offline simulator
builds (:mod:`merlin_convoy.sim`: poses as measured, the inputs the sim
applies for each command) and writes the summary of docs/convoy.md
(:func:`merlin_convoy.scenario_plugin.summary_of`) to ``summary_file``.
In lockstep it reports its progress to the sim as an observer
(docs/lockstep.md), so that no queue overflows.

    ros2 run merlin convoy_monitor --ros-args -p robots:=[merlin1,merlin2,merlin3] \\
        -p duration:=40.0 -p summary_file:=summary.json
"""
import json
import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from merlin.ros_util import (declare_table, diag_values, lockstep_qos, node_options,
                             odom_to_state, refuse_live_changes, run, StartupError)
from merlin.sim.lockstep import OBSERVED_TOPIC, ObserverProgress, stamp_ns, step_ns, WATCHDOG
from merlin.sim.scenario import write_summary
from merlin_convoy import params as P
from merlin_convoy.agent import AgentConfig, ConvoyAgent
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Header

#: The agent counters the summary reports: those every :class:`ConvoyAgent` has (the offline
#: simulator's too; the screening counters a node adds at its inputs are in its own report).
AGENT_COUNTS = tuple(ConvoyAgent(AgentConfig()).counts)


class ConvoyMonitorNode(Node):

    def __init__(self, **kw):
        super().__init__('convoy_monitor', **kw)
        values = declare_table(self, P.MONITOR)
        try:
            errors = P.check_ranges(P.MONITOR, values)
            robots = [str(r) for r in values['robots'] if str(r)]
            if len(robots) < 3:
                errors.append(f'robots = {robots} must name at least 3 agents')
            if errors:
                raise ValueError('; '.join(errors))
            self.limits = P.limits_from(values)
        except ValueError as exc:
            raise StartupError(f'convoy_monitor: {exc}') from None
        refuse_live_changes(self, 'convoy_monitor')
        self.robots = robots
        self.ts = values['ts']
        self.settle = values['settle']
        self.duration = values['duration']
        self.summary_file = values['summary_file']
        self.final = False
        self.odom = {r: {} for r in robots}       # k -> (x, y, theta)
        self.cmd = {r: {} for r in robots}        # k -> (v, omega)
        self.report = dict.fromkeys(robots)       # newest convoy report
        self.target = {}                          # k -> (cx, cy)
        self.radius = {}                          # k -> r
        self.watchdog_commands = 0
        # lockstep: the sim's, the agents' and the target's outputs are transient local, so
        # this node, which starts with the sim and whose readers can match after the first
        # steps, gets those steps too (docs/lockstep.md, invariant 5)
        qos = lockstep_qos() if values['lockstep'] else 50
        for r in robots:
            self.create_subscription(Odometry, f'/{r}/odom', lambda m, r=r: self.on_odom(r, m),
                                     qos)
            self.create_subscription(TwistStamped, f'/{r}/cmd_vel',
                                     lambda m, r=r: self.on_cmd(r, m), qos)
            self.create_subscription(DiagnosticArray, f'/{r}/convoy',
                                     lambda m, r=r: self.on_report(r, m), qos)
        self.create_subscription(Odometry, '/target/odom', self.on_target, qos)
        self.create_subscription(Vector3Stamped, '/target/radius', self.on_radius, qos)
        self.progress = None
        if values['lockstep']:
            self.progress = ObserverProgress([f'/{r}/odom' for r in robots]
                                             + [f'/{r}/convoy' for r in robots], self.ts)
            self.observed = Header(frame_id=self.get_fully_qualified_name())
            self.observed_pub = self.create_publisher(Header, OBSERVED_TOPIC, 50)

    def _k(self, stamp):
        return int(round(stamp_ns(stamp) / step_ns(1, self.ts)))

    def observe(self, stream, stamp):
        if self.progress is not None:
            p = self.progress.on_stamp(stream, stamp_ns(stamp))
            if p is not None:
                self.observed.stamp.sec, self.observed.stamp.nanosec = divmod(p, 1_000_000_000)
                self.observed_pub.publish(self.observed)

    def on_odom(self, r, msg):
        self.observe(f'/{r}/odom', msg.header.stamp)
        s = odom_to_state(msg)
        self.odom[r][self._k(msg.header.stamp)] = (s.x, s.y, s.theta)
        self.check_final()

    def on_cmd(self, r, msg):
        if msg.header.frame_id == WATCHDOG:
            self.watchdog_commands += 1
            return
        self.cmd[r][self._k(msg.header.stamp)] = (msg.twist.linear.x, msg.twist.angular.z)
        self.check_final()

    def on_report(self, r, msg):
        self.observe(f'/{r}/convoy', msg.header.stamp)
        self.report[r] = msg                  # parsed at the end (its counters)
        self.check_final()

    def on_target(self, msg):
        p = msg.pose.pose.position
        self.target[self._k(msg.header.stamp)] = (p.x, p.y)
        self.check_final()

    def on_radius(self, msg):
        self.radius[self._k(msg.header.stamp)] = msg.vector.x
        self.check_final()

    def silent(self, r, last):
        """Whether agent ``r`` stopped commanding 2 s (sim) before step ``last``: it died."""
        newest = max(self.cmd[r], default=-1)
        return newest < last - int(round(2.0 / self.ts))

    def missing_at(self, k, dead=()):
        """Return the streams that hold no message of step ``k`` (dead agents' commands aside)."""
        out = [topic for topic, got in (('/target/odom', self.target),
                                        ('/target/radius', self.radius)) if k not in got]
        for r in self.robots:
            out += [f'/{r}/odom'] if k not in self.odom[r] else []
            out += [f'/{r}/cmd_vel'] if k not in self.cmd[r] and r not in dead else []
        return out

    def dead(self):
        """Agents silent for 2 s before the newest odometry: their missing commands are stops."""
        last = max((max(o, default=-1) for o in self.odom.values()), default=-1)
        return {r for r in self.robots if self.silent(r, last)}

    def steps(self):
        """
        Return the number of complete steps from 0 on (every stream holds them).

        A dead agent's missing commands count as stops (what its car does).
        """
        k, dead = 0, self.dead()
        while not self.missing_at(k, dead):
            k += 1
        return k

    def check_final(self):
        if self.final or not self.duration:
            return
        last = int(round(self.duration / self.ts))
        if last not in self.target or last not in self.radius or not all(
                last in self.odom[r] and (last in self.cmd[r] and self.report[r] is not None
                                          and self._k(self.report[r].header.stamp) >= last
                                          or self.silent(r, last))
                for r in self.robots):
            return
        self.final = True
        self.write_summary()

    def summary(self):
        import numpy as np

        from merlin.sim.lockstep import step_time
        from merlin_convoy.scenario_plugin import summary_of
        from merlin_convoy.sim import applied, result_of
        K = self.steps()
        if K < 2:
            missing = self.missing_at(K, self.dead())
            return {'error': f'fewer than 2 complete steps recorded: step {K} '
                             f'(t = {step_time(K, self.ts):.3f} s) is missing on {missing}',
                    'steps': K, 'missing': missing}
        N = len(self.robots)
        X, Y, TH, V, B, OM = (np.empty((K, N)) for _ in range(6))
        for i, r in enumerate(self.robots):
            beta_state = 0.0
            for k in range(K):
                X[k, i], Y[k, i], TH[k, i] = self.odom[r][k]
                V[k, i], B[k, i], OM[k, i], beta_state = applied(
                    *self.cmd[r].get(k, (0.0, 0.0)), beta_state, self.limits)
        C = np.array([self.target[k] for k in range(K)])
        R = np.array([self.radius[k] for k in range(K)])
        t = np.array([step_time(k, self.ts) for k in range(K)])
        phases = tuple(self.get_parameter('phase_starts').value)
        res = result_of(t, X, Y, TH, V, B, OM, C, R, np.full((K, N), np.nan), self.ts, phases)
        counts = {}
        for r in self.robots:
            rep = diag_values(self.report[r].status[0]) if self.report[r] else {}
            counts[r] = {c: int(rep[c]) for c in AGENT_COUNTS if c in rep}
        s = summary_of(self.robots, self.settle, res, counts)
        s['watchdog_commands'] = self.watchdog_commands
        return s

    def write_summary(self):
        s = self.summary()
        if self.summary_file:
            write_summary(self.summary_file, s)
        return s

    def close(self):
        if not self.final:
            s = self.write_summary()
            sys.stdout.write(json.dumps(s) + '\n')


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [ConvoyMonitorNode(**node_options(argv))]


def main(args=None):
    return run(ConvoyMonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
