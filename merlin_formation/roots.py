"""
Rightmost characteristic root of the delayed P/PD loop, with the standard library only.

This is the part of :mod:`merlin_formation.stability` that the follower node
needs at start (:func:`merlin_formation.gains.check_gain`).  It uses
``math``/``cmath`` only, so a follower process never loads numpy or scipy:
those two add about 60 MB to a 63 MB rclpy node, beyond the 100 MB budget
per node process.  The rest of the toolkit (argument-principle counts,
charts, Lemma 3.2, time-domain checks) stays in ``stability``, which
re-exports everything here.

Symbols as in Chapter 3: ``k`` [1/s], ``d`` [-], ``T`` [s];
``h(s) = s + k e^{-sT} - d s e^{-sT}`` (3.21) and its normalized form
``g_{k,d}(z) = z + kT e^{-z} - d z e^{-z}`` (3.22) with ``z = sT``.  Every
root finder works on ``Psi(z) = kT`` with ``Psi(a) = d a - a e^a``
(Definition 3.1), since ``g_{k,d}(z) = e^{-z} (kT - Psi(z))``.
"""
import cmath
import math
import sys

from merlin_formation.model import check_finite

#: Relative tolerance (in units of the parameters) within which a point is
#: taken to *be* a degenerate point (Lambert-W branch point, Lemma 3.2
#: double root, Thm 3.5 triple root).  A double root moves by
#: ``sqrt(perturbation)``, so a point one rounding error away from it has
#: roots 1e-8 away: the closed form at the degenerate point is the honest
#: answer for inputs that were meant to be on it.
SNAP = 32.0 * sys.float_info.epsilon

#: Number of Lambert-W branches used to seed the complex roots.
N_BRANCHES = 12

#: Branch iterations before Newton takes over.
FIXED_POINT_ITERS = 8

#: Largest ``|k T|`` accepted.  Stable gains have ``0 < kT < 1.69`` (3.23);
#: beyond this the argument-principle boxes overflow double precision.
KT_MAX = 1e12

_E2 = math.exp(-2.0)
_EXPN1 = math.exp(-1.0)
_OMEGA = 0.56714329040978387299997      # W_0(1)
_NAN = complex(math.nan, math.nan)


# --------------------------------------------------------------------------
# input checks (once, where data enters)
# --------------------------------------------------------------------------

def check_kdT(k, d, T, positive_T=False):
    """``(k, d, T)`` as floats, or ValueError naming the argument and its bound."""
    k = check_finite('k', k)
    d = check_finite('d', d)
    T = check_finite('T', T)
    if not -1.0 < d < 1.0:
        raise ValueError(f'd must satisfy -1 < d < 1 (Eq. 3.23), got {d}')
    if T < 0.0 or (positive_T and T == 0.0):
        bound = '> 0' if positive_T else '>= 0'
        raise ValueError(f'delay T must be {bound} s, got {T}')
    if abs(k * T) > KT_MAX:
        raise ValueError(f'|k*T| = {abs(k * T):.6g} is above {KT_MAX:g}, the range the root '
                         'finder is verified for (stable gains have 0 < k*T < 1.69, Eq. 3.23)')
    return k, d, T


# --------------------------------------------------------------------------
# Lambert W
# --------------------------------------------------------------------------

