"""
Decentralized consensus PMPC (Alg. 3, Sec. 5.4.3): one agent's step, batched over agents.

Each agent ``i`` holds the set-points ``gamma_i = [v_i, beta_i]`` of (5.19)
and, once per control step:

1. predicts its own closed-form arc (5.19) over the horizon ``t_f`` and its
   two ring neighbours' arcs from their last received pose and ``gamma_j``
   (data of the previous step, aged by ``age``);
2. evaluates its cost ``J_i`` (5.29b)-(5.33b), (5.35) on the horizon grid
   ``s_k = k dt``, ``k = 1..K`` (rectangle rule, terminal cost at ``t_f``) and
   its **exact** gradient ``dJ_i/dgamma_i``: the arcs are differentiated in
   closed form (no costate integration; for constant set-points this equals
   the discrete costate of Thm 5.2 on the same grid);
3. applies the gradient-plus-consensus update (5.37) and clips to the limits.

Every function takes arrays with a leading batch axis (one entry per
agent) or scalars, so one ROS node per robot and the offline simulator run
the same code.  Agent ``i``'s neighbours are ``ahead`` (``i + 1``, the next
agent counter-clockwise) and ``behind`` (``i - 1``).

Variants (see docs/convoy.md):

``balance_cost``
    ``'cos'``: (5.33b) as written, ``rho5/2 sum_j cos(theta_i - theta_j)``.
    It balances N = 3 but not N >= 4 (finding 1).  ``'gap'`` (default):
    ``rho5/2 (g_ahead - g_behind)^2`` with ``g`` the polar gaps about the
    predicted target at ``t_f``, minimal at the mid-point for every N.
``consensus``
    ``'metropolis'``: (5.37) with ``alpha_0 = 1/3`` (Metropolis weights on a
    ring); it forces equal set-points and freezes the spacing (finding 2).
    ``'scaled'``: the same with ``alpha`` (default 0.01).  ``'none'``
    (default): ``alpha = 0``.
``target_prediction``
    ``'hold'``: target and radius held at their last measurement over the
    horizon.  ``'constant_velocity'`` (default): extrapolated with the
    measured ``f_c`` and ``f_r`` (removes the lag on radius ramps).
"""
from dataclasses import dataclass
import functools
import math
from typing import NamedTuple

from merlin.sim.model import check_finite
from merlin_convoy.model import phi1
import numpy as np

TWO_PI = 2.0 * math.pi

BALANCE_COSTS = ('cos', 'gap')
CONSENSUS = ('metropolis', 'scaled', 'none')
TARGET_PREDICTION = ('hold', 'constant_velocity')

#: Metropolis weight on a ring (degree 2 everywhere): 1 / (1 + max(deg_i, deg_j))
METROPOLIS_ALPHA = 1.0 / 3.0


