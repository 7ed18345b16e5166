"""
Centralized parameterized MPC, "locker room" (Alg. 2, Sec. 5.4.3).

The closed-loop law (5.16)-(5.18) has the parameters
``gamma = [k_d, k_p, K, u0]`` (5.22):

* (5.17) ``omega = u0 1 + K D cos(D^T theta)`` [rad/s] (angular rate about the target),
* (5.16a) ``v = omega * d``, ``d_i = ||p_i - c||`` [m/s],
* (5.18) ``e_dot_i = (p_i - c)^T / d_i ([v_i cos theta_i; v_i sin theta_i] - f_c) - f_r`` [m/s],
* (5.16b) ``beta = arctan(l / r + k_p e + k_d e_dot)`` [rad], ``e = d - r``.

The cost (5.34) ``J = int (L1 + L2 + L3) dt + Psi1 + Psi2`` uses (5.29a)-(5.33a).
It is evaluated on the explicit Euler grid ``q_{k+1} = q_k + dt f(q_k, gamma, t_k)``
and its gradient ``dJ/dgamma`` comes from the costates of Thm 5.2, (5.27)-(5.28),
integrated backward on the same grid (the discrete adjoint), so it matches
finite differences of the discrete ``J`` to rounding.  The target ``c(t)`` and
radius ``r(t)`` follow the known :class:`~merlin_convoy.model.Schedule`; they do
not depend on ``gamma``, so their costates vanish and are not carried.

:func:`plan` is Alg. 2: steepest descent (5.36) with an Armijo step.
"""
from dataclasses import dataclass
import math
from typing import NamedTuple

from merlin_convoy.model import Schedule
import numpy as np

TWO_PI = 2.0 * math.pi
BALANCE_COSTS = ('cos', 'gap')

#: gamma_0 of the three centralized scenarios of 5.5.1 (L1966, L1968, L1980)
GAMMA0_STATIC = (0.6, 0.1, 2.0, 2.0)
GAMMA0_SHRINK = (0.6, 0.1, 2.0, 2.0)
GAMMA0_MOVING = (0.6, 0.2, 3.0, 10.0)


