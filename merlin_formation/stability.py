"""
Characteristic roots, stability charts, optimal gains and internal dynamics (Sections 3.4-3.6).

This is the toolkit behind ``merlin tune``.  The rightmost-root finder
(:func:`rightmost_root`) lives in :mod:`merlin_formation.roots`, numpy-free,
because the follower's start-up check (:func:`merlin_formation.gains.check_gain`)
calls it too; it is re-exported here.  The
closed-form regions (3.15)/(3.23) and the optimal gains of Thm 3.4/3.5 live
in :mod:`merlin_formation.gains` and are reused here.

Symbols follow Chapter 3 of the dissertation:

* ``k`` [1/s] proportional gain, ``d`` [-] derivative gain, ``T`` [s] delay;
* ``h(s) = s + k e^{-sT} - d s e^{-sT}`` (3.21), roots ``s`` [1/s];
* ``g_{k,d}(z) = z + k e^{-z} - d z e^{-z}`` (3.22) is the normalized form:
  ``z = sT`` and ``k -> kT``; functions with a ``kT`` argument work in
  these normalized units;
* ``Psi(a) = d a - a e^a`` (Definition 3.1).  Multiplying (3.22) by ``e^z``
  gives ``g_{k,d}(z) = e^{-z} (kT - Psi(z))``, so the roots of (3.22) are
  exactly the solutions of ``Psi(z) = kT`` with ``Psi`` continued to complex
  ``z``; every root finder below works on that form.

For ``d != 0`` the equation is neutral: its roots include a chain whose real
parts tend to ``ln|d| / T`` (:func:`chain_abscissa`).  Taking moduli in
``z e^z = d z - kT`` gives, for every root ``z = a + ib``, the identity
``|z|^2 (e^{2a} - d^2) = kT (kT - 2 d a)``: roots right of ``ln|d|`` are
confined to a box that the argument-principle counts use.

Inputs are checked once where they enter (the public functions); the
private ``_`` functions trust them.
"""
from dataclasses import dataclass
import math

from merlin_formation import gains
from merlin_formation.model import check_finite, wrap
from merlin_formation.roots import check_kdT as _check_kdT
from merlin_formation.roots import critical_points as _critical_points
from merlin_formation.roots import N_BRANCHES, rightmost_root, SNAP  # noqa: F401 (re-exported)
from merlin_formation.roots import residual as _residual
from merlin_formation.roots import rightmost_normalized as _rightmost_normalized
from merlin_formation.roots import roots_normalized as _roots_normalized

import numpy as np
from scipy import optimize
from scipy.integrate import cumulative_simpson


# --------------------------------------------------------------------------
# input checks (once, where data enters)
# --------------------------------------------------------------------------

def _check_d(d):
    d = check_finite('d', d)
    if not -1.0 < d < 1.0:
        raise ValueError(f'd must satisfy -1 < d < 1 (Eq. 3.23), got {d}')
    return d


def _check_T(T):
    T = check_finite('T', T)
    if T <= 0.0:
        raise ValueError(f'delay T must be > 0 s, got {T}')
    return T


# --------------------------------------------------------------------------
# quasi-polynomials and curves
# --------------------------------------------------------------------------

def h(s, k, d, T):
    """
    Characteristic quasi-polynomial of the PD loop (3.20).

    ``h_{T,k,d}(s) = s + k e^{-sT} - d s e^{-sT}``, Eq. (3.21).

    Parameters
    ----------
    s : complex or array_like
        Laplace variable [1/s].
    k, d, T : float
        Gain [1/s], derivative gain [-], delay [s].

    """
    s = np.asarray(s, dtype=complex)
    e = np.exp(-s * T)
    return s + k * e - d * s * e  # Eq. (3.21)


def g(z, kT, d):
    """
    Evaluate the normalized characteristic function ``g_{k,d}(z)``, Eq. (3.22).

    ``g_{k,d}(z) = z + k e^{-z} - d z e^{-z}``.

    ``kT`` is the normalized gain (the ``k`` of (3.22)).  ``g(Ts) = T h(s)``.
    """
    z = np.asarray(z, dtype=complex)
    return z + (kT - d * z) * np.exp(-z)  # Eq. (3.22)


def psi(a, d):
    """
    Curve Psi of Definition 3.1: ``k(a) = d a - a e^a`` (normalized ``kT``).

    A real ``a`` is a root of (3.22) exactly when ``kT = Psi(a)``; for complex
    ``a`` the same holds (see the module docstring).
    """
    a = np.asarray(a)
    return a * ((d - 1.0) - np.expm1(a))  # Definition 3.1: d a - a e^a, exact near a = 0, d = 1


def _dpsi(z, d):
    return d - (1.0 + z) * np.exp(z)  # d Psi / dz


