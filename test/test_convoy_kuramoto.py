"""Cycle graph (5.3)-(5.4), Kuramoto (5.5), cosine-Kuramoto (5.7), Thm 5.1, joining (Fig. 5.5)."""
import math

from hypothesis import given, settings
from hypothesis import strategies as st
from merlin_convoy import kuramoto as K
import numpy as np
import pytest

TWO_PI = 2 * math.pi


@pytest.mark.parametrize('N', [3, 4, 7, 10])
def test_incidence_matrix_properties(N):
    D = K.cycle_incidence(N)
    psi = np.random.default_rng(N).normal(size=N)
    assert np.allclose(D.sum(axis=0), 0.0)                     # each edge has one head, one tail
    assert np.allclose(D.T @ psi, np.roll(psi, -1) - psi)       # (D^T psi)_j = psi_{j+1} - psi_j
    assert np.allclose(D @ psi, np.roll(psi, 1) - psi)          # (D y)_i = y_{i-1} - y_i
    Pm = np.roll(np.eye(N), 1, axis=0)                          # cyclic down-shift
    L = K.laplacian(N)
    assert np.allclose(L, D.T @ D)                              # (5.4), D circulant
    assert np.allclose(L, 2 * np.eye(N) - Pm - Pm.T)
    assert np.allclose(np.sort(np.linalg.eigvalsh(L)),
                       np.sort(2 - 2 * np.cos(TWO_PI * np.arange(N) / N)))


@pytest.mark.parametrize('N, ok', [(3, True), (2, False), (True, False), (3.0, False)])
def test_incidence_needs_three_vertices(N, ok):
    if ok:
        assert K.cycle_incidence(N).shape == (3, 3)
    else:
        with pytest.raises(ValueError, match='N must be an integer >= 3'):
            K.cycle_incidence(N)


def test_stacked_forms_match_incidence_matrix():
    rng = np.random.default_rng(0)
    N = 6
    D = K.cycle_incidence(N)
    psi, omega = rng.uniform(0, TWO_PI, N), rng.normal(size=N)
    assert np.allclose(K.kuramoto_rate(psi, omega, 2.5), omega - 2.5 * D @ np.sin(D.T @ psi))
    assert np.allclose(K.cosine_kuramoto_rate(psi, 2.5), 2.5 * D @ np.cos(D.T @ psi))


@pytest.mark.parametrize('N', [3, 4, 10])
def test_balanced_ring_is_equilibrium_with_minimal_V(N):
    phi = 0.3 + TWO_PI * np.arange(N) / N
    assert np.allclose(K.cosine_kuramoto_rate(phi, 10.0), 0.0, atol=1e-12)
    assert K.lyapunov(phi) == pytest.approx(2 * math.pi ** 2 / N)   # min of (5.8) on the simplex


@settings(max_examples=15, deadline=None)
@given(st.integers(3, 12), st.integers(0, 2 ** 31))
def test_theorem_5_1_gaps_converge_and_V_never_increases(N, seed):
    rng = np.random.default_rng(seed)
    while True:
        phi0 = np.sort(rng.uniform(0, TWO_PI, N))
        if K.gaps(phi0).min() > 1e-3:
            break
    phi, V = K.deploy(phi0, K=10.0, dt=0.01, steps=3000)
    assert np.all(np.diff(V) <= 1e-12)                          # (5.8) non-increasing
    assert np.abs(K.gaps(phi[-1]) - TWO_PI / N).max() < 1e-3    # Thm 5.1
    assert V[-1] == pytest.approx(2 * math.pi ** 2 / N, rel=1e-5)


def test_sec_5_3_example_ten_agents_balanced_in_200_steps():
    phi0 = np.sort(np.random.default_rng(1).uniform(0, TWO_PI, 10))
    phi, V = K.deploy(phi0, K=10.0, dt=0.01, steps=200)
    assert np.abs(K.gaps(phi[-1]) - TWO_PI / 10).max() < math.radians(1.0)
    assert V[-1] < V[0]


@pytest.mark.parametrize('second, ok', [(1.0, False), (1.0 + 1e-6, True)])
def test_coincident_angles_are_refused(second, ok):
    phi0 = [1.0, second, 3.0, 5.0]
    if ok:
        K.deploy(phi0, steps=1)
    else:
        with pytest.raises(ValueError, match='coincident agents 0 and 1'):
            K.deploy(phi0, steps=1)


def test_unordered_angles_are_refused():
    with pytest.raises(ValueError, match='ordered counter-clockwise'):
        K.check_ordered([0.0, 3.0, 1.0, 5.0])


@pytest.mark.parametrize('kw, msg', [({'K': 0.0}, 'K must be > 0'),
                                     ({'dt': -0.01}, 'dt must be > 0'),
                                     ({'steps': 1.5}, 'steps must be an integer')])
def test_deploy_refuses_bad_parameters(kw, msg):
    with pytest.raises(ValueError, match=msg):
        K.deploy([0.0, 2.0, 4.0], **kw)


def test_kuramoto_identical_frequencies_synchronise_phases():
    psi0 = np.array([0.1, 0.5, -0.3, 0.2, 0.0])
    psi, rate = K.kuramoto(psi0, 1.5, K=2.0, dt=0.01, steps=3000)
    assert np.ptp(psi[-1]) < 1e-6                               # phase synchronisation (Fig. 5.2)
    assert np.allclose(rate[-1], 1.5)


def test_kuramoto_different_frequencies_lock_with_constant_offsets():
    omega = np.array([1.0, 1.2, 0.9, 1.1])
    psi, rate = K.kuramoto(np.zeros(4), omega, K=2.0, dt=0.01, steps=4000)
    assert np.allclose(rate[-1], omega.mean(), atol=1e-8)      # (5.2): 1^T D = 0 keeps the mean
    assert np.ptp(psi[-1]) > 0.05                               # offsets remain (Fig. 5.3)
    assert np.allclose(np.diff(psi[-2:], axis=0), np.diff(psi[-3:-1], axis=0), atol=1e-10)


def test_join_four_newcomers_respread_to_45_degrees():
    old = TWO_PI * np.arange(4) / 4
    phi, is_new = K.join(old, [0.3, 2.0, 2.2, 4.0])
    assert is_new.sum() == 4 and phi.size == 8
    assert np.all(np.diff(phi) > 0)
    traj, V = K.deploy(phi, K=10.0, dt=0.01, steps=1000)
    assert np.abs(K.gaps(traj[-1]) - TWO_PI / 8).max() < math.radians(0.1)
    assert np.all(np.diff(V) <= 1e-12)


def test_join_refuses_a_newcomer_on_a_settled_agent():
    with pytest.raises(ValueError, match='coincident'):
        K.join([0.0, 2.0, 4.0], [2.0])