@dataclass(frozen=True)
class CentralParams:
    """
    Parameters of Alg. 2 (the text gives only Delta t = 0.001 s for 5.5.1).

    Parameters
    ----------
    t_f : float
        Planning horizon [s], ``> dt`` (not given; default 2).
    dt : float
        Euler step [s], ``> 0`` (5.5.1 uses 0.001, the default).  The closed
        loop is stiff for large ``u0`` (``v = u0 d``): at ``u0 = 10`` the Euler
        costates diverge with ``dt = 0.01``.
    weights : tuple of 5 floats
        ``[rho1 .. rho5]``, ``>= 0`` (not given for 5.5.1; the 5.6 values).
    wheelbase : float
        ``l`` [m], ``> 0``.
    balance_cost : str
        ``'cos'``: (5.33a) ``rho5/2 sum cos(theta_{i+1} - theta_i)``;
        ``'gap'`` (default): ``rho5/2 sum (g_i - 2 pi / N)^2`` on the polar gaps.

    """

    t_f: float = 2.0
    dt: float = 0.001
    weights: tuple = (5.0, 10.0, 1.0, 30.0, 8.0)
    wheelbase: float = 0.25
    balance_cost: str = 'gap'

    def __post_init__(self):
        for name in ('t_f', 'dt', 'wheelbase'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be > 0, got {value!r}')
        if self.t_f < self.dt:
            raise ValueError(f't_f must be >= dt = {self.dt} s, got {self.t_f}')
        w = tuple(float(x) for x in self.weights)
        if len(w) != 5 or not all(math.isfinite(x) and x >= 0 for x in w):
            raise ValueError('weights must be 5 finite values >= 0 [rho1..rho5], '
                             f'got {self.weights!r}')
        object.__setattr__(self, 'weights', w)
        if self.balance_cost not in BALANCE_COSTS:
            raise ValueError(f'balance_cost must be one of {"|".join(BALANCE_COSTS)}, '
                             f'got {self.balance_cost!r}')
        object.__setattr__(self, 'K', max(1, int(round(self.t_f / self.dt))))


def check_gamma(gamma):
    """Return ``gamma = [k_d, k_p, K, u0]`` as a float array; refuse a bad length or non-finite."""
    g = np.asarray(gamma, dtype=float)
    if g.shape != (4,) or not np.all(np.isfinite(g)):
        raise ValueError(f'gamma must be 4 finite values [k_d, k_p, K, u0], got {gamma!r}')
    return g


class _Loop(NamedTuple):
    fx: np.ndarray
    fy: np.ndarray
    fth: np.ndarray
    v: np.ndarray
    beta: np.ndarray
    omega: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    s: np.ndarray
    n: np.ndarray      # (2, N) unit vectors p - c
    d: np.ndarray
    a: np.ndarray      # heading differences theta_{i+1} - theta_i


def law(x, y, th, gamma, c, r, f_c, f_r, ell):
    """
    Evaluate the centralized control of (5.16)-(5.18) and the closed loop (5.15).

    ``x, y, th`` have the agents on the last axis (shape ``(N,)`` or
    ``(K, N)``); ``c`` and ``f_c`` are ``(cx, cy)`` pairs and ``r, f_r``
    scalars or ``(K, 1)`` columns that broadcast against them.

    Returns a record with ``fx, fy, fth`` (the state rates), ``v`` [m/s],
    ``beta`` [rad], ``omega`` [rad/s], ``e, e_dot`` [m, m/s] and intermediates.
    """
    k_d, k_p, K, u0 = gamma
    a = np.roll(th, -1, axis=-1) - th                         # D^T theta
    ca = np.cos(a)
    omega = u0 + K * (np.roll(ca, 1, axis=-1) - ca)           # Eq. (5.17) [rad/s]
    dx, dy = x - c[0], y - c[1]
    d = np.hypot(dx, dy)
    n = (dx / d, dy / d)
    v = omega * d                                             # Eq. (5.16a) [m/s]
    ch, sh = np.cos(th), np.sin(th)
    e = d - r
    e_dot = n[0] * (v * ch - f_c[0]) + n[1] * (v * sh - f_c[1]) - f_r   # Eq. (5.18) [m/s]
    s = ell / r + k_p * e + k_d * e_dot                       # tan(beta), Eq. (5.16b)
    beta = np.arctan(s)                                       # Eq. (5.16b) [rad]
    return _Loop(v * ch, v * sh, v * s / ell, v, beta, omega, e, e_dot, s, n, d, a)


def _costs(X, Y, TH, lp, c, r, P):
    """Compute the running costs (5.29a)-(5.31a) per grid row ``k < K`` and the terminal cost."""
    r1, r2, r3, r4, r5 = P.weights
    x, y, th = X[:-1], Y[:-1], TH[:-1]
    L1 = 0.5 * r1 * (lp.omega * lp.omega).sum(axis=-1)        # Eq. (5.29a)
    thd = 0.5 * math.pi + np.arctan2(lp.n[1], lp.n[0])
    L2 = -0.5 * r2 * np.cos(th - thd).sum(axis=-1)            # Eq. (5.30a)
    ex = np.exp(-((np.roll(x, -1, axis=-1) - x) ** 2 + (np.roll(y, -1, axis=-1) - y) ** 2))
    L3 = r3 * ex.sum(axis=-1)                                 # Eq. (5.31a), every edge twice
    xK, yK, thK = X[-1], Y[-1], TH[-1]
    cK = (c[0][-1, 0], c[1][-1, 0])
    e = np.hypot(xK - cK[0], yK - cK[1]) - r[-1, 0]
    Psi = 0.5 * r4 * float(e @ e)                             # Eq. (5.32a)
    if P.balance_cost == 'cos':
        Psi += 0.5 * r5 * float(np.cos(np.roll(thK, -1) - thK).sum())   # Eq. (5.33a)
    else:
        ang = np.arctan2(yK - cK[1], xK - cK[0])
        g = (np.roll(ang, -1) - ang) % TWO_PI - TWO_PI / xK.size
        Psi += 0.5 * r5 * float(g @ g)                        # gap-balancing variant
    return L1 + L2 + L3, Psi


class Plan(NamedTuple):
    """A simulated horizon: grid, states, inputs and the cost."""

    t: np.ndarray       # (K + 1,) [s]
    x: np.ndarray       # (K + 1, N) [m]
    y: np.ndarray
    theta: np.ndarray   # [rad]
    v: np.ndarray       # (K, N) [m/s]
    beta: np.ndarray    # (K, N) [rad]
    J: float


def _schedule_grid(schedule, t0, P):
    """
    Grid times and the schedule on it: ``(t, (cx, cy), r, (fcx, fcy), fr)``.

    Each is a column ``(K+1, 1)``.
    """
    t = t0 + P.dt * np.arange(P.K + 1)
    c = np.array([schedule.c(tk) for tk in t])
    fc = np.array([schedule.f_c(tk) for tk in t])
    r = np.array([[schedule.r(tk)] for tk in t])
    fr = np.array([[schedule.f_r(tk)] for tk in t])
    return t, (c[:, :1], c[:, 1:]), r, (fc[:, :1], fc[:, 1:]), fr


def rollout(q0, gamma, schedule, P, t0=0.0, grid=None, detail=False):
    """
    Simulate (5.15) under (5.16)-(5.18) with Euler steps and evaluate (5.34).

    ``q0 = (x, y, theta)``, three ``(N,)`` arrays, agents CCW ordered.
    With ``detail`` the law's intermediates on the grid are returned too.
    """
    g = check_gamma(gamma)
    x0, y0, th0 = (np.asarray(a, dtype=float) for a in q0)
    N = x0.size
    if N < 3:
        raise ValueError(f'the ring needs N >= 3 agents, got {N}')
    t, c, r, fc, fr = grid if grid is not None else _schedule_grid(schedule, t0, P)
    K = P.K
    X = np.empty((K + 1, N))
    Y = np.empty((K + 1, N))
    TH = np.empty((K + 1, N))
    X[0], Y[0], TH[0] = x0, y0, th0
    ell, dt = P.wheelbase, P.dt
    with np.errstate(all='ignore'):     # a diverging candidate gives J = inf or nan
        for k in range(K):
            lp = law(X[k], Y[k], TH[k], g, (c[0][k, 0], c[1][k, 0]), r[k, 0],
                     (fc[0][k, 0], fc[1][k, 0]), fr[k, 0], ell)
            X[k + 1] = X[k] + dt * lp.fx                      # Euler on Eq. (5.15)
            Y[k + 1] = Y[k] + dt * lp.fy
            TH[k + 1] = TH[k] + dt * lp.fth
        cols = ((c[0][:-1], c[1][:-1]), r[:-1], (fc[0][:-1], fc[1][:-1]), fr[:-1])
        lp = law(X[:-1], Y[:-1], TH[:-1], g, cols[0], cols[1], cols[2], cols[3], ell)
        L, Psi = _costs(X, Y, TH, lp, c, r, P)
        J = float(dt * L.sum() + Psi)
    plan_ = Plan(t, X, Y, TH, lp.v, lp.beta, J)
    return (plan_, lp, cols) if detail else plan_


def _backward(K, dt, k_d, k_p, lx, ly, lth, ch, sh, sl, vl, kdnh, om, dk, n0, n1, tx, ty,
              Ksp, Ksa, kdv_nhp, v, lp, dom_dK, Lx, Ly, Lth, acc):
    """Sweep the discrete costates (5.27)-(5.28) back; fill ``acc`` with lambda^T df/dgamma."""
    for k in range(K - 1, -1, -1):
        # lambda^T df/dz at row k, Eq. (5.28)
        A = lx * ch[k] + ly * sh[k] + lth * sl[k]             # coefficient of dv/dz
        Bs = lth * vl[k]                                      # coefficient of ds/dz
        C = A + Bs * kdnh[k]
        Cw = C * om[k] + Bs * k_p
        Cd = C * dk[k]
        Bk = Bs * k_d
        gx = Cw * n0[k] + Bk * tx[k]
        gy = Cw * n1[k] + Bk * ty[k]
        u1, u2 = Cd * Ksp[k], Cd * Ksa[k]
        gth = (np.roll(u1, -1) + np.roll(u2, 1) - u1 - u2 + Bs * kdv_nhp[k]
               + v[k] * (ly * ch[k] - lx * sh[k]))
        # (5.27): lambda^T df/dgamma
        acc[0, k] = Bs @ lp.e_dot[k]
        acc[1, k] = Bs @ lp.e[k]
        acc[2, k] = Cd @ dom_dK[k]
        acc[3, k] = Cd.sum()
        lx = lx + dt * (gx + Lx[k])                           # Eq. (5.28), discrete
        ly = ly + dt * (gy + Ly[k])
        lth = lth + dt * (gth + Lth[k])


def gradient(q0, gamma, schedule, P, t0=0.0):
    """
    ``J`` and ``dJ/dgamma`` (5.26) from the costates of Thm 5.2, backward on the Euler grid.

    (5.28) ``lambda_k = lambda_{k+1} + dt [(df/dq)^T lambda_{k+1} + (dL/dq)^T]``,
    ``lambda_K = (dPsi/dq)^T``;
    (5.27) ``xi_k = xi_{k+1} + dt [(dL/dgamma)^T + (df/dgamma)^T lambda_{k+1}]``,
    ``xi_K = 0`` (Psi does not depend on gamma); ``dJ/dgamma = xi_0^T``.
    """
    g = check_gamma(gamma)
    grid = _schedule_grid(schedule, t0, P)
    t, c, r, fc, fr = grid
    plan_, lp, cols = rollout(q0, g, schedule, P, grid=grid, detail=True)
    k_d, k_p, Kc, u0 = g
    r1, r2, r3, r4, r5 = P.weights
    ell, dt, K = P.wheelbase, P.dt, P.K
    X, Y, TH = plan_.x, plan_.y, plan_.theta
    N = X.shape[1]
    # terminal costate lambda_K = dPsi/dq
    x, y, th = X[K], Y[K], TH[K]
    dx, dy = x - c[0][K, 0], y - c[1][K, 0]
    d = np.hypot(dx, dy)
    e = d - r[K, 0]
    lx, ly = r4 * e * dx / d, r4 * e * dy / d                 # d Psi1 / dp
    if P.balance_cost == 'cos':
        sa = np.sin(np.roll(th, -1) - th)
        lth = 0.5 * r5 * (sa - np.roll(sa, 1))                # d Psi2 / dtheta, (5.33a)
    else:
        ang = np.arctan2(dy, dx)
        gg = (np.roll(ang, -1) - ang) % TWO_PI - TWO_PI / N
        dphi = r5 * (np.roll(gg, 1) - gg)
        lx = lx - dphi * dy / (d * d)
        ly = ly + dphi * dx / (d * d)
        lth = np.zeros(N)
    # step coefficients on the whole grid (rows k < K), see the chain in docs/convoy.md
    x, y, th = X[:-1], Y[:-1], TH[:-1]
    n0, n1 = lp.n
    dk, v, s, om, a = lp.d, lp.v, lp.s, lp.omega, lp.a
    ch, sh = np.cos(th), np.sin(th)
    nh = n0 * ch + n1 * sh
    nhp = -n0 * sh + n1 * ch
    wx, wy = v * ch - cols[2][0], v * sh - cols[2][1]
    wn = wx * n0 + wy * n1
    tx, ty = (wx - wn * n0) / dk, (wy - wn * n1) / dk         # (I - n n^T)(v h - f_c) / d
    sa = np.sin(a)
    sp = np.roll(sa, 1, axis=-1)
    ca = np.cos(a)
    dom_dK = np.roll(ca, 1, axis=-1) - ca
    # dL/dq on the grid
    W = r1 * om
    Lth = Kc * (W * (-sp - sa) + np.roll(W * sp, -1, axis=-1) + np.roll(W * sa, 1, axis=-1))
    se = np.sin(th - (0.5 * math.pi + np.arctan2(n1, n0)))
    Lth = Lth + 0.5 * r2 * se
    Lx = 0.5 * r2 * se * n1 / dk                              # -rho2/2 sin * dthd/dp
    Ly = -0.5 * r2 * se * n0 / dk
    ax, ay = x - np.roll(x, -1, axis=-1), y - np.roll(y, -1, axis=-1)
    ea = np.exp(-(ax * ax + ay * ay))
    bx, by = x - np.roll(x, 1, axis=-1), y - np.roll(y, 1, axis=-1)
    eb = np.exp(-(bx * bx + by * by))
    Lx = Lx - 2.0 * r3 * (ea * ax + eb * bx)
    Ly = Ly - 2.0 * r3 * (ea * ay + eb * by)
    # dL/dgamma summed over the grid (only L1 depends on gamma, through omega)
    xi = dt * np.array([0.0, 0.0, r1 * float((om * dom_dK).sum()), r1 * float(om.sum())])
    sl = s / ell
    vl = v / ell
    kdnh = k_d * nh
    kdv_nhp = k_d * v * nhp
    Ksp, Ksa = Kc * sp, Kc * sa
    acc = np.zeros((4, K))
    with np.errstate(over='ignore', invalid='ignore'):    # a stiff loop is reported below
        _backward(K, dt, k_d, k_p, lx, ly, lth, ch, sh, sl, vl, kdnh, om, dk, n0, n1, tx, ty,
                  Ksp, Ksa, kdv_nhp, v, lp, dom_dK, Lx, Ly, Lth, acc)
    xi = xi + dt * acc.sum(axis=1)
    with np.errstate(over='ignore'):
        finite = math.isfinite(float(np.linalg.norm(xi))) and math.isfinite(plan_.J)
    if not finite:
        raise ValueError(f'dJ/dgamma is not finite at gamma = {list(g)}: '
                         f'the Euler step dt = {dt} s '
                         'is too large for this stiff closed loop; use a smaller dt')
    return plan_.J, xi


class PlanResult(NamedTuple):
    """Output of :func:`plan`: ``gamma*``, and per iteration gamma, cost, gradient norm, step."""

    gamma: np.ndarray
    J: list
    grad_norm: list
    steps: list
    converged: bool
    history: list = []


def plan(q0, gamma0, schedule, P=None, t0=0.0, max_iter=30, s0=1.0, shrink=0.5,
         sigma=1e-4, s_min=1e-10, grad_tol=1e-3, rel_tol=1e-4, progress=None):
    """
    Alg. 2: steepest descent (5.36) ``gamma <- gamma - s dJ/dgamma`` with an Armijo step.

    Backtracking: the trial steps are ``s = s_start shrink^m``, ``m = 0, 1, ...``;
    the first one meeting the Armijo condition
    ``J(gamma - s g) <= J(gamma) - sigma s ||g||^2`` is taken, and halving
    continues while it lowers ``J`` further; then one quadratic-interpolation
    trial through ``J(0)``, ``J'(0) = -||g||^2`` and the best ``J(s)`` is
    taken if it is lower still (the text's constants are not given; without
    this refinement steepest descent crawls along the stiff ``u0`` direction).
    ``s_start`` is ``s0`` at the first iteration and then four times the last
    accepted step (at most ``s0``).

    Stops (``converged = True``) when the step falls below ``s_min``,
    ``||g|| < grad_tol`` or the relative decrease of ``J`` is below
    ``rel_tol``; otherwise after ``max_iter`` iterations.
    ``progress(it, J, grad_norm)`` is called once per iteration.
    """
    P = P or CentralParams()
    gam = check_gamma(gamma0)
    grid = _schedule_grid(schedule, t0, P)
    J, g = gradient(q0, gam, schedule, P, t0)
    Js, norms, steps, hist = [J], [float(np.linalg.norm(g))], [], [gam.copy()]
    if progress:
        progress(0, J, norms[-1])
    converged = False
    s_start = s0
    for it in range(1, max_iter + 1):
        gn2 = float(g @ g)
        if math.sqrt(gn2) < grad_tol:
            converged = True
            break
        s = s_start
        best = None
        while s >= s_min:
            cand = gam - s * g                                # Eq. (5.36)
            Jc = rollout(q0, cand, schedule, P, grid=grid).J
            if best is None:
                if math.isfinite(Jc) and Jc <= J - sigma * s * gn2:
                    best = (Jc, s, cand)                      # Armijo condition met
            elif math.isfinite(Jc) and Jc < best[0]:
                best = (Jc, s, cand)
            else:
                break
            s *= shrink
        if best is None:
            converged = True
            break
        # one quadratic-interpolation trial (Nocedal & Wright 3.5) through J(0), J'(0), J(s)
        Jb, sb, _ = best
        curv = Jb - J + gn2 * sb
        if curv > 0:
            sq = gn2 * sb * sb / (2.0 * curv)
            cand = gam - sq * g
            Jc = rollout(q0, cand, schedule, P, grid=grid).J
            if math.isfinite(Jc) and Jc < Jb:
                best = (Jc, sq, cand)
        J_old = J
        _, s, gam = best
        J, g = gradient(q0, gam, schedule, P, t0)
        Js.append(J)
        norms.append(float(np.linalg.norm(g)))
        steps.append(s)
        hist.append(gam.copy())
        s_start = min(s0, 4.0 * s)
        if progress:
            progress(it, J, norms[-1])
        if abs(J_old - J) <= rel_tol * max(1.0, abs(J)):
            converged = True
            break
    return PlanResult(gam, Js, norms, steps, converged, hist)


def default_schedule():
    """Return a static target at the origin on a 2.5 m circle."""
    return Schedule()
