"""
Convoy model (Sec. 5.4.2): target and radius schedules, dynamics (5.15), arcs (5.19).

The convoy state is ``q = [x^T, y^T, theta^T, c^T, r]^T`` in R^{3N+3}: rear-axle
positions [m] and headings [rad] of the N cars, target position ``c`` [m]
and desired protection radius ``r`` [m].  The target motion ``f_c(t)``
[m/s] and the radius change ``f_r(t)`` [m/s] are given as a
:class:`Schedule` of phases with constant rates, so ``c(t)`` and ``r(t)``
are piecewise linear and known in closed form.

Agents are indexed counter-clockwise around the target; agent ``i``'s ring
neighbours are ``i - 1`` (behind) and ``i + 1`` (ahead), modulo N.
"""
from dataclasses import dataclass, field
import math
from typing import Tuple

from merlin.sim.model import check_finite
import numpy as np

TWO_PI = 2.0 * math.pi


_finite = check_finite


@dataclass(frozen=True)
class Phase:
    """
    One phase of the target schedule, from ``t0`` [s] until the next phase.

    ``velocity`` is ``f_c`` [m/s] (2-vector), ``r_rate`` is ``f_r`` [m/s].
    """

    t0: float
    velocity: Tuple[float, float] = (0.0, 0.0)
    r_rate: float = 0.0
    name: str = ''


@dataclass(frozen=True)
class Schedule:
    """
    Target motion ``f_c(t)`` and radius change ``f_r(t)`` of (5.15), piecewise constant.

    Parameters
    ----------
    c0 : (float, float)
        Target position at ``t = 0`` [m].
    r0 : float
        Desired radius at ``t = 0`` [m], ``> r_min``.
    phases : tuple of Phase
        Sorted by ``t0``; the first starts at 0.  Empty means a static target.
    r_min : float
        Floor of the radius [m], ``> 0``: ``f_r`` becomes 0 when ``r`` reaches
        it (scenario 2 of 5.5.1 would reach 0 at t = 9 s).

    """

    c0: Tuple[float, float] = (0.0, 0.0)
    r0: float = 2.5
    phases: Tuple[Phase, ...] = field(default_factory=tuple)
    r_min: float = 0.5

    def __post_init__(self):
        _finite('r0', self.r0)
        _finite('r_min', self.r_min)
        if self.r_min <= 0:
            raise ValueError(f'r_min must be > 0 m, got {self.r_min}')
        if self.r0 < self.r_min:
            raise ValueError(f'r0 must be >= r_min = {self.r_min} m, got {self.r0}')
        prev = -math.inf
        for k, p in enumerate(self.phases):
            _finite(f'phases[{k}].t0', p.t0)
            if p.t0 <= prev:
                raise ValueError(f'phases[{k}].t0 = {p.t0} must be > phases[{k - 1}].t0 = {prev}')
            prev = p.t0
        if self.phases and self.phases[0].t0 != 0.0:
            raise ValueError(f'phases[0].t0 must be 0 s, got {self.phases[0].t0}')
        object.__setattr__(self, '_starts', np.array([p.t0 for p in self.phases] or [0.0]))
        vel = np.array([p.velocity for p in self.phases] or [(0.0, 0.0)], dtype=float)
        rr = np.array([p.r_rate for p in self.phases] or [0.0], dtype=float)
        if vel.shape[1:] != (2,) or not np.all(np.isfinite(vel)) or not np.all(np.isfinite(rr)):
            raise ValueError('phases: velocity must be finite 2-vectors [m/s], '
                             'r_rate finite [m/s]')
        # c and r at each phase start (piecewise-linear integration, r floored)
        c_at = [np.array(self.c0, dtype=float)]
        r_at = [float(self.r0)]
        for k in range(1, len(self._starts)):
            h = self._starts[k] - self._starts[k - 1]
            c_at.append(c_at[-1] + vel[k - 1] * h)
            r_at.append(max(self.r_min, r_at[-1] + rr[k - 1] * h))
        object.__setattr__(self, '_vel', vel)
        object.__setattr__(self, '_rr', rr)
        object.__setattr__(self, '_c_at', np.array(c_at))
        object.__setattr__(self, '_r_at', np.array(r_at))

    def _k(self, t):
        return max(0, int(np.searchsorted(self._starts, t, side='right')) - 1)

    def f_c(self, t):
        """Return the target velocity ``f_c`` [m/s] of (5.15) at time ``t``."""
        return self._vel[self._k(t)].copy()

    def f_r(self, t):
        """Return the radius rate ``f_r`` [m/s] of (5.15) at ``t``; 0 once ``r`` hits ``r_min``."""
        k = self._k(t)
        rate = self._rr[k]
        if rate < 0 and self.r(t) <= self.r_min:
            return 0.0
        return float(rate)

    def c(self, t):
        """Return the target position ``c`` [m] at time ``t``."""
        k = self._k(t)
        return self._c_at[k] + self._vel[k] * (t - self._starts[k])

    def r(self, t):
        """Return the desired radius ``r`` [m] at time ``t``, floored at ``r_min``."""
        k = self._k(t)
        return max(self.r_min, self._r_at[k] + self._rr[k] * (t - self._starts[k]))

    def phase_starts(self):
        """Start times [s] of the phases."""
        return [float(s) for s in self._starts]