def chain_abscissa(d, T=1.0):
    """
    ``ln|d| / T`` [1/s]: the real part the neutral root chain tends to.

    For large ``|s|``, (3.21) reduces to ``e^{sT} = d``; ``-inf`` for ``d == 0``
    (retarded case, no chain).
    """
    d = check_finite('d', d)
    T = _check_T(T)
    return -math.inf if d == 0.0 else math.log(abs(d)) / T


def phi_curve(d, b_max=4.0 * math.pi, a_range=(-6.0, 1.0), n_b=400, n_a=500):
    """
    Points of the curve Phi of Definition 3.1 (roots with ``b != 0``).

    For each ``b`` on a grid in ``(0, b_max]``, Eq. (3.29)
    ``0 = d b - e^a b cos(b) - e^a a sin(b)`` is solved for every ``a`` in
    ``a_range`` (bracketed on a grid, refined with :func:`scipy.optimize.brentq`),
    and ``k`` follows from Eq. (3.28) ``k = d a + e^a b sin(b) - e^a a cos(b)``.

    Returns
    -------
    k, a, b : ndarray
        Normalized gain ``kT``, real part ``a`` and imaginary part ``b`` of a
        root ``a + ib`` of (3.22) for ``(kT, d)``; sorted by ``b``.

    """
    d = _check_d(d)
    b = np.linspace(b_max / n_b, b_max, n_b)
    a = np.linspace(a_range[0], a_range[1], n_a)

    def f29(aa, bb):
        return d * bb - np.exp(aa) * (bb * np.cos(bb) + aa * np.sin(bb))  # Eq. (3.29)

    F = f29(a[:, None], b[None, :])
    ks, as_, bs = [], [], []
    for j, bj in enumerate(b):
        col = F[:, j]
        for i in np.nonzero(np.signbit(col[:-1]) != np.signbit(col[1:]))[0]:
            ai = optimize.brentq(f29, a[i], a[i + 1], args=(bj,), xtol=1e-13)
            # Eq. (3.28)
            ks.append(d * ai + math.exp(ai) * (bj * math.sin(bj) - ai * math.cos(bj)))
            as_.append(ai)
            bs.append(bj)
    return np.array(ks), np.array(as_), np.array(bs)


def dominant_roots(k, d, T, count=6):
    """
    Return the ``count`` rightmost isolated roots of (3.21) [1/s], ``imag >= 0``.

    Rightmost first.

    Conjugates are not listed.  For ``d != 0`` the chain of roots beyond
    these tends to ``ln|d|/T`` (:func:`chain_abscissa`).
    """
    k, d, T = _check_kdT(k, d, T, positive_T=True)
    roots, _ = _roots_normalized(k * T, d, n_branches=max(N_BRANCHES, count + 2))
    return np.array(roots[:count]) / T


# --------------------------------------------------------------------------
# argument-principle counts
# --------------------------------------------------------------------------

def _root_box(kap, d, sigma):
    """
    ``(X, Y)``: every root of (3.22) with ``Re z >= sigma`` has ``Re z < X``, ``|Im z| < Y``.

    From ``|z|^2 (e^{2a} - d^2) = kT (kT - 2 d a)`` for a root ``a + ib``
    (``sigma > ln|d|``): on each grid interval ``[a_i, a_i+1]`` the right-hand
    side is linear and ``e^{2a} - d^2`` increasing, which bounds ``b^2 =
    |z|^2 - a^2`` from above.  Beyond ``A`` no root can exist because
    ``(kT^2 + 2|d kT| a) / (e^{2a} - d^2) < a^2`` there.  Vectorized in ``kap``.
    """
    kap = np.atleast_1d(np.asarray(kap, float))
    ak = np.abs(kap)
    A = max(sigma, 1.0)
    while np.any((ak ** 2 + 2 * abs(d) * ak * A) / (math.exp(2 * A) - d * d) >= A * A):
        A += 1.0
    if d == 0.0:
        a = np.linspace(sigma, A, 300)
    else:
        L = math.log(abs(d))
        a = L + np.geomspace(sigma - L, A - L, 300)
        a[0] = sigma
    num = kap[:, None] * (kap[:, None] - 2.0 * d * a[None, :])
    hi_num = np.maximum(num[:, :-1], num[:, 1:])
    den = np.exp(2.0 * a[:-1]) - d * d
    lo_sq = np.where((a[:-1] <= 0.0) & (a[1:] >= 0.0), 0.0, np.minimum(a[:-1] ** 2, a[1:] ** 2))
    b2 = hi_num / den[None, :] - lo_sq[None, :]
    possible = b2 >= 0.0
    Y = np.sqrt(np.max(np.where(possible, b2, 0.0), axis=1)) + 0.5
    last = np.where(possible, a[None, 1:], sigma)
    X = np.max(last, axis=1) + 0.5
    return X, Y