def lambertw(z, k=0, tol=1e-8):
    """
    Branch ``k`` of the Lambert W function, ``W_k(z) e^{W_k(z)} = z``.

    A line-by-line port of ``scipy.special.lambertw`` (Halley's method from
    the same initial guesses: the branch-point series, a (3, 2) Pade
    approximant near 0 and the two-term asymptotic series), so that the
    branches agree with scipy's; ``test/test_roots.py`` checks that they do.
    Unlike scipy it returns the exact ``-1`` at the branch point
    ``z = -1/e`` for ``k = 0`` and ``k = -1`` (scipy returns NaN there, where
    Halley's step divides by ``w + 1 = 0``): that is Thm 3.4's optimum.

    Parameters
    ----------
    z : complex
        Argument.
    k : int
        Branch index.
    tol : float
        Relative step size at which Halley's iteration stops (it converges
        cubically, so the result is accurate to rounding).

    Returns
    -------
    complex
        ``nan + nan j`` if the iteration does not converge.

    """
    z = complex(z)
    if cmath.isnan(z):
        return z
    if z.real == math.inf:
        return z + 2j * math.pi * k
    if z.real == -math.inf:
        return -z + (2 * math.pi * k + math.pi) * 1j
    if z == 0:
        return z if k == 0 else complex(-math.inf, 0.0)
    if z == 1 and k == 0:
        return complex(_OMEGA, 0.0)
    if (k in (0, -1) and z.imag == 0.0
            and abs(math.e * z.real + 1.0) <= 2.0 * sys.float_info.epsilon):
        return complex(-1.0, 0.0)                   # branch point: W_0 = W_-1 = -1
    if k == 0:
        if abs(z + _EXPN1) < 0.3:
            # 2 (e z + 1) by parts: Python's complex + float would turn Im = -0.0 into +0.0
            # and put z just below the branch cut on the upper side (scipy keeps the sign)
            p = cmath.sqrt(complex(2.0 * (math.e * z.real + 1.0), 2.0 * math.e * z.imag))
            w = -1.0 + p - p * p / 3.0              # branch-point series (4.22 of Corless)
        elif -1.0 < z.real < 1.5 and abs(z.imag) < 1.0 and -2.5 * abs(z.imag) - 0.2 < z.real:
            w = (z * ((12.85106382978723404255 * z + 12.34042553191489361902) * z + 1.0)
                 / ((32.53191489361702127660 * z + 14.34042553191489361702) * z + 1.0))
        else:
            w = _lambertw_asy(z, k)
    elif k == -1 and abs(z) <= _EXPN1 and z.imag == 0.0 and z.real < 0.0:
        w = complex(math.log(-z.real), 0.0)
    else:
        w = _lambertw_asy(z, k)
    try:
        for _ in range(100):                        # Halley's method (5.9 of Corless)
            if w.real >= 0.0:                       # arranged to avoid overflow in exp
                wewz = w - z * cmath.exp(-w)
                wn = w - wewz / (w + 1.0 - (w + 2.0) * wewz / (2.0 * w + 2.0))
            else:
                ew = cmath.exp(w)
                wew = w * ew
                wewz = wew - z
                wn = w - wewz / (wew + ew - (w + 2.0) * wewz / (2.0 * w + 2.0))
            if abs(wn - w) <= tol * abs(wn):
                return wn
            w = wn
    except (OverflowError, ZeroDivisionError, ValueError):
        pass
    return _NAN


def _lambertw_asy(z, k):
    w = cmath.log(z) + 2j * math.pi * k             # two terms of the asymptotic series
    return w - cmath.log(w)


# --------------------------------------------------------------------------
# real roots: Psi(a) = kT on the monotone pieces of Psi
# --------------------------------------------------------------------------

def _psi(a, d):
    # Definition 3.1, real a: d a - a e^a = a ((d - 1) - expm1(a)), exact near a = 0, d = 1
    return a * ((d - 1.0) - math.expm1(a))


def critical_points(d):
    """
    Real ``a`` with ``Psi'(a) = 0``, i.e. ``(1 + a) e^a = d`` (also Eq. 3.34).

    ``a = W_j(d e) - 1``.  Returns ``(points, inflection)``; ``inflection`` is
    True at ``d = -e^-2`` where the two merge at ``a = -2``.
    """
    x = d * math.e
    if d > 0.0:
        return [_polish_critical(lambertw(x, 0).real - 1.0, d)], False
    if d == 0.0:
        return [-1.0], False
    if abs(d / _E2 + 1.0) <= SNAP:
        return [-2.0], True                  # branch point of W: double critical point
    if x < -_EXPN1:
        return [], False
    return [lambertw(x, -1).real - 1.0, lambertw(x, 0).real - 1.0], False


