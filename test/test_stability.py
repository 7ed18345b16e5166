"""
Characteristic roots, regions, optimal gains and internal dynamics (Sections 3.4-3.6).

Closed forms are checked to 1e-8, region boundaries as pairs just inside /
just outside, roots against an argument-principle count and against the
decay rate of the integrated DDE (3.20).
"""
import math
import signal

from hypothesis import given, settings
from hypothesis import strategies as st

from merlin_formation import gains
from merlin_formation import stability as S

import numpy as np
import pytest
from scipy import optimize
from scipy.special import lambertw

E1 = math.exp(-1.0)
E2 = math.exp(-2.0)
EPS = 1e-6


# --------------------------------------------------------------------------
# closed forms, to 1e-8
# --------------------------------------------------------------------------

@pytest.mark.parametrize('T', [0.3, 0.8, 2.0])
@pytest.mark.parametrize('kT', [0.05, 0.2, 0.9, 1.2, 1.5])
def test_d0_roots_are_lambert_w(kT, T):
    k = kT / T
    roots = S.dominant_roots(k, 0.0, T, count=5)
    expected = [complex(lambertw(-kT, n)) / T for n in range(1, 4)]
    w0 = complex(lambertw(-kT, 0)) / T
    assert S.rightmost_root(k, 0.0, T) == pytest.approx(complex(w0.real, abs(w0.imag)), abs=1e-8)
    for z in expected:                                   # Eq. (3.14): s = W_n(-kT)/T
        assert np.min(np.abs(roots - z)) < 1e-8
    assert np.max(np.abs(S.h(roots, k, 0.0, T))) < 1e-9


@pytest.mark.parametrize('T', [0.1, 0.8, 1.0, 3.7])
def test_p_optimum_double_root_thm_3_4(T):
    k, lam = gains.optimal_p(T)
    root = S.rightmost_root(k, 0.0, T)
    assert lam == -1.0 / T
    assert abs(root - complex(-1.0 / T, 0.0)) < 1e-8
    # a double root of (3.21): h and h' vanish at -1/T
    s = -1.0 / T
    assert abs(s + k * math.exp(-s * T)) < 1e-12 / T
    assert abs(1.0 - k * T * math.exp(-s * T)) < 1e-12


@pytest.mark.parametrize('T', [0.1, 0.8, 1.0, 3.7])
def test_pd_optimum_thm_3_5(T):
    """
    At ``kT = 4e^-2``, ``d = -e^-2`` the root -2 of (3.22) is triple.

    The issue text calls it a double root; ``g''(-2) = (kT + 2d + 2d) e^2 = 0``
    too, and ``g'''(-2) = 1``.
    """
    k, d, lam = gains.optimal_pd(T)
    root = S.rightmost_root(k, d, T)
    assert lam == -2.0 / T
    assert abs(root - complex(-2.0 / T, 0.0)) < 1e-8
    z, kT = -2.0, k * T
    ez = math.exp(-z)
    assert abs(z + (kT - d * z) * ez) < 1e-12                      # g
    assert abs(1.0 - (kT + d - d * z) * ez) < 1e-12                # g'
    assert abs((kT + 2 * d - d * z) * ez) < 1e-12                  # g''
    assert -(kT + 3 * d - d * z) * ez == pytest.approx(1.0, abs=1e-12)  # g'''
    rep = S.verify_rightmost(k, d, T)
    assert rep.verified and rep.multiplicity == 3 and rep.n_right == 0


@pytest.mark.parametrize('d', [-0.15, -0.3, -0.5, -0.7, -0.9])
def test_lemma_3_2_complex_intersection(d):
    (p,) = [q for q in S.intersections(d) if q.case == 'b!=0']
    L = math.log(abs(d))
    assert p.a == pytest.approx(L, abs=1e-12)                      # a^ = ln|d|
    assert p.k == pytest.approx(2 * d * L, abs=1e-12)              # k^ = 2 d ln|d|
    # both a^ and a^ + i b^ are roots of g_{k^,d} (Eqs. 3.35-3.36)
    assert abs(S.g(p.a, p.k, d)) < 1e-12
    assert abs(S.g(complex(p.a, p.b), p.k, d)) < 1e-12
    assert p.b > 0 and abs(math.remainder(p.b, 2 * math.pi)) > 1e-3
    for T in (0.5, 0.8):
        root = S.rightmost_root(p.k / T, d, T)
        assert abs(root.real - L / T) < 1e-8