def _box_path(sigma, X, Y, step):
    """Upper half of the rectangle boundary: ``X -> X+iY -> sigma+iY -> sigma``."""
    def seg(p, q):
        n = max(2, int(math.ceil(abs(q - p) / step)) + 1)
        return p + (q - p) * np.linspace(0.0, 1.0, n)[:-1]
    return np.concatenate([seg(X + 0j, X + 1j * Y), seg(X + 1j * Y, sigma + 1j * Y),
                           seg(sigma + 1j * Y, sigma + 0j), [sigma + 0j]])


def _count_right(kap, d, sigma, step=0.1, max_rounds=40):
    """
    Count the roots of (3.22) with ``Re z > sigma`` (with multiplicity).

    Argument principle on the rectangle of :func:`_root_box`, using the
    conjugate symmetry (winding = 2 x the change of arg along the upper half).
    The path is refined until every step of ``arg g`` is below ``pi/4``.
    """
    X, Y = _root_box(kap, d, sigma)
    z = _box_path(sigma, float(X[0]), float(Y[0]), step)
    for _ in range(max_rounds):
        G = g(z, kap, d)
        if not np.all(np.isfinite(G) & (G != 0.0)):
            raise ArithmeticError(f'a root lies on the line Re z = {sigma}: count undefined')
        inc = np.angle(G[1:] / G[:-1])
        big = np.nonzero(np.abs(inc) > np.pi / 4)[0]
        if big.size == 0:
            break
        z = np.insert(z, big + 1, 0.5 * (z[big] + z[big + 1]))
    else:
        raise ArithmeticError('argument-principle path did not resolve')
    total = inc.sum() / np.pi
    n = int(round(total))
    if abs(total - n) > 0.05:
        raise ArithmeticError(f'non-integer winding {total:.3f}')
    return n


def count_roots_right(k, d, T, sigma=0.0):
    """
    Count the roots of (3.21) with ``Re s > sigma`` [1/s], with multiplicity.

    Argument principle on a rectangle that provably contains every root
    right of ``sigma`` (see the module docstring).  ``sigma`` must lie right
    of the neutral chain, ``sigma > ln|d| / T``: left of it there are
    infinitely many roots.

    Raises
    ------
    ValueError
        If ``sigma <= ln|d|/T``.
    ArithmeticError
        If a root lies on ``Re s = sigma`` (the count is undefined there).

    """
    k, d, T = _check_kdT(k, d, T, positive_T=True)
    sigma = check_finite('sigma', sigma)
    if d != 0.0 and sigma * T <= math.log(abs(d)):
        raise ValueError(f'sigma = {sigma} 1/s must be > ln|d|/T = {math.log(abs(d)) / T:.6g} 1/s '
                         '(infinitely many roots to its right)')
    return _count_right(k * T, d, sigma * T)


@dataclass(frozen=True)
class RootReport:
    """
    Rightmost root of (3.21) together with its verification.

    ``rightmost`` is what :func:`rightmost_root` returns; ``supremum`` its
    real part; ``attained`` False when the supremum is the chain abscissa
    ``ln|d|/T`` and no isolated root reaches it.  ``multiplicity`` is known
    exactly only at the degenerate points (2 or 3), else 1 (0 when not
    attained).  ``n_right`` is the argument-principle count of roots with
    ``Re s > supremum + margin`` (must be 0), ``n_near`` the count right of
    ``supremum - margin`` (``None`` when that line is left of the chain).
    """

    k: float
    d: float
    T: float
    rightmost: complex
    supremum: float
    attained: bool
    multiplicity: int
    chain_abscissa: float
    roots: tuple
    residual: float
    margin: float
    n_right: int
    n_near: object
    verified: bool


def verify_rightmost(k, d, T, count=6, margin=1e-6):
    """
    Rightmost root plus the other dominant roots, each verified.

    Every listed root must have a relative residual below 1e-9, the
    argument-principle count right of ``supremum + margin/T`` must be zero,
    and right of ``supremum - margin/T`` it must be at least the multiplicity
    of the rightmost root (when that line is right of the chain).  Next to a
    multiple root ``g`` is too flat to count on a line ``1e-6`` away; the
    offset then grows tenfold, up to ``1000 margin`` (reported in
    ``RootReport.margin``).

    Returns
    -------
    RootReport

    """
    k, d, T = _check_kdT(k, d, T, positive_T=True)
    kap = k * T
    roots, mult = _roots_normalized(kap, d, n_branches=max(N_BRANCHES, count + 2))
    z, attained, m = _rightmost_normalized(kap, d)
    listed = np.array(roots[:count])
    res = max((_residual(z, kap, d) for z in roots[:count]), default=0.0)
    L = math.log(abs(d)) if d != 0.0 else -math.inf
    for off in margin * 10.0 ** np.arange(4):
        # near a multiple root g is flat (|g| ~ off^m rounds to 0): widen the offset
        try:
            n_right = _count_right(kap, d, z.real + off)
            break
        except ArithmeticError:
            continue
    else:
        raise ArithmeticError(f'argument-principle count failed near Re z = {z.real}')
    n_near = None
    if z.real - off > L and attained:
        try:
            n_near = _count_right(kap, d, z.real - off)
        except ArithmeticError:
            n_near = None
    ok = res < 1e-9 and n_right == 0 and (n_near is None or n_near >= max(m, 1))
    return RootReport(k, d, T, complex(z.real / T, z.imag / T), z.real / T, attained, m,
                      L / T, tuple(listed / T), res, off / T, n_right, n_near, bool(ok))


