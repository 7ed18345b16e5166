"""
Measured closed-loop decay (issue 12, section 1): the library behind ``merlin tune --closed-loop``.

Known answers: the method of steps in closed form on the first delay
intervals, the exact exponential for ``T = 0``, the rightmost root of (3.21)
from :func:`scipy.special.lambertw` (``d = 0``) or from a Newton polish of
(3.21) written here, exact decaying cosines for the fit, and
:func:`merlin_formation.offline.simulate` for the nonlinear loop.
"""
import math

from merlin_formation import closed_loop as C
from merlin_formation import gains as G
from merlin_formation import offline
from merlin_formation import scenario as SC
from merlin_formation.model import formation_outputs, State, step

import numpy as np
import pytest
from scipy.special import lambertw

T8 = 0.8


def newton_root(k, d, T, s):
    """Polish a root of (3.21), ``s + (k - d s) e^{-sT} = 0``, from the guess ``s``."""
    for _ in range(60):
        e = np.exp(-s * T)
        h = s + (k - d * s) * e
        dh = 1.0 - d * e - T * (k - d * s) * e
        s = s - h / dh
    return s


# --------------------------------------------------------------------------
# (3.20) integrated directly
# --------------------------------------------------------------------------

@pytest.mark.parametrize('k,T', [(0.3, 0.8), (1.0, 0.5)])
def test_method_of_steps_matches_the_closed_form_of_the_first_intervals(k, T):
    # d = 0: e = e0 (1 - k t) on [0, T], e0 (1 - k t + k^2 (t - T)^2 / 2) on [T, 2T]
    t, e = C.integrate_linear(k, 0.0, T, e0=0.2, duration=2 * T)
    first, second = t <= T, (t > T) & (t <= 2 * T)
    assert e[first] == pytest.approx(0.2 * (1 - k * t[first]), abs=1e-12)
    assert e[second] == pytest.approx(
        0.2 * (1 - k * t[second] + 0.5 * k * k * (t[second] - T) ** 2), abs=1e-9)


def test_neutral_derivative_jump_is_kept_across_the_delay():
    # d != 0: on [T, 2T] e' = -k e(t - T) + d e'(t - T) = -k e0 (1 - k (t - T)) - d k e0
    k, d, T = 0.5, -0.3, 1.0
    t, e = C.integrate_linear(k, d, T, e0=1.0, duration=2 * T)
    s = (t > T) & (t <= 2 * T)
    tt = t[s] - T
    exact = (1 - k * T) + (-k - d * k) * tt + 0.5 * k * k * tt ** 2
    assert e[s] == pytest.approx(exact, abs=1e-9)


def test_zero_delay_is_the_exact_exponential():
    t, e = C.integrate_linear(0.7, -0.2, 0.0, e0=0.2, duration=5.0)
    assert e == pytest.approx(0.2 * np.exp(-0.7 / 1.2 * t), rel=1e-12)


@pytest.mark.parametrize('k,d,T,oscillatory', [
    (1.2, -0.135, 0.8, True),      # the issue's PD pair: -0.649 +- 1.80j
    (0.3, 0.0, 0.8, False),        # P, real root W_0(-kT)/T
    (0.5, -0.3, 1.0, False),       # PD, real simple root
    (1.0, 0.3, 0.5, True),         # positive d, complex pair
])
def test_linear_model_recovers_the_rightmost_root_within_2_percent(k, d, T, oscillatory):
    if d == 0.0:
        expected = complex(lambertw(-k * T, 0)) / T
    else:
        expected = newton_root(k, d, T, C.linear_decay(k, d, T))
        assert abs(expected + (k - d * expected) * np.exp(-expected * T)) < 1e-12
    rep = C.measure(None, k, d, T, model='linear')
    assert rep['settles'] and rep['saturated_steps'] == 0
    assert (abs(expected.imag) > 1e-6) == oscillatory
    assert rep['fit']['method'] == ('peaks' if oscillatory else 'samples')
    assert rep['decay_closed_loop'] == pytest.approx(expected.real, rel=0.02)
    assert rep['ratio'] == pytest.approx(1.0, abs=0.02)


# --------------------------------------------------------------------------
# the fit
# --------------------------------------------------------------------------

@pytest.mark.parametrize('sigma,omega', [(-0.3, 1.7), (-1.1, 0.9)])
def test_fit_of_a_decaying_cosine_is_its_real_part(sigma, omega):
    t = np.arange(0.0, 40.0, 0.01)
    fit = C.fit_decay(t, 0.2 * np.exp(sigma * t) * np.cos(omega * t + 0.4))
    assert fit.method == 'peaks' and fit.settles
    assert fit.rate == pytest.approx(sigma, rel=2e-3)


def test_fit_ignores_the_rounding_floor_and_flags_divergence():
    t = np.arange(0.0, 40.0, 0.1)
    e = 0.2 * np.exp(-2.0 * t)
    e[e < 1e-13] = 1e-14 * np.cos(t[e < 1e-13])       # noise below the floor
    fit = C.fit_decay(t, e)
    assert fit.method == 'samples' and fit.rate == pytest.approx(-2.0, rel=1e-9)
    grow = C.fit_decay(t, 0.2 * np.exp(6.0 * t))       # passes 1e100 at t = 38.6 s
    assert not grow.settles and grow.amplitude == math.inf and grow.rate > 0


