"""Laws (3.4)/(3.11)/(3.12)/(3.19), guards, history and rules 2-4 of the follower."""
import math

from merlin_formation.control import (Follower, FollowerConfig, Gains, io_linearization,
                                      p_law, pd_law)
from merlin_formation.history import StateHistory
from merlin_formation.model import (formation_outputs, formation_rates, Limits, State, step,
                                    yaw_rate)

import numpy as np
import pytest

L = 0.5
BIG = Limits(L, 1e6, 1.5707)


def test_law_3_4_realises_3_3_exactly_without_delay():
    rng = np.random.default_rng(1)
    n = 0
    for _ in range(200):
        lead = State(0.0, *rng.uniform(-3, 3, 2), rng.uniform(-3, 3), rng.uniform(0.2, 2.0))
        fol = State(0.0, *rng.uniform(-3, 3, 2), rng.uniform(-3, 3))
        rho, alpha, phi = formation_outputs(lead, fol)
        if rho < 0.5 or abs(math.cos(alpha)) < 0.2:
            continue
        omega_L = yaw_rate(lead.v, rng.uniform(-0.4, 0.4), L)
        rho_dot = p_law(2.0, rho, 3.0)                           # (3.3)
        alpha_dot = p_law(0.3, alpha, 4.0)
        v_F, beta_F = io_linearization(rho_dot, alpha_dot, rho, alpha, phi, lead.v, L)
        got = formation_rates(rho, alpha, phi, v_F, yaw_rate(v_F, beta_F, L), lead.v, omega_L)
        assert got[0] == pytest.approx(rho_dot, abs=1e-9)
        assert got[1] == pytest.approx(alpha_dot, abs=1e-9)
        n += 1
    assert n > 50


def test_pd_law_3_19_and_p_law_3_11():
    assert p_law(2.0, 1.5, 0.8) == pytest.approx(0.4)
    assert pd_law(2.0, 1.5, 0.3, 0.8, -0.1) == pytest.approx(0.4 - 0.03)


def test_guards_keep_inputs_finite():
    # cos(alpha) = 0 (remark (b) of 3.3.2) and a vanishing denominator (v_F -> 0)
    for args in [(0.1, 0.1, 2.0, math.pi / 2, 0.3, 1.0), (0.0, 0.1, 2.0, 0.0, math.pi / 2, 0.0)]:
        v, beta = io_linearization(*args, L)
        assert math.isfinite(v) and math.isfinite(beta)


def _cfg(**kw):
    base = {'rho_d': 2.0, 'alpha_d': 0.5, 'gains': Gains(0.6767, 0.6767, -0.1353, -0.1353),
            'mode': 'pd', 'limits': Limits(L, 2.0, 0.5), 'delay_max': 0.8, 'leader_timeout': 1.5}
    base.update(kw)
    return FollowerConfig(**base)


@pytest.mark.parametrize('kw,needle', [
    ({'mode': 'pid'}, "mode = 'pid'"), ({'rho_d': 0.2}, 'rho_d = 0.2 m must be > rho_min'),
    ({'alpha_d': 1.6}, 'alpha_d = 1.6'), ({'leader_timeout': 0.8}, 'leader_timeout = 0.8'),
    ({'delay_max': math.nan}, 'delay_max must be finite')])
def test_config_errors_name_value_and_bound(kw, needle):
    with pytest.raises(ValueError, match=needle.replace('(', r'\(')):
        _cfg(**kw)


def test_rule_2_drops_and_counts_older_leader_messages():
    f = Follower(_cfg())
    assert f.on_leader(State(1.0, 0, 0, 0))
    assert not f.on_leader(State(0.9, 0, 0, 0))
    assert not f.on_leader(State(1.0, 0, 0, 0))
    assert f.on_leader(State(1.1, 0, 0, 0))
    assert f.counts['leader_dropped_old'] == 2 and f.counts['leader_received'] == 4
    assert f.leader.t == 1.1          # rule 3: the newest is the reference


def test_delay_is_read_from_stamps_and_own_state_is_looked_up_at_the_leader_stamp():
    f = Follower(_cfg())
    own = [State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.0, 1.0, 0.0) for k in range(11)]
    for s in own:
        f.on_own(s)
    f.on_leader(State(0.45, 0.0, 0.0, 0.0, 1.0, 0.0))
    cmd = f.command()
    assert cmd.status == 'ok'
    assert cmd.delay == pytest.approx(1.0 - 0.45)                     # rule 4
    me = State(0.45, -2.0 + 0.45, -1.0, 0.0)                          # interpolated
    assert (cmd.rho, cmd.alpha) == pytest.approx(formation_outputs(State(0.45, 0, 0, 0), me)[:2])