def convoy_rate(q, v, beta, t, schedule, ell):
    """
    Convoy dynamics ``q_dot`` of Eq. (5.15).

    ``q_dot = [v * cos(theta); v * sin(theta); v * tan(beta) / l; f_c(t); f_r(t)]``
    with ``*`` the element-wise product.

    Parameters
    ----------
    q : ndarray, shape (3N + 3,)
        ``[x, y, theta, c, r]``.
    v, beta : ndarray, shape (N,)
        Speeds [m/s] and steering angles [rad].
    t : float
        Time [s].
    schedule : Schedule
        The target's motion, for ``f_c(t)`` and ``f_r(t)``.
    ell : float
        Wheelbase ``l`` [m].

    """
    q = np.asarray(q, dtype=float)
    N = (q.size - 3) // 3
    th = q[2 * N:3 * N]
    return np.concatenate([v * np.cos(th), v * np.sin(th),            # Eq. (5.15) [m/s]
                           v * np.tan(beta) / ell,                    # Eq. (5.15) [rad/s]
                           schedule.f_c(t), [schedule.f_r(t)]])       # Eq. (5.15) [m/s]


def _complex(re, im):
    out = np.empty(np.shape(re), dtype=complex)
    out.real = re
    out.imag = im
    return out


def phi12(a, second=True):
    """
    ``phi1(i a) = int_0^1 e^{i a s} ds`` and ``phi2(i a) = int_0^1 s e^{i a s} ds`` for real ``a``.

    ``phi1 = (sin a + i (1 - cos a)) / a`` and
    ``phi2 = ((cos a + a sin a - 1) + i (sin a - a cos a)) / a^2``, sharing one
    ``cos``/``sin`` evaluation; for ``|a| < 0.01`` their Taylor series (error
    below 1e-15) replace the cancelling quotients.  Returns ``(phi1, phi2)``
    (``phi2`` is ``None`` unless ``second``).
    """
    a = np.asarray(a, dtype=float)
    c, sn = np.cos(a), np.sin(a)
    small = np.abs(a) < 1e-2
    any_small = bool(small.any())
    safe = np.where(small, 1.0, a) if any_small else a
    inv = 1.0 / safe
    p1 = _complex(sn * inv, (1.0 - c) * inv)
    if any_small:
        a2 = a * a
        ser = _complex(1.0 - a2 / 6.0 + a2 * a2 / 120.0,
                       a * (0.5 - a2 / 24.0 + a2 * a2 / 720.0))
        p1 = np.where(small, ser, p1)
    if not second:
        return p1, None
    inv2 = inv * inv
    p2 = _complex((c + safe * sn - 1.0) * inv2, (sn - safe * c) * inv2)
    if any_small:
        ser = _complex(0.5 - a2 / 8.0 + a2 * a2 / 144.0,
                       a * (1.0 / 3.0 - a2 / 30.0 + a2 * a2 / 840.0))
        p2 = np.where(small, ser, p2)
    return p1, p2


def phi1(a):
    """
    Evaluate phi1 at ``i a`` for real ``a``, see :func:`phi12`.

    ``phi1(i a) = (e^{i a} - 1) / (i a) = int_0^1 e^{i a s} ds``.
    """
    return phi12(a, second=False)[0]


def phi2(a):
    """
    Evaluate phi2 at ``i a`` for real ``a``, see :func:`phi12`.

    ``phi2(i a) = int_0^1 s e^{i a s} ds = (e^{i a} (1 - i a) - 1) / a^2``.
    """
    return phi12(a)[1]


def arc(x, y, theta, v, beta, t, ell):
    """
    Closed-form trajectory of (2.20) with constant set-points (5.19).

    With ``w = v tan(beta) / l``: ``theta(t) = theta + w t`` and
    ``x(t) + i y(t) = x + i y + v t e^{i theta} (e^{i w t} - 1) / (i w t)``,
    the circular arc of 5.4.2.1 (a straight line when ``w = 0``).

    All arguments broadcast; returns ``(x_t, y_t, theta_t)``.
    """
    w = v * np.tan(beta) / ell                              # Eq. (2.20) [rad/s]
    E = t * np.exp(1j * theta) * phi1(w * t)                # int_0^t e^{i(theta + w s)} ds [s]
    z = x + 1j * y + v * E                                  # Eq. (5.19) arc [m]
    return z.real, z.imag, theta + w * t


def polar(px, py, c):
    """Distances ``d_i = ||p_i - c||`` [m] and polar angles ``atan2`` [rad] about ``c``."""
    dx, dy = px - c[0], py - c[1]
    return np.hypot(dx, dy), np.arctan2(dy, dx)


def ring_gaps(px, py, c):
    """CCW polar gaps ``(phi_{i+1} - phi_i) mod 2 pi`` [rad] about ``c``."""
    _, ang = polar(np.asarray(px), np.asarray(py), c)
    return (np.roll(ang, -1) - ang) % TWO_PI


def min_distance(px, py):
    """Smallest distance between any two cars [m] (all pairs, not only neighbours)."""
    p = np.stack([np.asarray(px, float), np.asarray(py, float)], axis=-1)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    d[np.diag_indices(len(p))] = np.inf
    return float(d.min())


def on_circle(angles, radius, c=(0.0, 0.0), ccw=True):
    """Poses ``(x, y, theta)`` on a circle at polar ``angles`` [rad], tangential headings."""
    a = np.asarray(angles, dtype=float)
    x = c[0] + radius * np.cos(a)
    y = c[1] + radius * np.sin(a)
    th = a + (math.pi / 2 if ccw else -math.pi / 2)
    return x, y, th
