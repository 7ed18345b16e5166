"""
Offline convoy runs: the two findings, the corrected variants, 5.5.2's four phases, 5.6, the CLI.

Every run is deterministic (seeded initial angles, no noise).
"""
import json
import math

from merlin_convoy import offline as off
from merlin_convoy.decentralized import AgentParams
import numpy as np
import pytest
from scipy.optimize import minimize

DEG = math.pi / 180


def run(N, duration=20.0, seed=0, **variants):
    return off.simulate(off.ConvoyConfig(N=N, duration=duration, seed=seed,
                                         params=AgentParams(**variants)))


def test_finding_1_sum_of_cosines_is_not_minimised_by_equal_gaps_for_N_4():
    """(5.33) as a function of the gaps x on the simplex sum(x) = 2 pi, x >= 0."""
    for N, balanced_is_min in ((3, True), (4, False), (5, False)):
        best = min(minimize(lambda x: np.cos(x).sum(), x0, method='SLSQP',
                            bounds=[(0, 2 * math.pi)] * N,
                            constraints={'type': 'eq', 'fun': lambda x: x.sum() - 2 * math.pi}).fun
                   for x0 in np.random.default_rng(N).dirichlet(np.ones(N), 20) * 2 * math.pi)
        balanced = N * math.cos(2 * math.pi / N)
        assert best == pytest.approx(-1.5 + (N - 3), abs=1e-6)  # three 120 deg gaps, the rest 0
        assert bool(abs(best - balanced) < 1e-6) is balanced_is_min


@pytest.fixture(scope='module')
def faithful():
    """(5.33b) cos balance cost without consensus, from seeded random starts."""
    return {N: run(N, duration=12.0, balance_cost='cos', consensus='none') for N in (3, 4)}


def test_finding_1_faithful_cos_cost_balances_3_agents(faithful):
    s = faithful[3]
    assert s.spacing_error[0] > 30 * DEG
    assert s.spacing_error[-1] < 5 * DEG


def test_finding_1_faithful_cos_cost_does_not_balance_4_agents(faithful):
    s = faithful[4]
    assert s.spacing_error[-1] > 90 * DEG                       # stays bunched
    assert abs(s.spacing_error[-1] - s.spacing_error[-300]) < 1 * DEG   # and has stopped moving


def test_finding_2_metropolis_consensus_freezes_the_faithful_scheme():
    s = run(3, duration=10.0, balance_cost='cos', consensus='metropolis')
    free = run(3, duration=10.0, balance_cost='cos', consensus='none')
    assert s.spacing_error[0] > 30 * DEG
    assert abs(s.spacing_error[-1] - s.spacing_error[0]) < 2 * DEG        # frozen
    assert free.spacing_error[-1] < 5 * DEG                                # balances without it
    for g in (s.v[-1], s.beta[-1]):                                        # near-equal set-points
        assert np.ptp(g) < 0.05 * np.mean(g)


def test_finding_2_metropolis_consensus_slows_the_gap_cost():
    s = run(4, duration=10.0, seed=1, balance_cost='gap', consensus='metropolis')
    free = run(4, duration=10.0, seed=1, balance_cost='gap', consensus='none')
    assert free.spacing_error[-1] < 5 * DEG
    assert s.spacing_error[-1] > 10 * free.spacing_error[-1]


@pytest.mark.parametrize('N, consensus, t_end', [(4, 'none', 15.0), (4, 'scaled', 25.0),
                                                 (8, 'none', 15.0)])
def test_corrected_gap_cost_balances(N, consensus, t_end):
    s = run(N, duration=t_end, seed=1, balance_cost='gap', consensus=consensus)
    assert s.spacing_error[0] > 30 * DEG
    assert s.spacing_error[-1] < 2 * DEG
    assert np.abs(s.radial_error[-1]).max() < 0.05
    assert s.min_distance.min() > 0.5


@pytest.fixture(scope='module')
def phases():
    out, sim = off.run_case('decentralized')
    return out, sim


def test_552_each_settled_window_meets_radial_and_spacing_targets(phases):
    out, s = phases
    assert len(out['windows']) == 7
    for t0, t1 in out['windows']:
        m = (s.t >= t0) & (s.t <= t1)
        e = s.radial_error[m]
        assert math.sqrt(np.mean(e * e)) < 0.2, (t0, t1)
        assert s.spacing_error[m].max() < 10 * DEG, (t0, t1)


def test_552_no_collision_steering_bounded_target_inside(phases):
    _, s = phases
    assert s.min_distance.min() >= 0.5
    assert np.abs(s.beta).max() <= 0.3 + 1e-12
    assert np.all(s.gaps < math.pi)        # every gap < pi: the target is inside the ring
    assert np.all(s.radial_error + s.r[:, None] > 0.5)