def root_count_chart(kT, d, sigma=0.0, step=0.1):
    """
    Root counts of (3.22) right of ``Re z = sigma`` on a ``(d, kT)`` grid (Fig. 3.8).

    Parameters
    ----------
    kT : array_like, shape (n,)
        Normalized gains.
    d : array_like, shape (m,)
        Derivative gains, ``|d| < 1`` and ``sigma > ln|d|``.
    sigma : float
        Abscissa of the line ``Re z = sigma`` right of which roots are counted.
    step : float
        Largest spacing of the vectorized path's points along the box edges.

    Returns
    -------
    ndarray of int, shape (m, n)
        ``counts[i, j]`` = number of roots with ``Re z > sigma`` at
        ``(kT[j], d[i])``; 0 is the stable region (3.23) for ``sigma = 0``.

    Notes
    -----
    Vectorized over ``kT``: one path per row of ``d`` (the union of the
    boxes), fixed step; points whose winding is not clearly an integer
    or whose path is too coarse are recounted with the adaptive path.

    """
    kT = np.asarray(kT, float).ravel()
    d = np.asarray(d, float).ravel()
    for name, arr in (('kT', kT), ('d', d)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'{name} must be finite')
    if np.any(np.abs(d) >= 1.0):
        raise ValueError('d must satisfy -1 < d < 1 (Eq. 3.23)')
    sigma = check_finite('sigma', sigma)
    counts = np.empty((d.size, kT.size), dtype=int)
    for i, di in enumerate(d):
        if di != 0.0 and sigma <= math.log(abs(di)):
            raise ValueError(f'sigma = {sigma} must be > ln|d| = {math.log(abs(di)):.6g}')
        X, Y = _root_box(kT, di, sigma)
        z = _box_path(sigma, float(X.max()), float(Y.max()), step)
        with np.errstate(all='ignore'):
            G = kT[:, None] * np.exp(-z)[None, :] + (z - di * z * np.exp(-z))[None, :]
            inc = np.angle(G[:, 1:] / G[:, :-1])
        total = inc.sum(axis=1) / np.pi
        n = np.rint(total)
        bad = ((np.abs(inc).max(axis=1) > np.pi / 2) | (np.abs(total - n) > 0.05)
               | ~np.isfinite(total))
        counts[i] = n.astype(int)
        for j in np.nonzero(bad)[0]:
            try:
                counts[i, j] = _count_right(kT[j], di, sigma)
            except ArithmeticError:
                counts[i, j] = -1               # a root on the line: boundary point
    return counts


# --------------------------------------------------------------------------
# regions, margins, Lemma 3.2 and the optimal gains
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Margins:
    """
    Distance of ``(k, d, T)`` to the boundary of (3.15)/(3.23).

    ``relative`` is :func:`merlin_formation.gains.margin` (``1 - kT/bound``);
    ``k_max`` [1/s] and ``delay_max`` [s] are the largest gain and delay
    that keep the point inside; ``decay_rate`` [1/s] is ``-Re`` of the
    rightmost root (the stability exponent ``-lambda_0`` of Thm 3.4/3.5).
    """

    in_region: bool
    kT: float
    kT_bound: float
    relative: float
    k_max: float
    delay_max: float
    decay_rate: float


def margins(k, d, T):
    """
    Margins to the stability boundary, Eq. (3.15) (``d == 0``) or (3.23).

    Reuses :func:`merlin_formation.gains.in_region` and
    :func:`merlin_formation.gains.margin`.
    """
    k, d, T = _check_kdT(k, d, T)
    bound = gains.kt_bound(d)
    k_max = bound / T if T > 0.0 else math.inf        # [1/s]
    delay_max = bound / k if k > 0.0 else 0.0         # [s]
    return Margins(gains.in_region(k, d, T), k * T, bound, gains.margin(k, d, T),
                   k_max, delay_max, -rightmost_root(k, d, T).real)


@dataclass(frozen=True)
class Intersection:
    """
    An intersection ``(k, a)`` of Psi and Phi (Lemma 3.2), normalized (``k = kT``).

    ``b`` is the imaginary part of the complex root there (0 for the
    ``b = 0`` case); ``case`` is ``'b=0'`` (Eqs. (3.33)-(3.34)), ``'b!=0'``
    (``a = ln(-d)``, ``k = 2 d ln(-d)``) or ``'b in 2piZ'`` (``a = ln d``,
    ``k = 0``).
    """

    k: float
    a: float
    b: float
    case: str


