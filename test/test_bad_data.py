"""
Bad data on the wire, without ROS: every rejection reason, its boundary, and its counter.

The follower (:mod:`merlin_formation.control`), the camera path
(:mod:`merlin_formation.relative`) and the convoy agent
(:mod:`merlin_convoy.agent`).  docs/reliability.md.
"""
import math
import random

from merlin_convoy.agent import AgentConfig, ConvoyAgent, Message, target_of
from merlin_formation import params as P
from merlin_formation.camera import Frame
from merlin_formation.control import Follower, FollowerConfig, Gains, STATE_FIELDS
from merlin_formation.model import State
from merlin_formation.relative import RelativeConfig, RelativeTracker
import pytest

TOL = 0.2           # [s] the default future_tolerance
BAD = (math.nan, math.inf, -math.inf)


def follower(**kw):
    kw.setdefault('mode', 'p')
    return Follower(FollowerConfig(rho_d=2.0, alpha_d=0.0,
                                   gains=Gains(0.6767, 0.6767, -0.1353, -0.1353), **kw))


def lead(t, x=None):
    return State(t, 0.5 * t if x is None else x, 0.0, 0.0, 0.5, 0.0)


def own(t):
    return State(t, 0.5 * t - 2.0, -0.3, 0.0, 0.5, 0.0)


def advance(f, t, start=None):
    """Feed own odometry every 0.1 s from ``start`` (or the newest + 0.1 s) up to ``t``."""
    k = round((f.history.newest.t if start is None else start - 0.1) * 10) + 1
    while k * 0.1 <= t + 1e-9:
        assert f.on_own(own(k * 0.1))
        k += 1


def finite_cmd(cmd):
    return all(math.isfinite(x) for x in (cmd.v, cmd.beta, cmd.omega))


def test_default_tolerance_is_documented_value():
    assert FollowerConfig(rho_d=2.0, alpha_d=0.0, gains=Gains(1, 1)).future_tolerance == TOL
    assert AgentConfig().future_tolerance == TOL


# -- follower: non-finite ----------------------------------------------------------------
@pytest.mark.parametrize('field', STATE_FIELDS)
@pytest.mark.parametrize('bad', BAD)
def test_a_nonfinite_leader_field_is_rejected_counted_and_never_used(field, bad):
    f = follower()
    advance(f, 1.0, start=0.5)
    assert f.on_leader(lead(0.9))
    assert not f.on_leader(lead(0.95)._replace(**{field: bad}))
    assert f.counts['leader_nonfinite'] == 1 and f.counts['leader_received'] == 2
    assert f.leader == lead(0.9)                     # the valid one is kept
    cmd = f.command()
    assert cmd.status == 'ok' and finite_cmd(cmd) and cmd.t - cmd.delay == pytest.approx(0.9)


@pytest.mark.parametrize('field', STATE_FIELDS)
@pytest.mark.parametrize('bad', BAD)
def test_a_nonfinite_own_field_is_rejected_counted_and_never_used(field, bad):
    f = follower()
    assert f.on_own(own(1.0))
    assert not f.on_own(own(1.1)._replace(**{field: bad}))
    assert f.counts['own_nonfinite'] == 1 and len(f.history) == 1
    assert f.history.newest == own(1.0)
    f.on_leader(lead(1.0))
    cmd = f.command()
    assert cmd.status == 'ok' and finite_cmd(cmd) and cmd.t == 1.0


def test_a_first_nonfinite_leader_leaves_no_leader():
    f = follower()
    f.on_own(own(1.0))
    assert not f.on_leader(lead(1.0, x=math.nan))
    assert f.leader is None and f.command().status == 'no_leader'


# -- follower: stamps from the future ----------------------------------------------------
def test_leader_future_boundary_against_the_newest_own_stamp():
    f = follower()
    f.on_own(own(10.0))
    assert f.on_leader(lead(10.0 + TOL))                       # just inside: accepted
    assert not f.on_leader(lead(10.0 + TOL + 0.001))           # just outside
    assert f.counts['leader_future'] == 1 and f.leader.t == 10.0 + TOL