@pytest.mark.parametrize('d', [0.6, E2, 0.05, -0.05, -0.1, -0.13])
def test_lemma_3_2_real_intersection_double_root(d):
    (p,) = [q for q in S.intersections(d) if q.case == 'b=0' and q.a > -2.0]
    a = complex(lambertw(d * math.e, 0)).real - 1.0
    assert p.a == pytest.approx(a, abs=1e-12)
    assert abs(1.0 + p.a - d * math.exp(-p.a)) < 1e-12            # Eq. (3.34)
    assert p.k == pytest.approx(d * p.a - p.a * math.exp(p.a), abs=1e-12)  # Eq. (3.33)
    k, lam = S.optimal_k(d, 0.8)
    assert k == pytest.approx(p.k / 0.8) and lam == pytest.approx(p.a / 0.8)
    assert abs(S.rightmost_root(k, d, 0.8) - complex(lam, 0.0)) < 1e-8


@pytest.mark.parametrize('d', [-0.6, -0.3, -E2, -0.05, 0.0, 0.4])
def test_thm_3_3_optimal_k_is_a_minimum(d):
    k, lam = S.optimal_k(d, 1.0)
    a = S.rightmost_root(k, d, 1.0).real
    assert a == pytest.approx(lam, abs=1e-8)
    for f in (1 - 1e-3, 1 + 1e-3):
        assert S.rightmost_root(k * f, d, 1.0).real > lam + 1e-7
    res = optimize.minimize_scalar(lambda x: S.rightmost_root(x, d, 1.0).real,
                                   bounds=(0.5 * k, 1.5 * k), method='bounded',
                                   options={'xatol': 1e-7})
    # nothing beats the optimum; near it a~ - lam grows like |k - k^|^(1/m), m the multiplicity
    assert lam - 1e-9 <= res.fun < lam + 5e-3


def test_thm_3_3_global_minimum_over_d():
    res = optimize.minimize_scalar(lambda d: S.optimal_k(d)[1], bounds=(-0.9, 0.5),
                                   method='bounded', options={'xatol': 1e-10})
    assert res.x == pytest.approx(-E2, abs=1e-5)
    assert res.fun == pytest.approx(-2.0, abs=1e-8)
    assert S.optimal_k(-E2) == pytest.approx((4 * E2, -2.0), abs=1e-12)
    assert S.optimal_pd(0.8) == gains.optimal_pd(0.8)
    assert S.optimal_p(0.8) == gains.optimal_p(0.8)


def test_psi_and_phi_curves_are_roots():
    d = -0.1
    a = np.linspace(-4, 0.5, 9)
    for ai, ki in zip(a, S.psi(a, d)):
        assert abs(S.g(ai, ki, d)) < 1e-12                          # Definition 3.1
    k, a, b = S.phi_curve(d, n_b=60, n_a=200)
    assert k.size > 40
    res = np.abs(S.g(a + 1j * b, k, d))
    assert np.max(res) < 1e-9                                       # Eqs. (3.28)-(3.29)


# --------------------------------------------------------------------------
# regions: boundary pairs, chart, margins
# --------------------------------------------------------------------------

@pytest.mark.parametrize('d', [-0.9, -0.5, -E2, 0.0, 0.3, 0.9])
def test_region_boundary_pairs(d):
    T = 0.8
    k_c = gains.kt_bound(d) / T
    inside, outside = k_c * (1 - EPS), k_c * (1 + EPS)
    assert S.count_roots_right(inside, d, T, 0.0) == 0
    assert S.rightmost_root(inside, d, T).real < 0
    assert S.count_roots_right(outside, d, T, 0.0) == 2            # a pair crosses (3.18)/(3.26)
    root = S.rightmost_root(outside, d, T)
    assert root.real > 0 and root.imag > 0
    assert abs(root.imag * T - math.acos(d)) < 1e-3                # crossing at b = arccos(d)
    assert S.margins(inside, d, T).relative > 0 > S.margins(outside, d, T).relative


