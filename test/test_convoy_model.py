"""Convoy model (5.15): schedules f_c, f_r, closed-form arcs (5.19), geometry helpers."""
import math

from merlin_convoy import model as M
import numpy as np
import pytest
from scipy.integrate import solve_ivp


def test_schedule_is_piecewise_linear_with_radius_floor():
    sch = M.Schedule(c0=(1.0, 2.0), r0=3.0, r_min=1.0, phases=(
        M.Phase(0.0, (0.5, 0.0), -0.5), M.Phase(2.0, (0.0, -1.0), 0.0),
        M.Phase(4.0, (0, 0), -1.0)))
    assert np.allclose(sch.c(1.0), [1.5, 2.0])
    assert np.allclose(sch.c(3.0), [2.0, 1.0])
    assert sch.r(2.0) == pytest.approx(2.0)
    assert sch.r(4.5) == pytest.approx(1.5)
    assert sch.r(10.0) == 1.0 and sch.f_r(10.0) == 0.0        # floored: rate stops
    assert sch.f_r(4.5) == -1.0
    assert np.allclose(sch.f_c(3.0), [0.0, -1.0])


@pytest.mark.parametrize('kw, msg', [
    ({'r0': 0.4, 'r_min': 0.5}, 'r0 must be >= r_min'),
    ({'r_min': 0.0}, 'r_min must be > 0'),
    ({'phases': (M.Phase(1.0),)}, r'phases\[0\].t0 must be 0'),
    ({'phases': (M.Phase(0.0), M.Phase(0.0))}, r'phases\[1\].t0 = 0.0 must be >'),
    ({'r0': float('nan')}, 'r0 must be finite')])
def test_schedule_refuses_bad_input(kw, msg):
    with pytest.raises(ValueError, match=msg):
        M.Schedule(**kw)


@pytest.mark.parametrize('v, beta', [(0.4, 0.0), (0.4, 0.1), (-0.3, -0.2), (1.0, 1e-9)])
def test_arc_matches_numerical_integration_of_5_15(v, beta):
    ell = 0.25
    sch = M.Schedule()
    q0 = np.array([1.0, -0.5, 0.7, 0.0, 0.0, 2.5])

    def f(t, q):
        return M.convoy_rate(q, np.array([v]), np.array([beta]), t, sch, ell)
    sol = solve_ivp(f, (0, 2.0), q0, rtol=1e-11, atol=1e-12)
    x, y, th = M.arc(q0[0], q0[1], q0[2], v, beta, 2.0, ell)
    assert np.allclose([x, y, th], sol.y[:3, -1], atol=1e-8)


def test_phi_functions_match_quadrature():
    from scipy.integrate import quad
    for a in (0.0, 1e-5, 1e-4, 5e-3, 0.02, 1.0, -2.0):
        e1 = complex(quad(lambda s: math.cos(a * s), 0, 1)[0],
                     quad(lambda s: math.sin(a * s), 0, 1)[0])
        e2 = complex(quad(lambda s: s * math.cos(a * s), 0, 1)[0],
                     quad(lambda s: s * math.sin(a * s), 0, 1)[0])
        assert abs(M.phi1(np.array([a]))[0] - e1) < 1e-12
        assert abs(M.phi2(np.array([a]))[0] - e2) < 1e-12


def test_geometry_helpers():
    x, y, th = M.on_circle(2 * math.pi * np.arange(4) / 4, 2.0, (1.0, 1.0))
    assert np.allclose(M.ring_gaps(x, y, (1.0, 1.0)), math.pi / 2)
    assert M.min_distance(x, y) == pytest.approx(2.0 * math.sqrt(2.0))
    assert np.allclose(th, 2 * math.pi * np.arange(4) / 4 + math.pi / 2)
