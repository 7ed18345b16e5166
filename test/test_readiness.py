"""
Readiness analysis (issue 9, dissertation Ch. 4): library and ``merlin readiness``.

Expected values come from closed forms (Example 4.1, (4.12)-(4.13), det M =
l + eps cos phi, Prop. 4.1 for phi = 0 and its failure band for phi != 0),
from finite differences, and from inequalities the issue asks for (ordering of
J, sign and size of the optimal deviation).  CPU is kept small: short
horizons and few quadrature directions wherever the property allows; the
defaults run once (module fixture) for the ordering and the optimum.
"""
import json
import math
from pathlib import Path
import subprocess
import sys

from merlin_convoy import graph as G
from merlin_convoy import readiness as R
from merlin_convoy import readiness_cli as cli

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: a cheap problem with a general wheelbase, eps and phi
SMALL = {'n_followers': 5, 'radius': 1.3, 'wheelbase': 0.7, 'eps': 0.2, 'phi': 0.3,
         'perturbation': 0.1, 'horizon': 2.0, 'n_directions': 4, 'dt': 0.1}
#: CLI options of a cheap, valid run (the bad-input tests change one of them)
CHEAP = ['--horizon', '0.5', '--directions', '2', '--max-iter', '2', '--quiet']


def run(capsys, *args):
    """``merlin readiness ARGS`` in-process: ``(exit code, stdout, stderr)``."""
    rc = cli.main(['readiness', *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def one_json(out):
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


def near_ring_state(prob, rng, spread=0.05):
    """Random follower states near x* and a leader jumped by the perturbation."""
    s = np.zeros((prob.n_followers, 3))
    s[:, :2] = prob.x_star[:-1] + spread * rng.standard_normal((prob.n_followers, 2))
    s[:, 2] = rng.uniform(0, 2 * math.pi, prob.n_followers)
    leader = prob.x_star[-1] + R.leader_perturbation(rng.uniform(0, 2 * math.pi),
                                                     prob.perturbation)
    return s, leader


# --------------------------------------------------------------------------
# graph (Fig. 4.1, (2.13)) and edge lists
# --------------------------------------------------------------------------

@pytest.mark.parametrize('n', [3, 6])
def test_ring_with_spokes_incidence(n):
    edges = G.ring_with_spokes(n)
    D = G.incidence_matrix(edges, n + 1)
    assert D.shape == (n + 1, 2 * n)
    assert np.all(D.sum(axis=0) == 0) and np.all(np.abs(D).sum(axis=0) == 2)  # (2.13)
    for k, (i, j) in enumerate(edges):
        assert D[i, k] == -1 and D[j, k] == 1
    L = D @ D.T                                     # graph Laplacian
    assert np.allclose(np.diag(L), [3] * n + [n])   # 2 ring neighbours + leader; N_f spokes
    pos = G.ring_positions(n, 2.0)
    d = G.rest_lengths(edges, pos)
    assert np.allclose(d[:n], 2 * 2.0 * math.sin(math.pi / n)) and np.allclose(d[n:], 2.0)


def test_ring_needs_three_followers():
    with pytest.raises(ValueError, match='n_followers >= 3'):
        G.ring_with_spokes(2)


def test_edge_list_parsing():
    text = '# ring of three\n0 1\n1 2 2.5  # heavier\n2 0\n0 L\n1, 3\n'
    edges, c = G.parse_edge_list(text, 3)
    assert edges.tolist() == [[0, 1], [1, 2], [2, 0], [0, 3], [1, 3]]
    assert c.tolist() == [1.0, 2.5, 1.0, 1.0, 1.0]


@pytest.mark.parametrize('text, ok', [
    ('0 1\n1 2\n2 3\n', True),          # leader index N_f = 3: inside
    ('0 1\n1 2\n2 4\n', False),         # index N_f + 1: outside
    ('0 3\n1 3\n2 3 1e-9\n', True),     # weight just above 0
    ('0 3\n1 3\n2 3 0\n', False),       # weight 0
    ('0 3\n1 3\n2 3\n', True),
    ('0 3\n1 3\n2 2\n', False),         # self-loop
    ('0 3\n1 3\n2 3\n3 2\n', False),    # repeated (reversed)
    ('0 3\n1 3\n0 1\n', False),         # follower 2 has no path to the leader
    ('0 3\n1 3 x\n2 3\n', False),       # not a number
    ('0 1 2 3\n', False),               # four fields
])
def test_edge_list_refusals(text, ok):
    if ok:
        G.parse_edge_list(text, 3)
    else:
        with pytest.raises(ValueError):
            G.parse_edge_list(text, 3)


# --------------------------------------------------------------------------
# energy (4.9)-(4.13): gradient, Hessian, W1, W2, rigidity matrix
# --------------------------------------------------------------------------

def test_energy_gradient_hessian_against_finite_differences():
    rng = np.random.default_rng(3)
    n = 5
    edges = G.ring_with_spokes(n)
    c = rng.uniform(0.5, 2.0, len(edges))
    d = G.rest_lengths(edges, G.ring_positions(n, 1.0))
    x = G.ring_positions(n, 1.0) + 0.1 * rng.standard_normal((n + 1, 2))
    g = R.energy_gradient(x, edges, c, d)
    H = R.energy_hessian(x, edges, c, d)
    h = 1e-6
    fd_g = np.zeros_like(x)
    fd_H = np.zeros_like(H)
    for a in range(n + 1):
        for b in range(2):
            e = np.zeros_like(x)
            e[a, b] = h
            fd_g[a, b] = (R.energy(x + e, edges, c, d) - R.energy(x - e, edges, c, d)) / (2 * h)
            fd_H[:, 2 * a + b] = ((R.energy_gradient(x + e, edges, c, d)
                                   - R.energy_gradient(x - e, edges, c, d)) / (2 * h)).ravel()
    assert np.allclose(g, fd_g, rtol=1e-7, atol=1e-9)
    assert np.allclose(H, fd_H, rtol=1e-6, atol=1e-7)
    assert np.allclose(H, H.T)
    v = rng.standard_normal(x.shape)
    D = G.incidence_matrix(edges, n + 1)
    assert np.allclose(R.hessian_vector(x, v, D, c, d).ravel(), H @ v.ravel())
    # energy as the sum over edges of e_k^2 / 2 with e = c (r - d)   (4.10)-(4.11)
    r = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    assert R.energy(x, edges, c, d) == pytest.approx(0.5 * np.sum((c * (r - d)) ** 2), rel=1e-14)


def test_at_target_hessian_is_rigidity_form():
    """(4.12)-(4.13): at x* the gradient vanishes, W1 = 0, W2 = diag((c/d)^2) and H = R^T W2 R."""
    n = 6
    edges = G.ring_with_spokes(n)
    x = G.ring_positions(n, 1.7)
    d = G.rest_lengths(edges, x)
    c = np.linspace(0.5, 1.5, len(edges))
    r = np.linalg.norm(R.edge_vectors(x, edges), axis=-1)
    assert R.energy(x, edges, c, d) == pytest.approx(0.0, abs=1e-28)
    assert np.allclose(R.energy_gradient(x, edges, c, d), 0.0, atol=1e-14)
    assert np.allclose(R.weight_w1(r, c, d), 0.0, atol=1e-14)
    assert np.allclose(R.weight_w2(r, c, d), (c / d) ** 2)              # (4.13)
    Rm = R.rigidity_matrix(x, edges)
    H = R.energy_hessian(x, edges, c, d)
    assert np.allclose(H, Rm.T @ np.diag((c / d) ** 2) @ Rm)           # (4.12)
    assert np.all(np.linalg.eigvalsh(H) > -1e-12)


# --------------------------------------------------------------------------
# off-centre point (4.17)-(4.19) with a general wheelbase
# --------------------------------------------------------------------------

@pytest.mark.parametrize('ell, eps, phi', [(1.0, 0.1, 0.0), (0.25, 0.05, 0.4), (2.0, 0.3, -1.2)])
def test_control_drives_the_off_centre_point_at_mu(ell, eps, phi):
    rng = np.random.default_rng(7)
    theta = rng.uniform(0, 2 * math.pi, 20)
    mu = rng.standard_normal((20, 2))
    M = R.point_jacobian(theta, ell, eps, phi)
    assert np.allclose(np.linalg.det(M), ell + eps * math.cos(phi))      # det M
    v, omega = R.control(mu, theta, ell, eps, phi)
    assert np.allclose(np.einsum('nij,nj->ni', M, np.stack([v, omega], -1)), mu)  # (4.18)-(4.19)
    # z' along the car kinematics (4.16) equals mu (finite difference of (4.17))
    x = rng.standard_normal((20, 2))
    h = 1e-6

    def z(t):
        return R.off_centre_point(x + t * v[:, None] * R.p3(theta), theta + t * omega, ell, eps,
                                  phi)

    assert np.allclose((z(h) - z(-h)) / (2 * h), mu, atol=1e-7)
    beta = R.steering_angle(v, omega, ell)
    assert np.allclose(np.tan(beta) * v / ell, omega)                    # (4.16)


# --------------------------------------------------------------------------
# closed loop (4.20), costates (4.29)-(4.32), gradient (4.28)
# --------------------------------------------------------------------------

def test_vjp_is_the_costate_system():
    """closed_loop_vjp = (dg/ds)^T (finite differences) = -(4.31)/(4.32) in the block form."""
    prob = R.Readiness(**SMALL)
    rng = np.random.default_rng(11)
    s, leader = near_ring_state(prob, rng)
    n = prob.n_followers
    Jac = np.zeros((3 * n, 3 * n))
    h = 1e-6
    for col in range(3 * n):
        e = np.zeros(3 * n)
        e[col] = h
        e = e.reshape(n, 3)
        Jac[:, col] = ((R.closed_loop(prob, s + e, leader)
                        - R.closed_loop(prob, s - e, leader)) / (2 * h)).ravel()
    xi = rng.standard_normal((n, 3))
    vjp = R.closed_loop_vjp(prob, s, leader, xi)
    assert np.allclose(vjp.ravel(), Jac.T @ xi.ravel(), rtol=1e-6, atol=1e-8)
    assert np.allclose(R.costate_rhs_matrix(prob, s, leader, xi), -vjp, rtol=1e-10, atol=1e-12)
    assert np.allclose(R.costate_rhs(prob, s, leader, xi), -vjp)


@pytest.mark.parametrize('phi, weights', [(0.0, None), (0.3, 'random')])
def test_gradient_matches_finite_differences(phi, weights):
    rng = np.random.default_rng(5)
    kw = dict(SMALL, phi=phi)
    if weights:
        kw['weights'] = rng.uniform(0.5, 1.5, 2 * SMALL['n_followers'])
    prob = R.Readiness(**kw)
    theta = rng.uniform(0, 2 * math.pi, prob.n_followers)
    _, grad = R.cost_and_gradient(prob, theta)
    h = 1e-5
    fd = np.array([(R.cost(prob, theta + h * e) - R.cost(prob, theta - h * e)) / (2 * h)
                   for e in np.eye(prob.n_followers)])
    assert np.linalg.norm(grad - fd) <= 1e-5 * np.linalg.norm(fd)


@pytest.mark.parametrize('trial', ['bb', 'double'])
def test_descent_lowers_J_monotonically(trial):
    prob = R.Readiness(**dict(SMALL, horizon=3.0))
    theta0 = np.random.default_rng(2).uniform(0, 2 * math.pi, prob.n_followers)
    res = R.armijo_descent(prob, theta0, max_iter=15, trial=trial)
    J = np.array([h[0] for h in res.history])
    steps = np.array([h[2] for h in res.history])
    gn = np.array([h[1] for h in res.history])
    assert len(J) >= 3 and J[-1] < J[0]
    assert np.all(np.diff(J) < 0)
    assert np.all(J[1:] <= J[:-1] - 1e-4 * steps[1:] * gn[:-1] ** 2)   # Armijo condition
    assert res.cost == pytest.approx(float(R.cost(prob, res.theta)), rel=1e-12)


def test_rotated_ring_has_the_same_cost():
    """
    Rotating the formation by 2 pi / N_f (relabelling the followers) keeps J.

    That holds when the quadrature grid is rotation invariant (K a multiple of N_f).
    """
    prob = R.Readiness(**dict(SMALL, n_directions=10))
    theta = R.tangential_headings(prob) + np.random.default_rng(4).uniform(-0.3, 0.3, 5)
    rotated = np.roll(theta, 1) + 2 * math.pi / prob.n_followers      # follower i takes i - 1's
    assert float(R.cost(prob, rotated)) == pytest.approx(float(R.cost(prob, theta)), rel=1e-10)


def test_local_minima_are_distinct_and_sorted():
    prob = R.Readiness(**dict(SMALL, horizon=1.5, n_directions=2))
    mins = R.local_minima(prob, 2, np.random.default_rng(0), max_iter=40)
    costs = [m.cost for m in mins]
    assert costs == sorted(costs)
    assert sum(len(m.starts) for m in mins) == 3
    assert any('tangential' in m.starts for m in mins)
    for a in range(len(mins)):
        for b in range(a + 1, len(mins)):
            assert not R._same_minimum(prob, mins[a], mins[b])


# --------------------------------------------------------------------------
# ordering, horizon reversal and the optimum (the defaults run once)
# --------------------------------------------------------------------------

def test_defaults_ordering_and_inward_optimum(capsys):
    rc, out, err = run(capsys, '--json')
    assert rc == 0 and 'Traceback' not in err
    rep = one_json(out)
    p = rep['parameters']
    assert (p['n_followers'], p['radius'], p['wheelbase'], p['eps'], p['phi'],
            p['perturbation'], p['horizon'], p['n_directions']) == (6, 1.0, 1.0, 0.1, 0.0,
                                                                    0.1, 12.0, 16)
    J = rep['cost']
    assert J['optimal'] <= J['tangential'] < J['uniform']              # the ordering
    assert rep['descent']['converged'] is True
    dev = np.array(rep['deviation_deg'])
    assert np.all(dev > 1.0) and np.all(dev < 10.0)                    # a few degrees inward
    assert np.ptp(dev) < 0.01                                          # the ring's symmetry
    # the reported headings are the tangential ones turned by the deviation
    alpha = 2 * math.pi * np.arange(6) / 6
    assert np.allclose(R.wrap(np.array(rep['headings']) - alpha - math.pi / 2),
                       np.radians(dev))
    # one progress line per iteration on stderr, with J, |grad J| and the step
    lines = [ln for ln in err.splitlines() if ln.startswith('[tangential] iter')]
    assert len(lines) == rep['descent']['iterations'] >= 1
    assert all('J = ' in ln and '|grad J| = ' in ln and 'step = ' in ln for ln in lines)
    assert float(lines[-1].split('J = ')[1].split(',')[0]) == pytest.approx(J['optimal'],
                                                                            rel=1e-8)


def test_short_horizon_reverses_tangential_and_uniform():
    """At T = 1 uniform (and radial) headings are cheaper than tangential; at T = 12 not."""
    short = R.Readiness(horizon=1.0, n_directions=8)
    J_tang = float(R.cost(short, R.tangential_headings(short)))
    J_unif = float(R.cost(short, R.uniform_headings(short)))
    J_rad = float(R.cost(short, R.radial_headings(short)))
    assert J_rad < J_unif < J_tang


# --------------------------------------------------------------------------
# Prop. 4.1: V = E along (4.20)
# --------------------------------------------------------------------------

@pytest.mark.parametrize('ell, eps', [(1.0, 0.1), (0.25, 0.4)])
def test_prop41_energy_non_increasing_for_phi_zero(ell, eps):
    prob = R.Readiness(**dict(SMALL, wheelbase=ell, eps=eps, phi=0.0, horizon=3.0,
                              n_directions=6, dt=0.02))
    rng = np.random.default_rng(9)
    for _ in range(3):
        theta0 = rng.uniform(0, 2 * math.pi, prob.n_followers)
        _, _, e = R.simulate(prob, theta0, record=True)               # (steps + 1, K)
        assert np.all(np.diff(e, axis=0) <= 1e-15 * e[:-1])
        assert e[-1].max() < e[0].max()
    for _ in range(50):
        s, leader = near_ring_state(prob, rng)
        terms = R.energy_rate_terms(prob, s, leader)
        assert np.all(terms <= 0.0)
        assert R.energy_rate(prob, s, leader) == pytest.approx(terms.sum(), rel=1e-12, abs=1e-18)


@pytest.mark.parametrize('phi', [0.5, -0.3])
def test_prop41_fails_for_phi_nonzero(phi):
    prob = R.Readiness(**dict(SMALL, phi=phi, eps=0.1, wheelbase=1.0, n_directions=1,
                              horizon=0.05, dt=0.005))
    s, leader, rate = R.prop41_counterexample(prob, theta_l=0.0)
    assert rate > 0.0
    assert np.all(R.energy_rate_terms(prob, s, leader) > 0.0)
    # along (4.20) from that state (the readiness set-up with theta_l = 0) E increases
    _, e = R.cost_history(prob, s[:, 2])
    assert np.all(np.diff(e[:3]) > 0.0)
    # the positive band: fraction atan(eps |sin phi| / (l + eps cos phi)) / pi of the headings
    g_angle = s[:, 2] - math.acos(-0.5 * 0.1 * math.sin(phi) / (1.0 + 0.1 * math.cos(phi)))
    psi = np.linspace(0, 2 * math.pi, 20000, endpoint=False)
    states = np.repeat(s[None], len(psi), axis=0)
    states[:, 0, 2] = g_angle[0] + psi
    frac = np.mean(R.energy_rate_terms(prob, states, leader)[:, 0] > 0.0)
    assert frac == pytest.approx(R.positive_rate_fraction(1.0, 0.1, phi), abs=2e-4)


def test_prop41_counterexample_vanishes_for_phi_zero():
    prob = R.Readiness(**dict(SMALL, phi=0.0))
    _, _, rate = R.prop41_counterexample(prob)
    assert rate <= 1e-18 and R.positive_rate_fraction(1.0, 0.1, 0.0) == 0.0


# --------------------------------------------------------------------------
# merlin readiness: output, --seed, --edges, --plot, bad input
# --------------------------------------------------------------------------

def test_text_output_and_progress(capsys):
    rc, out, err = run(capsys, '--horizon', '1', '--directions', '4', '--followers', '4')
    assert rc == 0 and 'Traceback' not in err
    assert 'optimal headings' in out and 'deviation [deg, + inward]' in out
    for name in ('optimal', 'tangential', 'uniform', 'random'):
        assert f'\n  {name}' in out
    assert '[tangential] iter 1: J = ' in err


def test_json_shape_seed_and_quiet(capsys):
    args = ['--json', '--quiet', '--horizon', '1', '--directions', '2', '--max-iter', '3']
    rc, out, err = run(capsys, *args, '--seed', '4')
    assert rc == 0 and err == ''
    a = one_json(out)
    assert {'headings', 'deviation_deg', 'cost', 'parameters'} <= set(a)
    assert set(a['cost']) == {'optimal', 'tangential', 'uniform', 'random', 'radial'}
    assert len(a['headings']) == len(a['deviation_deg']) == 6
    b = one_json(run(capsys, *args, '--seed', '4')[1])
    c = one_json(run(capsys, *args, '--seed', '5')[1])
    assert a['cost']['random'] == b['cost']['random'] != c['cost']['random']
    assert a['random_headings'] == b['random_headings']
    assert a['cost']['optimal'] == c['cost']['optimal']           # the seed only moves "random"


def test_restarts_report_every_minimum(capsys):
    rc, out, _ = run(capsys, '--json', '--quiet', '--horizon', '1', '--directions', '2',
                     '--followers', '3', '--restarts', '2', '--max-iter', '30')
    assert rc == 0
    rep = one_json(out)
    assert sum(len(m['starts']) for m in rep['minima']) == 3
    assert [m['cost'] for m in rep['minima']] == sorted(m['cost'] for m in rep['minima'])


def test_edges_file(capsys, tmp_path):
    f = tmp_path / 'ring.txt'
    f.write_text(''.join(f'{i} {(i + 1) % 4}\n{i} L 2\n' for i in range(4)))
    rc, out, _ = run(capsys, '--json', '--followers', '4', '--edges', f, *CHEAP)
    assert rc == 0
    rep = one_json(out)
    assert rep['parameters']['graph'] == 'edge list' and rep['parameters']['n_edges'] == 8
    rc, out, _ = run(capsys, '--json', '--followers', '4', *CHEAP)
    assert one_json(out)['parameters']['graph'].startswith('ring with spokes')


def test_plot_writes_figures(capsys, tmp_path):
    rc, out, err = run(capsys, '--plot', tmp_path / 'figs', '--plot-horizons', '0.25',
                       '--followers', '3', *CHEAP)
    assert rc == 0, err
    files = [ln.split('wrote ', 1)[1] for ln in out.splitlines() if ln.startswith('wrote ')]
    assert len(files) == 4
    for f in files:
        assert Path(f).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.parametrize('option, good, bad', [
    ('--followers', '3', '2'),                       # N >= 3
    ('--radius', '1e-3', '0'),                       # R > 0
    ('--radius', '1e-3', '-1'),
    ('--epsilon', '1e-3', '0'),                      # eps > 0
    ('--offset-angle', '1.5707', '1.5708'),          # |phi| < pi/2
    ('--offset-angle', '-1.5707', '-1.5708'),
    ('--horizon', '0.01', '0'),                      # T > 0
    ('--horizon', '0.01', '-1e-3'),
    ('--wheelbase', '1e-3', '0'),
    ('--perturbation', '1e-3', '0'),
    ('--directions', '1', '0'),
    ('--radius', '1', 'nan'),
    ('--plot-horizons', '0.5', '0.5,0'),
    ('--seed', '0', '-1'),
    ('--max-iter', '1', '0'),
    ('--restarts', '0', '-1'),
])
def test_bad_input_boundary_pairs(capsys, tmp_path, option, good, bad):
    """Just inside the bound: runs (exit 0).  Just outside: exit 2, one line naming the option."""
    def argv(value):
        opts = {'--horizon': '0.5', '--directions': '2', '--max-iter': '2', '--followers': '3'}
        opts[option] = value
        extra = ['--plot', str(tmp_path / 'p')] if option == '--plot-horizons' else []
        return [x for kv in opts.items() for x in kv] + ['--quiet'] + extra

    rc, _, err = run(capsys, *argv(good))
    assert rc == 0, err
    rc, out, err = run(capsys, *argv(bad))
    assert rc == 2 and out == ''
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert err.startswith('merlin readiness: error: ') and option in err


def test_stage_memory_bound(capsys):
    """The exact adjoint keeps every RK4 stage: a run needing > 1 GB is refused up front."""
    steps_allowed = R.MAX_STAGE_BYTES / (4 * 3 * 8 * 16 * 6)           # defaults: K = 16, N_f = 6
    R.Readiness(horizon=0.1 * 0.999 * steps_allowed)                   # just inside: constructs
    with pytest.raises(ValueError, match='GB'):
        R.Readiness(horizon=0.1 * 1.001 * steps_allowed)
    rc, out, err = run(capsys, '--horizon', '1e6')
    assert rc == 2 and out == '' and len(err.strip().splitlines()) == 1 and '--horizon' in err


def test_bad_edges_file_one_line(capsys, tmp_path):
    f = tmp_path / 'bad.txt'
    f.write_text('0 1\n1 9\n')
    rc, out, err = run(capsys, '--json', '--followers', '3', '--edges', f, *CHEAP)
    assert rc == 2 and 'Traceback' not in err and len(err.strip().splitlines()) == 1
    assert 'edge 2' in err and json.loads(out)['error'].startswith('--edges')
    rc, _, err = run(capsys, '--followers', '3', '--edges', tmp_path / 'missing.txt', *CHEAP)
    assert rc == 2 and 'cannot read' in err


def test_merlin_dispatcher_runs_readiness():
    """``python -m merlin readiness`` (the installed entry point) prints one JSON object."""
    proc = subprocess.run([sys.executable, '-m', 'merlin', 'readiness', '--json', *CHEAP],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    rep = one_json(proc.stdout)
    assert rep['cost']['optimal'] <= rep['cost']['tangential']