@dataclass(frozen=True)
class AgentParams:
    """
    Parameters of the decentralized PMPC (defaults from 5.5.2 and 5.6).

    Parameters
    ----------
    t_f : float
        Horizon [s], ``> dt`` (5.5.2: 2 s).
    dt : float
        Horizon grid step and control step [s], ``> 0`` (5.5.2: 0.01 s).
    mu : float
        Gradient step of (5.37), ``> 0`` (5.5.2: 0.001).
    weights : tuple of 5 floats
        ``[rho1 .. rho5]`` of (5.29b)-(5.33b), each ``>= 0`` (5.6: [5, 10, 1, 30, 8]).
    wheelbase : float
        ``l`` [m], ``> 0`` (not given in the text; project default 0.25).
    v_min, v_max : float
        Speed set-point bounds [m/s], ``0 <= v_min < v_max`` (not given; 0 and 2).
    beta_max : float
        Steering bound [rad], in ``(0, pi/2)`` (Fig. 5.12: 0.3).
    balance_cost, consensus, target_prediction : str
        Variants, see the module docstring.
    alpha : float or None
        Consensus weight: ``None`` picks 1/3 for ``metropolis``, 0.01 for
        ``scaled``, 0 for ``none``.  Must lie in ``[0, 1/2]``.
    r_min : float
        Floor of the predicted radius [m], ``> 0``.

    """

    t_f: float = 2.0
    dt: float = 0.01
    mu: float = 0.001
    weights: tuple = (5.0, 10.0, 1.0, 30.0, 8.0)
    wheelbase: float = 0.25
    v_min: float = 0.0
    v_max: float = 2.0
    beta_max: float = 0.3
    balance_cost: str = 'gap'
    consensus: str = 'none'
    target_prediction: str = 'constant_velocity'
    alpha: float = None
    r_min: float = 0.1

    def __post_init__(self):
        def num(name):
            return check_finite(name, getattr(self, name))
        for name in ('dt', 'mu', 'wheelbase', 'v_max', 'beta_max', 'r_min'):
            if num(name) <= 0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)}')
        if num('t_f') < self.dt:
            raise ValueError(f't_f must be >= dt = {self.dt} s, got {self.t_f}')
        if not 0 <= num('v_min') < self.v_max:
            raise ValueError(f'v_min must be in [0, v_max = {self.v_max}) m/s, got {self.v_min}')
        if self.beta_max >= math.pi / 2:
            raise ValueError(f'beta_max must be < pi/2 = {math.pi / 2:.6f} rad, '
                             f'got {self.beta_max}')
        w = tuple(float(x) for x in self.weights)
        if len(w) != 5 or not all(math.isfinite(x) and x >= 0 for x in w):
            raise ValueError('weights must be 5 finite values >= 0 [rho1..rho5], '
                             f'got {self.weights!r}')
        object.__setattr__(self, 'weights', w)
        for name, allowed in (('balance_cost', BALANCE_COSTS), ('consensus', CONSENSUS),
                              ('target_prediction', TARGET_PREDICTION)):
            if getattr(self, name) not in allowed:
                raise ValueError(f'{name} must be one of {"|".join(allowed)}, '
                                 f'got {getattr(self, name)!r}')
        if self.alpha is None:
            a = {'metropolis': METROPOLIS_ALPHA, 'scaled': 0.01, 'none': 0.0}[self.consensus]
            object.__setattr__(self, 'alpha', a)
        elif not 0 <= num('alpha') <= 0.5:
            raise ValueError(f'alpha must be in [0, 0.5], got {self.alpha}')
        object.__setattr__(self, 'K', max(1, int(round(self.t_f / self.dt))))

    @property
    def horizon(self):
        """Horizon sample times ``s_k = k dt``, ``k = 1..K`` [s]."""
        return self.dt * np.arange(1, self.K + 1)


class Pose(NamedTuple):
    """Own measured pose (rear axle) [m, m, rad]; fields are floats or ``(B,)`` arrays."""

    x: object
    y: object
    theta: object


class Neighbour(NamedTuple):
    """
    A ring neighbour's last message: pose [m, m, rad], ``gamma_j = (v, beta)`` and age [s].

    ``age`` is the time since the pose was measured (``dt`` under lockstep,
    where step ``k`` uses the neighbours' data of step ``k - 1``).  ``valid``
    is ``False`` for a missing or stale neighbour: its terms are dropped
    (the agent holds its circle).
    """

    x: object
    y: object
    theta: object
    v: object
    beta: object
    age: object = 0.0
    valid: object = True


class Target(NamedTuple):
    """Target measurement: position ``c`` [m], velocity ``f_c`` [m/s], radius ``r`` and ``f_r``."""

    cx: object
    cy: object
    vx: object = 0.0
    vy: object = 0.0
    r: object = 2.5
    r_rate: object = 0.0


class StepResult(NamedTuple):
    """Output of :func:`agent_step`: the new set-points and the diagnostics."""

    v: np.ndarray          # new v_i [m/s]
    beta: np.ndarray       # new beta_i [rad]
    J: np.ndarray          # J_i at the old gamma_i
    grad_v: np.ndarray     # dJ_i/dv_i
    grad_beta: np.ndarray  # dJ_i/dbeta_i


def _col(a):
    return np.asarray(a, dtype=float)[..., None]


def neighbour_arc(nb, s, ell):
    """Neighbour positions (complex) and headings at own horizon times ``s``, from (5.19)."""
    t = s + _col(nb.age)
    w = _col(nb.v) * np.tan(_col(nb.beta)) / ell                       # [rad/s]
    z = _col(nb.x) + 1j * _col(nb.y) + _col(nb.v) * np.exp(1j * _col(nb.theta)) * (t * phi1(w * t))
    return z, _col(nb.theta) + w * t


@functools.lru_cache(maxsize=32)
def _grid(dt, K):
    """Horizon sample times ``s_k = k dt``, ``k = 1..K`` [s] (read-only, cached)."""
    s = dt * np.arange(1, K + 1)
    s.setflags(write=False)
    return s