def test_gain_sign_boundary_pair():
    T = 0.8
    assert S.count_roots_right(EPS, 0.3, T, 0.0) == 0
    assert S.count_roots_right(-EPS, 0.3, T, 0.0) == 1
    assert S.rightmost_root(-EPS, 0.3, T).real > 0 > S.rightmost_root(EPS, 0.3, T).real


@pytest.mark.parametrize('sign', [-1.0, 1.0])
def test_derivative_gain_boundary_pair(sign):
    """|d| = 1 is reached only as kT -> 0 (r sin r -> 0): take kT inside (3.23) there."""
    inside = sign * (1 - 1e-4)
    kT = 0.5 * gains.pd_bound(inside)
    root = S.rightmost_root(kT, inside, 1.0)
    assert math.log(abs(inside)) <= root.real < 0
    assert S.count_roots_right(kT, inside, 1.0, 0.0) == 0
    outside = sign * (1 + 1e-4)                                     # chain moves to ln|d| > 0
    z0 = complex(math.log(abs(outside)), math.pi if sign < 0 else 2 * math.pi)
    z = optimize.newton(lambda z: S.g(z, kT, outside), z0, tol=1e-14)
    assert abs(S.g(z, kT, outside)) < 1e-12 and z.real > 0
    with pytest.raises(ValueError, match='-1 < d < 1'):
        S.rightmost_root(kT, outside, 1.0)


def test_chart_matches_closed_form_region():
    kT = np.linspace(0.03, 3.5, 40)
    d = np.linspace(-0.97, 0.97, 36)
    counts = S.root_count_chart(kT, d)
    bound = np.array([gains.pd_bound(x) for x in d])
    assert np.array_equal(counts == 0, kT[None, :] < bound[:, None])
    assert np.all(counts % 2 == 0) and counts.max() >= 4


def test_margins_fields():
    m = S.margins(1.2, -0.135, 0.8)
    assert m.in_region and m.kT == pytest.approx(0.96)
    assert m.relative == pytest.approx(gains.margin(1.2, -0.135, 0.8))
    assert m.k_max * 0.8 == pytest.approx(gains.pd_bound(-0.135))
    assert m.delay_max * 1.2 == pytest.approx(gains.pd_bound(-0.135))
    assert m.decay_rate == pytest.approx(-S.rightmost_root(1.2, -0.135, 0.8).real)


# --------------------------------------------------------------------------
# verification of the fast root finder
# --------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(kT=st.floats(0.005, 4.0), d=st.floats(-0.99, 0.99), T=st.floats(0.05, 3.0))
def test_rightmost_root_verified_by_argument_principle(kT, d, T):
    rep = S.verify_rightmost(kT / T, d, T, count=4)
    assert rep.verified, rep
    assert rep.attained                                             # see rightmost_root docstring
    assert rep.rightmost == S.rightmost_root(kT / T, d, T)
    assert rep.rightmost.imag >= 0
    assert rep.supremum >= rep.chain_abscissa


@pytest.mark.parametrize('kT,d', [(E1 + 1e-9, 0.0), (E1 - 1e-9, 0.0),
                                  (4 * E2 + 1e-7, -E2), (4 * E2 - 1e-7, -E2),
                                  (4 * E2, -E2 + 1e-7), (0.3, -0.999), (0.01, 0.999),
                                  (1e-4, 1e-5), (25.0, -0.4)])
def test_delicate_points_verified(kT, d):
    rep = S.verify_rightmost(kT, d, 1.0)
    assert rep.verified, rep


def test_count_needs_line_right_of_chain():
    with pytest.raises(ValueError, match='ln'):
        S.count_roots_right(0.5, -0.5, 1.0, sigma=math.log(0.5) - 0.1)


def test_oscillation_label_matches_d0_branch_point():
    T = 0.8
    below = S.rightmost_root(E1 / T * (1 - 1e-4), 0.0, T)
    above = S.rightmost_root(E1 / T * (1 + 1e-4), 0.0, T)
    assert below.imag == 0.0 and above.imag > 1e-3
    assert gains.check_gain('rho', E1 / T * (1 + 1e-4), 0.0, T).oscillatory
    assert not gains.check_gain('rho', 4 * E2 / T, -E2, T).oscillatory