def test_leader_future_boundary_against_the_step_time_when_it_is_later():
    f = follower()
    f.on_own(own(10.0))
    assert f.on_leader(lead(10.5 + TOL), now=10.5)
    assert not f.on_leader(lead(10.5 + TOL + 0.001), now=10.5)
    g = follower()                                              # no own odometry yet
    assert not g.on_leader(lead(3.0 + TOL + 0.001), now=3.0)
    assert g.on_leader(lead(3.0 + TOL), now=3.0)
    assert g.counts['leader_future'] == 1
    h = follower()                                              # nothing to compare with
    assert h.on_leader(lead(1e6))


def test_the_clock_counts_only_while_there_is_no_own_odometry():
    """A clock read on receipt includes the latency: an own stamp does not hide a skew."""
    f = follower()
    assert not f.on_leader(lead(3.0 + TOL + 0.001), clock=3.0)
    assert f.on_leader(lead(3.0 + TOL), clock=3.0)
    f.on_own(own(10.0), clock=10.0)
    assert not f.on_leader(lead(10.0 + TOL + 0.001), clock=50.0)     # the own stamp rules
    assert f.on_leader(lead(10.0 + TOL), clock=0.0)
    assert f.counts['leader_future'] == 2


def test_own_future_boundary_against_the_clock_only():
    for kw in ('now', 'clock'):
        f = follower()
        assert f.on_own(own(5.0 + TOL), **{kw: 5.0})
        assert not f.on_own(own(5.0 + TOL + 0.001), **{kw: 5.0})
        assert f.counts['own_future'] == 1
    g = follower()
    assert g.on_own(own(0.0)) and g.on_own(own(100.0))          # no clock: a jump is valid


def test_tolerance_zero_and_its_range():
    f = follower(future_tolerance=0.0)
    f.on_own(own(1.0))
    assert f.on_leader(lead(1.0)) and not f.on_leader(lead(1.001))
    with pytest.raises(ValueError, match='future_tolerance = -0.1 s must be >= 0'):
        follower(future_tolerance=-0.1)
    with pytest.raises(ValueError, match='future_tolerance'):
        P.follower_config({'future_tolerance': 10.5})
    assert P.follower_config({'future_tolerance': 0.5}).future_tolerance == 0.5


def test_a_future_stamp_cannot_poison_rule_2():
    """Without the check one stamp 100 s ahead would make every valid message 'old'."""
    f = follower()
    f.on_own(own(1.0))
    assert not f.on_leader(lead(101.0))
    for k in range(2, 6):
        f.on_own(own(k * 0.1 + 1.0))
        assert f.on_leader(lead(k * 0.1 + 1.0))
    assert f.counts['leader_future'] == 1 and f.counts['leader_dropped_old'] == 0


# -- follower: duplicates, reordering, time going backwards --------------------------------
def test_duplicates_are_rule_2_drops_and_counted_as_duplicates():
    f = follower()
    assert f.on_own(own(1.0)) and not f.on_own(own(1.0))
    assert f.on_leader(lead(1.0)) and not f.on_leader(lead(1.0))
    c = f.counts
    assert (c['own_dropped_old'], c['own_duplicate']) == (1, 1)
    assert (c['leader_dropped_old'], c['leader_duplicate']) == (1, 1)


def test_reordered_and_backwards_leader_messages_keep_the_newest():
    f = follower()
    f.on_own(own(2.0))
    for t in (1.0, 1.2, 1.1, 0.5, 1.3, 1.25):
        f.on_leader(lead(t))
    assert f.leader.t == 1.3 and f.leader_previous.t == 1.2       # rule 3
    assert f.counts['leader_dropped_old'] == 3 and f.counts['leader_duplicate'] == 0


def test_own_time_going_backwards_is_dropped():
    f = follower()
    for t in (1.0, 1.1, 0.9, 1.1, 1.2):
        f.on_own(own(t))
    assert [s.t for s in f.history._s] == [1.0, 1.1, 1.2]
    assert f.counts['own_dropped_old'] == 2 and f.counts['own_duplicate'] == 1


