r"""
``convoy_agent``: one robot of a circular convoy around a moving target (Ch. 5).

Talks only to its two ring neighbours (``ahead``, counter-clockwise, and
``behind``), so traffic grows with N, not N^2.  Subscribes ``odom`` (its own),
``/<ahead>/odom``, ``/<behind>/odom``, ``/<ahead>/convoy/gamma``,
``/<behind>/convoy/gamma``, ``target/odom`` and ``target/radius`` (see the
``target`` node); publishes ``cmd_vel`` (TwistStamped: linear.x = v,
angular.z = v tan(beta) / l), ``convoy/gamma`` (``geometry_msgs/
Vector3Stamped``: x = v_i [m/s], y = beta_i [rad], stamped with the pose it
was computed at) every ``comm_every`` steps, and ``convoy``
(``diagnostic_msgs/DiagnosticArray``, readable with ``merlin echo``: radial
error, gaps to each neighbour, gamma, J, neighbour ages, optimisation time,
status and counters).

    ros2 run merlin convoy_agent --ros-args --params-file config/convoy_experiment.yaml \\
        -r __ns:=/merlin1 -p ahead:=merlin2 -p behind:=merlin3

Each step runs :class:`merlin_convoy.agent.ConvoyAgent` (the decentralized
PMPC of Alg. 3, or the centralized law with ``gamma_star``).  A neighbour
whose messages (gamma and odometry) are older than ``stale_after`` is
dropped: the agent holds its circle and says so.  A neighbour whose gamma
is stale but whose odometry is fresh (its controller died or froze; its car
is stopped by its own safety) is taken as a stopped car, so the agent keeps
clear of it, and it says so.  Target data older than ``target_timeout``, or
own odometry silent for ``own_timeout``, stops the robot.

With ``lockstep: true`` (set by ``merlin scenario``) step ``k`` is computed
only when its inputs are complete (docs/lockstep.md): the own odometry and
the target data of ``t_k`` and the neighbours' messages of the step that
:func:`merlin_convoy.agent.message_step` names (an earlier step, so a ring
never deadlocks).

Bad data (docs/reliability.md): in free run every incoming message
is screened where it enters (:meth:`merlin_convoy.agent.ConvoyAgent.screen`:
non-finite values, stamps beyond the receiver's time plus
``future_tolerance``, rule 2 on the own odometry, the target data and the
neighbours' gamma; duplicated neighbour odometry) and a rejected one is
counted (``<input>_<reason>``) and never used; a rejected own odometry
message is not answered.  Own odometry steps that never arrived (the reader
keeps the newest) are counted in ``own_missed``.  ``stamp_offset`` (free run
only) injects clock skew: the node acts as if its clock were offset by that
much.
"""
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from merlin.ros_util import (check_parked, declare_table, DiagReport, fill_cmd, lockstep_qos,
                             node_options, now_sec, odom_to_state, own_watchdog,
                             refuse_live_changes, run, stamp_to_sec, StartupError)
from merlin.sim.lockstep import DirectInput, PeerInput, stamp_ns, step_ns, StepGate
from merlin.sim.model import yaw_rate
from merlin_convoy import params as P
from merlin_convoy.agent import (convoy_values, ConvoyAgent, Message, message_step,
                                 missed_steps, target_of)
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node


def configure(values, namespace):
    """Pure check of the agent parameters: the :class:`AgentConfig` or ``ValueError``."""
    cfg = P.agent_config(values)
    m = P.merged(P.AGENT, values)
    if m['lockstep'] and m['stamp_offset'] != 0.0:
        raise ValueError(f"stamp_offset = {m['stamp_offset']} s with lockstep: the lockstep has "
                         'one clock; clock skew is a free-run fault (set stamp_offset: 0)')
    own = namespace.strip('/')
    for side in ('ahead', 'behind'):
        name = str(values[side]).strip('/')
        if not name or '/' in name:
            raise ValueError(f"{side} = '{values[side]}' must name one neighbour robot "
                             '(its namespace, such as merlin2)')
        if name == own:
            raise ValueError(f"{side} = '{name}' is this robot itself")
    return cfg


