"""Decentralized PMPC (Alg. 3): exact gradients, batching, consensus (5.37), limits, parameters."""
import math

from merlin_convoy import decentralized as Dz
from merlin_convoy.decentralized import AgentParams, Neighbour, Pose, Target
import numpy as np
import pytest

OWN = Pose(2.4, 0.3, 1.7)
AHEAD = Neighbour(-0.2, 2.3, 3.0, 0.5, 0.05, 0.01)
BEHIND = Neighbour(0.5, -1.2, 0.2, 0.3, 0.12, 0.01)
TARGET = Target(0.1, -0.1, 0.2, 0.1, 2.5, 0.1)


@pytest.mark.parametrize('balance', Dz.BALANCE_COSTS)
@pytest.mark.parametrize('prediction', Dz.TARGET_PREDICTION)
@pytest.mark.parametrize('gamma', [(0.4, 0.07), (0.4, 0.0), (1.2, -0.25)])
@pytest.mark.parametrize('behind_valid', [True, False])
def test_gradient_matches_finite_differences(balance, prediction, gamma, behind_valid):
    P = AgentParams(balance_cost=balance, target_prediction=prediction)
    behind = BEHIND._replace(valid=behind_valid)
    _, gv, gb = Dz.cost_and_gradient(OWN, gamma, AHEAD, behind, TARGET, P)
    h = 1e-6

    def J(v, b):
        return Dz.cost_and_gradient(OWN, (v, b), AHEAD, behind, TARGET, P)[0]
    fv = (J(gamma[0] + h, gamma[1]) - J(gamma[0] - h, gamma[1])) / (2 * h)
    fb = (J(gamma[0], gamma[1] + h) - J(gamma[0], gamma[1] - h)) / (2 * h)
    assert abs(gv - fv) <= 1e-5 * max(abs(fv), 1e-2)
    assert abs(gb - fb) <= 1e-5 * max(abs(fb), 1e-2)


def test_batched_step_equals_one_call_per_agent():
    rng = np.random.default_rng(3)
    N = 5
    own = Pose(*rng.normal(size=(3, N)))
    ahead = Neighbour(*rng.normal(size=(3, N)), rng.uniform(0.2, 0.6, N), rng.uniform(-.2, .2, N),
                      np.full(N, 0.01), np.array([True, True, False, True, True]))
    behind = Neighbour(*rng.normal(size=(3, N)), rng.uniform(0.2, 0.6, N), rng.uniform(-.2, .2, N),
                       np.full(N, 0.2), np.ones(N, bool))
    gamma = (rng.uniform(0.2, 0.6, N), rng.uniform(-0.2, 0.2, N))
    tg = Target(0.0, 0.0, 0.1, 0.0, 2.5, 0.0)
    P = AgentParams(consensus='scaled')
    batch = Dz.agent_step(own, gamma, ahead, behind, tg, P)
    for i in range(N):
        one = Dz.agent_step(Pose(*(a[i] for a in own)), (gamma[0][i], gamma[1][i]),
                            Neighbour(*(a[i] for a in ahead)), Neighbour(*(a[i] for a in behind)),
                            tg, P)
        for a, b in zip(batch, one):
            assert a[i] == pytest.approx(float(b), rel=1e-12, abs=1e-14)


def test_metropolis_consensus_is_the_neighbourhood_mean_minus_the_gradient():
    P = AgentParams(consensus='metropolis')
    assert P.alpha == pytest.approx(1 / 3)
    ahead = AHEAD._replace(v=0.7, beta=0.2)
    behind = BEHIND._replace(v=0.1, beta=-0.1)
    v, b = Dz.consensus_update((0.4, 0.0), (2.0, -3.0), ahead, behind, P)
    assert v == pytest.approx((0.7 + 0.4 + 0.1) / 3 - P.mu * 2.0)     # (5.37)
    assert b == pytest.approx((0.2 + 0.0 - 0.1) / 3 + P.mu * 3.0)


