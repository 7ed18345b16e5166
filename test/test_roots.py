"""The numpy-free root finder the follower uses at start (merlin_formation.roots)."""
import cmath
import math
import subprocess
import sys

from hypothesis import given, settings
from hypothesis import strategies as st

from merlin_formation import roots as R

import pytest
from scipy.special import lambertw as scipy_lambertw

E1 = math.exp(-1.0)

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@settings(max_examples=2000, deadline=None)
@given(re=finite, im=st.one_of(st.just(0.0), st.just(-0.0), finite),
       k=st.integers(-6, 6))
def test_lambertw_agrees_with_scipy(re, im, k):
    z = complex(re, im)
    want = complex(scipy_lambertw(z, k))
    got = R.lambertw(z, k)
    if cmath.isnan(want):
        return                                  # scipy's own failures (e.g. the branch point)
    if not cmath.isfinite(want):                # W_k(0) = -inf for k != 0
        assert got == want
        return
    assert abs(got - want) <= 1e-12 * max(1.0, abs(want)), (z, k, got, want)
    if math.isfinite(got.real) and abs(got) < 300:
        assert abs(got * cmath.exp(got) - z) <= 1e-12 * max(1.0, abs(z))


@pytest.mark.parametrize('k', [0, -1])
def test_lambertw_branch_point_is_exact(k):
    assert R.lambertw(-E1, k) == -1.0           # scipy returns nan here
    assert cmath.isnan(complex(scipy_lambertw(-E1, k)))


@pytest.mark.parametrize('z, k, want', [
    (0.0, 0, 0.0), (1.0, 0, 0.56714329040978387), (math.e, 0, 1.0),
    (-0.5 * math.log(2), 0, -math.log(2)), (-0.5 * math.log(2), -1, -2 * math.log(2)),
])
def test_lambertw_known_values(z, k, want):
    assert R.lambertw(z, k) == pytest.approx(want, abs=1e-15)


@pytest.mark.parametrize('k, d, T', [(1.2, -0.135, 0.8), (0.5, 0.0, 0.8), (1.0, 0.5, 1.0),
                                     (4 * math.exp(-2) / 0.8, -math.exp(-2), 0.8),
                                     (2.0, -0.9, 0.3), (0.01, 0.95, 2.0)])
def test_rightmost_root_is_a_root(k, d, T):
    s = R.rightmost_root(k, d, T)
    h = s + k * cmath.exp(-s * T) - d * s * cmath.exp(-s * T)     # Eq. (3.21)
    assert abs(h) < 1e-9 * (1 + abs(s))
    assert s.imag >= 0


@pytest.mark.parametrize('bad, message', [
    ({'k': 1.0, 'd': 1.0, 'T': 0.8}, '-1 < d < 1'),
    ({'k': 1.0, 'd': -1.0, 'T': 0.8}, '-1 < d < 1'),
    ({'k': 1.0, 'd': 0.0, 'T': -1e-9}, 'T must be >= 0'),
    ({'k': math.nan, 'd': 0.0, 'T': 0.8}, 'k'),
])
def test_bad_input_names_the_bound(bad, message):
    with pytest.raises(ValueError, match=message):
        R.rightmost_root(**bad)


def test_follower_gain_check_never_loads_numpy_or_scipy():
    """The follower's start-up path (params -> gains -> roots) needs only the standard library."""
    code = ('import sys\n'
            'from merlin_formation import control, gains, params\n'
            'for d in (0.0, -0.135):\n'
            '    assert gains.check_gain("rho", 1.2, d, 0.8).stable\n'
            'print(sorted(m for m in sys.modules if m.split(".")[0] in ("numpy", "scipy")))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == '[]'


# --------------------------------------------------------------------------
# issue 11, item 16: tiny kT, the real root near 0 to a relative tolerance
# --------------------------------------------------------------------------

@pytest.mark.parametrize('kT', [1e-8, 1e-12, 1e-16, 1e-20, 1e-100, 1e-300])
@pytest.mark.parametrize('d', [-0.9, -E1 * E1, 0.5])
def test_tiny_gain_real_root_is_exact_to_relative_precision(kT, d):
    # Psi(a) = kT with Psi(a) = a (d - e^a): a = -kT/c - kT^2/c^3 + O(kT^3), c = 1 - d
    c = 1.0 - d
    series = -kT / c - kT * kT / c ** 3
    s = R.rightmost_root(kT, d, 1.0)
    assert s.imag == 0.0 and s.real < 0.0                 # stable for every kT > 0 (Thm 3.2)
    assert abs(s.real - series) <= 1e-13 * abs(series)


@pytest.mark.parametrize('kT, sign', [(1e-300, -1.0), (-1e-300, 1.0)])
def test_tiny_gain_boundary_pair_has_the_sign_of_minus_kT(kT, sign):
    # just inside (kT > 0: stable) and just outside (kT < 0: unstable, Thm 3.2) of kT = 0
    assert math.copysign(1.0, R.rightmost_root(kT, -0.135, 0.8).real) == sign


@pytest.mark.parametrize('d', [1.0 - 2.0 ** -53, 1.0 - 1e-12, 0.5])
def test_critical_point_near_d_1_solves_3_34_to_relative_precision(d):
    (a,), _ = R.critical_points(d)
    # (1 + a) e^a = d  <=>  log1p(a) + a = log(d)  (Eq. 3.34); a ~ (d - 1)/2 for d -> 1
    assert abs(math.log1p(a) + a - math.log(d)) <= 4.0 * sys.float_info.epsilon * abs(a)
