"""Closed-form stability regions (3.15), (3.23) and optimal gains (Thm 3.4, 3.5)."""
import math

from merlin_formation.gains import (check_gain, in_region, margin, optimal_p, optimal_pd,
                                    p_rightmost_root, pd_bound)

import pytest

EPS = 1e-6


@pytest.mark.parametrize('T', [0.2, 0.6, 0.8, 2.0])
def test_p_region_3_15_boundary_pair(T):
    k_c = math.pi / 2 / T
    assert in_region(k_c * (1 - EPS), 0.0, T)
    assert not in_region(k_c * (1 + EPS), 0.0, T)
    assert p_rightmost_root(k_c * (1 - EPS), T).real < 0
    assert p_rightmost_root(k_c * (1 + EPS), T).real > 0


@pytest.mark.parametrize('d', [-0.9, -0.5, -math.exp(-2), 0.3, 0.9])
@pytest.mark.parametrize('T', [0.5, 0.8])
def test_pd_region_3_23_boundary_pair(d, T):
    r = math.acos(d)
    k_c = r * math.sin(r) / T
    assert pd_bound(d) == pytest.approx(r * math.sin(r))
    assert in_region(k_c * (1 - EPS), d, T)
    assert not in_region(k_c * (1 + EPS), d, T)
    assert margin(k_c * (1 - EPS), d, T) > 0 > margin(k_c * (1 + EPS), d, T)


@pytest.mark.parametrize('d', [-1.0, 1.0, -1.0001, 1.5])
def test_pd_region_needs_abs_d_below_one(d):
    assert not in_region(0.1, d, 0.8)
    with pytest.raises(ValueError, match='-1 < d < 1'):
        pd_bound(d)


@pytest.mark.parametrize('k', [0.0, -0.1])
def test_k_must_be_positive(k):
    assert not in_region(k, 0.0, 0.8)
    assert not check_gain('rho', k, 0.0, 0.8).stable


def test_optimal_gains_thm_3_4_and_3_5():
    k, lam = optimal_p(0.8)
    assert k == pytest.approx(math.exp(-1) / 0.8) and lam == pytest.approx(-1 / 0.8)
    assert p_rightmost_root(k, 0.8).real == pytest.approx(-1 / 0.8, abs=1e-6)
    k, d, lam = optimal_pd(0.8)
    assert k == pytest.approx(0.6766764161830634) and d == pytest.approx(-0.1353352832366127)
    assert lam == pytest.approx(-2.5)
    with pytest.raises(ValueError, match='T must be > 0'):
        optimal_pd(0.0)


def test_check_gain_names_the_bound_and_flags_oscillation():
    bad = check_gain('rho', 2.0, 0.0, 0.8)
    assert not bad.stable
    assert 'k_rho = 2.0' in bad.message and '1.5708' in bad.message and 'Eq. 3.15' in bad.message
    ring = check_gain('rho', 1.5, 0.0, 0.6)           # kT = 0.9 > 1/e: complex root
    assert ring.stable and ring.oscillatory
    calm = check_gain('rho', 0.3, 0.0, 0.6)           # kT = 0.18 < 1/e: real root
    assert calm.stable and not calm.oscillatory
    bad_d = check_gain('alpha', 0.5, -1.0, 0.8)
    assert not bad_d.stable and 'd_alpha = -1.0' in bad_d.message


def test_bad_numbers_are_refused_by_name():
    with pytest.raises(ValueError, match='T must be finite'):
        check_gain('rho', 1.0, 0.0, math.nan)
    with pytest.raises(ValueError, match='delay T must be >= 0'):
        check_gain('rho', 1.0, 0.0, -0.1)
