"""
Bad data, delay spikes and clock skew over real DDS (docs/reliability.md).

A ``follower`` process in free run (no lockstep) is fed by this test's node,
which publishes its own and its leader's odometry stamped with wall time
(the follower's clock: no ``use_sim_time``), injects each kind of bad
message, and checks the counters of the ``formation`` report against what it
injected, and that ``cmd_vel`` never carries a non-finite value or answers a
rejected message.
"""
import math
import time

from merlin.param import PatientCall
import pytest

from rosutil import send_until_answered, spin_until

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros

PERIOD = 0.05                   # [s] of the test's odometry streams
OK, WARN = b'\x00', b'\x01'      # DiagnosticStatus levels


def _odom(t, x, y, theta, v):
    from nav_msgs.msg import Odometry

    from merlin.ros_util import state_to_odom
    from merlin_formation.model import State
    return state_to_odom(State(t, x, y, theta, v, 0.0), Odometry())


def _lead(t):
    return _odom(t, 0.5 * (t % 1000.0), 0.0, 0.0, 0.5)


def _own(t):
    return _odom(t, 0.5 * (t % 1000.0) - 2.0, -0.3, 0.0, 0.5)


class Stamps:
    """
    Wall-clock stamps [s] for one test's streams, never more than ``max_gap`` after the last.

    The receivers judge a stamp against the newest own odometry stamp (rule 2), so a
    stall of this test process on a loaded machine would otherwise open a gap between
    two periods' stamps that they rightly read as data from the future.  After a stall
    the stamps lag the wall clock and catch up by ``max_gap - PERIOD`` each period.
    """

    def __init__(self, max_gap=1.5 * PERIOD):
        self.max_gap, self.t = max_gap, None

    def __call__(self):
        now = time.time()
        self.t = now if self.t is None else max(self.t + 1e-3, min(now, self.t + self.max_gap))
        return self.t


def pump(node, seconds):
    """Spin ``node`` for ``seconds``, running every callback that comes (not just one)."""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        node.executor_.spin_once(timeout_sec=left)


def counted_per_report(reports, key, pred):
    """
    Check that ``key`` grows by one exactly in the reports where ``pred(values)`` holds.

    Returns how often it did.  Reports are compared with their predecessor,
    so reports lost before the test's reader matched do not matter.
    """
    values = [r[2] for r in reports]
    steps = [b[key] - a[key] for a, b in zip(values, values[1:])]
    assert steps == [float(pred(b)) for b in values[1:]], (key, steps)
    return int(sum(steps))


def _stamp(msg):
    from merlin.ros_util import stamp_to_sec
    return stamp_to_sec(msg.header.stamp)