def test_a_mixed_bad_stream_counts_exactly_what_was_injected_and_commands_stay_finite():
    rnd = random.Random(3)
    f = follower()
    injected = dict.fromkeys(('leader_nonfinite', 'leader_future', 'leader_dropped_old',
                              'own_nonfinite', 'own_dropped_old'), 0)
    bad_stamps = set()
    t_lead = None
    for k in range(1, 400):
        t = 0.1 * k
        kind = rnd.choice(['ok'] * 5 + ['nan', 'future', 'old', 'own_nan', 'own_old'])
        if kind == 'nan':
            bad = lead(t + 0.03)._replace(**{rnd.choice(STATE_FIELDS): rnd.choice(BAD)})
            injected['leader_nonfinite'] += 1
            if math.isfinite(bad.t):
                bad_stamps.add(bad.t)
            assert not f.on_leader(bad, now=t)
        elif kind == 'future':
            injected['leader_future'] += 1
            bad_stamps.add(t + 0.5003)
            assert not f.on_leader(lead(t + 0.5003), now=t)
        elif kind == 'old' and t_lead is not None:
            injected['leader_dropped_old'] += 1
            assert not f.on_leader(lead(t_lead - 0.05), now=t)
        elif kind == 'own_nan':
            injected['own_nonfinite'] += 1
            assert not f.on_own(own(t)._replace(x=math.nan), now=t)
            continue
        elif kind == 'own_old' and len(f.history):
            injected['own_dropped_old'] += 1
            assert not f.on_own(own(f.history.newest.t - 0.05), now=t)
            continue
        assert f.on_leader(lead(t), now=t)
        t_lead = t
        assert f.on_own(own(t), now=t)
        cmd = f.command()
        assert finite_cmd(cmd) and f.leader.t not in bad_stamps
    assert {k: f.counts[k] for k in injected} == injected
    assert min(injected.values()) > 10


# -- follower: delay spikes ------------------------------------------------------------------
def test_delay_beyond_delay_max_is_counted_per_step_and_per_spike():
    f = follower(delay_max=0.8)
    lags = [0.5, 0.8, 0.9, 1.0, 0.5, 0.5, 1.2, 0.3]          # [s]
    holds = []
    advance(f, 9.9, start=8.0)
    for k, lag in enumerate(lags):
        t = 10.0 + k
        advance(f, t)
        f.on_leader(lead(t - lag))
        cmd = f.command()
        assert cmd.status == 'ok' and finite_cmd(cmd) and abs(cmd.delay - lag) < 1e-9
        holds.append(f.guarantee_holds)
    assert holds == [True, True, False, False, True, True, False, True]   # 0.8: just inside
    assert f.counts['over_delay_max'] == 3 and f.counts['delay_spikes'] == 2


def test_stale_data_stops_and_clears_the_spike_flag_and_predictor_keeps_its_guarantee():
    f = follower(delay_max=0.8, leader_timeout=1.5)
    advance(f, 9.0, start=7.5)
    f.on_leader(lead(8.0))
    assert f.command().status == 'ok' and not f.guarantee_holds
    advance(f, 9.6)
    assert f.command().status == 'stale' and f.guarantee_holds
    p = follower(mode='predictor', delay_max=0.8)
    p.on_leader(lead(8.0))
    p.on_own(own(9.0))
    assert p.command().status == 'ok' and p.guarantee_holds and p.counts['over_delay_max'] == 1


# -- follower: clock skew (the behaviour docs/reliability.md states) ---------------
@pytest.mark.parametrize('offset', [0.3, -0.3])
def test_clock_skew_shifts_the_measured_delay_or_rejects_the_leader(offset):
    """Own stamps and clock 0.3 s off, a direct link (true delay 0), ts = 0.1 s."""
    f = follower(delay_max=0.8, leader_timeout=1.5)
    status = []
    for k in range(1, 40):
        t = 0.1 * k
        f.on_leader(lead(t), clock=t + offset)                  # as the node: its clock
        f.on_own(own(t + offset), clock=t + offset)
        cmd = f.command()
        status.append(cmd.status)
        assert finite_cmd(cmd)
    if offset > 0:      # delays measured 0.3 s too long, own state of 0.3 s earlier used
        assert status == ['no_history'] * 3 + ['ok'] * 36 and abs(cmd.delay - offset) < 1e-9
        assert f.counts['leader_future'] == 0
    else:               # leader 0.3 s "in the future" > tolerance 0.2 s: every one rejected
        assert set(status) == {'no_leader'} and f.counts['leader_future'] == 39


# -- camera path ---------------------------------------------------------------------------
def tracker(target_speed='estimate'):
    return RelativeTracker(follower(), RelativeConfig(1.0, target_speed))


@pytest.mark.parametrize('field', ['t', 'x', 'y', 'yaw'])
def test_a_nonfinite_frame_is_rejected_and_counted(field):
    tr = tracker()
    tr.on_own(own(0.0))
    tr.on_own(own(0.1))
    frame = Frame(0.1, 0.6, '', 1.5, 0.0, 0.0)
    assert not tr.on_frame(frame._replace(**{field: math.nan}))
    assert tr.counts['frames_nonfinite'] == 1 and tr.leader is None
    assert tr.on_frame(frame)