def test_552_radius_change_without_back_and_forth(phases):
    """Phase 4 (target paused, r 3.5 -> 2.5 m): nobody reverses, distances only shrink."""
    _, s = phases
    m = (s.t >= 50.0) & (s.t <= 60.0)
    d = s.radial_error[m] + s.r[m, None]
    wrong_way = np.clip(np.diff(d, axis=0), 0, None).sum(axis=0)     # outward travel [m]
    assert np.all(s.v >= 0.0)
    assert np.all(wrong_way < 0.05)
    assert np.all(d[-1] - 2.5 < 0.1) and np.all(d[0] > 3.3)


def test_experiment_5_6_with_5_hz_messages():
    out, s = off.run_case('experiment')
    assert out['radial_rms'] < 0.2 and out['spacing_max'] < 10 * DEG
    assert out['min_distance'] > 0.5
    assert np.abs(s.positions).max() < 3.0                  # stays on the 6 m x 6 m field


def test_centralized_law_offline_keeps_a_balanced_circle():
    cfg = off.ConvoyConfig(N=4, duration=5.0, strategy='centralized',
                           angles=(0.0, 1.5, 3.1, 4.7), gamma=(0.6, 0.1, 2.0, 0.2))
    s = off.simulate(cfg)
    assert np.abs(s.radial_error).max() < 0.02
    assert s.spacing_error[-1] < 0.5 * s.spacing_error[0]      # the K term re-spreads (5.17)
    assert np.all(np.isnan(s.J))


def test_silent_agent_is_dropped_by_its_neighbours():
    cfg = off.ConvoyConfig(N=5, duration=8.0, seed=2, jitter=0.3, silent=((0, 3.0),))
    s = off.simulate(cfg)
    k = int(round(3.0 / cfg.dt))
    assert np.all(s.v[k + 1:, 0] == 0.0)
    assert s.min_distance.min() > 0.5


@pytest.mark.parametrize('kw', [
    {'N': 5, 'duration': 1.5, 'jitter': 0.5, 'schedule': off.phases_552(),
     'params': AgentParams(t_f=1.53, consensus='scaled')},
    {'N': 7, 'duration': 1.5, 'comm_every': 3, 'stale_after': 0.02, 'silent': ((2, 0.5),),
     'params': AgentParams(balance_cost='cos', target_prediction='hold')},
    {'N': 64, 'duration': 0.3, 'jitter': 0.5, 'schedule': off.Schedule(r0=10.0)}])
def test_batched_run_equals_one_call_per_agent_bit_for_bit(kw):
    """``simulate(batch=False)``: one ``agent_step`` per agent and step, as one node per robot."""
    cfg = off.ConvoyConfig(seed=1, **kw)
    a, b = off.simulate(cfg), off.simulate(cfg, batch=False)
    for f in ('x', 'y', 'theta', 'v', 'beta', 'J', 'min_distance'):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_min_distances_is_the_smallest_pairwise_distance():
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(2, 300, 9))
    ref = [min(math.hypot(x[k, i] - x[k, j], y[k, i] - y[k, j])
               for i in range(9) for j in range(i)) for k in range(300)]
    assert off.min_distances(x, y, chunk=64) == pytest.approx(ref, rel=1e-15)


def test_summary_fields_and_windows():
    s = run(3, duration=12.0)
    out = off.summarize(s, [[5.0, 12.0]])
    assert set(out) == {'radial_rms', 'radial_max', 'spacing_max', 'min_distance', 'effort',
                        'agents', 'windows'}
    e = s.radial_error[s.t >= 5.0 - 1e-9]
    assert out['radial_rms'] == pytest.approx(math.sqrt(np.mean(e * e)))
    assert out['effort'] == pytest.approx(sum(a['effort'] for a in out['agents'].values()))
    assert off.default_windows([0.0, 10.0, 12.0], 20.0) == [[5.0, 10.0], [17.0, 20.0]]


def test_cli_json(capsys):
    assert off.main(['static', '--json', '--agents', '3', '--duration', '1']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['N'] == 3 and len(out['agents']) == 3
    assert out['radial_rms'] is None                 # no settled window in 1 s: null, not NaN
    assert out['min_distance'] > 0


@pytest.mark.parametrize('argv, msg', [(['static', '--agents', '2'], '--agents must be >= 3'),
                                       (['static', '--duration', '0'], '--duration must be > 0'),
                                       (['static', '--alpha', '0.9'], 'alpha must be in')])
def test_cli_bad_input_is_one_line(argv, msg, capsys):
    assert off.main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count('\n') == 1


@pytest.mark.parametrize('kw, msg', [({'N': 2}, 'N must be an integer >= 3'),
                                     ({'comm_every': 0}, 'comm_every must be'),
                                     ({'strategy': 'x'}, 'strategy must be one of'),
                                     ({'angles': (0.0, 1.0)}, 'angles must hold N = 4')])
def test_config_is_checked(kw, msg):
    with pytest.raises(ValueError, match=msg):
        off.ConvoyConfig(**kw)
