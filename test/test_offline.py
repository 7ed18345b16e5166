"""The offline simulator reproduces the qualitative results of Figs. 3.12-3.15."""
import dataclasses
import math

from merlin_formation import scenario as S
from merlin_formation.delay import DelayConfig
from merlin_formation.gains import check_gain
from merlin_formation.offline import simulate

import numpy as np
import pytest


def _with_constant_delay(scn, T):
    """Return the same scenario with a constant delay T on every link (gains unchanged)."""
    for lk in scn.links:
        lk.delay = DelayConfig(T, T, 10.0, scn.ts) if T > 0 else None
    for f, cfg in scn.followers.items():
        scn.followers[f] = dataclasses.replace(cfg, delay_max=T)
    return scn


def _errors(res, scn, f, settle):
    m = res.t >= settle
    cfg = scn.followers[f]
    e_rho = res.rho[f][m] - cfg.rho_d
    e_alpha = (res.alpha[f][m] - cfg.alpha_d + math.pi) % (2 * math.pi) - math.pi
    return e_rho, e_alpha


def test_no_delay_fig_3_12_reaches_the_formation_exactly():
    scn = S.load('no_delay')
    res = simulate(scn)
    for f in scn.followers:
        e_rho, e_alpha = _errors(res, scn, f, scn.settle_time)
        assert np.abs(e_rho).max() < 1e-4 and np.abs(e_alpha).max() < 1e-4


def test_uncompensated_steady_state_error_grows_with_the_delay_fig_3_13():
    means = []
    for T in (0.0, 0.2, 0.4, 0.6):
        scn = _with_constant_delay(S.load('uncompensated'), T)
        res = simulate(scn, duration=40.0)
        e_rho, _ = _errors(res, scn, 'merlin2', 25.0)
        assert e_rho.std() < 0.01                  # a steady state, not an oscillation
        means.append(e_rho.mean())
    assert abs(means[0]) < 1e-3                    # no delay: no error
    assert means[1] > 0.05 and means[2] > means[1] + 0.05 and means[3] > means[2] + 0.05


def test_compensation_removes_that_error():
    scn = _with_constant_delay(S.load('uncompensated'), 0.4)
    for f in scn.followers:
        scn.followers[f] = dataclasses.replace(scn.followers[f], mode='p')
    res = simulate(scn, duration=40.0)
    e_rho, _ = _errors(res, scn, 'merlin2', 25.0)
    assert abs(e_rho.mean()) < 0.01


def test_p_type_k_1_5_T_0_6_oscillates_fig_3_14():
    scn = S.load('p_type')
    cfg = scn.followers['merlin2']
    assert (cfg.gains.k_rho, cfg.delay_max, cfg.mode) == (1.5, 0.6, 'p')
    assert check_gain('rho', 1.5, 0.0, 0.6).oscillatory       # complex rightmost root
    res = simulate(scn)
    e_rho, _ = _errors(res, scn, 'merlin2', scn.settle_time)
    crossings = np.count_nonzero(np.diff(np.sign(e_rho)) != 0)
    assert e_rho.std() > 0.1 and crossings >= 10


def test_pd_thm_3_5_holds_1_cm_and_half_a_degree_under_0_4_to_0_8_s_fig_3_15():
    scn = S.load('v_formation')
    assert all(lk.delay.delay_min == 0.4 and lk.delay.delay_max == 0.8 for lk in scn.links)
    res = simulate(scn)
    seen = np.concatenate([res.delay[f][res.t >= 5.0] for f in scn.followers])
    assert seen.min() >= 0.5 - 1e-9 and seen.max() <= 0.8 + 1e-9 and len(set(seen.round(6))) == 4
    for f in scn.followers:
        e_rho, e_alpha = _errors(res, scn, f, scn.settle_time)
        assert np.abs(e_rho).max() < 0.01, f
        assert np.degrees(np.abs(e_alpha)).max() < 0.5, f
        assert res.counts[f]['leader_dropped_old'] > 0      # rule 2 did happen, and was counted


def test_simulation_is_deterministic_and_seeded():
    scn = S.load('v_formation')
    scn.noise = (0.01, 0.005)
    a, b = simulate(scn, 10.0), simulate(scn, 10.0)
    assert np.array_equal(a.rho['merlin5'], b.rho['merlin5'])
    scn.noise_seed = 1
    c = simulate(scn, 10.0)
    assert not np.array_equal(a.rho['merlin5'], c.rho['merlin5'])


def test_merlin_experiment_table_3_1_form():
    scn = S.load('merlin_experiment')
    s = simulate(scn).summary(scn)
    for f, row in s['followers'].items():
        assert row['rho_mean'] == pytest.approx(1.5, abs=0.01)
        assert row['alpha_mean'] == pytest.approx(scn.followers[f].alpha_d, abs=math.radians(0.5))
        assert row['samples'] > 500