def _lemma_b(L):
    """
    Smallest ``b > 0`` with ``-L (1 - cos b) = b sin b`` (3.35), ``b`` not in ``2 pi Z``.

    With ``t = b/2`` it reads ``tan t = 2 t / |L|``; the first solution lies
    in ``(0, pi/2)`` if ``|L| < 2``, else in ``(pi, 3 pi / 2)``.  For
    ``|L| -> 0`` (``d -> -1``) it tends to ``pi/2`` as ``pi/2 - u`` with
    ``u ~ |L|/pi``: there it is solved for ``u`` (``cos u = c (pi/2 - u) sin u``),
    which a bracket in ``t`` cannot resolve once ``u < 1e-12``.
    """
    c = 2.0 / abs(L)
    if c > 1e6:
        u = optimize.brentq(lambda u: math.cos(u) - c * (0.5 * math.pi - u) * math.sin(u),
                            0.0, 0.5, xtol=1e-300, rtol=4.0 * np.finfo(float).eps)
        return math.pi - 2.0 * u
    lo, hi = (1e-9, math.pi / 2 - 1e-12) if c > 1.0 else (math.pi + 1e-12, 1.5 * math.pi - 1e-12)
    t = optimize.brentq(lambda t: math.sin(t) - c * t * math.cos(t), lo, hi, xtol=1e-15)
    return 2.0 * t


def intersections(d):
    """
    All intersection points of Psi and Phi for ``d`` (Lemma 3.2), normalized.

    * ``b = 0``: ``0 = 1 + a - d e^{-a}`` (3.34), i.e. ``a = W_j(d e) - 1``,
      and ``k = d a - a e^a`` (3.33); real only for ``d >= -e^-2``.
    * ``b != 0``, ``d < 0``: ``a = ln(-d)``, ``k = 2 d ln(-d)``.
    * ``b in 2 pi Z``, ``d > 0``: ``a = ln d``, ``k = 0``.
    """
    d = _check_d(d)
    pts = []
    crit, inflection = _critical_points(d)
    for a in crit:
        pts.append(Intersection(float(psi(a, d)), a, 0.0, 'b=0'))     # Eqs. (3.33)-(3.34)
    if d < 0.0:
        L = math.log(-d)
        pts.append(Intersection(2.0 * d * L, L, _lemma_b(L), 'b!=0'))  # Lemma 3.2 (b != 0)
    elif d > 0.0:
        pts.append(Intersection(0.0, math.log(d), 2.0 * math.pi, 'b in 2piZ'))
    return sorted(pts, key=lambda p: -p.a)


def optimal_k(d, T=1.0):
    """
    Gain that minimizes the rightmost real part for a given ``d`` (Lemma 3.2, Thm 3.3).

    ``min_k a~(kT, d) = max_i a_i`` over the intersections with ``k_i > 0``:
    ``a = W_0(d e) - 1`` for ``d >= -e^-2`` (3.33)-(3.34), otherwise
    ``a = ln(-d)``, ``k = 2 d ln(-d) / T``.

    Returns
    -------
    k : float
        Optimal gain [1/s].
    lambda0 : float
        The smallest stability exponent ``a / T`` [1/s] (Thm 3.4/3.5).

    """
    d = _check_d(d)
    T = _check_T(T)
    best = max((p for p in intersections(d) if p.k > 0.0), key=lambda p: p.a)
    return best.k / T, best.a / T


def optimal_p(T):
    """Thm 3.4: ``k = e^-1/T``, ``lambda0 = -1/T`` (:func:`merlin_formation.gains.optimal_p`)."""
    return gains.optimal_p(T)


def optimal_pd(T):
    """
    Thm 3.5: ``k = 4 e^-2/T``, ``d = -e^-2``, ``lambda0 = -2/T``.

    From :func:`merlin_formation.gains.optimal_pd`.
    """
    return gains.optimal_pd(T)


def rightmost_curve(kT, d):
    """``a~(kT, d)``: real part of (3.22)'s rightmost root over ``kT`` (Fig. 3.10, Thm 3.3)."""
    d = _check_d(d)
    kT = np.asarray(kT, float)
    if not np.all(np.isfinite(kT)):
        raise ValueError('kT must be finite')
    return np.array([_rightmost_normalized(float(x), d)[0].real
                     for x in kT.ravel()]).reshape(kT.shape)


# --------------------------------------------------------------------------
# time-domain check: method of steps
# --------------------------------------------------------------------------

def _simpson_matrix(m):
    """``W`` with ``(f @ W)[j] = int_0^{t_j} f`` (cumulative Simpson, ``m+1`` points, step 1)."""
    return cumulative_simpson(np.eye(m + 1), dx=1.0, axis=0, initial=0.0).T


