"""
Closed-form stability regions and optimal gains (Thm 3.1-3.5).

This is the small shared part that the follower uses to validate its gains
before it moves.  The full characteristic-root toolkit (``merlin tune``) is
:mod:`merlin_formation.stability`.

Throughout, ``k`` [1/s] is the proportional gain (``k_rho`` or ``k_alpha``),
``d`` [-] the derivative gain (``d_rho`` or ``d_alpha``) and ``T`` [s] the
delay bound.
"""
from dataclasses import dataclass
import math

from merlin_formation.model import check_finite
from merlin_formation.roots import rightmost_root


def _check(k, d, T):
    k = check_finite('k', k)
    d = check_finite('d', d)
    T = check_finite('T', T)
    if T < 0.0:
        raise ValueError(f'delay T must be >= 0 s, got {T}')
    return k, d, T


def p_bound():
    """Upper bound of ``kT`` for the P-type law, Eq. (3.15): ``pi/2``."""
    return math.pi / 2.0  # Eq. (3.15)


def pd_bound(d):
    """
    Upper bound ``r sin(r)``, ``r = arccos(d)``, of ``kT`` for the PD law, Eq. (3.23).

    Raises
    ------
    ValueError
        If ``|d| >= 1`` (outside Eq. (3.23) for every ``k``).

    """
    d = check_finite('d', d)
    if not -1.0 < d < 1.0:
        raise ValueError(f'd = {d} is outside the PD stability region: need -1 < d < 1 (Eq. 3.23)')
    r = math.acos(d)
    return r * math.sin(r)  # Eq. (3.23)


def kt_bound(d=0.0):
    """Upper bound of ``kT``: Eq. (3.15) for ``d == 0``, Eq. (3.23) otherwise."""
    return p_bound() if d == 0.0 else pd_bound(d)


def in_region(k, d, T):
    """
    Tell whether ``(k, d, T)`` lies strictly inside Eq. (3.15) / (3.23).

    For ``T == 0`` the closed loop ``(1 - d) x' = -k x`` is stable for
    ``k > 0`` and ``|d| < 1``.
    """
    k, d, T = _check(k, d, T)
    if k <= 0.0 or not -1.0 < d < 1.0:
        return False
    return k * T < kt_bound(d)


def margin(k, d, T):
    """
    Relative distance to the stability boundary along ``k``: ``1 - kT / bound``.

    Positive inside the region, zero on it, negative outside (``-inf`` for
    ``|d| >= 1``; ``k <= 0`` gives ``k`` itself, i.e. a non-positive value).
    """
    k, d, T = _check(k, d, T)
    if not -1.0 < d < 1.0:
        return -math.inf
    if k <= 0.0:
        return k
    return 1.0 - k * T / kt_bound(d)


def optimal_p(T):
    """
    Thm 3.4: ``k = e^-1 / T`` gives the smallest stability exponent ``-1/T``.

    Returns
    -------
    k : float  [1/s]
    lambda0 : float  [1/s]

    """
    T = check_finite('T', T)
    if T <= 0.0:
        raise ValueError(f'delay T must be > 0 s for an optimal gain, got {T}')
    return math.exp(-1.0) / T, -1.0 / T  # Thm 3.4


def optimal_pd(T):
    """
    Thm 3.5: ``k = 4 e^-2 / T``, ``d = -e^-2`` give the exponent ``-2/T``.

    Returns
    -------
    k : float  [1/s]
    d : float  [-]
    lambda0 : float  [1/s]

    """
    T = check_finite('T', T)
    if T <= 0.0:
        raise ValueError(f'delay T must be > 0 s for an optimal gain, got {T}')
    return 4.0 * math.exp(-2.0) / T, -math.exp(-2.0), -2.0 / T  # Thm 3.5


def p_rightmost_root(k, T):
    """
    Rightmost root of ``s + k e^{-sT} = 0`` (3.14): ``W_0(-kT) / T`` [1/s], imag >= 0.

    The principal branch of the Lambert W function gives the rightmost root
    of the retarded equation (3.14) for ``k > 0``, ``T > 0``; at Thm 3.4's
    optimum ``kT = e^-1`` it is the double root ``-1/T``.
    """
    return rightmost_root(k, 0.0, T)  # Eq. (3.14)


@dataclass(frozen=True)
class GainCheck:
    """Verdict on one gain pair for the delay bound ``T``."""

    name: str           # 'rho' or 'alpha'
    k: float
    d: float
    T: float
    stable: bool
    margin: float       # 1 - kT/bound
    oscillatory: bool   # rightmost root complex (stable but ringing)
    rightmost: complex  # rightmost characteristic root [1/s]
    message: str


def check_gain(name, k, d, T):
    """
    Check one channel's gains against Eq. (3.15)/(3.23) for the bound ``T``.

    The message names the value and the bound it violates.  Stable but
    oscillatory gains (complex rightmost root) are flagged so the caller can
    warn.
    """
    k, d, T = _check(k, d, T)
    dn = f'd_{name}'
    kn = f'k_{name}'
    if not -1.0 < d < 1.0:
        return GainCheck(name, k, d, T, False, -math.inf, False, complex('nan'),
                         f'{dn} = {d} is outside the stability region: '
                         f'need -1 < {dn} < 1 (Eq. 3.23)')
    if k <= 0.0:
        return GainCheck(name, k, d, T, False, k, False, complex('nan'),
                         f'{kn} = {k} is outside the stability region: '
                         f'need {kn} > 0 (Thm 3.1/3.2)')
    bound = kt_bound(d)
    if T == 0.0:
        root = complex(-k / (1.0 - d), 0.0)
        return GainCheck(name, k, d, T, True, 1.0, False, root,
                         f'{kn} = {k}, {dn} = {d}: stable without delay, root {root.real:.4g} 1/s')
    eq = '3.15' if d == 0.0 else '3.23'
    m = 1.0 - k * T / bound
    if m <= 0.0:
        return GainCheck(name, k, d, T, False, m, False, complex('nan'),
                         f'{kn} = {k} with delay_max = {T} s gives {kn}*T = {k * T:.6g}, '
                         f'outside the stability region {kn}*T < {bound:.6g} (Eq. {eq}); '
                         f'use {kn} < {bound / T:.6g}')
    root = rightmost_root(k, d, T)
    osc = abs(root.imag) > 1e-9
    msg = (f'{kn} = {k}, {dn} = {d}, delay_max = {T} s: stable, margin {m:.1%} '
           f'to {kn}*T < {bound:.6g}; rightmost root {root.real:.4g}{root.imag:+.4g}j 1/s')
    if osc:
        msg += ' (oscillatory)'
    return GainCheck(name, k, d, T, True, m, osc, root, msg)
