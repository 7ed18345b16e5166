"""Centralized PMPC (Alg. 2): law (5.16)-(5.18), costate gradient (Thm 5.2), Armijo (5.36)."""
import math

from merlin_convoy import centralized as C
from merlin_convoy.model import on_circle, Phase, Schedule
import numpy as np
import pytest


def _start(N, r, seed=1, noise=0.2):
    rng = np.random.default_rng(seed)
    x, y, th = on_circle(np.sort(rng.uniform(0, 2 * math.pi, N)), r)
    return (x + rng.normal(0, noise, N), y + rng.normal(0, noise, N),
            th + rng.normal(0, noise / 2, N))


def test_law_on_a_balanced_circle_is_the_feed_forward_arc():
    N, r, ell = 5, 2.5, 0.25
    x, y, th = on_circle(2 * math.pi * np.arange(N) / N, r)
    lp = C.law(x, y, th, (0.6, 0.1, 2.0, 0.4), (0.0, 0.0), r, (0.0, 0.0), 0.0, ell)
    assert np.allclose(lp.omega, 0.4)                          # (5.17): D cos(D^T theta) = 0
    assert np.allclose(lp.v, 0.4 * r)                          # (5.16a)
    assert np.allclose(lp.e_dot, 0.0, atol=1e-12)              # (5.18): tangential motion
    assert np.allclose(lp.beta, math.atan(ell / r))            # (5.16b): curvature 1/r


@pytest.mark.parametrize('balance', C.BALANCE_COSTS)
def test_costate_gradient_matches_finite_differences(balance):
    sch = Schedule(c0=(0.1, 0.2), r0=3.0, phases=(Phase(0.0, (0.3, 0.2), -0.1),
                                                  Phase(0.7, (0.0, 0.1), 0.05)))
    P = C.CentralParams(t_f=1.5, dt=0.01, balance_cost=balance)
    q0 = _start(5, 3.0)
    g0 = np.array([0.6, 0.1, 2.0, 0.5])
    _, grad = C.gradient(q0, g0, sch, P)
    for i in range(4):
        h = 1e-6 * max(1.0, abs(g0[i]))
        e = np.zeros(4)
        e[i] = h
        fd = (C.rollout(q0, g0 + e, sch, P).J - C.rollout(q0, g0 - e, sch, P).J) / (2 * h)
        assert abs(grad[i] - fd) <= 1e-5 * abs(fd)


def test_armijo_descent_decreases_J_monotonically():
    sch = Schedule(r0=3.0, phases=(Phase(0.0, (0.5, 0.5), 0.0),))
    P = C.CentralParams(t_f=1.0, dt=0.002)
    res = C.plan(_start(4, 3.0, seed=2), (0.6, 0.2, 3.0, 1.0), sch, P, max_iter=6)
    assert len(res.J) >= 3
    assert np.all(np.diff(res.J) < 0)
    assert all(s > 0 for s in res.steps)


def test_static_target_drives_u0_to_zero_as_in_5_5_1():
    N = 5
    q0 = on_circle(2 * math.pi * np.arange(N) / N, 2.5)
    res = C.plan(q0, C.GAMMA0_STATIC, Schedule(r0=2.5), C.CentralParams(t_f=1.0), max_iter=30)
    assert res.converged
    assert abs(res.gamma[3]) < 0.01 * C.GAMMA0_STATIC[3]      # u0: 2 -> about 0
    assert abs(res.history[1][3]) < 0.1 * C.GAMMA0_STATIC[3]  # mostly done after 1 iteration


def test_stiff_closed_loop_is_refused_with_advice():
    sch = Schedule(r0=3.0, phases=(Phase(0.0, (2.0, 2.0), 0.0),))
    q0 = on_circle(2 * math.pi * np.arange(4) / 4, 3.0)
    with pytest.raises(ValueError, match='use a smaller dt'):
        C.gradient(q0, C.GAMMA0_MOVING, sch, C.CentralParams(t_f=2.0, dt=0.01))


@pytest.mark.parametrize('gamma, ok', [((0.6, 0.1, 2.0, 2.0), True), ((0.6, 0.1, 2.0), False),
                                       ((0.6, 0.1, float('inf'), 2.0), False)])
def test_gamma_is_checked(gamma, ok):
    if ok:
        assert C.check_gamma(gamma).shape == (4,)
    else:
        with pytest.raises(ValueError, match=r'gamma must be 4 finite values \[k_d, k_p, K, u0\]'):
            C.check_gamma(gamma)


@pytest.mark.parametrize('kw, msg', [
    ({'t_f': 0.0}, 't_f must be > 0'),
    ({'dt': 0.1, 't_f': 0.05}, 't_f must be >= dt'),
    ({'balance_cost': 'x'}, 'balance_cost must be one of cos|gap'),
    ({'weights': (1, 1, 1, 1)}, 'weights must be 5')])
def test_central_params_are_checked(kw, msg):
    with pytest.raises(ValueError, match=msg):
        C.CentralParams(**kw)


def test_ring_needs_three_agents():
    with pytest.raises(ValueError, match='N >= 3'):
        C.rollout(([1.0, -1.0], [0.0, 0.0], [1.5, -1.5]), C.GAMMA0_STATIC, Schedule(),
                  C.CentralParams(t_f=0.1))
