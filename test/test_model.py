"""Kinematics (2.20), limits (3.5) and formation outputs (3.1)-(3.2) against known answers."""
import math

from merlin_formation.model import (formation_outputs, formation_rates, Limits, saturate, State,
                                    steering_from_yaw_rate, step, wrap, yaw_rate)

import numpy as np
import pytest
from scipy.integrate import solve_ivp

L = 0.5


def _ode(_, q, v, beta):
    return [math.cos(q[2]) * v, math.sin(q[2]) * v, math.tan(beta) * v / L]  # (2.20)


@pytest.mark.parametrize('v,beta', [(1.0, 0.0), (1.0, 0.05), (-0.7, 0.3), (2.0, -0.45),
                                    (0.5, 1e-10)])
def test_step_is_the_exact_solution_of_2_20(v, beta):
    s0 = State(0.0, 1.0, -2.0, 0.7)
    ref = solve_ivp(_ode, (0, 3.0), [s0.x, s0.y, s0.theta], args=(v, beta), rtol=1e-12,
                    atol=1e-12).y[:, -1]
    s = step(s0, v, beta, 3.0, L)
    assert s.t == 3.0
    assert (s.x, s.y) == pytest.approx((ref[0], ref[1]), abs=1e-9)
    assert wrap(s.theta - ref[2]) == pytest.approx(0.0, abs=1e-9)
    assert s.v == v and s.omega == pytest.approx(yaw_rate(v, beta, L))


def test_rates_3_2_agree_with_finite_differences_of_3_1():
    rng = np.random.default_rng(3)
    for _ in range(50):
        lead = State(0.0, *rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi))
        fol = State(0.0, *rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi))
        vL, bL, vF, bF = rng.uniform(-2, 2), rng.uniform(-0.5, 0.5), rng.uniform(-2, 2), \
            rng.uniform(-0.5, 0.5)
        z0 = np.array(formation_outputs(lead, fol))
        if z0[0] < 0.5:
            continue
        h = 1e-6
        z1 = np.array(formation_outputs(step(lead, vL, bL, h, L), step(fol, vF, bF, h, L)))
        fd = np.array([z1[0] - z0[0], wrap(z1[1] - z0[1]), wrap(z1[2] - z0[2])]) / h
        an = formation_rates(*z0, vF, yaw_rate(vF, bF, L), vL, yaw_rate(vL, bL, L))
        assert fd == pytest.approx(an, rel=1e-4, abs=1e-4)


def test_outputs_3_1_for_a_follower_behind_and_right():
    # leader at the origin heading +x; follower 1 m behind, 1 m to the right, same heading
    rho, alpha, phi = formation_outputs(State(0, 0.0, 0.0, 0.0), State(0, -1.0, -1.0, 0.0))
    assert rho == pytest.approx(math.sqrt(2))
    assert alpha == pytest.approx(math.pi / 4)
    assert phi == pytest.approx(wrap(math.pi / 4 + math.pi))


@pytest.mark.parametrize('v,beta,expect', [
    (1.999, 0.499, (1.999, 0.499)),      # just inside
    (2.001, 0.501, (2.0, 0.5)),          # just outside
    (-2.001, -0.501, (-2.0, -0.5)),
    (math.nan, 0.1, (0.0, 0.0)),         # never a NaN to a robot
    (1.0, math.inf, (0.0, 0.0)),
])
def test_saturation_3_5(v, beta, expect):
    assert saturate(v, beta, Limits(0.5, 2.0, 0.5)) == expect


@pytest.mark.parametrize('kw,needle', [({'wheelbase': 0.0}, 'wheelbase'),
                                       ({'v_max': -1.0}, 'v_max'),
                                       ({'beta_max': 1.6}, 'beta_max'),
                                       ({'v_max': math.nan}, 'v_max')])
def test_limits_refuse_bad_values_naming_them(kw, needle):
    with pytest.raises(ValueError, match=needle):
        Limits(**kw)


def test_steering_inverse_keeps_last_beta_at_standstill():
    assert steering_from_yaw_rate(1.0, yaw_rate(1.0, 0.3, L), L) == pytest.approx(0.3)
    assert steering_from_yaw_rate(0.0, 0.0, L, beta_last=0.2) == 0.2