class Rig:
    """The test's side of one follower: publishers, and every command and report received."""

    def __init__(self, node, ns, stamps=None):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry

        from merlin.ros_util import diag_values
        self.node, self.ns = node, ns
        self.stamps = Stamps() if stamps is None else stamps     # shared by rigs fed together
        self.cmds, self.reports, self.diagnostics = [], [], []
        self.report_stamps = []         # [s], one per report
        node.create_subscription(TwistStamped, f'{ns}/cmd_vel', self.cmds.append, 500)

        def on_report(m):
            self.report_stamps.append(_stamp(m))
            self.reports.append((m.status[0].level, m.status[0].message,
                                 diag_values(m.status[0])))
        node.create_subscription(DiagnosticArray, f'{ns}/formation', on_report, 500)
        node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda m: self.diagnostics.extend(
                (s.level, s.message) for s in m.status if s.name == f'{ns}/follower'), 500)
        self.own = node.create_publisher(Odometry, f'{ns}/odom', 500)
        self.lead = node.create_publisher(Odometry, f'{ns}/leader/odom', 500)
        self.n_own = self.n_lead = 0
        self.cmds_lost = 0              # commands sent before this test's reader matched
        self.valid_lead = set()         # stamps [us] of the valid leader messages

    def matched(self):
        n = self.node
        return (self.own.get_subscription_count() and self.lead.get_subscription_count()
                and n.count_publishers(f'{self.ns}/cmd_vel')
                and n.count_publishers(f'{self.ns}/formation'))

    def prime(self, offset=0.0, timeout=20.0):
        """
        Send valid own odometry every PERIOD until the follower reports one; count from it.

        :meth:`matched` sees this test's writers match the follower's readers, and the
        follower's writers in the graph, but discovery can be one-sided: the follower's own
        reader can match this test's writer, and this test's readers the follower's writers,
        only after the first messages went out, and those are lost (stress, 2026-12-24: the
        clock skew test's one own message was never reported in 20 s).  The report and the
        command of the ``i``-th message sent prove that all three matched: reliable delivery
        loses nothing after it.  That report counts what the follower received (a suffix of
        messages ``0..i``), so ``n_own`` then counts only what it got, and ``cmds_lost`` the
        commands it sent before this test's command reader matched.  ``offset`` is the
        follower's ``stamp_offset`` [s]: its reports are stamped by its skewed clock.
        """
        sent = []                       # own stamps [s]; 1 ms apart at least (Stamps)

        def of(stamps, t):              # the index of stamp t [s] in stamps, or None
            return next((j for j, u in enumerate(stamps) if abs(u - t) < 2e-6), None)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            sent.append(self.stamps())
            self.pub_own(_own(sent[-1]))
            pump(self.node, PERIOD)
            commanded = [_stamp(c) for c in self.cmds]
            for i, t in enumerate(sent):
                j = of(self.report_stamps, t + offset)
                if j is not None and of(commanded, t) is not None:
                    got = int(self.reports[j][2]['own_received'])
                    self.n_own -= i + 1 - got
                    self.cmds_lost = got - sum(of(commanded, u) is not None
                                               for u in sent[:i + 1])
                    return
        raise AssertionError(f'no report and command answered any of {len(sent)} own '
                             f'messages in {timeout} s')

    def pub_own(self, msg):
        self.own.publish(msg)
        self.n_own += 1

    def pub_lead(self, msg, valid=True):
        self.lead.publish(msg)
        self.n_lead += 1
        if valid:
            self.valid_lead.add(round(_stamp(msg), 6))

    def last(self):
        return self.reports[-1][2] if self.reports else {}

    def settle(self, timeout=10.0):
        """
        Return the first report that has counted every message published.

        Each own odometry message is answered with a report, so a valid one is
        sent every PERIOD until a report counts them all (the leader's arrive
        on another topic, maybe after the last own one).
        """
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            last = self.last()
            counted = (last.get('own_received'), last.get('leader_received'))
            if counted == (self.n_own, self.n_lead):
                return last
            self.pub_own(_own(self.stamps()))
            spin_until(self.node, lambda: self.last().get('own_received') == self.n_own, 5.0)
        raise AssertionError(f'no report counted {self.n_own} own and {self.n_lead} leader '
                             f'messages: {self.last()}')


def follower_args(ns, *extra):
    return ('--ros-args', '-r', f'__ns:={ns}', '-p', 'rho_d:=2.0', '-p', 'delay_max:=0.8',
            '-p', 'leader_timeout:=1.5', '-p', 'own_timeout:=5.0', '-p', 'mode:=p',
            '-p', 'diagnostics_period:=0.0', *extra)