def _arc_terms(w, s, c, sn, second=True, s_low=None):
    """
    Evaluate the arc integrals at ``a = w s`` in real arithmetic, given ``cos a`` and ``sin a``.

    Returns ``F = s phi1(i a) = int_0^s e^{i w u} du`` and, if ``second``,
    ``H = s^2 phi2(i a) = int_0^s u e^{i w u} du``, as
    ``(F.real, F.imag, H.real, H.imag)``:
    ``F = (sin a + i (1 - cos a)) / w`` and
    ``H = ((cos a + a sin a - 1) + i (sin a - a cos a)) / w^2``; where
    ``|a| < 0.01`` the Taylor series of :func:`merlin_convoy.model.phi12`
    (error below 1e-15) replace the cancelling quotients.  ``w`` is
    ``(..., 1)`` and ``s`` broadcasts against it.  When ``s`` grows along
    the last axis, ``s_low`` (a lower bound of every row of ``s``, or
    ``s`` itself when it is the grid ``(K,)``) bounds the columns that can
    hold a small ``a``, and the series is evaluated there only.  Every
    operation is elementwise, so a batch of agents gives each agent's
    numbers bit for bit (``test/test_convoy_offline.py``).
    """
    a = w * s
    iw = 1.0 / np.where(w == 0.0, 1.0, w)                           # [s/rad], w = 0 is all series
    Fr = sn * iw
    Fi = np.subtract(1.0, c)
    Fi *= iw
    Hr = Hi = None
    if second:
        iw2 = iw * iw
        Hr = a * sn
        Hr += c
        Hr -= 1.0
        Hr *= iw2
        Hi = a * c
        np.subtract(sn, Hi, out=Hi)
        Hi *= iw2
    if s_low is None and np.ndim(s) == 1 and a.shape[-1] == len(s):
        s_low = s
    if s_low is not None:
        # rounding is monotone, so |w_i| s_ik >= min|w| s_low_k: no column past n is small
        # (fmin skips a NaN agent, whose own numbers are NaN anyway, for the others' sake)
        n = int(np.count_nonzero(np.fmin.reduce(np.abs(w), axis=None) * s_low < 1e-2))
    else:
        n = a.shape[-1]
    if n:
        a_s = a[..., :n]
        sm = np.abs(a_s) < 1e-2
        s_s = np.broadcast_to(s, a.shape)[..., :n]
        a2 = a_s * a_s
        a4 = a2 * a2
        Fr[..., :n] = np.where(sm, s_s * (1.0 - a2 / 6.0 + a4 / 120.0), Fr[..., :n])
        Fi[..., :n] = np.where(sm, s_s * (a_s * (0.5 - a2 / 24.0 + a4 / 720.0)), Fi[..., :n])
        if second:
            s2 = s_s * s_s
            Hr[..., :n] = np.where(sm, s2 * (0.5 - a2 / 8.0 + a4 / 144.0), Hr[..., :n])
            Hi[..., :n] = np.where(sm, s2 * (a_s * (1.0 / 3.0 - a2 / 30.0 + a4 / 840.0)),
                                   Hi[..., :n])
    return Fr, Fi, Hr, Hi