def test_invalid_neighbour_is_left_out_of_consensus_and_cost():
    P = AgentParams(consensus='scaled', balance_cost='cos')
    far = BEHIND._replace(x=50.0, v=1.9, valid=False)
    near = BEHIND._replace(valid=False)
    assert Dz.cost_and_gradient(OWN, (0.4, 0.1), AHEAD, far, TARGET, P)[0] == pytest.approx(
        Dz.cost_and_gradient(OWN, (0.4, 0.1), AHEAD, near, TARGET, P)[0])
    v, _ = Dz.consensus_update((0.4, 0.0), (0.0, 0.0), AHEAD._replace(v=0.4), far, P)
    assert v == pytest.approx(0.4)


@pytest.mark.parametrize('beta_in, beta_out', [(0.2999, 0.2999), (0.3001, 0.3), (-0.31, -0.3)])
def test_steering_is_clipped_to_beta_max(beta_in, beta_out):
    P = AgentParams()
    _, b = Dz.consensus_update((0.4, beta_in), (0.0, 0.0), AHEAD, BEHIND, P)
    assert b == pytest.approx(beta_out)


@pytest.mark.parametrize('kw, msg', [
    ({'t_f': 0.005}, 't_f must be >= dt'), ({'dt': 0.0}, 'dt must be > 0'),
    ({'mu': -1.0}, 'mu must be > 0'), ({'beta_max': math.pi / 2}, 'beta_max must be < pi/2'),
    ({'weights': (1, 2, 3)}, 'weights must be 5'),
    ({'weights': (1, 2, 3, 4, -1)}, 'weights must be 5'),
    ({'balance_cost': 'sin'}, 'balance_cost must be one of cos|gap'),
    ({'consensus': 'mean'}, 'consensus must be one of metropolis|scaled|none'),
    ({'target_prediction': 'kalman'}, 'target_prediction must be one of'),
    ({'alpha': 0.51}, r'alpha must be in \[0, 0.5\]'), ({'v_min': 2.0}, 'v_min must be in'),
    ({'mu': 'a'}, 'mu must be a real number')])
def test_parameters_are_checked(kw, msg):
    with pytest.raises(ValueError, match=msg):
        AgentParams(**kw)


def test_defaults_are_those_of_5_5_2():
    P = AgentParams()
    assert (P.t_f, P.dt, P.mu, P.weights, P.beta_max) == (2.0, 0.01, 0.001, (5, 10, 1, 30, 8), 0.3)
    assert P.K == 200
    assert (P.balance_cost, P.consensus, P.target_prediction, P.alpha) == (
        'gap', 'none', 'constant_velocity', 0.0)


@pytest.mark.parametrize('balance', Dz.BALANCE_COSTS)
def test_trajectory_cost_of_the_arc_equals_the_pmpc_cost(balance):
    from merlin_convoy.model import arc
    P = AgentParams(balance_cost=balance)
    v, b = 0.45, 0.08
    x, y, th = arc(OWN.x, OWN.y, OWN.theta, v, b, P.horizon, P.wheelbase)
    J = Dz.trajectory_cost(x + 1j * y, th, np.full(P.K, v), AHEAD, BEHIND, TARGET, P)
    assert J == pytest.approx(
        float(Dz.cost_and_gradient(OWN, (v, b), AHEAD, BEHIND, TARGET, P)[0]), rel=1e-12)


@pytest.mark.parametrize('bad', ['own', 'ahead', 'target'])
def test_non_finite_input_keeps_the_old_set_points(bad):
    P = AgentParams()
    own, ahead, tg = OWN, AHEAD, TARGET
    if bad == 'own':
        own = OWN._replace(x=float('nan'))
    elif bad == 'ahead':
        ahead = AHEAD._replace(theta=float('inf'))
    else:
        tg = TARGET._replace(r=float('nan'))
    res = Dz.agent_step(own, (0.4, 0.1), ahead, BEHIND, tg, P)
    assert (float(res.v), float(res.beta)) == (0.4, 0.1)