@pytest.mark.parametrize('amp,settles', [(0.019, True), (0.021, False)])
def test_settles_boundary_is_a_tenth_of_the_initial_error(amp, settles):
    t = np.arange(0.0, 40.0, 0.1)
    e = 0.2 * np.exp(-0.1 * t)
    e[t >= 30.0] = amp * np.exp(-0.1 * (t[t >= 30.0] - 30.0))
    assert C.fit_decay(t, e, e0=0.2).settles is settles


# --------------------------------------------------------------------------
# the nonlinear loop
# --------------------------------------------------------------------------

@pytest.mark.parametrize('path', ['circle', 'straight'])
def test_rigid_follower_holds_its_formation(path):
    link = C.named_link(path)
    v, beta = link.path.inputs(0.0)
    w = v * math.tan(beta) / link.limits.wheelbase
    lead = State(0.0, 1.0, -2.0, 0.3, v, w)
    me = C.rigid_follower(lead, v, w, 2.2, link.alpha_d)
    assert formation_outputs(lead, me)[:2] == pytest.approx((2.2, link.alpha_d), abs=1e-12)
    beta_f = math.atan(link.limits.wheelbase * w / me.v)
    lead2, me2 = step(lead, v, beta, 3.0, link.limits.wheelbase), \
        step(me, me.v, beta_f, 3.0, link.limits.wheelbase)
    assert formation_outputs(lead2, me2)[:2] == pytest.approx((2.2, link.alpha_d), abs=1e-9)


def test_link_loop_is_the_offline_simulator():
    # without the pre-history the link loop is step for step offline.simulate's merlin2
    scn = SC.load('v_formation')
    res = offline.simulate(scn, 15.0)
    run = C.simulate_link(C.scenario_link('v_formation'), scn.followers['merlin2'],
                          scn.link_of('merlin2').delay, 15.0, history=False,
                          follower0=scn.initial['merlin2'])
    assert np.array_equal(run.e_rho, res.rho['merlin2'] - 2.0)


def test_initial_function_is_the_constant_error():
    link = C.named_link('circle')
    k, d, _ = G.optimal_pd(T8)
    run = C.simulate_link(link, C.follower_config(link, k, d, T8), C.constant_delay(T8, 0.1), 1.0)
    assert run.e_rho[0] == pytest.approx(0.2, abs=1e-12) and run.status[0] == 'ok'
    assert run.counts['stopped_steps'] == 0


def test_circle_decays_far_slower_than_3_20_and_the_straight_path_close_to_it():
    # the issue's measurements: Thm 3.5 gains, constant 0.8 s, Ts 0.1
    k, d, _ = G.optimal_pd(T8)
    circle = C.measure(C.named_link('circle'), k, d, T8)
    straight = C.measure(C.named_link('straight'), k, d, T8)
    assert circle['decay_linear'] == pytest.approx(-2.0 / T8, abs=1e-9)
    assert circle['settles'] and straight['settles']
    assert circle['ratio'] < 0.15                 # about -0.19 1/s against -2.5
    assert 0.6 < straight['ratio'] < 1.2          # about -1.86 1/s
    # the P optimum (Thm 3.4) decays faster than the PD optimum on the circle
    p = C.measure(C.named_link('circle'), G.optimal_p(T8)[0], 0.0, T8)
    assert p['decay_closed_loop'] < circle['decay_closed_loop']


def test_the_issue_pd_pair_does_not_settle_on_the_circle():
    rep = C.measure(C.named_link('circle'), 1.2, -0.135, T8)
    assert rep['decay_linear'] < -0.6                      # (3.20) says it decays
    assert rep['settles'] is False and rep['decay_closed_loop'] is None
    assert rep['oscillation_amplitude'] > 0.2 and rep['saturated_steps'] > 0


def test_optimum_is_inside_the_region_and_at_least_as_fast_as_thm_3_5():
    res = C.optimize(C.named_link('circle'), T8, grid=3, rounds=1)
    opt, thm = res['optimum'], res['thm_3_5']
    assert opt['in_region'] and opt['margin'] >= res['margin'] - 1e-12
    for tau in (0.2, 0.5, T8):                                 # every delay up to T
        assert G.in_region(opt['k'], opt['d'], tau)
    assert opt['settles'] and opt['decay_closed_loop'] <= thm['decay_closed_loop']
    assert res['evaluations'] <= 3 * 3 + 2 + 9


@pytest.mark.parametrize('kw,ok', [({'delay_min': 0.4}, True), ({'loss': 0.1}, True),
                                   ({}, False)])
def test_delay_profile(kw, ok):
    dly = C.delay_profile(T8, 0.1, **kw)
    assert dly.delay_max == T8 and (dly.delay_min < T8 or dly.loss > 0) is ok