def cost_and_gradient(own, gamma, ahead, behind, target, params):
    """
    Cost ``J_i`` of (5.35) and its exact gradient w.r.t. ``gamma_i = [v_i, beta_i]``.

    ``J_i = sum_k dt (L_i1 + L_i2 + L_i3)(s_k) + Psi_i1 + Psi_i2`` on the
    horizon grid, with

    * (5.29b) ``L_i1 = rho1/2 (v_i / d_i)^2``,
    * (5.30b) ``L_i2 = -rho2/2 cos(theta_i - theta_id)``,
      ``theta_id = pi/2 + atan2(y_i - c2, x_i - c1)``,
    * (5.31b) ``L_i3 = rho3/2 sum_{j in N_i} exp(-||p_i - p_j||^2)``,
    * (5.32b) ``Psi_i1 = rho4/2 e_i^2``, ``e_i = d_i - r``,
    * (5.33b) ``Psi_i2`` per ``params.balance_cost``.

    Returns ``(J, dJ/dv, dJ/dbeta)``, each of the batch shape.

    The costs depend only on distances and angle differences, so they are
    evaluated in the agent's frame at ``t = 0`` (origin at its pose,
    x axis along ``theta_i``): its arc (5.19) is then ``z = v F(s)``,
    ``theta = w s`` with ``F = int_0^s e^{i w u} du``, and the target and
    neighbours are rotated once per agent.  Everything is real arithmetic
    on ``(x, y)`` pairs: numpy's complex multiply uses fused multiply-adds
    in its SIMD loop but not for numpy scalars, while real ``+ - * /`` are
    exactly rounded in every code path, so one agent's numbers are the same
    alone and in a batch.  The chain rule is summed over the horizon before
    it is scaled: with ``z_v = F + v w_v F_w``, ``z_b = v w_b F_w``
    (``F_w = dF/dw = i H``, ``H = int_0^s u e^{i w u} du``),
    ``theta_v = s w_v`` and ``theta_b = s w_b``,
    ``dJ/dv = dt sum(dL/dv|_explicit + <G, F>) + w_v M`` and
    ``dJ/dbeta = w_b M`` with ``M = dt sum(v <G, F_w> + L_theta s)``.
    """
    P = params
    r1, r2, r3, r4, r5 = P.weights
    ell, dt, K = P.wheelbase, P.dt, P.K
    s = _grid(dt, K)                                                # [s], (K,)
    v, beta = _col(gamma[0]), _col(gamma[1])
    x0, y0, th0 = _col(own.x), _col(own.y), _col(own.theta)
    tb = np.tan(beta)
    w = v * tb / ell                                                # Eq. (2.20) [rad/s]
    w_v, w_b = tb / ell, v * (1.0 + tb * tb) / ell                  # dw/dv, dw/dbeta
    cr, sr = np.cos(th0), np.sin(th0)

    def local(px, py):
        """Rotate ``p - p_i(0)`` by ``-theta_i(0)``: the agent's frame [m]."""
        px, py = px - x0, py - y0
        return cr * px + sr * py, cr * py - sr * px

    a = w * s
    cs, sn = np.cos(a), np.sin(a)
    Fr, Fi, Hr, Hi = _arc_terms(w, s, cs, sn)
    zx, zy = v * Fr, v * Fi                                         # Eq. (5.19) own arc [m]

    pred = P.target_prediction == 'constant_velocity'
    c0x, c0y = local(_col(target.cx), _col(target.cy))              # target now [m]
    dx, dy = zx - c0x, zy - c0y                                     # delta = z - c
    cvx = cvy = 0.0
    if pred:                                                        # c(s) = c + f_c s [m]
        vx, vy = _col(target.vx), _col(target.vy)
        cvx, cvy = cr * vx + sr * vy, cr * vy - sr * vx
        dx -= cvx * s
        dy -= cvy * s
    rr = target.r_rate if pred else 0.0
    r_end = np.maximum(P.r_min, np.asarray(target.r, float) + np.asarray(rr, float) * P.t_f)

    d2 = dx * dx
    d2 += dy * dy
    inv_d2 = 1.0 / d2
    d = np.sqrt(d2)
    inv_d = 1.0 / d
    # (5.30b) heading cost: cos(theta - theta_d) = (e_y dx - e_x dy) / d, sin(..) = -(e.delta) / d
    Lth = cs * dx                                                   # dL2/dtheta = rho2/2 sin(..)
    Lth += sn * dy
    Lth *= (-0.5 * r2) * inv_d
    L = sn * dx
    L -= cs * dy
    L *= (-0.5 * r2) * inv_d                                        # L2
    L += (0.5 * r1) * v * v * inv_d2                                # + L1 (5.29b)
    # dL/d(x, y) of (5.29b) and (5.30b): -rho1 v^2 / d^4 delta - rho2/2 sin(..) i delta / d^2
    g1 = inv_d2 * inv_d2
    g1 *= (-r1) * v * v
    k2 = Lth * inv_d2
    Gx = g1 * dx
    Gx += k2 * dy
    Gy = g1 * dy
    Gy -= k2 * dx
    ends = []
    for nb in (ahead, behind):
        # (5.31b) with the neighbour's arc (5.19) from its message, aged by age [s]
        vj, age = _col(nb.v), _col(nb.age)
        wj = vj * np.tan(_col(nb.beta)) / ell                       # [rad/s]
        t = s + age
        aj = wj * t
        Fjr, Fji, _, _ = _arc_terms(wj, t, np.cos(aj), np.sin(aj), second=False,
                                    s_low=s + np.fmin.reduce(age, axis=None))
        thn = _col(nb.theta)
        nx, ny = local(_col(nb.x), _col(nb.y))
        ax, ay = vj * np.cos(thn - th0), vj * np.sin(thn - th0)
        m = _col(np.asarray(nb.valid, dtype=float))
        qx = zx - nx                                                # z_i - z_j [m]
        qx -= ax * Fjr
        qx += ay * Fji
        qy = zy - ny
        qy -= ay * Fjr
        qy -= ax * Fji
        ex = qx * qx
        ex += qy * qy
        np.negative(ex, out=ex)
        np.exp(ex, out=ex)
        ex *= r3 * m                                                # rho3 exp(-|z_i - z_j|^2)
        L += 0.5 * ex
        Gx -= ex * qx
        Gy -= ex * qy
        ends.append((nx + ax * Fjr[..., -1:] - ay * Fji[..., -1:],
                     ny + ay * Fjr[..., -1:] + ax * Fji[..., -1:],
                     thn + wj * t[..., -1:], np.asarray(nb.valid, dtype=float)))
    J = dt * L.sum(axis=-1)
    A = Gx * Fr
    A += Gy * Fi
    Bw = Gy * Hr                                                    # <G, i H>
    Bw -= Gx * Hi
    Bw *= v
    Bw += Lth * s
    v_, wv_, wb_ = v[..., 0], w_v[..., 0], w_b[..., 0]
    M = dt * Bw.sum(axis=-1)
    grad_v = dt * (r1 * v_ * inv_d2.sum(axis=-1) + A.sum(axis=-1)) + wv_ * M
    grad_b = wb_ * M

    # terminal costs at t_f (last grid point)
    dxT, dyT, dT = dx[..., -1], dy[..., -1], d[..., -1]
    e = dT - r_end
    Psi = 0.5 * r4 * e * e                                          # Eq. (5.32b)
    GTx = r4 * e * dxT / dT
    GTy = r4 * e * dyT / dT
    PthT = 0.0
    (zax, zay, tha, ma), (zbx, zby, thb, mb) = ((px[..., 0], py[..., 0], th[..., 0], mm)
                                                for px, py, th, mm in ends)
    if P.balance_cost == 'cos':
        thT = (th0 + w * s[-1])[..., 0]
        Psi = Psi + 0.5 * r5 * (ma * np.cos(thT - tha) + mb * np.cos(thT - thb))   # Eq. (5.33b)
        PthT = -0.5 * r5 * (ma * np.sin(thT - tha) + mb * np.sin(thT - thb))
    else:
        cTx, cTy = (c0x + cvx * s[-1])[..., 0], (c0y + cvy * s[-1])[..., 0]
        phi_i = np.arctan2(dyT, dxT)
        g_ahead = (np.arctan2(zay - cTy, zax - cTx) - phi_i) % TWO_PI
        g_behind = (phi_i - np.arctan2(zby - cTy, zbx - cTx)) % TWO_PI
        diff = g_ahead - g_behind
        Psi = Psi + ma * mb * 0.5 * r5 * diff * diff                # gap-balancing variant
        kT = ma * mb * 2.0 * r5 * diff / (dT * dT)                  # -d/d(x, y): i delta / d^2
        GTx = GTx + kT * dyT
        GTy = GTy - kT * dxT
    J = J + Psi
    GFw = GTy * Hr[..., -1] - GTx * Hi[..., -1]
    grad_v = grad_v + GTx * Fr[..., -1] + GTy * Fi[..., -1] + v_ * wv_ * GFw + PthT * s[-1] * wv_
    grad_b = grad_b + v_ * wb_ * GFw + PthT * s[-1] * wb_
    return J, grad_v, grad_b