def drive(rig, seconds, lag=0.0, extra=None):
    """Publish valid leader (stamped ``now - lag``) and own odometry every PERIOD."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = rig.stamps()
        rig.pub_lead(_lead(t - lag))
        if extra is not None:
            extra(t)
        rig.pub_own(_own(t))
        pump(rig.node, PERIOD)


def test_bad_data_is_rejected_counted_and_never_reaches_cmd_vel(node_process, ros_node):
    ns = '/bad'
    # future_tolerance 0.5 s: a test process starved for 0.2 s on a loaded machine must not
    # make its valid leader messages "future" (the boundary is test_bad_data.py's)
    proc = node_process('follower', *follower_args(ns, '-p', 'future_tolerance:=0.5'))
    rig = Rig(ros_node, ns)
    spin_until(ros_node, rig.matched)
    rig.prime()
    drive(rig, 1.0)                                     # a valid start: tracking
    assert rig.reports and rig.reports[-1][2]['status'] == 'ok'
    injected = {'leader_nonfinite': 0, 'leader_future': 0, 'leader_dropped_old': 0,
                'leader_duplicate': 0, 'own_nonfinite': 0, 'own_future': 0,
                'own_dropped_old': 0, 'own_duplicate': 0}
    bad_own = set()
    kinds = ['lead_nan', 'lead_inf', 'lead_twist_nan', 'lead_future', 'lead_old', 'lead_dup',
             'own_nan', 'own_future', 'own_old', 'own_dup']
    for i in range(3 * len(kinds)):
        t = rig.stamps()
        kind = kinds[i % len(kinds)]
        good_lead, good_own = _lead(t), _own(t)
        rig.pub_lead(good_lead)
        if kind in ('lead_nan', 'lead_inf', 'lead_twist_nan'):
            m = _lead(t + 0.013)
            if kind == 'lead_nan':
                m.pose.pose.position.x = math.nan
            elif kind == 'lead_inf':
                m.pose.pose.orientation.z = math.inf
            else:
                m.twist.twist.linear.x = math.nan
            rig.pub_lead(m, valid=False)
            injected['leader_nonfinite'] += 1
        elif kind == 'lead_future':
            rig.pub_lead(_lead(t + 2.0), valid=False)
            injected['leader_future'] += 1
        elif kind == 'lead_old':                    # time going backwards / reordered
            rig.pub_lead(_lead(t - 0.5), valid=False)
            injected['leader_dropped_old'] += 1
        elif kind == 'lead_dup':
            rig.pub_lead(good_lead)
            injected['leader_dropped_old'] += 1
            injected['leader_duplicate'] += 1
        rig.pub_own(good_own)
        if kind == 'own_nan':
            m = _own(t + 0.013)
            m.pose.pose.position.y = math.nan
            rig.pub_own(m)
            bad_own.add(round(_stamp(m), 6))
            injected['own_nonfinite'] += 1
        elif kind == 'own_future':
            m = _own(t + 2.0)
            rig.pub_own(m)
            bad_own.add(round(_stamp(m), 6))
            injected['own_future'] += 1
        elif kind == 'own_old':
            m = _own(t - 0.5)
            rig.pub_own(m)
            bad_own.add(round(_stamp(m), 6))
            injected['own_dropped_old'] += 1
        elif kind == 'own_dup':
            rig.pub_own(good_own)
            injected['own_dropped_old'] += 1
            injected['own_duplicate'] += 1
        pump(ros_node, PERIOD)
    drive(rig, 0.5)                                     # valid again
    last = rig.settle()
    assert {k: int(last[k]) for k in injected} == injected, last
    assert last['status'] == 'ok'
    # no command is non-finite, none answers a rejected own message, and every
    # command comes from a valid leader message
    assert rig.cmds and all(math.isfinite(c.twist.linear.x) and math.isfinite(c.twist.angular.z)
                            for c in rig.cmds)
    assert not bad_own & {round(_stamp(c), 6) for c in rig.cmds}
    rejected_own = injected['own_nonfinite'] + injected['own_future'] + \
        injected['own_dropped_old']
    spin_until(ros_node, lambda: len(rig.cmds) == rig.n_own - rejected_own - rig.cmds_lost)
    used = [r[2]['leader_stamp'] for r in rig.reports if r[2]['status'] == 'ok']
    assert len(used) > 40 and all(round(s, 6) in rig.valid_lead for s in used)
    assert all(math.isfinite(r[2]['rho']) for r in rig.reports if r[2]['status'] == 'ok')
    out = proc.stop()
    assert 'leader_nonfinite=%d' % injected['leader_nonfinite'] in out, out


def test_delay_spike_beyond_delay_max_is_counted_and_the_guarantee_is_said_not_to_hold(
        node_process, ros_node):
    ns = '/spike'
    proc = node_process('follower', *follower_args(ns))
    rig = Rig(ros_node, ns)
    spin_until(ros_node, rig.matched)
    rig.prime()
    drive(rig, 1.0, lag=0.3)
    assert rig.last()['stability_guarantee'] == 'holds'
    drive(rig, 1.5, lag=1.1)                # > delay_max 0.8 s, < leader_timeout 1.5 s
    spike = rig.last()
    assert spike['status'] == 'ok' and spike['stability_guarantee'] == 'does not hold'
    assert 1.0 < spike['delay'] < 1.2
    level, message, _ = rig.reports[-1]
    assert level == WARN and 'stability guarantee does not hold: delay' in message
    assert 'delay_max 0.8 s' in message
    drive(rig, 1.0, lag=0.3)                # back within: rule 2 waits for newer stamps
    last = rig.settle()
    assert last['stability_guarantee'] == 'holds' and rig.reports[-1][0] == OK
    over = counted_per_report(rig.reports, 'over_delay_max',
                              lambda v: v['status'] != 'stale' and v['delay'] > 0.8 + 1e-9)
    assert last['delay_spikes'] == 1 and over > 10
    assert all(math.isfinite(c.twist.linear.x) for c in rig.cmds)
    # /diagnostics says it too (diagnostics_period 0: every step)
    assert any(lvl == WARN and 'stability guarantee does not hold' in msg
               for lvl, msg in rig.diagnostics)
    out = proc.stop()
    assert 'the stability guarantee the gains were chosen for does not hold' in out, out


def test_clock_skew_of_plus_and_minus_0_3_s(node_process, ros_node):
    """
    +0.3 s: delays measured 0.3 s too long (over delay_max 0.25 s: flagged), still tracking.

    -0.3 s: every leader message is 0.3 s "from the future" > future_tolerance 0.2 s:
    rejected and counted; the robot never moves.  The own odometry comes first: before
    it the receiver's time is its clock, which includes the latency (docs).
    """
    plus = node_process('follower', *follower_args('/skewp', '-p', 'stamp_offset:=0.3',
                                                   '-p', 'delay_max:=0.25'))
    minus = node_process('follower', *follower_args('/skewn', '-p', 'stamp_offset:=-0.3'))
    stamps = Stamps()
    p, m = Rig(ros_node, '/skewp', stamps), Rig(ros_node, '/skewn', stamps)
    spin_until(ros_node, lambda: p.matched() and m.matched())
    p.prime(offset=0.3)                 # own odometry first, till the follower reports it
    m.prime(offset=-0.3)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        t = stamps()
        for rig in (p, m):
            rig.pub_lead(_lead(t))
            rig.pub_own(_own(t))
        pump(ros_node, PERIOD)
    lp, lm = p.settle(), m.settle()
    ok = [r[2]['delay'] for r in p.reports if r[2]['status'] == 'ok']
    # at least 0.3 s: the leader's stamp is never later than the own one (less the skew);
    # more when the leader's message is handled after the own one of a later period
    assert len(ok) > 10 and all(d > 0.3 - 1e-3 for d in ok) and min(ok) < 0.3 + 1e-3, ok
    assert counted_per_report(p.reports, 'over_delay_max', lambda v: v['delay'] > 0.25) > 10
    assert lp['stability_guarantee'] == 'does not hold'
    assert lp['leader_future'] == 0
    assert lm['leader_future'] == m.n_lead and lm['status'] == 'no_leader'
    assert all(c.twist.linear.x == 0.0 for c in m.cmds) and m.cmds
    # the skew is fixed at start: a live change is refused
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    cli = ros_node.create_client(SetParameters, '/skewp/follower/set_parameters')
    spin_until(ros_node, cli.service_is_ready)
    call = PatientCall(cli, SetParameters.Request(parameters=[Parameter(
        name='stamp_offset', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=0.0))]))
    spin_until(ros_node, call.done)
    res = call.result().results[0]
    assert not res.successful and 'stamp_offset (fault injection) is fixed' in res.reason
    assert 'stamp_offset 0.3 s' in plus.stop()
    assert 'leader_future=%d' % m.n_lead in minus.stop()


def test_convoy_agent_rejects_and_counts_bad_data(node_process, ros_node):
    """One ``convoy_agent`` (free run) fed by the test: own, target and both neighbours."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped, Vector3Stamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import diag_values, sec_to_stamp
    proc = node_process('convoy_agent', '--ros-args', '-r', '__ns:=/c1', '-p', 'ahead:=c2',
                        '-p', 'behind:=c3', '-p', 'agents:=3', '-p', 'ts:=0.05',
                        '-p', 'own_timeout:=5.0', '-p', 'future_tolerance:=0.5')
    n = ros_node
    cmds, reports = [], []
    n.create_subscription(TwistStamped, '/c1/cmd_vel', cmds.append, 500)
    n.create_subscription(DiagnosticArray, '/c1/convoy',
                          lambda m: reports.append(diag_values(m.status[0])), 500)
    pubs = {'own': n.create_publisher(Odometry, '/c1/odom', 500),
            'target': n.create_publisher(Odometry, '/c1/target/odom', 500),
            'radius': n.create_publisher(Vector3Stamped, '/c1/target/radius', 500)}
    for side, nb in (('ahead', 'c2'), ('behind', 'c3')):
        pubs[f'{side}_odom'] = n.create_publisher(Odometry, f'/{nb}/odom', 500)
        pubs[f'{side}_gamma'] = n.create_publisher(Vector3Stamped, f'/{nb}/convoy/gamma', 500)
    spin_until(n, lambda: all(p.get_subscription_count() for p in pubs.values())
               and n.count_publishers('/c1/cmd_vel') and n.count_publishers('/c1/convoy'))
    sent = dict.fromkeys(pubs, 0)

    def odom(t, angle, x=None):
        r = 2.5
        return _odom(t, r * math.cos(angle) if x is None else x, r * math.sin(angle),
                     angle + math.pi / 2, 0.4)

    def vec(t, x, y):
        m = Vector3Stamped()
        sec_to_stamp(t, m.header.stamp)
        m.vector.x, m.vector.y = x, y
        return m

    def pub(name, msg):
        pubs[name].publish(msg)
        sent[name] += 1

    def valid(t, skip_own=False):
        pub('target', odom(t, 0.0, x=0.0))
        pub('radius', vec(t, 2.5, 0.0))
        for side, a in (('ahead', 2 * math.pi / 3), ('behind', -2 * math.pi / 3)):
            pub(f'{side}_odom', odom(t, a))
            pub(f'{side}_gamma', vec(t, 0.4, 0.0))
        if not skip_own:
            pub('own', odom(t, 0.0))

    injected = {}
    bad_own = set()
    stamps = Stamps()

    def inject(name, reason, msg):
        pub(name, msg)
        key = f'{name}_{reason}'
        injected[key] = injected.get(key, 0) + 1

    for _ in range(10):
        valid(stamps())
        pump(n, PERIOD)
    kinds = ['own_nan', 'own_future', 'own_dup', 'target_nan', 'target_future', 'target_old',
             'radius_inf', 'ahead_odom_nan', 'behind_odom_future', 'ahead_odom_dup',
             'ahead_gamma_nan', 'behind_gamma_future', 'behind_gamma_old', 'ahead_gamma_dup']
    for i in range(2 * len(kinds)):
        t = stamps()
        kind = kinds[i % len(kinds)]
        valid(t, skip_own=True)
        if kind == 'own_nan':
            m = odom(t + 0.013, 0.0)
            m.pose.pose.orientation.w = math.nan
            inject('own', 'nonfinite', m)
            bad_own.add(round(_stamp(m), 6))
        elif kind == 'own_future':
            m = odom(t + 2.0, 0.0)
            inject('own', 'future', m)
            bad_own.add(round(_stamp(m), 6))
        elif kind == 'target_nan':
            inject('target', 'nonfinite', odom(t + 0.013, 0.0, x=math.nan))
        elif kind == 'target_future':
            inject('target', 'future', odom(t + 2.0, 0.0, x=0.0))
        elif kind == 'target_old':
            inject('target', 'old', odom(t - 0.5, 0.0, x=0.0))
        elif kind == 'radius_inf':
            inject('radius', 'nonfinite', vec(t + 0.013, math.inf, 0.0))
        elif kind == 'ahead_odom_nan':
            inject('ahead_odom', 'nonfinite', odom(t + 0.013, math.nan))
        elif kind == 'behind_odom_future':
            inject('behind_odom', 'future', odom(t + 2.0, -2 * math.pi / 3))
        elif kind == 'ahead_odom_dup':
            inject('ahead_odom', 'duplicate', odom(t, 2 * math.pi / 3))
        elif kind == 'ahead_gamma_nan':
            inject('ahead_gamma', 'nonfinite', vec(t + 0.013, math.nan, 0.0))
        elif kind == 'behind_gamma_future':
            inject('behind_gamma', 'future', vec(t + 2.0, 0.4, 0.0))
        elif kind == 'behind_gamma_old':
            inject('behind_gamma', 'old', vec(t - 0.5, 0.4, 0.0))
        elif kind == 'ahead_gamma_dup':
            inject('ahead_gamma', 'old', vec(t, 0.4, 0.0))
        m = odom(t, 0.0)
        pub('own', m)
        if kind == 'own_dup':
            inject('own', 'old', m)
        pump(n, PERIOD)
    end = time.monotonic() + 10.0
    while not (reports and all(int(reports[-1].get(k, -1)) == v for k, v in injected.items())):
        assert time.monotonic() < end, {   # injected vs counted, for the counters that differ
            k: (v, reports[-1].get(k) if reports else None) for k, v in injected.items()
            if not reports or int(reports[-1].get(k, -1)) != v}
        valid(stamps())
        pump(n, PERIOD)
    last = reports[-1]
    assert len(injected) == len(kinds)
    assert last['status'] == 'ok', last
    assert all(math.isfinite(c.twist.linear.x) and math.isfinite(c.twist.angular.z)
               for c in cmds)
    assert not bad_own & {round(_stamp(c), 6) for c in cmds}
    assert all(math.isfinite(r['v']) and math.isfinite(r['beta']) for r in reports)
    out = proc.stop()
    assert 'ahead_gamma_nonfinite=2' in out, out