def test_uncompensated_mode_uses_the_current_own_state_3_9():
    f = Follower(_cfg(mode='uncompensated', gains=Gains(1.5, 2.0)))
    for k in range(11):
        f.on_own(State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.0, 1.0, 0.0))
    f.on_leader(State(0.45, 0.0, 0.0, 0.0, 1.0, 0.0))
    cmd = f.command()
    assert cmd.rho == pytest.approx(math.hypot(1.0, 1.0))   # follower now at (-1, -1)


@pytest.mark.parametrize('age,status', [(1.49, 'ok'), (1.51, 'stale')])
def test_stale_leader_stops_the_robot(age, status):
    f = Follower(_cfg())
    for k in range(40):
        f.on_own(State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.0, 1.0, 0.0))
    t_now = 3.9
    f.on_leader(State(t_now - age, 0.0, 0.0, 0.0, 1.0, 0.0))
    cmd = f.command()
    assert cmd.status == status
    if status == 'stale':
        assert (cmd.v, cmd.beta, cmd.omega) == (0.0, 0.0, 0.0)
    else:
        assert cmd.v != 0.0


def test_too_close_stops_the_robot():
    f = Follower(_cfg())
    f.on_own(State(0.0, 0.0, 0.0, 0.0))
    f.on_leader(State(0.0, 0.1, 0.0, 0.0, 1.0))
    assert f.command().status == 'too_close' and f.command().v == 0.0


def test_commands_are_saturated():
    f = Follower(_cfg(gains=Gains(50.0, 50.0, 0.0, 0.0), mode='p', delay_max=0.0))
    f.on_own(State(0.0, -20.0, 5.0, 0.0))
    f.on_leader(State(0.0, 0.0, 0.0, 0.0, 1.0))
    cmd = f.command()
    assert cmd.saturated and abs(cmd.v) <= 2.0 and abs(cmd.beta) <= 0.5
    assert cmd.omega == pytest.approx(yaw_rate(cmd.v, cmd.beta, L))


def test_history_interpolates_angles_across_pi_and_refuses_outside_window():
    h = StateHistory(1.0)
    h.append(State(0.0, 0.0, 0.0, math.pi - 0.1))
    h.append(State(0.1, 1.0, 0.0, -math.pi + 0.1))
    assert not h.append(State(0.05, 0, 0, 0)) and h.out_of_order == 1
    mid = h.at(0.05)
    assert mid.x == pytest.approx(0.5)
    assert abs(abs(mid.theta) - math.pi) < 1e-9
    assert h.at(-0.01) is None
    assert h.at(0.2) is None and h.at(0.2, max_extrapolation=0.15).x == 1.0


def test_cascade_follower_reaches_its_formation_without_delay():
    cfg = _cfg(mode='p', gains=Gains(3.0, 4.0), delay_max=0.0)
    f = Follower(cfg)
    lead, me = State(0.0, 0.0, 0.0, 0.0), State(0.0, -3.0, -1.0, 0.3)
    for k in range(300):
        lead = lead._replace(t=0.1 * k)
        me = me._replace(t=0.1 * k)
        f.on_own(me)
        f.on_leader(lead)
        cmd = f.command()
        lead = step(lead, 1.0, 0.05, 0.1, L)
        me = step(me, cmd.v, cmd.beta, 0.1, L)
    rho, alpha, _ = formation_outputs(lead, me)
    assert rho == pytest.approx(2.0, abs=0.01) and alpha == pytest.approx(0.5, abs=0.01)


# -- cascades: the leader's own formation report (docs/reliability.md) ----------------
def _cascade_follower():
    """Return a tracking follower (own odometry 0 .. 3.9 s) with an Upstream."""
    from merlin_formation.control import Upstream
    f = Follower(_cfg(), upstream=Upstream())
    for k in range(40):
        f.on_own(State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.0, 1.0, 0.0))
    f.on_leader(State(3.4, 0.0, 0.0, 0.0, 1.0, 0.0))
    return f


@pytest.mark.parametrize('status,stops', [
    ('stale', True), ('no_leader', True), ('no_history', True), ('target_lost', True),
    ('upstream_stopped', True), ('ok', False), ('too_close', False), ('', False)])
def test_a_leader_that_lost_its_data_stops_its_followers_but_not_its_own_stops(status, stops):
    f = _cascade_follower()
    assert f.command().status == 'ok'
    assert f.on_upstream(3.8, 'merlin3', status)
    cmd = f.command()
    assert cmd.status == ('upstream_stopped' if stops else 'ok')
    assert (cmd.v == 0.0 and cmd.omega == 0.0) == stops
    assert f.upstream.counts['upstream_stops'] == int(stops)