def test_frame_future_boundary():
    tr = tracker()
    tr.on_own(own(0.0))
    tr.on_own(own(1.0))
    assert not tr.on_frame(Frame(1.0 + TOL + 0.001, 2.0, '', 1.5, 0.0, 0.0))
    assert tr.counts['frames_future'] == 1
    assert not tr.on_frame(Frame(1.0 + TOL, 2.0, '', 1.5, 0.0, 0.0))   # inside: no history yet
    assert tr.counts['frames_future'] == 1 and tr.counts['frames_no_history'] == 1


def test_nonfinite_and_old_twists_are_dropped_and_counted():
    tr = tracker('topic')
    tr.on_twist(0.1, 0.4, 0.0)
    tr.on_twist(0.2, math.nan, 0.0)
    tr.on_twist(0.2, 0.4, math.inf)
    tr.on_twist(0.1, 0.5, 0.0)
    assert len(tr.twists) == 1
    c = tr.counts
    assert (c['twists_received'], c['twists_nonfinite'], c['twists_dropped_old']) == (4, 2, 1)


# -- start-up refusals -----------------------------------------------------------------------
def test_stamp_offset_has_a_range_and_is_refused_with_lockstep():
    pytest.importorskip('rclpy')
    from merlin_convoy.agent_node import configure as agent_configure
    from merlin_formation.follower_node import configure
    with pytest.raises(ValueError, match='stamp_offset'):
        configure({'stamp_offset': 5.5})
    with pytest.raises(ValueError, match='stamp_offset = 0.3 s with lockstep'):
        configure({'stamp_offset': 0.3, 'lockstep': True})
    configure({'stamp_offset': -0.3})
    ring = {'ahead': 'a', 'behind': 'b'}
    with pytest.raises(ValueError, match='stamp_offset = -0.3 s with lockstep'):
        agent_configure(dict(ring, stamp_offset=-0.3, lockstep=True), '/c')
    assert agent_configure(dict(ring, stamp_offset=-0.3), '/c').future_tolerance == TOL


# -- convoy agent ------------------------------------------------------------------------------
TARGET = target_of(0.0, 0.0, 0.0, 0.0, 2.5, 0.0)


def agent(**kw):
    return ConvoyAgent(AgentConfig(**kw))


def nb(stamp, **kw):
    return Message(stamp, 0.0, 2.5, math.pi, 0.4, 0.0)._replace(**kw)


@pytest.mark.parametrize('reason,t,values,ref,newest', [
    ('', 1.0 + TOL, (0.0, 1.0), 1.0, 0.9),                 # just inside
    ('future', 1.0 + TOL + 0.001, (0.0, 1.0), 1.0, 0.9),   # just outside
    ('old', 0.9, (0.0, 1.0), 1.0, 0.9),                    # duplicate
    ('old', 0.8, (0.0, 1.0), 1.0, 0.9),                    # reordered / backwards
    ('', 0.9 + 1e-6, (0.0, 1.0), 1.0, 0.9),
    ('nonfinite', 1.0, (math.nan, 1.0), 1.0, 0.9),
    ('nonfinite', 1.0, (0.0, -math.inf), 1.0, 0.9),
    ('nonfinite', math.inf, (0.0, 1.0), None, None),
    ('', 1e6, (0.0, 1.0), None, None),                     # nothing to compare with
])
def test_agent_screen_reasons_and_boundaries(reason, t, values, ref, newest):
    a = agent()
    assert a.screen('ahead_gamma', t, values, ref, newest) == reason
    if reason:
        assert a.counts[f'ahead_gamma_{reason}'] == 1


@pytest.mark.parametrize('which', ['own', 'target', 't'])
@pytest.mark.parametrize('bad', BAD)
def test_agent_nonfinite_own_or_target_stops_and_keeps_its_set_points(which, bad):
    a = agent()
    pose, target, t = (2.5, 0.0, math.pi / 2), TARGET, 1.0
    if which == 'own':
        pose = (bad, 0.0, math.pi / 2)
    elif which == 'target':
        target = TARGET._replace(r=bad)
    else:
        t = bad
    out = a.step(t, pose, nb(0.99), nb(0.99, y=-2.5), target)
    assert (out.v, out.beta) == (0.0, 0.0) and out.status.startswith('stopped')
    assert a.gamma == (0.4, 0.0) and a.counts['steps'] == 0
    assert a.counts[('target' if which == 'target' else 'own') + '_nonfinite'] == 1