def _method_of_steps(rate, x0, T, m, n_delays, stop=None, record=False, check_every=20):
    """
    Integrate ``x'(t) = rate(x(t-T), x'(t-T))`` from the constant history ``x = x0``, ``x' = 0``.

    Both equations integrated here, (3.20) and (3.41), have a right-hand side
    that only involves delayed values, so on each delay interval ``x`` is a
    cumulative quadrature of known data (the method of steps), done with
    cumulative Simpson on ``m + 1`` points.  Derivative jumps at ``t = jT``
    (which a neutral equation keeps) fall on interval ends.

    ``x0`` may be an array (one trajectory per entry) and ``T`` an array
    broadcasting against it.  ``stop(x)`` ends the run early when it returns
    True.  Returns ``x`` on the last interval, or with ``record`` the whole
    solution on ``[0, n_delays T]`` (``n_delays m + 1`` points).
    """
    W = _simpson_matrix(m) * (np.asarray(T, float)[..., None, None] / m)
    x = np.repeat(np.asarray(x0, float)[..., None], m + 1, axis=-1)
    v = np.zeros_like(x)
    out = [x[..., :1]]
    for j in range(n_delays):
        v = rate(x, v)
        x = x[..., -1:] + (v[..., None, :] @ W)[..., 0, :]
        if record:
            out.append(x[..., 1:])
        if stop is not None and j % check_every == check_every - 1 and stop(x):
            break
    return np.concatenate(out, axis=-1) if record else x


def simulate_pd(k, d, T, t_end, m=64, x0=1.0):
    """
    Solution of the PD loop (3.20) ``x' = -k x(t-T) + d x'(t-T)``, history ``x = x0``, ``x' = 0``.

    Method of steps (:func:`scipy.integrate.cumulative_simpson`, ``m`` points
    per delay): an independent time-domain check of the characteristic roots.

    Returns
    -------
    t, x : ndarray
        Time [s] and solution on ``[0, t_end]`` (rounded up to whole delays).

    """
    k, d, T = _check_kdT(k, d, T, positive_T=True)
    n = int(math.ceil(check_finite('t_end', t_end) / T))
    x = _method_of_steps(lambda x, v: -k * x + d * v, x0, T, m, n, record=True)  # Eq. (3.20)
    return np.arange(x.size) * (T / m), x


# --------------------------------------------------------------------------
# internal dynamics, Thm 3.6
# --------------------------------------------------------------------------

def internal_coefficients(v_leader, beta_leader, rho_d, alpha_d, wheelbase):
    """
    ``M`` and ``N`` of the internal dynamics (3.41) ``x' = M sin(x(t-T)) - N``.

    ``M = v_L / (rho_d cos(alpha_d))``, ``N = v_L tan(beta_L) / l`` (3.41), both
    [1/s]; ``x = e_3 - alpha_d`` [rad].

    Parameters
    ----------
    v_leader : float
        Leader speed ``v_L`` [m/s], ``!= 0``.
    beta_leader : float
        Leader steering angle ``beta_L`` [rad], ``|beta_L| < pi/2``.
    rho_d : float
        Desired separation [m], ``> 0``.
    alpha_d : float
        Desired bearing [rad], ``|alpha_d| < pi/2`` (Section 3.3.2).
    wheelbase : float
        ``l`` [m], ``> 0``.

    """
    v = check_finite('v_leader', v_leader)
    beta = check_finite('beta_leader', beta_leader)
    rho_d = check_finite('rho_d', rho_d)
    alpha_d = check_finite('alpha_d', alpha_d)
    ell = check_finite('wheelbase', wheelbase)
    if v == 0.0:
        raise ValueError('v_leader must be != 0 (M != 0 in Eq. 3.41)')
    if not abs(beta) < math.pi / 2:
        raise ValueError(f'beta_leader must satisfy |beta_leader| < pi/2, got {beta}')
    if rho_d <= 0.0:
        raise ValueError(f'rho_d must be > 0 m, got {rho_d}')
    if not abs(alpha_d) < math.pi / 2:
        raise ValueError(f'alpha_d must satisfy |alpha_d| < pi/2 (Section 3.3.2), got {alpha_d}')
    if ell <= 0.0:
        raise ValueError(f'wheelbase must be > 0 m, got {ell}')
    M = v / (rho_d * math.cos(alpha_d))      # Eq. (3.41) [1/s]
    N = v * math.tan(beta) / ell               # Eq. (3.41) [1/s]
    return M, N


def leader_steering_bound(rho_d, alpha_d, wheelbase):
    """
    Remark (a) of Section 3.3.2: ``|beta_L| < atan(l / (rho_d |cos(alpha_d)|))`` [rad].

    Equivalent to ``|N| < |M|`` in (3.41): two equilibria exist.
    """
    rho_d = check_finite('rho_d', rho_d)
    alpha_d = check_finite('alpha_d', alpha_d)
    ell = check_finite('wheelbase', wheelbase)
    if rho_d <= 0.0 or ell <= 0.0:
        raise ValueError('rho_d and wheelbase must be > 0 m')
    return math.atan(ell / (rho_d * abs(math.cos(alpha_d))))


