"""
Follower ``mode: predictor`` (issue 12, section 2): prediction, twist estimate, gain check, loop.

Known answers: the exact arc of (2.20) (:func:`merlin_formation.model.step`),
the undelayed loop (3.3) (rate ``-k``), mode ``p`` at zero delay, and the
stability bounds (3.15)/(3.23) the other modes are held to.
"""
import math

from merlin_formation import closed_loop as C
from merlin_formation import gains as G
from merlin_formation import params as P
from merlin_formation.control import (estimate_twist, Follower, FollowerConfig, Gains,
                                      leader_twist, MODES, predict_arc)
from merlin_formation.model import Limits, State, step, yaw_rate

import numpy as np
import pytest

L = 0.5
T8 = 0.8


@pytest.mark.parametrize('v,beta,tau', [(1.0, 0.05, 0.8), (0.7, -0.3, 1.3), (-0.5, 0.2, 0.6),
                                        (1.0, 0.0, 0.8), (1.0, 0.3, -0.4)])
def test_prediction_is_the_exact_arc_of_2_20(v, beta, tau):
    s = State(2.0, 1.0, -1.0, 2.9, v, yaw_rate(v, beta, L))
    got = predict_arc(s, v, yaw_rate(v, beta, L), tau)
    exact = step(s, v, beta, tau, L)
    assert (got.t, got.x, got.y, got.theta) == pytest.approx(
        (exact.t, exact.x, exact.y, exact.theta), abs=1e-12)


@pytest.mark.parametrize('v,beta', [(1.0, 0.05), (0.4, -0.45), (-0.8, 0.2), (1.2, 0.0)])
def test_twist_estimate_recovers_constant_inputs(v, beta):
    a = State(0.0, 3.0, 1.0, -3.0)
    b = step(a, v, beta, 0.3, L)
    v_hat, w_hat = estimate_twist(a, b)
    assert (v_hat, w_hat) == pytest.approx((v, yaw_rate(v, beta, L)), abs=1e-12)


def test_leader_twist_uses_odometry_and_estimates_only_when_it_is_missing():
    a = State(0.0, 0.0, 0.0, 0.0, 1.0, 0.2)
    b = step(a, 1.0, math.atan(0.2 * L), 0.1, L)                  # carries v, omega
    assert leader_twist(a, b) == (b.v, b.omega, False)
    v, w, est = leader_twist(a, b._replace(v=0.0, omega=0.0))     # pose only
    assert est and (v, w) == pytest.approx((1.0, 0.2), abs=1e-12)
    still = a._replace(t=0.1, v=0.0, omega=0.0)                   # really standing
    assert leader_twist(a._replace(v=0.0, omega=0.0), still) == (0.0, 0.0, False)
    assert leader_twist(None, still) == (0.0, 0.0, False)


def _cfg(**kw):
    base = {'rho_d': 2.0, 'alpha_d': math.pi / 4,
            'gains': Gains(0.6767, 0.6767, -0.1353, -0.1353), 'mode': 'predictor',
            'limits': Limits(L, 2.0, 0.5), 'delay_max': T8, 'leader_timeout': 1.5}
    base.update(kw)
    return FollowerConfig(**base)


def test_predictor_at_zero_delay_is_mode_p():
    # no delay: the prediction is the message itself and (3.3)-(3.4) is (3.11)-(3.12)
    cmds = {}
    for mode in ('p', 'predictor'):
        f = Follower(_cfg(mode=mode))
        for k in range(5):
            f.on_own(State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.1, 1.0, 0.0))
        f.on_leader(State(0.4, 0.0, 0.2, 0.0, 1.0, 0.1))
        cmds[mode] = f.command()
    assert cmds['predictor'].delay == 0.0
    assert cmds['predictor'][:4] == pytest.approx(cmds['p'][:4], abs=1e-15)


@pytest.mark.parametrize('age,status', [(1.49, 'ok'), (1.51, 'stale')])
def test_predictor_keeps_the_stale_stop(age, status):
    f = Follower(_cfg())
    for k in range(40):
        f.on_own(State(0.1 * k, -2.0 + 0.1 * k, -1.0, 0.0, 1.0, 0.0))
    f.on_leader(State(3.9 - age, 0.0, 0.0, 0.0, 1.0, 0.0))
    cmd = f.command()
    assert cmd.status == status and (cmd.v == 0.0) is (status == 'stale')


@pytest.mark.parametrize('twist', [True, False])
def test_predictor_steady_error_on_the_constant_input_circle_is_below_1_mm(twist):
    link = C.named_link('circle')
    k, _, _ = G.optimal_pd(T8)
    cfg = C.follower_config(link, k, 0.0, T8, mode='predictor')
    run = C.simulate_link(link, cfg, C.constant_delay(T8, link.ts), 60.0, twist=twist)
    late = run.t >= 40.0
    assert np.max(np.abs(run.e_rho[late])) < 1e-3                  # [m]
    assert np.max(np.abs(run.e_alpha[late])) < 1e-3                # [rad]
    assert run.counts['stopped_steps'] == 0
    assert (run.counts.get('twist_estimated', 0) > 0) is (not twist)


def test_predictor_decays_faster_than_the_pd_optimum_at_08_s():
    link = C.named_link('circle')
    k, d, _ = G.optimal_pd(T8)
    pd = C.measure(link, k, d, T8)
    pred = C.measure(link, k, 0.0, T8, mode='predictor')
    assert pd['settles'] and pred['settles']
    assert pred['decay_linear'] == pytest.approx(-k)                 # (3.3), no delay
    assert pred['decay_closed_loop'] < pd['decay_closed_loop']


def test_mode_is_a_parameter_choice():
    assert 'predictor' in MODES
    assert 'predictor' in next(p for p in P.FOLLOWER if p.name == 'mode').choices
    assert P.follower_config({'mode': 'predictor'}).mode == 'predictor'
    with pytest.raises(ValueError, match='predictor'):
        P.follower_config({'mode': 'smith'})


@pytest.mark.parametrize('k,ok', [(1e-9, True), (0.0, False), (-0.5, False)])
def test_predictor_gain_check_boundary_k_positive(k, ok):
    cfg = _cfg(gains=Gains(k, 0.6767))
    errors, _, checks = P.gain_errors(cfg)
    assert (not errors) is ok
    if not ok:
        assert errors == [f'k_rho = {k} is outside the stability region: need k_rho > 0 '
                          '(Thm 3.1/3.2)']
    else:
        assert checks[0].rightmost == pytest.approx(complex(-k, 0.0))   # (3.3): root -k


@pytest.mark.parametrize('delay_max', [0.8, 5.0])
def test_predictor_is_certified_for_gains_the_delayed_modes_refuse(delay_max):
    # kT = 2.4 (or 15) is outside (3.15): p refuses, predictor's loop carries no delay
    gains = Gains(3.0, 3.0)
    p_err, _, _ = P.gain_errors(_cfg(mode='p', gains=gains, delay_max=delay_max,
                                     leader_timeout=delay_max + 1.0))
    pr_err, pr_warn, checks = P.gain_errors(_cfg(gains=gains, delay_max=delay_max,
                                                 leader_timeout=delay_max + 1.0))
    assert p_err and f'use k_rho < {math.pi / 2 / delay_max:.6g}' in p_err[0]
    assert pr_err == [] and pr_warn == []
    assert all(c.T == 0.0 and c.rightmost == pytest.approx(complex(-3.0, 0.0)) for c in checks)