@pytest.mark.parametrize('field', Message._fields)
def test_agent_nonfinite_neighbour_is_dropped_like_a_missing_one(field):
    a = agent()
    out = a.step(1.0, (2.5, 0.0, math.pi / 2), nb(0.99, **{field: math.nan}),
                 nb(0.99, y=-2.5), TARGET)
    assert math.isfinite(out.v) and math.isfinite(out.beta) and math.isfinite(out.J)
    assert 'no fresh data from ahead' in out.status and math.isnan(out.age_ahead)
    assert a.counts['ahead_nonfinite'] == 1 and a.counts['stale_ahead'] == 0


def test_agent_future_neighbour_boundary():
    a = agent()
    a.step(1.0, (2.5, 0.0, math.pi / 2), nb(1.0 + TOL), nb(1.0 + TOL + 0.001, y=-2.5), TARGET)
    assert a.counts['ahead_future'] == 0 and a.counts['behind_future'] == 1


def test_agent_tolerance_is_validated_and_in_the_table():
    from merlin_convoy import params as CP
    with pytest.raises(ValueError, match='future_tolerance = -1.0 must be >= 0 s'):
        AgentConfig(future_tolerance=-1.0)
    assert CP.agent_config({'future_tolerance': 0.05}).future_tolerance == 0.05
    with pytest.raises(ValueError, match='stamp_offset'):
        CP.agent_config({'stamp_offset': -6.0})


# -- clock skew in closed loop: the bias is bounded (docs/reliability.md) ------------
def skew_run(skew, true_delay, beta_L=0.0, duration=60.0, ts=0.1):
    """
    One follower behind a leader at 0.5 m/s, its clock ``skew`` [s] off; returns the end state.

    The follower's own stamps and clock are ``t + skew``, the leader's ``t``; the
    leader's messages arrive ``true_delay`` late.  Exact kinematics (2.20).
    """
    from merlin.sim.model import Limits
    from merlin_formation.model import formation_outputs, step, wrap
    lim = Limits()
    f = follower(limits=lim)
    lead_s, me = State(0.0, 0.0, 0.0, 0.0, 0.5, 0.0), State(0.0, -2.0, 0.0, 0.0, 0.5, 0.0)
    queue, status = [], set()
    for k in range(int(round(duration / ts)) + 1):
        t = k * ts
        lead_s, me = lead_s._replace(t=t), me._replace(t=t)
        queue.append(lead_s)
        while queue and queue[0].t <= t - true_delay + 1e-9:
            f.on_leader(queue.pop(0), clock=t + skew)
        f.on_own(me._replace(t=t + skew), clock=t + skew)
        cmd = f.command()
        status.add(cmd.status)
        lead_s = step(lead_s, 0.5, beta_L, ts, lim.wheelbase)
        me = step(me, cmd.v, cmd.beta, ts, lim.wheelbase)
    rho, alpha, _ = formation_outputs(lead_s._replace(t=me.t), me)
    return rho - 2.0, wrap(alpha), cmd, status, f.counts


@pytest.mark.parametrize('skew', [0.3, -0.3])
def test_clock_skew_within_the_tolerance_leaves_a_bounded_bias_of_v_times_the_skew(skew):
    """Behind a 0.5 s link the -0.3 s skew is accepted (measured 0.2 s): no instability."""
    e_rho, e_alpha, cmd, status, counts = skew_run(skew, 0.5)
    assert cmd.status == 'ok' and abs(cmd.delay - (0.5 + skew)) < 1e-9
    assert abs(e_rho - (-0.5 * skew)) < 1e-3 and abs(e_alpha) < 1e-6     # e_rho = -v_L skew
    assert counts['leader_future'] == 0
    e_rho0, *_ = skew_run(0.0, 0.5)
    assert abs(e_rho0) < 1e-6
    e_rho_arc, e_alpha_arc, cmd, *_ = skew_run(skew, 0.5, beta_L=0.1)     # on an arc
    assert cmd.status == 'ok' and abs(e_rho_arc) < 0.5 * abs(skew) and abs(e_alpha_arc) < 0.07