@dataclass(frozen=True)
class Equilibrium:
    """
    An equilibrium of (3.41) and its local stability (Thm 3.6).

    ``x`` [rad] in ``[0, 2 pi)``; ``slope`` is ``M_hat`` of the linearization
    ``y' = slope * y(t - T)`` ((3.44)); ``stability`` is ``'stable'``,
    ``'unstable'``, ``'critical'`` (``|C| = pi/2``, on the boundary of (3.45))
    or ``'semi-stable'`` (``|M| = |N|``: the two equilibria merge, the
    linearization has the root 0 and solutions approach from one side only);
    ``rightmost_root`` [1/s] of ``s - slope e^{-sT}``.
    """

    name: str
    x: float
    slope: float
    stability: str
    rightmost_root: complex


def _check_MNT(M, N, T):
    M = check_finite('M', M)
    N = check_finite('N', N)
    T = check_finite('T', T)
    if M == 0.0:
        raise ValueError('M must be != 0 (Eq. 3.41)')
    if T < 0.0:
        raise ValueError(f'delay T must be >= 0 s, got {T}')
    return M, N, T


def _local(name, x, slope, T):
    """Thm 3.1 applied to ``y' = slope y(t-T)``: stable iff ``0 < -slope T < pi/2`` (3.45)."""
    k = -slope                                 # (3.44) is (3.14) with this gain
    if k * T == math.pi / 2 or abs(k * T - math.pi / 2) <= 1e-12:
        label = 'critical'
    else:
        label = 'stable' if gains.in_region(k, 0.0, T) else 'unstable'
    return Equilibrium(name, x % (2.0 * math.pi), slope, label, rightmost_root(k, 0.0, T))


def internal_equilibria(M, N, T):
    """
    Equilibria of (3.41) in ``[0, 2 pi)`` and their local stability, Thm 3.6.

    * ``|M| < |N|``: none.
    * ``|M| = |N|`` (relative tolerance 1e-12): ``x_e = sgn(N/M) pi/2``, semi-stable.
    * ``|M| > |N|``: ``x1 = arcsin(N/M)``, ``x2 = pi - arcsin(N/M)``; with
      ``C = sgn(M) T sqrt(M^2 - N^2)`` (3.42), ``x1`` is stable if
      ``-C in (0, pi/2)``, ``x2`` if ``C in (0, pi/2)`` ((3.45)).  At
      ``T = 0`` the sign of ``M`` decides (the closed interval ``[0, pi/2)``
      of Thm 3.6 would call both stable there; the linearization
      ``y' = -/+ M_hat y`` does not).

    Returns
    -------
    case : str
        ``'|M|<|N|'``, ``'|M|=|N|'`` or ``'|M|>|N|'``.
    equilibria : list of Equilibrium

    """
    M, N, T = _check_MNT(M, N, T)
    if abs(abs(M) - abs(N)) <= 1e-12 * abs(M):
        x = math.copysign(math.pi / 2, N / M)
        return '|M|=|N|', [Equilibrium('x_e', x % (2 * math.pi), 0.0, 'semi-stable', 0j)]
    if abs(M) < abs(N):
        return '|M|<|N|', []
    sigma = math.asin(N / M)
    M_hat = M * math.cos(sigma)                # = sgn(M) sqrt(M^2 - N^2) [1/s]
    return '|M|>|N|', [_local('x1', sigma, M_hat, T),                 # Eq. (3.44)
                       _local('x2', math.pi - sigma, -M_hat, T)]


def heading_offset(x):
    """
    Follower-minus-leader heading ``theta_F - theta_L`` [rad] at ``x`` of (3.41).

    On the zero dynamics ``alpha = alpha_d``, so ``x = phi - alpha_d =
    theta_F - theta_L + pi`` by (3.1); the result is wrapped to ``[-pi, pi)``.
    """
    return wrap(x - math.pi)


def _internal_rate(M, N):
    return lambda x, v: M * np.sin(x) - N      # Eq. (3.41), delayed argument


