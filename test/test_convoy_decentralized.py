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
            assert a[i] == float(b)                                # bit for bit, see below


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


def test_an_agent_in_a_batch_is_not_changed_by_the_others():
    """
    Straight, turning, NaN and stale agents side by side: each equals its own call bit for bit.

    Only real ``+ - * /`` (exactly rounded in numpy's SIMD and scalar loops
    alike) and elementwise functions mix the agents' numbers; numpy's
    complex multiply would not do (fused multiply-adds in the SIMD loop, not
    for numpy scalars), which is why ``cost_and_gradient`` has no complex
    arrays.  The short horizon (K = 153) puts rows off the SIMD lanes.
    """
    P = AgentParams(t_f=1.53, consensus='scaled')
    N = 6
    rng = np.random.default_rng(5)
    own = Pose(*rng.normal(size=(3, N)))
    gamma = (np.array([0.4, 0.4, 1.1, 0.3, 0.5, 0.2]), np.array([0.0, 0.2, -0.1, 0.0, 1e-9, 0.05]))
    ahead = Neighbour(*rng.normal(size=(3, N)), rng.uniform(0.2, 0.6, N),
                      np.array([0.0, 0.1, 0.0, -0.2, 0.0, 0.0]),
                      np.array([0.01, 0.01, np.nan, 0.2, 0.0, 0.3]),
                      np.array([True, True, True, False, True, True]))
    behind = Neighbour(*rng.normal(size=(3, N)), rng.uniform(0.2, 0.6, N), np.zeros(N),
                       np.full(N, 0.01), np.ones(N, bool))
    tg = Target(0.3, -0.2, 0.05, 0.02, 2.5, 0.01)
    for balance in Dz.BALANCE_COSTS:
        P = AgentParams(t_f=1.53, consensus='scaled', balance_cost=balance)
        batch = Dz.cost_and_gradient(own, gamma, ahead, behind, tg, P)
        assert np.isnan(batch[0][2]) and np.isfinite(np.delete(batch[0], 2)).all()
        for i in range(N):
            one = Dz.cost_and_gradient(
                Pose(*(float(a[i]) for a in own)), (float(gamma[0][i]), float(gamma[1][i])),
                Neighbour(*(a[i] for a in ahead)), Neighbour(*(a[i] for a in behind)), tg, P)
            for a, b in zip(batch, one):
                assert np.array_equal(a[i], b, equal_nan=True), (balance, i)


def _complex_reference(own, gamma, ahead, behind, target, P):
    """J and gradient in complex arithmetic in the world frame (the form before the real one)."""
    from merlin_convoy.model import phi12
    r1, r2, r3, r4, r5 = P.weights
    ell, dt, s = P.wheelbase, P.dt, P.horizon
    v, beta = gamma
    tb = math.tan(beta)
    w, w_v, w_b = v * tb / ell, tb / ell, v * (1 + tb * tb) / ell
    rot = np.exp(1j * own.theta)
    p1, p2 = phi12(w * s)
    E, E_w = s * rot * p1, 1j * s * s * rot * p2
    z = own.x + 1j * own.y + v * E
    z_v, z_b = E + v * E_w * w_v, v * E_w * w_b
    th = own.theta + w * s
    c = target.cx + 1j * target.cy + (target.vx + 1j * target.vy) * s
    delta = z - c
    d2 = abs(delta) ** 2
    q = np.exp(1j * th) * delta.conjugate() / np.sqrt(d2)
    L = 0.5 * r1 * v * v / d2 - 0.5 * r2 * q.imag
    G = -r1 * v * v / d2 ** 2 * delta + 0.5 * r2 * q.real * 1j * delta / d2
    Lth = -0.5 * r2 * q.real
    ends = []
    for nb in (ahead, behind):
        t = s + nb.age
        wj = nb.v * math.tan(nb.beta) / ell
        zj = nb.x + 1j * nb.y + nb.v * np.exp(1j * nb.theta) * t * phi12(wj * t, False)[0]
        ex = float(nb.valid) * np.exp(-abs(z - zj) ** 2)
        L = L + 0.5 * r3 * ex
        G = G - r3 * ex * (z - zj)
        ends.append((zj[-1], nb.theta + wj * t[-1], float(nb.valid)))
    J = dt * L.sum()
    gv = dt * (r1 * v / d2 + (G.conjugate() * z_v).real + Lth * s * w_v).sum()
    gb = dt * ((G.conjugate() * z_b).real + Lth * s * w_b).sum()
    e = abs(delta[-1]) - max(P.r_min, target.r + target.r_rate * P.t_f)
    J += 0.5 * r4 * e * e
    GT = r4 * e * delta[-1] / abs(delta[-1])
    PthT = 0.0
    (za, tha, ma), (zb, thb, mb) = ends
    if P.balance_cost == 'cos':
        J += 0.5 * r5 * (ma * math.cos(th[-1] - tha) + mb * math.cos(th[-1] - thb))
        PthT = -0.5 * r5 * (ma * math.sin(th[-1] - tha) + mb * math.sin(th[-1] - thb))
    else:
        phi = np.angle(delta[-1])
        diff = (np.angle(za - c[-1]) - phi) % (2 * math.pi) - (phi - np.angle(zb - c[-1])) % (
            2 * math.pi)
        J += ma * mb * 0.5 * r5 * diff * diff
        GT -= ma * mb * 2 * r5 * diff * 1j * delta[-1] / abs(delta[-1]) ** 2
    gv += (GT.conjugate() * z_v[-1]).real + PthT * s[-1] * w_v
    gb += (GT.conjugate() * z_b[-1]).real + PthT * s[-1] * w_b
    return J, gv, gb


@pytest.mark.parametrize('balance', Dz.BALANCE_COSTS)
@pytest.mark.parametrize('gamma', [(0.4, 0.07), (0.4, 0.0), (1.2, -0.25)])
def test_real_arithmetic_in_the_agent_frame_equals_the_complex_world_frame_form(balance, gamma):
    P = AgentParams(balance_cost=balance)
    behind = BEHIND._replace(age=0.2)
    got = Dz.cost_and_gradient(OWN, gamma, AHEAD, behind, TARGET, P)
    ref = _complex_reference(OWN, gamma, AHEAD, behind, TARGET, P)
    for a, b in zip(got, ref):
        assert float(a) == pytest.approx(b, rel=1e-12, abs=1e-13)