def trajectory_cost(z, th, v, ahead, behind, target, params):
    """
    ``J_i`` of (5.35) for any predicted own trajectory on the horizon grid (no gradient).

    ``z`` (complex positions [m]), ``th`` [rad] and ``v`` [m/s] are arrays of
    shape ``(K,)`` on ``s_k = k dt``, ``k = 1..K``; the neighbours and the
    target are predicted as in :func:`cost_and_gradient`, which gives the
    same value for the arc (5.19).  Used by the NMPC baselines of
    ``bench/bench_convoy.py`` (piecewise-constant inputs, the same cost).
    """
    P = params
    r1, r2, r3, r4, r5 = P.weights
    s = P.horizon
    pred = P.target_prediction == 'constant_velocity'
    c = target.cx + 1j * target.cy + ((target.vx + 1j * target.vy) * s if pred else 0.0)
    r_end = max(P.r_min, target.r + (target.r_rate * P.t_f if pred else 0.0))
    delta = z - c
    d2 = (delta * delta.conjugate()).real
    ang = np.angle(delta)
    L = 0.5 * r1 * v * v / d2 - 0.5 * r2 * np.cos(th - (0.5 * math.pi + ang))
    ends = []
    for nb in (ahead, behind):
        zj, thj = neighbour_arc(nb, s, P.wheelbase)
        dz = z - zj.ravel()
        L = L + float(nb.valid) * 0.5 * r3 * np.exp(-(dz * dz.conjugate()).real)
        ends.append((zj.ravel()[-1], thj.ravel()[-1], float(nb.valid)))
    J = P.dt * float(L.sum())
    e = abs(delta[-1]) - r_end
    J += 0.5 * r4 * e * e
    (za, tha, ma), (zb, thb, mb) = ends
    if P.balance_cost == 'cos':
        J += 0.5 * r5 * (ma * math.cos(th[-1] - tha) + mb * math.cos(th[-1] - thb))
    else:
        g_a = (np.angle(za - c[-1]) - ang[-1]) % TWO_PI
        g_b = (ang[-1] - np.angle(zb - c[-1])) % TWO_PI
        J += ma * mb * 0.5 * r5 * (g_a - g_b) ** 2
    return J