class AgentNode(Node):

    def __init__(self, **kw):
        super().__init__('convoy_agent', **kw)
        values = declare_table(self, P.AGENT)
        try:
            cfg = configure(values, self.get_namespace())
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        refuse_live_changes(self, 'convoy_agent')
        self.agent = ConvoyAgent(cfg)
        self.n_agents = int(values['agents'])
        self.ahead, self.behind = (str(values[s]).strip('/') for s in ('ahead', 'behind'))
        self.wheelbase = cfg.params.wheelbase
        self.ts_ns = step_ns(1, cfg.ts)
        self.own_timeout = values['own_timeout']
        self.target_timeout = values['target_timeout']
        self.lockstep = values['lockstep']
        self.stamp_offset = float(values['stamp_offset'])     # [s] injected clock skew
        self.own_newest_t = None        # newest accepted own stamp (skewed) [s]
        self.side = {self.ahead: 'ahead', self.behind: 'behind'}
        self.cmd = TwistStamped()               # the newest answer (lockstep: of answered_ns)
        self.stop_cmd = TwistStamped()          # the watchdog's stop, never an answer
        self.answered_ns = None
        self.gamma_msg = Vector3Stamped()
        self.diag = DiagReport(self.get_fully_qualified_name(), self.get_namespace())
        self.counts = {'target_stale': 0, 'watchdog_stops': 0, 'silent_neighbour_steps': 0,
                       'repeated_answers': 0, 'own_missed': 0}
        self.status = None
        self.k = 0                      # own steps (the communication rate counts them)
        self.first_t = None
        self.last_own_wall = None
        self.watchdog_stopped = False
        qos = lockstep_qos() if self.lockstep else 10
        # in lockstep the commands and reports are transient local too: the monitor, which
        # starts with the sim, must not miss the first steps (docs/lockstep.md)
        self.pub_cmd = self.create_publisher(TwistStamped, 'cmd_vel',
                                             lockstep_qos() if self.lockstep else 50)
        self.pub_gamma = self.create_publisher(Vector3Stamped, 'convoy/gamma', qos)
        self.pub_diag = self.create_publisher(type(self.diag.msg), 'convoy',
                                              lockstep_qos() if self.lockstep else 50)
        self.target = self.radius = None
        self.nb_odom = {self.ahead: {}, self.behind: {}}     # stamp [ns] -> Odometry
        self.nb_gamma = {self.ahead: None, self.behind: None}
        if self.lockstep:
            def odom_step(t_ns):
                m = message_step(self._k(t_ns), cfg.comm_every)
                return step_ns(0 if m is None else m, cfg.ts)

            def gamma_step(t_ns):
                m = message_step(self._k(t_ns), cfg.comm_every)
                return None if m is None else step_ns(m, cfg.ts)
            self.inputs = {'target': DirectInput('target odom'),
                           'radius': DirectInput('target radius')}
            for side, nb in (('ahead', self.ahead), ('behind', self.behind)):
                self.inputs[f'{side}_odom'] = PeerInput(f'/{nb}/odom', odom_step)
                self.inputs[f'{side}_gamma'] = PeerInput(f'/{nb}/convoy/gamma', gamma_step)
            self.gate = StepGate(self.inputs.values())
            self.create_subscription(Odometry, 'odom', self.on_own_step, 50)
            self.create_subscription(Odometry, 'target/odom',
                                     lambda m: self.on_input('target', m), qos)
            self.create_subscription(Vector3Stamped, 'target/radius',
                                     lambda m: self.on_input('radius', m), qos)
            for side, nb in (('ahead', self.ahead), ('behind', self.behind)):
                self.create_subscription(Odometry, f'/{nb}/odom',
                                         lambda m, s=side: self.on_input(f'{s}_odom', m), 50)
                self.create_subscription(Vector3Stamped, f'/{nb}/convoy/gamma',
                                         lambda m, s=side: self.on_input(f'{s}_gamma', m), qos)
            self.parked_since = (None, 0.0)
            self.create_timer(1.0, self.check_parked,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.create_subscription(Odometry, 'odom', self.on_own, 10)
            self.create_subscription(Odometry, 'target/odom', self.on_target, 10)
            self.create_subscription(Vector3Stamped, 'target/radius', self.on_radius, 10)
            for nb in (self.ahead, self.behind):
                self.create_subscription(Odometry, f'/{nb}/odom',
                                         lambda m, nb=nb: self.on_nb_odom(nb, m), 10)
                self.create_subscription(Vector3Stamped, f'/{nb}/convoy/gamma',
                                         lambda m, nb=nb: self.on_nb_gamma(nb, m), 10)
            self.create_timer(max(self.own_timeout / 2.0, 0.05), self.watchdog)
        p = cfg.params
        self.get_logger().info(
            f'{cfg.mode}, ring: ahead {self.ahead}, behind {self.behind}, N = {self.n_agents}; '
            f'horizon {p.t_f} s, ts {cfg.ts} s, messages every {cfg.comm_every} steps; '
            f'balance_cost {p.balance_cost}, consensus {p.consensus}, target_prediction '
            f'{p.target_prediction}' + ('; lockstep' if self.lockstep else ''))

    def _k(self, t_ns):
        return int(round(t_ns / self.ts_ns))

    # -- lockstep (docs/lockstep.md) -------------------------------------------
    def on_input(self, name, msg):
        self.inputs[name].on_data(stamp_ns(msg.header.stamp), msg)
        self.run_steps()

    def on_own_step(self, msg):
        self.last_own_wall = now_sec(self)
        t_ns = stamp_ns(msg.header.stamp)
        if t_ns == self.answered_ns:
            # the sim resends the odometry of a step it has no answer of: the answer went
            # out before this writer matched the sim's reader (volatile), so send it again
            self.counts['repeated_answers'] += 1
            self.pub_cmd.publish(self.cmd)
        self.gate.on_own(t_ns, msg)
        self.run_steps()

    def run_steps(self):
        for t_ns, own, by_name in self.gate.ready_steps():
            got = {key: by_name[i.name] for key, i in self.inputs.items()}
            k = self._k(t_ns)
            msgs = []
            for side in ('ahead', 'behind'):
                odom = odom_to_state(got[f'{side}_odom'][-1])
                g = got[f'{side}_gamma']
                v, beta = ((g[-1].vector.x, g[-1].vector.y) if g else
                           (float(self.agent.cfg.gamma0[0]), float(self.agent.cfg.gamma0[1])))
                msgs.append(Message(odom.t, odom.x, odom.y, odom.theta, v, beta))
            tg, rd = got['target'][-1], got['radius'][-1]
            self.answered_ns = t_ns
            self.compute(k, own, msgs[0], msgs[1], tg, rd)

    def check_parked(self):
        """Say once per step what a step parked for over a second (wall) waits for."""
        check_parked(self)

    def reference(self):
        """
        Return the receiver's time [s]: the newest own stamp, else the (skewed) node clock.

        As :func:`merlin_formation.control.receiver_time`: a clock read on
        receipt includes the latency, which would hide a sender's skew.
        """
        if self.own_newest_t is not None:
            return self.own_newest_t
        return now_sec(self) + self.stamp_offset

    @staticmethod
    def _stamp(msg):
        return None if msg is None else stamp_to_sec(msg.header.stamp)

    def on_target(self, msg):
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        if not self.agent.screen('target', stamp_to_sec(msg.header.stamp),
                                 (p.x, p.y, v.x, v.y), self.reference(),
                                 self._stamp(self.target)):
            self.target = msg

    def on_radius(self, msg):
        if not self.agent.screen('radius', stamp_to_sec(msg.header.stamp),
                                 (msg.vector.x, msg.vector.y), self.reference(),
                                 self._stamp(self.radius)):
            self.radius = msg

    def on_nb_odom(self, nb, msg):
        o = odom_to_state(msg)
        name = f'{self.side[nb]}_odom'
        if self.agent.screen(name, o.t, o[1:], self.reference()):
            return
        hist = self.nb_odom[nb]
        t_ns = stamp_ns(msg.header.stamp)
        if t_ns in hist:                # a duplicate: the same stamp is kept once
            self.agent.counts[name + '_duplicate'] = \
                self.agent.counts.get(name + '_duplicate', 0) + 1
            return
        hist[t_ns] = msg
        if len(hist) > 400:
            for s in sorted(hist)[:len(hist) - 400]:
                del hist[s]

    def on_nb_gamma(self, nb, msg):
        if not self.agent.screen(f'{self.side[nb]}_gamma', stamp_to_sec(msg.header.stamp),
                                 (msg.vector.x, msg.vector.y), self.reference(),
                                 self._stamp(self.nb_gamma[nb])):
            self.nb_gamma[nb] = msg

    def _message(self, nb, t):
        """
        Return the neighbour's newest message at ``t``: its gamma with its odometry of that stamp.

        A neighbour whose gamma is stale (or never came) while its odometry is
        fresh has a dead or frozen controller and a car that its own safety
        stops: it is taken as a stopped car (``v = beta = 0``) at its newest
        pose, so the agent keeps clear of it; ``silent`` says so.
        """
        hist, g = self.nb_odom[nb], self.nb_gamma[nb]
        stale = self.agent.cfg.stale_after + 1e-9
        if g is not None:
            t_ns = stamp_ns(g.header.stamp)
            stamps = [s for s in hist if s <= t_ns]
            if stamps and t - stamp_to_sec(g.header.stamp) <= stale:
                o = odom_to_state(hist[max(stamps)])
                return Message(stamp_to_sec(g.header.stamp), o.x, o.y, o.theta, g.vector.x,
                               g.vector.y), False
        if hist:
            o = odom_to_state(hist[max(hist)])
            if g is None and self.first_t is not None and t - self.first_t <= stale:
                # starting: the neighbour has not sent yet; as at step 0, assume gamma0
                v0, b0 = self.agent.cfg.gamma0
                return Message(o.t, o.x, o.y, o.theta, float(v0), float(b0)), False
            if t - o.t <= stale:
                return Message(o.t, o.x, o.y, o.theta, 0.0, 0.0), True
        return None, False

    def on_own(self, msg):
        s = odom_to_state(msg)
        s = s._replace(t=s.t + self.stamp_offset)       # as stamped by this (maybe skewed) host
        if self.agent.screen('own', s.t, s[1:], now_sec(self) + self.stamp_offset,
                             self.own_newest_t):
            return              # rejected and counted: not answered, the watchdog runs on
        if self.own_newest_t is not None:     # steps its reader overwrote, or the net lost
            self.counts['own_missed'] += missed_steps(self.own_newest_t, s.t,
                                                      self.ts_ns * 1e-9)
        self.own_newest_t = t = s.t
        self.last_own_wall = now_sec(self)
        self.watchdog_stopped = False
        if self.first_t is None:
            self.first_t = t
        tg, rd = self.target, self.radius
        if tg is None or rd is None or t - min(stamp_to_sec(tg.header.stamp),
                                               stamp_to_sec(rd.header.stamp)) \
                > self.target_timeout:
            self.counts['target_stale'] += 1
            self.stop(msg, 'stopped: no target data' if tg is None or rd is None else
                      f'stopped: target data older than target_timeout {self.target_timeout} s')
            return
        (ahead, silent_a), (behind, silent_b) = (self._message(n, t)
                                                 for n in (self.ahead, self.behind))
        silent = [n for n, s in ((self.ahead, silent_a), (self.behind, silent_b)) if s]
        self.counts['silent_neighbour_steps'] += bool(silent)
        self.compute(self.k, msg, ahead, behind, tg, rd,
                     note='; '.join(f'{n} silent: taken as a stopped car' for n in silent),
                     state=s)

    def stop(self, own, why):
        fill_cmd(self.cmd, 0.0, 0.0, 0.0, 'base_link')
        self.cmd.header.stamp = own.header.stamp
        self.pub_cmd.publish(self.cmd)
        self.say(why)
        self.k += 1

    def watchdog(self):
        """Own odometry silent for own_timeout (node clock): command a stop, say so once."""
        if own_watchdog(self, self.stop_cmd):
            self.counts['watchdog_stops'] += 1

    def compute(self, k, own, ahead, behind, tg, rd, note='', state=None):
        s = odom_to_state(own) if state is None else state
        p, v_c = tg.pose.pose.position, tg.twist.twist.linear
        target = target_of(p.x, p.y, v_c.x, v_c.y, rd.vector.x, rd.vector.y)
        t0 = time.perf_counter()
        out = self.agent.step(s.t, (s.x, s.y, s.theta), ahead, behind, target)
        opt_ms = (time.perf_counter() - t0) * 1e3
        if self.agent.sends(k):
            g = self.gamma_msg
            g.header.stamp = own.header.stamp
            g.vector.x, g.vector.y = out.v, out.beta
            self.pub_gamma.publish(g)
        fill_cmd(self.cmd, s.t, out.v, yaw_rate(out.v, out.beta, self.wheelbase), 'base_link')
        self.cmd.header.stamp = own.header.stamp
        self.pub_cmd.publish(self.cmd)
        status = out.status if not note else (note if out.status == 'ok' else
                                              f'{out.status}; {note}')
        self.say(status)
        values = convoy_values((s.x, s.y), target, ahead, behind, out, self.n_agents)
        values.update(self.agent.counts)
        values.update(self.counts)
        values['optimisation_ms'] = opt_ms
        values['iterations'] = 1        # one gradient step per control step (5.37)
        values['status'] = status
        level = DiagnosticStatus.OK if status == 'ok' else DiagnosticStatus.WARN
        self.pub_diag.publish(self.diag.update(s.t, level, status, values))
        self.k = k + 1

    def say(self, status):
        if status != self.status:
            if status == 'ok':
                if self.status is not None:
                    self.get_logger().info('both neighbours fresh again: convoying')
            else:
                self.get_logger().warning(status)
            self.status = status

    def close(self):
        c = dict(self.agent.counts, **self.counts)
        self.get_logger().info('counts: ' + ', '.join(f'{k}={v}' for k, v in c.items()))


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [AgentNode(**node_options(argv))]


def main(args=None):
    return run(AgentNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