def test_convoy_agent_counts_the_own_odometry_steps_it_never_got(node_process, ros_node):
    """
    Free run: own odometry on the ``ts`` grid with steps 20 and 40-42 left out.

    Each sent sample is answered (the test waits for the command of its
    stamp before the next, so no reader queue overwrites one), and the
    agent reports ``own_missed = 4``: the steps it never got, which a slow
    agent's reader (it keeps the newest) would otherwise lose silently.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped, Vector3Stamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import diag_values, sec_to_stamp
    ts = 0.05
    proc = node_process('convoy_agent', '--ros-args', '-r', '__ns:=/c1', '-p', 'ahead:=c2',
                        '-p', 'behind:=c3', '-p', 'agents:=3', '-p', f'ts:={ts}',
                        '-p', 'own_timeout:=5.0')
    n = ros_node
    cmds, reports = [], []
    n.create_subscription(TwistStamped, '/c1/cmd_vel', cmds.append, 500)
    n.create_subscription(DiagnosticArray, '/c1/convoy',
                          lambda m: reports.append((_stamp(m), diag_values(m.status[0]))), 500)
    pubs = {'own': n.create_publisher(Odometry, '/c1/odom', 500),
            'target': n.create_publisher(Odometry, '/c1/target/odom', 500),
            'radius': n.create_publisher(Vector3Stamped, '/c1/target/radius', 500)}
    spin_until(n, lambda: all(p.get_subscription_count() for p in pubs.values())
               and n.count_publishers('/c1/cmd_vel') and n.count_publishers('/c1/convoy'))
    left_out = {20, 40, 41, 42}
    steps = 60
    t0 = round(time.time() - steps * ts - 2.0)   # all behind the clock: never a future stamp
    sent = []
    for k in range(steps):
        if k in left_out:
            continue
        t = t0 + k * ts
        radius = Vector3Stamped()
        sec_to_stamp(t, radius.header.stamp)
        radius.vector.x = 2.5
        sent.append(t)

        def send(t=t, radius=radius):
            pubs['target'].publish(_odom(t, 0.0, 0.0, 0.0, 0.0))
            pubs['radius'].publish(radius)
            pubs['own'].publish(_odom(t, 2.5, 0.0, math.pi / 2, 0.0))
        send_until_answered(n, send, lambda t=t: cmds and abs(_stamp(cmds[-1]) - t) < 1e-6,
                            f'step {k}')
        pump(n, 0.01)
    spin_until(n, lambda: reports and abs(reports[-1][0] - sent[-1]) < 1e-6)
    answered = sorted({round(_stamp(c), 6) for c in cmds if c.header.frame_id != 'watchdog'})
    assert answered == [round(t, 6) for t in sent]
    assert int(reports[-1][1]['own_missed']) == len(left_out), reports[-1]
    out = proc.stop()
    assert f'own_missed={len(left_out)}' in out, out


def test_a_monitor_whose_reader_matches_late_gets_every_lockstep_report(node_process, ros_node):
    """
    In lockstep the ``formation`` reports are transient local (the monitor is an observer).

    A monitor's reader can match a follower after its first steps (slow discovery on a
    loaded machine): it must still get every step's report, or the sim waits for it for
    ever (it never hears that stream) and the summary would miss samples.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped

    from merlin.ros_util import lockstep_qos
    ns = '/late'
    node_process('follower', *follower_args(ns, '-p', 'lockstep:=true'))
    rig = Rig(ros_node, ns)
    answers = []
    ros_node.create_subscription(TwistStamped, f'{ns}/cmd_vel', answers.append, 500)
    spin_until(ros_node, rig.matched)
    ts = 0.1
    for k in range(10):                          # steps 0..9, each answered before the next
        def answered(k=k):
            return any(abs(_stamp(c) - k * ts) < 1e-9 for c in answers)

        def send(k=k):
            rig.pub_lead(_lead(k * ts))
            rig.pub_own(_own(k * ts))
        send_until_answered(ros_node, send, answered, f'step {k}')
    late = []
    ros_node.create_subscription(DiagnosticArray, f'{ns}/formation',
                                 lambda m: late.append(round(_stamp(m), 6)), lockstep_qos())
    spin_until(ros_node, lambda: round(9 * ts, 6) in late)
    # a resent step answered twice is reported twice, in order
    assert sorted(set(late)) == [round(k * ts, 6) for k in range(10)] and late == sorted(late)