@pytest.mark.parametrize('bad', [{'k': math.nan}, {'d': 1.0}, {'d': -1.0}, {'T': -0.1},
                                 {'T': math.inf}])
def test_bad_input_names_argument(bad):
    args = {'k': 1.0, 'd': 0.0, 'T': 0.8}
    args.update(bad)
    (name,) = bad
    with pytest.raises(ValueError, match=name):
        S.rightmost_root(args['k'], args['d'], args['T'])


class _Hang(Exception):
    pass


def _raise_hang(*_):
    raise _Hang


@pytest.mark.parametrize('d', [-5e-324, -2.2250738585e-313, -1e-300])
def test_tiny_negative_d_terminates(d):
    """The real root ``a ~ kT/d`` is beyond the float range: skip it, do not hang (<= 2 s)."""
    old = signal.signal(signal.SIGALRM, _raise_hang)
    signal.setitimer(signal.ITIMER_REAL, 2.0)
    try:
        root = S.rightmost_root(1.0, d, 1.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
    w0 = complex(lambertw(-1.0, 0))                 # |d| ~ 0: the P-type root W_0(-kT)/T
    assert abs(root - complex(w0.real, abs(w0.imag))) < 1e-8


# --------------------------------------------------------------------------
# independent time-domain check: integrate (3.20)
# --------------------------------------------------------------------------

def _decay_rate(t, x, window):
    idx = (t // window).astype(int)
    n = idx.max()
    env = np.array([np.abs(x[idx == j]).max() for j in range(n)])
    tj = (np.arange(n) + 0.5) * window
    return np.polyfit(tj[n // 2:], np.log(env[n // 2:]), 1)[0]


@pytest.mark.parametrize('k,d,T', [(1.0, 0.0, 1.0), (0.2, 0.0, 1.0), (1.2, -0.135, 0.8),
                                   (0.5, 0.3, 1.0), (0.3, -0.5, 1.0), (3.0, 0.5, 0.5)])
def test_decay_rate_of_dde_matches_rightmost_root(k, d, T):
    root = S.rightmost_root(k, d, T)
    window = max(T, 2 * math.pi / root.imag) if root.imag > 1e-9 else T
    t, x = S.simulate_pd(k, d, T, t_end=min(40.0 / abs(root.real), 400 * T))
    assert _decay_rate(t, x, window) == pytest.approx(root.real, rel=2e-3)


def test_simulate_pd_first_intervals_exact():
    # x = 1 on [-1, 0]: x = 1 - t on [0, 1], x = 1 - t + (t - 1)^2 / 2 on [1, 2]
    t, x = S.simulate_pd(1.0, 0.0, 1.0, 2.0)
    assert np.allclose(x, np.where(t <= 1, 1 - t, 1 - t + (t - 1) ** 2 / 2), atol=1e-12)


# --------------------------------------------------------------------------
# internal dynamics, Thm 3.6
# --------------------------------------------------------------------------

def test_internal_coefficients_3_41():
    M, N = S.internal_coefficients(0.5, 0.087, 1.5, 0.52, 0.25)
    assert M == pytest.approx(0.5 / (1.5 * math.cos(0.52)))
    assert N == pytest.approx(0.5 * math.tan(0.087) / 0.25)
    for bad, name in [({'v_leader': 0.0}, 'v_leader'), ({'rho_d': -1.0}, 'rho_d'),
                      ({'alpha_d': math.pi / 2}, 'alpha_d'),
                      ({'wheelbase': math.nan}, 'wheelbase'),
                      ({'beta_leader': 2.0}, 'beta_leader')]:
        args = {'v_leader': 0.5, 'beta_leader': 0.087, 'rho_d': 1.5, 'alpha_d': 0.52,
                'wheelbase': 0.25}
        args.update(bad)
        with pytest.raises(ValueError, match=name):
            S.internal_coefficients(**args)


def test_leader_steering_bound_is_the_equilibrium_condition():
    rho_d, alpha_d, ell = 1.5, 0.52, 0.25
    b = S.leader_steering_bound(rho_d, alpha_d, ell)
    assert b == pytest.approx(math.atan(ell / (rho_d * math.cos(alpha_d))))
    for beta, case in ((b * (1 - EPS), '|M|>|N|'), (b * (1 + EPS), '|M|<|N|')):
        M, N = S.internal_coefficients(0.5, beta, rho_d, alpha_d, ell)
        assert S.internal_equilibria(M, N, 0.8)[0] == case


def test_thm_3_6_no_equilibrium():
    assert S.internal_equilibria(0.3, 0.5, 0.8) == ('|M|<|N|', [])
    assert S.attraction_delay(0.3, -0.5) is None


@pytest.mark.parametrize('M,N,x', [(0.4, 0.4, math.pi / 2), (0.4, -0.4, 1.5 * math.pi),
                                   (-0.4, 0.4, 1.5 * math.pi), (-0.4, -0.4, math.pi / 2)])
def test_thm_3_6_merged_equilibrium(M, N, x):
    case, eqs = S.internal_equilibria(M, N, 0.8)
    assert case == '|M|=|N|' and len(eqs) == 1
    assert eqs[0].x == pytest.approx(x)
    assert eqs[0].stability == 'semi-stable'
    assert abs(M * math.sin(eqs[0].x) - N) < 1e-12


@pytest.mark.parametrize('M,N', [(0.8, 0.3), (0.8, -0.3), (-0.8, 0.3), (-0.8, -0.3), (1.5, 0.0)])
def test_thm_3_6_two_equilibria_boundary_pair_in_T(M, N):
    Mh = math.copysign(math.sqrt(M * M - N * N), M)
    T_c = math.pi / (2 * abs(Mh))                                   # |C| = pi/2, Eq. (3.42)
    stable_name = 'x2' if M > 0 else 'x1'
    for T, label in ((T_c * (1 - EPS), 'stable'), (T_c * (1 + EPS), 'unstable'), (0.0, 'stable')):
        case, eqs = S.internal_equilibria(M, N, T)
        assert case == '|M|>|N|'
        by = {e.name: e for e in eqs}
        for e in eqs:
            assert abs(M * math.sin(e.x) - N) < 1e-12 and 0 <= e.x < 2 * math.pi
        assert by[stable_name].stability == label
        assert by['x1' if stable_name == 'x2' else 'x2'].stability == 'unstable'
        assert (by[stable_name].rightmost_root.real < 0) == (label == 'stable')
    assert by['x1'].x == pytest.approx(math.asin(N / M) % (2 * math.pi))
    assert by['x2'].x == pytest.approx((math.pi - math.asin(N / M)) % (2 * math.pi))


def test_straight_leader_follower_keeps_leader_heading():
    M, N = S.internal_coefficients(1.0, 0.0, 2.0, 0.3, 0.25)
    (_, eqs) = S.internal_equilibria(M, N, 0.5)
    (stable,) = [e for e in eqs if e.stability == 'stable']
    assert stable.x == pytest.approx(math.pi)                        # Sec. 3.3.2 case 1(a)
    assert S.heading_offset(stable.x) == pytest.approx(0.0, abs=1e-12)


def _all_converge(M, N, T, n=24):
    xs = [e.x for e in S.internal_equilibria(M, N, T)[1] if e.stability == 'stable'][0]
    for c in (np.arange(n) + 0.5) * 2 * math.pi / n:
        _, x = S.simulate_internal(M, N, T, c, t_end=600.0 / math.sqrt(M * M - N * N), m=16)
        tail = x[-200:]
        if np.max(np.abs((tail - xs + math.pi) % (2 * math.pi) - math.pi)) > 0.05:
            return False
    return True


def test_attraction_delay_scaling_and_local_bound():
    a = S.attraction_delay(-0.5, 0.0)
    assert a.T_local == pytest.approx(math.pi)
    assert 0.97 * a.T_local < a.T_a <= a.T_local                     # nu = 0: T_a ~ local bound
    # T_a(M, N) = tau_a(|N/M|) / |M|, mirror-symmetric in M and N
    b = S.attraction_delay(2.0, -0.9)
    c = S.attraction_delay(-1.0, 0.45)
    assert b.T_a == pytest.approx(c.T_a / 2.0, rel=1e-9)


def test_attraction_delay_boundary_pair_by_simulation():
    M, N = -1.0, 0.9
    a = S.attraction_delay(M, N)
    assert a.T_a < 0.5 * a.T_local                       # the global bound is the binding one
    assert _all_converge(M, N, 0.95 * a.T_a)
    assert not _all_converge(M, N, 1.05 * a.T_a)


# --------------------------------------------------------------------------
# issue 11, items 17-18: "NOT verified" and the whole open interval |d| < 1
# --------------------------------------------------------------------------

def test_failed_verification_is_reported_and_exits_3(monkeypatch, capsys):
    import dataclasses

    from merlin_formation import tune
    real = S.verify_rightmost
    monkeypatch.setattr(S, 'verify_rightmost',
                        lambda *a, **kw: dataclasses.replace(real(*a, **kw), verified=False))
    code = tune.main(['tune', '--delay', '0.8', '--k', '1.2', '--d', '-0.135'])
    out = capsys.readouterr()
    assert code == 3
    assert '  NOT verified: residual' in out.out and '  verified:' not in out.out
    assert 'NOT verified' in out.err and out.err.count('\n') == 1


def test_passed_verification_says_verified_and_exits_0(capsys):
    from merlin_formation import tune
    assert tune.main(['tune', '--delay', '0.8', '--k', '1.2', '--d', '-0.135']) == 0
    assert '  verified: residual' in capsys.readouterr().out


# d within a few ulps of -1 and 1 (the open interval), and the values of the issue
NEAR_ONE = [-1.0 + 2.0 ** -53, -1.0 + 1e-15, -1.0 + 3e-12, -1.0 + 1e-9,
            1.0 - 2.0 ** -53, 1.0 - 1.1e-16, 1.0 - 1e-12]


@pytest.mark.parametrize('d', NEAR_ONE)
def test_check_handles_d_next_to_plus_minus_one(d):
    from merlin_formation import tune
    rep = tune.check(1.0, d, 0.8)
    assert rep['verification']['ok']
    assert not rep['stable']                          # kT = 0.8 >> the bound, which -> 0
    assert rep['kT_bound'] < 0.01
    k_opt, lam = rep['optimal_k_for_d'], rep['optimal_lambda0_for_d']
    if d < 0.0:                             # Lemma 3.2, b != 0: a = ln(-d), k = 2 d ln(-d)
        L = math.log(-d)
        assert lam == pytest.approx(L / 0.8, rel=1e-9)
        assert k_opt == pytest.approx(2.0 * d * L / 0.8, rel=1e-9)
    else:                                   # b = 0: a ~ (d - 1)/2, k = Psi(a) ~ (1-d)^2/4
        assert lam == pytest.approx((d - 1.0) / 2.0 / 0.8, rel=1e-6)
        assert k_opt == pytest.approx((1.0 - d) ** 2 / 4.0 / 0.8, rel=1e-6)


# d = -1 + delta: the rightmost real part is delta (f^2 - 1) (normalized), which double
# precision resolves (|z| eps ~ 4e-16) only for delta >> 1e-14; nearer to -1 the report
# carries the "on the stability boundary to numerical precision" warning instead
@pytest.mark.parametrize('d', [-1.0 + 3e-12, -1.0 + 1e-9, 1.0 - 1e-12])
@pytest.mark.parametrize('f, stable', [(0.5, True), (1.01, False)])
def test_region_boundary_pairs_next_to_plus_minus_one(d, f, stable):
    k = f * gains.kt_bound(d) / 0.8
    rep = S.verify_rightmost(k, d, 0.8, count=4)
    assert rep.verified
    assert gains.in_region(k, d, 0.8) == stable
    assert (rep.rightmost.real < 0.0) == stable


def test_lemma_b_next_to_minus_one_tends_to_pi():
    # tan(b/2) = 2 (b/2) / |L| with L = ln(-d) -> 0: b = pi - 2u, u = |L|/pi (1 + O(L))
    for d in [-1.0 + 1e-15, -1.0 + 3e-12, -1.0 + 1e-7]:
        L = math.log(-d)
        b = [p.b for p in S.intersections(d) if p.case == 'b!=0'][0]
        assert abs((math.pi - b) - 2.0 * abs(L) / math.pi) <= 1e-15 + 1e-6 * abs(L)