def _attracted(nu, T, n_initial, m, tol, t_scale):
    """
    Tell whether every constant start converges, for ``x' = -sin(x(t-T)) - nu``.

    Normalized: ``M = -1``.

    ``nu`` and ``T`` are arrays of one shape; returns a bool array.  A
    trajectory counts as converged when, over one whole delay interval, it
    stays within ``tol`` rad of the stable equilibrium ``-arcsin(nu)``
    (mod 2 pi), where the linearization is stable (Thm 3.6) and ``sin`` is
    nearly linear.
    """
    c = (np.arange(n_initial) + 0.5) * (2.0 * np.pi / n_initial)
    nu_b = np.broadcast_to(nu[..., None], nu.shape + (n_initial,))
    xs = -np.arcsin(nu)[..., None, None]

    def dist(x):
        return np.abs((x - xs + np.pi) % (2.0 * np.pi) - np.pi).max(axis=-1)

    def rate(x, v):
        return -np.sin(x) - nu_b[..., None]    # Eq. (3.41) with M = -1, N = nu

    n_delays = int(math.ceil(np.max(t_scale / T)))
    x = _method_of_steps(rate, np.broadcast_to(c, nu_b.shape), T[..., None], m, n_delays,
                         stop=lambda x: bool(np.all(dist(x) < tol)))
    return np.all(dist(x) < tol, axis=-1)


def attraction_delay_normalized(nu, n_initial=24, m=12, tol=0.05, rounds=4, points=7,
                                horizon=300.0):
    """
    ``tau_a(nu) = |M| T_a(M, N)`` for ``nu = |N/M| < 1`` (Fig. 3.11), vectorized over ``nu``.

    Rescaling time by ``|M|`` and the symmetries ``x -> x + pi`` (``M -> -M``)
    and ``x -> -x`` (``N -> -N``) make ``|M| T_a`` a function of ``|N/M|``
    only.  It is searched in ``(0, T_loc]``, ``T_loc = pi / (2 sqrt(1 - nu^2))``
    the local-stability bound of Thm 3.6, by ``rounds`` of a ``points``-point
    section search; each candidate ``T`` is accepted when all ``n_initial``
    constant initial functions ``x = c``, ``c`` spread over ``[0, 2 pi)``,
    converge within ``horizon / sqrt(1 - nu^2)`` (normalized time).

    Returns the largest accepted ``T`` (a lower estimate: convergence that is
    slower than the horizon counts as failure).
    """
    nu = np.abs(np.atleast_1d(np.asarray(nu, float)))
    if not np.all(np.isfinite(nu)) or np.any(nu >= 1.0):
        raise ValueError('nu = |N/M| must be finite and < 1 (two equilibria, Thm 3.6)')
    Mh = np.sqrt(1.0 - nu ** 2)
    lo = np.zeros_like(nu)
    hi = np.pi / (2.0 * Mh)
    frac = np.arange(1, points + 1) / (points + 1.0)
    for r in range(rounds):
        Ts = (lo[:, None]
              + (hi - lo)[:, None] * (frac if r else np.append(frac[1:], 1.0 - 1e-9))[None, :])
        ok = _attracted(np.repeat(nu[:, None], Ts.shape[1], axis=1), Ts, n_initial, m, tol,
                        horizon / Mh[:, None])
        first_bad = np.where(ok.all(axis=1), Ts.shape[1], np.argmin(ok, axis=1))
        idx = np.arange(nu.size)
        new_lo = np.where(first_bad > 0, Ts[idx, np.maximum(first_bad - 1, 0)], lo)
        hi = np.where(first_bad < Ts.shape[1], Ts[idx, np.minimum(first_bad, Ts.shape[1] - 1)], hi)
        lo = new_lo
    return lo


@dataclass(frozen=True)
class Attraction:
    """
    Numerical delay bound for global attraction of (3.41) (Fig. 3.11).

    ``T_a`` [s] (lower estimate); ``T_local`` [s] = ``pi / (2 sqrt(M^2 - N^2))``,
    the local bound of Thm 3.6 (``T_a <= T_local``).
    """

    T_a: float
    T_local: float


def attraction_delay(M, N, **kw):
    """
    ``T_a(M, N)`` [s]: largest delay for which every constant initial function converges.

    Integrates (3.41) by the method of steps from ``x = c`` on ``[-T, 0]`` for
    ``c`` spread over ``[0, 2 pi)``; see :func:`attraction_delay_normalized`
    (keyword arguments are passed on).  ``None`` unless ``|M| > |N|``.
    """
    M, N, _ = _check_MNT(M, N, 0.0)
    if abs(N) >= abs(M) * (1.0 - 1e-12):
        return None
    nu = abs(N / M)
    tau = float(attraction_delay_normalized(nu, **kw)[0])
    return Attraction(tau / abs(M), math.pi / (2.0 * math.sqrt(M * M - N * N)))


def simulate_internal(M, N, T, c, t_end, m=32):
    """
    Solution of (3.41) from the constant initial function ``x = c`` on ``[-T, 0]``.

    Returns ``(t, x)`` [s, rad] on ``[0, t_end]`` (method of steps, ``m``
    points per delay).
    """
    M, N, T = _check_MNT(M, N, T)
    if T == 0.0:
        raise ValueError('delay T must be > 0 s for the method of steps')
    n = int(math.ceil(check_finite('t_end', t_end) / T))
    x = _method_of_steps(_internal_rate(M, N), check_finite('c', c), T, m, n, record=True)
    return np.arange(x.size) * (T / m), x