@pytest.mark.parametrize('age,stops', [(1.5, True), (1.51, False)])
def test_a_report_older_than_leader_timeout_is_silence_and_is_ignored(age, stops):
    f = _cascade_follower()
    f.on_upstream(3.9 - age, 'merlin3', 'stale')
    assert (f.command().status == 'upstream_stopped') == stops
    assert f.upstream.silent == (not stops)
    assert f.upstream.counts['upstream_silences'] == int(not stops)


def test_the_stop_ends_with_the_first_report_that_says_otherwise_and_episodes_are_counted():
    from merlin_formation.control import upstream_text
    f = _cascade_follower()
    f.on_upstream(3.7, 'merlin3', 'stale')
    assert f.command().status == 'upstream_stopped'
    assert upstream_text(f.upstream.report) == 'leader merlin3 stopped (its leader data is stale)'
    assert f.command().status == 'upstream_stopped'         # one episode, two steps
    f.on_upstream(3.8, 'merlin3', 'ok')
    assert f.command().status == 'ok'
    f.on_upstream(3.9, 'merlin3', 'no_leader')
    assert f.command().status == 'upstream_stopped'
    assert f.upstream.counts['upstream_stops'] == 2
    assert f.counts['stopped_steps'] == 3


def test_a_chain_names_the_robot_where_the_data_was_lost():
    from merlin_formation.control import upstream_text
    f = _cascade_follower()
    f.on_upstream(3.8, 'merlin4', 'upstream_stopped', 'merlin3', 'stale')
    assert f.command().status == 'upstream_stopped'
    r = f.upstream.report
    assert (r.root, r.root_status) == ('merlin3', 'stale')
    assert upstream_text(r) == \
        "leader merlin4 stopped (upstream: merlin3's leader data is stale)"
    # a root given for a status other than upstream_stopped is the leader itself
    f.on_upstream(3.9, 'merlin4', 'stale', 'merlin3', 'stale')
    assert (f.upstream.report.root, f.upstream.report.root_status) == ('merlin4', 'stale')


def test_own_stale_data_comes_before_the_upstream_stop():
    f = _cascade_follower()
    f.on_upstream(3.8, 'merlin3', 'stale')
    f.leader = State(3.9 - 1.51, 0.0, 0.0, 0.0, 1.0, 0.0)
    assert f.command().status == 'stale'


@pytest.mark.parametrize('t,kept,counter', [
    (math.nan, False, 'upstream_nonfinite'), (math.inf, False, 'upstream_nonfinite'),
    (3.9 + 0.2, True, None), (3.9 + 0.21, False, 'upstream_future'),
    (3.8, False, 'upstream_dropped_old'), (3.85, True, None)])
def test_bad_reports_are_rejected_and_counted(t, kept, counter):
    f = _cascade_follower()
    assert f.on_upstream(3.8, 'merlin3', 'ok')
    assert f.on_upstream(t, 'merlin3', 'stale') == kept
    c = f.upstream.counts
    assert c['upstream_received'] == 2
    bad = ('upstream_nonfinite', 'upstream_future', 'upstream_dropped_old')
    rejected = {k: v for k, v in c.items() if k in bad and v}
    assert rejected == ({counter: 1} if counter else {})
    assert f.command().status == ('upstream_stopped' if kept else 'ok')


def test_on_upstream_without_an_upstream_is_refused_and_the_law_is_unchanged():
    f, g = Follower(_cfg()), _cascade_follower()
    for k in range(40):
        f.on_own(State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.0, 1.0, 0.0))
    f.on_leader(State(3.4, 0.0, 0.0, 0.0, 1.0, 0.0))
    with pytest.raises(ValueError, match='no Upstream'):
        f.on_upstream(3.8, 'merlin3', 'stale')
    g.on_upstream(3.8, 'merlin3', 'ok')
    assert f.command() == g.command()       # an ok report changes nothing computed


def test_a_report_without_content_is_counted_as_received_and_unusable():
    from merlin_formation.control import Upstream
    up = Upstream()
    up.reject()
    assert up.counts['upstream_received'] == up.counts['upstream_nonfinite'] == 1
    assert up.report is None


@pytest.mark.parametrize('t, bad', [(0.5, []), (math.nan, ['t']), ('x', ['t']), (None, ['t'])])
def test_nonfinite_fields_names_exactly_the_fields_that_are_not_finite_reals(t, bad):
    from merlin.sim.model import finite_errors, nonfinite_fields
    s = State(t, 0.0, math.inf, 0.0)
    assert nonfinite_fields(s, ('t', 'x')) == bad
    assert nonfinite_fields(s, ('t', 'x', 'y')) == bad + ['y']
    errors = finite_errors(s, ('t', 'y'))
    assert len(errors) == len(bad) + 1 and errors[-1] == 'y must be finite, got inf'