def test_a_monitor_whose_reader_matches_late_gets_every_lockstep_odometry(
        node_process, ros_node):
    """
    In lockstep the sim's odometry is transient local, for the monitors (observers).

    The sim starts once its writers count the expected readers, but discovery can be
    one-sided: a monitor's reader can match the sim's writer only after the first steps.
    It must still get step 0, or the convoy monitor counts no complete step at all (stress,
    2026-12-24: ``fewer than 2 complete steps recorded``, with every step run) and the
    formation monitor's series starts late.  The sim resends step 0 only to the
    controllers that have not answered it.
    """
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import fill_cmd, lockstep_qos
    ts, steps = 0.1, 10
    node_process('sim', '--ros-args', '-p', 'robots:=[lt1]', '-p', 'lockstep:=true',
                 '-p', 'rate:=0.0', '-p', f'ts:={ts}', '-p', 'publish_clock:=false')
    cmd = ros_node.create_publisher(TwistStamped, '/lt1/cmd_vel', 50)
    seen = []

    def answer(m):                     # the controller: answers steps 0..steps-1, then stops
        seen.append(round(_stamp(m), 6))
        if _stamp(m) < (steps - 0.5) * ts:
            cmd.publish(fill_cmd(TwistStamped(), _stamp(m), 0.1, 0.0))
    ros_node.create_subscription(Odometry, '/lt1/odom', answer, 50)
    spin_until(ros_node, lambda: round(steps * ts, 6) in seen)     # step `steps` is out
    late = []
    ros_node.create_subscription(Odometry, '/lt1/odom',
                                 lambda m: late.append(round(_stamp(m), 6)), lockstep_qos())
    spin_until(ros_node, lambda: round(steps * ts, 6) in late)
    assert sorted(set(late)) == [round(k * ts, 6) for k in range(steps + 1)], late
    assert late[0] == 0.0 and late == sorted(late), late