def _polish_critical(a, d):
    """
    Newton on ``log(1 + a) + a = log d`` (the log of (3.34)), for ``d > 0``.

    ``a = W_0(d e) - 1`` is accurate to rounding in ``W`` but not relative to
    ``a`` itself when ``d`` is near 1 (``a ~ (d - 1)/2``); in this form
    ``log1p`` keeps the small ``a`` exact.
    """
    target = math.log1p(d - 1.0) if d > 0.5 else math.log(d)
    for _ in range(3):
        if not a > -1.0:
            break
        step = (math.log1p(a) + a - target) / (1.0 / (1.0 + a) + 1.0)
        a -= step
        if abs(step) <= sys.float_info.epsilon * abs(a):
            break
    return a


def _bisect(f, lo, hi, df=None):
    """
    Root of ``f`` in ``[lo, hi]``, where ``f`` changes sign, to a relative ``4 eps``.

    The tolerance is relative (``4 eps |a|``, floored at the smallest normal
    float), because the root of (3.22) near 0 is ``a ~ -kT/(1 - d)``: an
    absolute tolerance would leave its sign to chance for ``kT < 1e-15``.
    A bracket that straddles 0 is first split at 0.  With the derivative
    ``df`` the result is polished by safeguarded Newton steps (kept only
    while they stay in the bracket and reduce ``|f|``).
    """
    f_lo = f(lo)
    if lo < 0.0 < hi:
        f_0 = f(0.0)
        if f_0 == 0.0:
            return 0.0
        if (f_0 < 0.0) == (f_lo < 0.0):
            lo, f_lo = 0.0, f_0
        else:
            hi = 0.0
    tiny = sys.float_info.min
    while hi - lo > 4.0 * sys.float_info.epsilon * max(abs(lo), abs(hi)) + tiny:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            break                                   # adjacent floats
        f_mid = f(mid)
        if f_mid == 0.0:
            return mid
        if (f_mid < 0.0) == (f_lo < 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    a = 0.5 * (lo + hi)
    if df is None:
        return a
    f_a = f(a)
    for _ in range(3):                              # Newton polish inside [lo, hi]
        slope = df(a)
        if f_a == 0.0 or slope == 0.0 or not math.isfinite(slope):
            break
        b = a - f_a / slope
        if not lo <= b <= hi:
            break
        f_b = f(b)
        if not abs(f_b) < abs(f_a):
            break
        a, f_a = b, f_b
    return a


def _real_roots(kap, d):
    """
    Real roots of (3.22) as ``[(a, multiplicity)]``, solving ``Psi(a) = kT``.

    ``Psi`` is monotone between its critical points, so each piece holds at
    most one root, bracketed and found by bisection.  A critical point where
    ``Psi = kT`` (to :data:`SNAP`) is a double root (triple at the inflection
    ``d = -e^-2``, ``a = -2``).
    """
    crit, inflection = critical_points(d)
    # relative to the parameters: kT moves by SNAP |kT|, and Psi(c) by SNAP |c d| when d
    # does (dPsi/dd = c at a critical point); an absolute floor would take kT = 1e-16 to be
    # the double root Psi(c) = 3e-33 of d = 1 - 1e-16
    roots = [(c, 3 if inflection else 2) for c in crit
             if abs(kap - _psi(c, d)) <= SNAP * (abs(kap) + abs(c * d))]

    def f(a):
        # Psi(a) - kT = a (d - e^a) - kT, with d - e^a = (d - 1) - expm1(a): no cancellation
        # near a = 0, where the root is ~ -kT/(1 - d) for small kT (Definition 3.1)
        return a * ((d - 1.0) - math.expm1(min(a, 700.0))) - kap

    def df(a):
        return (d - 1.0) - math.expm1(min(a, 700.0)) - a * math.exp(min(a, 700.0))  # Psi'(a)

    def sign_at(a):
        if a == math.inf:
            return -1.0                                      # Psi(+inf) = -inf
        if a == -math.inf:                                   # Psi ~ d a, or -a e^a -> 0+
            return -math.copysign(1.0, d) if d != 0.0 else -math.copysign(1.0, kap)
        return math.copysign(1.0, f(a))

    def finite(a, towards, s):
        step = 1.0                                           # walk out until f has sign s
        while True:
            b = towards + math.copysign(step, a)
            if not math.isfinite(b):
                return None                                  # the root is beyond the floats
            if math.copysign(1.0, f(b)) == s:
                return b
            towards, step = b, 2.0 * step

    edges = [-math.inf] + ([] if inflection else list(crit)) + [math.inf]
    for lo, hi in zip(edges[:-1], edges[1:]):
        if any(lo <= q <= hi for q, _ in roots):
            continue          # Psi is monotone on the piece and equals kT at its multiple root
        s_lo, s_hi = sign_at(lo), sign_at(hi)
        if s_lo == s_hi:
            continue
        if not math.isfinite(lo):
            lo = finite(lo, hi if math.isfinite(hi) else 0.0, s_lo)
        if lo is not None and not math.isfinite(hi):
            hi = finite(hi, lo, s_hi)
        if lo is None or hi is None:
            continue               # e.g. d = -1e-320: Psi(a) = kT only at |a| ~ kT/|d| > 1e308
        roots.append((_bisect(f, lo, hi, df), 1))
    return roots


# --------------------------------------------------------------------------
# all dominant roots, normalized
# --------------------------------------------------------------------------

def _newton(zs, kap, d, iters=8):
    """Newton on ``F(z) = Psi(z) - kT`` (same roots as (3.22)); NaN where it diverges."""
    out = []
    for z in zs:
        try:
            for _ in range(iters):
                ez = cmath.exp(z)
                z = z - (d * z - z * ez - kap) / (d - (1.0 + z) * ez)
        except (OverflowError, ZeroDivisionError, ValueError):
            z = _NAN
        out.append(z)
    return out


def residual(z, kap, d):
    """``|Psi(z) - kT|`` relative to the size of its terms (``inf`` on overflow)."""
    try:
        zez = z * cmath.exp(z)
    except OverflowError:
        return math.inf
    return abs(d * z - zez - kap) / (abs(kap) + abs(d * z) + abs(zez) + 1e-300)


def _is_root(z, kap, d):
    return cmath.isfinite(z) and residual(z, kap, d) < 1e-10


def _complex_seeds(kap, d, crit):
    """Return starting points near the merging real roots at the critical points of Psi."""
    seeds = []
    for c, inflection in crit:
        dev = kap - _psi(c, d)
        if inflection:                                   # Psi''(-2) = 0, Psi'''(-2) = -e^-2
            r = complex(6.0 * dev / -_E2) ** (1.0 / 3.0)
            w = [r * cmath.exp(2j * math.pi * j / 3) for j in range(3)]
        else:
            r = cmath.sqrt(complex(2.0 * dev / (-(2.0 + c) * math.exp(c)), 0.0))
            w = [r, -r]
        seeds.extend(c + x for x in w)
    return seeds


def roots_normalized(kap, d, n_branches=N_BRANCHES):
    """
    Dominant roots of (3.22) with ``Im >= 0``: ``(roots, multiplicities)``, rightmost first.

    ``d = 0``: Lambert W, ``z = W_n(-kT)`` (3.14).  ``d != 0``: the branch
    iteration ``z <- W_n(d z - kT)`` (from ``z e^z = d z - kT``) seeded with
    the ``d = 0`` roots, the real roots from the monotone pieces of ``Psi``,
    and seeds at merging roots; everything is polished by Newton and kept
    only when its residual is small.
    """
    if kap == 0.0:
        roots = [(0j, 1)]
        if d != 0.0:
            arg = math.pi if d < 0.0 else 2.0 * math.pi
            roots += [(complex(math.log(abs(d)), arg + 2.0 * math.pi * j), 1)
                      for j in range(n_branches)]
        return _sort_roots(roots)
    if d == 0.0:
        if abs(math.e * kap - 1.0) <= SNAP:               # branch point: double root -1
            base, branches = [(-1.0 + 0j, 2)], range(1, n_branches)
        else:
            base, branches = [], range(-1, n_branches)
        z = [lambertw(complex(-kap, 0.0), n) for n in branches]   # Eq. (3.14), normalized
        z = _newton(z, kap, 0.0, iters=2)
        return _sort_roots(base + [(w, 1) for w in z if _is_root(w, kap, 0.0)])
    # neutral case
    branches = range(n_branches)
    z = [lambertw(complex(-kap, 0.0), n) for n in branches]
    for _ in range(FIXED_POINT_ITERS):
        z = [lambertw(d * w - kap, n) for w, n in zip(z, branches)]
    crit_pts, inflection = critical_points(d)
    z = _newton(z + _complex_seeds(kap, d, [(c, inflection) for c in crit_pts]), kap, d)
    cands = [(complex(a, 0.0), m) for a, m in _real_roots(kap, d)]
    for w in z:
        if not _is_root(w, kap, d):
            continue
        w = complex(w.real, abs(w.imag))
        if abs(w.imag) < 1e-9 * (1.0 + abs(w)):
            continue                                     # real roots come from Psi exactly
        cands.append((w, 1))
    return _sort_roots(cands)


def _sort_roots(cands):
    """Deduplicate and sort rightmost first; ties in the real part: smaller imag first."""
    out = []
    for z, m in sorted(cands, key=lambda c: (-c[1], abs(c[0].imag))):
        z = complex(z.real, abs(z.imag))
        if all(abs(z - q) > 1e-8 * (1.0 + abs(z)) for q, _ in out):
            out.append((z, m))
    out.sort(key=lambda c: (-round(c[0].real, 12), c[0].imag))
    return [z for z, _ in out], [m for _, m in out]


def rightmost_normalized(kap, d):
    """``(z, attained, multiplicity)``: rightmost root of (3.22), or the chain supremum."""
    roots, mult = roots_normalized(kap, d)
    best, m = roots[0], mult[0]
    if d != 0.0:
        L = math.log(abs(d))
        if best.real < L - 1e-12 * max(1.0, abs(L)):
            return complex(L, math.pi if d < 0.0 else 2.0 * math.pi), False, 0
    return best, True, m


def rightmost_root(k, d, T):
    """
    Rightmost characteristic root of ``h(s) = s + k e^{-sT} - d s e^{-sT}`` (3.21).

    Parameters
    ----------
    k : float
        Proportional gain [1/s] (any real; ``k <= 0`` is unstable, Thm 3.2).
    d : float
        Derivative gain [-], ``|d| < 1``.
    T : float
        Delay [s], ``>= 0``.

    Returns
    -------
    complex
        The root ``s`` [1/s] with the largest real part, ``imag >= 0``.

        * ``d == 0``: ``s = W_0(-kT) / T`` (Lambert W, (3.14)); at the branch
          point ``kT = e^-1`` the double root ``-1/T`` exactly.
        * ``d != 0`` (neutral): the real parts of a chain of roots tend to
          ``ln|d| / T``, so the supremum of the real parts is
          ``max(ln|d|/T, largest isolated root)``.  If an isolated root
          attains it, that root is returned (the real one when several share
          the real part, e.g. the Lemma 3.2 points); otherwise
          ``complex(ln|d|/T, pi/T)`` -- the supremum, with the imaginary
          part of the first member of the chain ``e^{sT} ~ d < 0``.  For
          real gains the supremum is in fact always attained: since
          ``Psi(ln|d|) = 2 d ln|d|``, ``kT < 2 d ln|d|`` puts a real root
          right of ``ln|d|``, and for ``kT > 2 d ln|d|`` (always when
          ``d > 0``) the chain approaches ``ln|d|`` from the right
          (``Re z_n - ln|d| ~ kT (kT - 2 d ln|d|) / (2 d^2 Im(z_n)^2)``);
          the fallback only guards against numerical failure.
        * ``T == 0``: ``-k / (1 - d)``.

    Notes
    -----
    Closed form for ``d == 0``; for ``d != 0``, Lambert-W branch iteration
    plus Newton and an exact real-root bracket of ``Psi(a) = kT`` (timing:
    ``bench/bench_stability.py``).  The argument-principle check that no
    root lies further right is :func:`merlin_formation.stability.verify_rightmost`.

    """
    k, d, T = check_kdT(k, d, T)
    if T == 0.0:
        return complex(-k / (1.0 - d), 0.0)
    z, _, _ = rightmost_normalized(k * T, d)
    return complex(z.real / T, z.imag / T)  # s = z / T