def consensus_update(gamma, grad, ahead, behind, params):
    """
    Gradient-plus-consensus update (5.37), then the limits.

    ``gamma_i+ = gamma_i - mu dJ_i/dgamma_i - sum_{j in N_i} alpha (gamma_i - gamma_j)``,
    over the valid neighbours; ``v`` is clipped to ``[v_min, v_max]`` and
    ``beta`` to ``+-beta_max`` (Fig. 5.12).
    """
    P = params
    v, beta = (np.asarray(g, dtype=float) for g in gamma)
    gv, gb = grad
    cv = 0.0
    cb = 0.0
    for nb in (ahead, behind):
        m = np.asarray(nb.valid, dtype=float)
        cv = cv + m * P.alpha * (v - nb.v)
        cb = cb + m * P.alpha * (beta - nb.beta)
    v_new = v - P.mu * gv - cv                                      # Eq. (5.37) [m/s]
    b_new = beta - P.mu * gb - cb                                   # Eq. (5.37) [rad]
    return (np.clip(v_new, P.v_min, P.v_max), np.clip(b_new, -P.beta_max, P.beta_max))


def agent_step(own, gamma, ahead, behind, target, params):
    """
    One control step of Alg. 3 for one agent (or a batch of agents).

    Parameters
    ----------
    own : Pose
        Own pose measured at step ``k``.
    gamma : (v, beta)
        Own set-points applied during the previous step.
    ahead, behind : Neighbour
        The ring neighbours' data of step ``k - 1`` (pose, ``gamma_j``, age).
    target : Target
        Target measurement at step ``k``.
    params : AgentParams
        Gains, horizon, limits and cost weights of the agent.

    Returns
    -------
    StepResult
        New ``(v, beta)`` to apply during step ``k``, plus ``J_i`` and its
        gradient at the old ``gamma_i``.  Where the inputs make the update
        non-finite (a NaN pose or message), the old set-points are kept
        (clipped to the limits; 0 if they are not finite either).

    """
    with np.errstate(all='ignore'):
        J, gv, gb = cost_and_gradient(own, gamma, ahead, behind, target, params)
        v, beta = consensus_update(gamma, (gv, gb), ahead, behind, params)
    # a non-finite measurement or message must never reach the wheels: keep the old set-points
    bad = ~(np.isfinite(v) & np.isfinite(beta))
    if np.any(bad):
        v_old, b_old = consensus_update(gamma, (0.0, 0.0), ahead._replace(valid=False),
                                        behind._replace(valid=False), params)
        v = np.where(bad, np.nan_to_num(v_old, nan=0.0), v)
        beta = np.where(bad, np.nan_to_num(b_old, nan=0.0), beta)
    return StepResult(v, beta, J, gv, gb)
