"""
Readiness of a ring of car-like followers around a leader (dissertation Ch. 4, App. B).

Pure numpy; no rclpy.  Symbols follow the dissertation, with the renames its
notes ask for (``../shared/design/ch4-ch5-notes.md`` section 0.5):

* ``gamma`` (4.24), the size of the leader's jump, is ``perturbation`` here;
* ``eta`` of (4.19), ``1 / (l + eps cos phi)``, is :func:`control_gain`;
  the Armijo step of (4.33) is ``step``; the costate is ``xi``;
* ``phi`` is the offset angle of the off-centre point (4.17), unrelated to
  the ``phi`` of Ch. 3 and 5.

Garbles of the text that this module corrects:

* (4.18)/(4.19) set the wheelbase ``l = 1``; here ``l`` is general:
  ``eta = 1 / (l + eps cos phi)`` and ``p1 = l p3(theta) + eps p3(theta - phi)``;
* (4.27): the leader starts at ``x_l(0) = x_l* + delta x_l``;
* (4.32), middle line: ``P4 P3^T`` (the text prints ``P4 P1^T``).

The readiness cost (4.26)/(4.27) is normalised as the **mean** over the
perturbation direction,

    J(theta0) = (1 / 2 pi) int_0^{2 pi} E(x(T; theta0, theta_l)) d theta_l
              ~ (1 / K) sum_k E(x(T; theta0, 2 pi k / K)),

i.e. the dissertation's integral divided by ``2 pi``.  The K-point rule on
the periodic integrand is the trapezoid rule, exact for trigonometric
polynomials of degree < K in ``theta_l`` (spectral accuracy).

The state ``s = [x_f; theta_f]`` is integrated with fixed-step classical RK4
and the gradient ``dJ/d theta0`` is the **exact discrete adjoint** of that
RK4 scheme (backpropagation through the stages), i.e. the derivative of the
computed J to rounding error.  Its continuous limit is the costate system
(4.28)-(4.32), which :func:`costate_rhs` implements for reference.
"""
from dataclasses import dataclass, field
import math

from merlin_convoy import graph as G
import numpy as np

# --------------------------------------------------------------------------
# edge-tension energy (4.9)-(4.14)
# --------------------------------------------------------------------------


def edge_vectors(x, edges):
    """``x_i - x_j`` for every edge ``k = (i, j)``; ``(..., N, 2)`` -> ``(..., M, 2)``."""
    edges = np.asarray(edges, dtype=int)
    return x[..., edges[:, 0], :] - x[..., edges[:, 1], :]


def tension(r, c, d):
    """Edge tension ``e_ij(r) = c_ij (r - d_ij)`` (4.11) [sqrt of energy units]."""
    return c * (r - d)  # Eq. (4.11)


def energy(x, edges, c, d):
    """
    Edge-tension energy ``E(x) = sum_k 1/2 e_k(||x_i - x_j||)^2`` (4.9)-(4.11).

    The double sum of (4.9) counts every edge twice and (4.10) halves it
    again, so ``E = sum over the M edges of e_k^2 / 2``.

    Parameters
    ----------
    x : ndarray, shape (..., N, 2)
        Positions [m].
    edges : array_like of int, shape (M, 2)
        The edges ``(i, j)``, indices into ``N``.
    c, d : ndarray, shape (M,)
        Weights ``c_ij > 0`` and rest lengths ``d_ij`` [m].

    Returns
    -------
    ndarray, shape (...)

    """
    r = np.linalg.norm(edge_vectors(x, edges), axis=-1)
    return 0.5 * np.sum(tension(r, c, d) ** 2, axis=-1)  # Eq. (4.9)-(4.10)


def weight_w1(r, c, d):
    """``[W1]_kk = w(r_k) = e e' / r = c^2 (1 - d / r)`` (Example 4.1)."""
    return c * c * (1.0 - d / r)


def weight_w2(r, c, d):
    """``[W2]_kk = w'(r_k) / r_k = c^2 d / r^3`` (Example 4.1)."""
    return c * c * d / r ** 3


def energy_gradient(x, edges, c, d, D=None):
    """
    ``(dE/dx)^T = ((D W1 D^T) (x) I_2) x`` (unnumbered, L1280), shape ``(..., N, 2)``.

    Row ``i`` is ``-mu_i`` of (4.14): ``sum_j w_ij (x_i - x_j)``.
    ``D`` is the incidence matrix (built from ``edges`` when omitted).
    """
    if D is None:
        D = G.incidence_matrix(edges, x.shape[-2])
    e = D.T @ x                                    # rows x_head - x_tail, (..., M, 2)
    r = np.linalg.norm(e, axis=-1)
    return D @ (weight_w1(r, c, d)[..., None] * e)  # Eq. (4.15) without the sign


def rigidity_matrix(x, edges):
    """
    Build the rigidity matrix ``R(x)``, shape ``(M, 2N)``.

    Row ``k = (i, j)`` holds ``(x_i - x_j)^T`` in block ``i`` and
    ``(x_j - x_i)^T`` in block ``j`` (standard; the text does not define it).
    """
    edges = np.asarray(edges, dtype=int)
    n = x.shape[0]
    R = np.zeros((len(edges), 2 * n))
    dx = x[edges[:, 0]] - x[edges[:, 1]]
    for k, (i, j) in enumerate(edges):
        R[k, 2 * i:2 * i + 2] = dx[k]
        R[k, 2 * j:2 * j + 2] = -dx[k]
    return R


def energy_hessian(x, edges, c, d):
    """
    ``d2E/dx2 = (D W1 D^T) (x) I_2 + R(x)^T W2(x) R(x)`` (L1284), shape ``(2N, 2N)``.

    At ``x*`` the first term vanishes ([W1]_kk = 0) and ``W2 = diag((c/d)^2)`` (4.12)-(4.13).
    """
    n = x.shape[0]
    D = G.incidence_matrix(edges, n)
    r = np.linalg.norm(edge_vectors(x, edges), axis=-1)
    L1 = D @ np.diag(weight_w1(r, c, d)) @ D.T
    R = rigidity_matrix(x, edges)
    return np.kron(L1, np.eye(2)) + R.T @ np.diag(weight_w2(r, c, d)) @ R


def hessian_vector(x, v, D, c, d):
    """``(d2E/dx2) v`` without forming the Hessian; ``x, v`` of shape ``(..., N, 2)``."""
    e = D.T @ x
    dv = D.T @ v
    r = np.linalg.norm(e, axis=-1)
    q = (weight_w1(r, c, d)[..., None] * dv
         + (weight_w2(r, c, d) * np.sum(e * dv, axis=-1))[..., None] * e)
    return D @ q


# --------------------------------------------------------------------------
# off-centre-point control (4.16)-(4.21)
# --------------------------------------------------------------------------


def p3(theta):
    """Return ``p3 = [cos theta, sin theta]^T`` (4.21) at ``theta``, shape ``(..., 2)``."""
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def p2(theta):
    """Return ``p2 = [-sin theta, cos theta]^T`` (4.19) ``= dp3/dtheta`` at ``theta``."""
    return np.stack([-np.sin(theta), np.cos(theta)], axis=-1)


def p1(theta, wheelbase, eps, phi):
    """Return ``p1 = l p3(theta) + eps p3(theta - phi)`` (4.19, general wheelbase ``l``)."""
    return wheelbase * p3(theta) + eps * p3(theta - phi)


def p4(theta, wheelbase, eps, phi):
    """``p4 = dp1/dtheta = l p2(theta) + eps p2(theta - phi)`` (4.32)."""
    return wheelbase * p2(theta) + eps * p2(theta - phi)


def control_gain(wheelbase, eps, phi):
    """``1 / det M = 1 / (l + eps cos phi)`` (the dissertation's eta of (4.19)) [1/m]."""
    return 1.0 / (wheelbase + eps * math.cos(phi))


def off_centre_point(x, theta, wheelbase, eps, phi):
    """``z_i = x_i + l p3(theta_i) + eps p3(theta_i - phi)`` (4.17) [m], rear-axle ``x_i``."""
    return x + p1(theta, wheelbase, eps, phi)  # Eq. (4.17)


def point_jacobian(theta, wheelbase, eps, phi):
    """
    ``M(theta)`` of (4.18), ``z' = M [v; omega]``.

    Columns ``p3(theta)`` and ``l p2(theta) + eps p2(theta - phi)``;
    ``det M = l + eps cos phi`` (the text's form is ``l = 1``).
    """
    return np.stack([p3(theta), p4(theta, wheelbase, eps, phi)], axis=-1)


def control(mu, theta, wheelbase, eps, phi):
    """
    ``[v_i; omega_i] = eta [p1(theta_i)^T; p2(theta_i)^T] mu_i`` (4.19): ``M^{-1} mu``.

    Parameters
    ----------
    mu : ndarray, shape (..., 2)
        Desired velocity of the off-centre point (4.14) [m/s].
    theta : ndarray, shape (...)
        Headings [rad].
    wheelbase, eps, phi : float
        Wheelbase ``l`` [m], offset ``eps`` [m] and angle ``phi`` [rad] of the
        controlled point (4.17).

    Returns
    -------
    v, omega : ndarray, shape (...)
        Speed [m/s] and yaw rate [rad/s]; the steering angle is
        ``beta = atan(l omega / v)`` (singular at ``v = 0``; simulate with ``(v, omega)``).

    """
    k = control_gain(wheelbase, eps, phi)
    v = k * np.sum(p1(theta, wheelbase, eps, phi) * mu, axis=-1)   # Eq. (4.19) [m/s]
    omega = k * np.sum(p2(theta) * mu, axis=-1)                     # Eq. (4.19) [rad/s]
    return v, omega


def steering_angle(v, omega, wheelbase):
    """``beta = atan(l omega / v)`` from (4.16) [rad] (undefined for ``v = 0``)."""
    return np.arctan(wheelbase * omega / v)


# --------------------------------------------------------------------------
# the problem: graph, geometry, car parameters, horizon, quadrature
# --------------------------------------------------------------------------

#: Defaults of ``merlin readiness`` (the regime of the notes' prototype, where
#: J(opt) <= J(tang) < J(uniform) holds; see docs/readiness.md).
DEFAULTS = {'n_followers': 6, 'radius': 1.0, 'wheelbase': 1.0, 'eps': 0.1, 'phi': 0.0,
            'perturbation': 0.1, 'horizon': 12.0, 'n_directions': 16, 'dt': 0.1}


#: Memory bound for the RK4 stages the exact adjoint keeps [bytes].
MAX_STAGE_BYTES = 1e9


@dataclass
class Readiness:
    """
    One readiness problem (4.27): ring, graph, car parameters, jump, horizon, quadrature.

    Parameters
    ----------
    n_followers : int
        ``N_f >= 3`` (the leader is not counted).
    radius : float
        Circle radius ``R > 0`` [m].
    wheelbase : float
        ``l > 0`` [m].
    eps : float
        Offset ``eps > 0`` of the controlled point (4.17) [m].
    phi : float
        Offset angle, ``|phi| < pi/2`` (4.17) [rad].
    perturbation : float
        Size ``gamma > 0`` of the leader's jump (4.24) [m].
    horizon : float
        ``T > 0`` [s].
    n_directions : int
        Quadrature nodes ``K >= 1`` over ``theta_l in [0, 2 pi)``.
    dt : float
        Largest RK4 step [s]; the step used is ``T / n_steps`` with ``n_steps``
        the smallest integer making it ``<= dt`` and ``<= 1 / (eta (l + eps)
        lambda_max)`` (``lambda_max`` of the follower Hessian block at ``x*``).
    edges, weights : array_like, optional
        Edge list over nodes ``0..N_f`` (leader ``N_f``) and weights ``c_ij``;
        default the ring with spokes of Fig. 4.1 with ``c_ij = 1``.

    """

    n_followers: int = DEFAULTS['n_followers']
    radius: float = DEFAULTS['radius']
    wheelbase: float = DEFAULTS['wheelbase']
    eps: float = DEFAULTS['eps']
    phi: float = DEFAULTS['phi']
    perturbation: float = DEFAULTS['perturbation']
    horizon: float = DEFAULTS['horizon']
    n_directions: int = DEFAULTS['n_directions']
    dt: float = DEFAULTS['dt']
    edges: object = None
    weights: object = None
    x_star: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        check_parameters(self.n_followers, self.radius, self.wheelbase, self.eps, self.phi,
                         self.perturbation, self.horizon, self.n_directions, self.dt)
        self.n_followers = int(self.n_followers)
        self.n_directions = int(self.n_directions)
        if self.edges is None:
            self.edges = G.ring_with_spokes(self.n_followers)
        if self.weights is None:
            self.weights = np.ones(len(self.edges))
        self.edges, self.weights = G.check_edges(self.edges, self.weights, self.n_followers)
        self.x_star = G.ring_positions(self.n_followers, self.radius)        # Eq. (4.23)
        self.d = G.rest_lengths(self.edges, self.x_star)                      # [m]
        self.D = G.incidence_matrix(self.edges, self.n_followers + 1)
        self.gain = control_gain(self.wheelbase, self.eps, self.phi)         # [1/m]
        # RK4 step: at most dt and at most 1 / (eta (l + eps) lambda_max(H_ff(x*))), the
        # fastest rate of the closed loop linearised at X* (|P3 P1^T| <= l + eps); RK4 is
        # stable up to 2.78 of that product, so stiff graphs (large c_ij) stay stable.
        if self.n_followers <= 300:
            H = energy_hessian(self.x_star, self.edges, self.weights, self.d)[:-2, :-2]
            lam = float(np.linalg.eigvalsh(H)[-1])
        else:                # block Gershgorin bound: 2 x the largest follower weighted degree
            deg = (np.abs(self.D) @ (self.weights ** 2))[:-1]
            lam = 2.0 * float(deg.max())
        rate = self.gain * (self.wheelbase + self.eps) * lam                 # [1/s]
        self.n_steps = max(1, math.ceil(self.horizon / min(self.dt, 1.0 / rate) - 1e-9))
        stage_bytes = 4 * 3 * 8 * self.n_steps * self.n_directions * self.n_followers
        if stage_bytes > MAX_STAGE_BYTES:
            raise ValueError(
                f'horizon {self.horizon:g} s needs {self.n_steps} RK4 steps x {self.n_directions} '
                f'directions x {self.n_followers} followers = {stage_bytes / 1e9:.1f} GB of '
                f'adjoint stages, at most {MAX_STAGE_BYTES / 1e9:g} GB: shorten the horizon or '
                'use fewer directions or followers')
        self.h = self.horizon / self.n_steps                                  # [s]
        self.directions = 2.0 * math.pi * np.arange(self.n_directions) / self.n_directions
        self.leader = self.x_star[-1] + leader_perturbation(self.directions, self.perturbation)

    @property
    def alpha(self):
        """Polar angles of the followers on the ring [rad]."""
        return 2.0 * math.pi * np.arange(self.n_followers) / self.n_followers

    def parameters(self):
        """JSON-ready dict of the parameters."""
        return {'n_followers': self.n_followers, 'radius': self.radius,
                'wheelbase': self.wheelbase, 'eps': self.eps, 'phi': self.phi,
                'perturbation': self.perturbation, 'horizon': self.horizon,
                'n_directions': self.n_directions, 'dt': self.h,
                'n_steps': self.n_steps, 'n_edges': len(self.edges),
                'normalisation': 'mean over the perturbation direction theta_l '
                                 '(the integral of (4.27) divided by 2 pi)',
                'quadrature': f'{self.n_directions}-point trapezoid rule on [0, 2 pi)',
                'integrator': 'fixed-step RK4', 'gradient': 'exact discrete adjoint of RK4'}


def check_parameters(n_followers, radius, wheelbase, eps, phi, perturbation, horizon,
                     n_directions=1, dt=0.05):
    """Raise ``ValueError`` (naming the argument and the bound) on invalid geometry or settings."""
    def finite(name, val):
        if not isinstance(val, (int, float, np.integer, np.floating)) or not math.isfinite(val):
            raise ValueError(f'{name} must be a finite number, got {val}')

    for name, val in (('n_followers', n_followers), ('radius', radius), ('wheelbase', wheelbase),
                      ('eps', eps), ('phi', phi), ('perturbation', perturbation),
                      ('horizon', horizon), ('n_directions', n_directions), ('dt', dt)):
        finite(name, val)
    if int(n_followers) != n_followers or n_followers < 3:
        raise ValueError(f'n_followers must be an integer >= 3, got {n_followers}')
    if radius <= 0:
        raise ValueError(f'radius must be > 0, got {radius}')
    if wheelbase <= 0:
        raise ValueError(f'wheelbase must be > 0, got {wheelbase}')
    if eps <= 0:
        raise ValueError(f'eps must be > 0 (Eq. 4.17), got {eps}')
    if not abs(phi) < math.pi / 2:
        raise ValueError(f'offset angle phi must satisfy |phi| < pi/2 (Eq. 4.17), got {phi}')
    if perturbation <= 0:
        raise ValueError(f'perturbation must be > 0 (Eq. 4.24), got {perturbation}')
    if horizon <= 0:
        raise ValueError(f'horizon must be > 0, got {horizon}')
    if int(n_directions) != n_directions or n_directions < 1:
        raise ValueError(f'n_directions must be an integer >= 1, got {n_directions}')
    if dt <= 0:
        raise ValueError(f'dt must be > 0, got {dt}')


def leader_perturbation(theta_l, perturbation):
    """Leader jump ``delta x_l = gamma [cos theta_l, sin theta_l]`` (4.24) [m], ``(..., 2)``."""
    return perturbation * p3(np.asarray(theta_l, dtype=float))  # Eq. (4.24)


def tangential_headings(prob, clockwise=False):
    """Headings tangent to the circle (the initial guess of Sec. 4.2.4) [rad]."""
    return prob.alpha + (-0.5 * math.pi if clockwise else 0.5 * math.pi)


def uniform_headings(prob, value=0.0):
    """All headings equal, ``theta0 = 0`` in Fig. 4.4 [rad]."""
    return np.full(prob.n_followers, float(value))


def radial_headings(prob):
    """Headings pointing away from the centre [rad]."""
    return prob.alpha.copy()


def random_headings(prob, rng):
    """Independent headings uniform on ``[0, 2 pi)`` [rad]."""
    return rng.uniform(0.0, 2.0 * math.pi, prob.n_followers)


def wrap(angle):
    """Angle wrapped to ``(-pi, pi]`` [rad]."""
    return -((-np.asarray(angle) + math.pi) % (2.0 * math.pi) - math.pi)


def deviation_from_tangential(prob, theta):
    """
    ``theta_i - (alpha_i + pi/2)`` wrapped; **positive inward** (toward the leader) [rad].

    For counter-clockwise tangential headings the centre lies at
    ``alpha_i + pi``, so turning toward it increases the heading.
    """
    return wrap(np.asarray(theta) - tangential_headings(prob))


# --------------------------------------------------------------------------
# closed loop (4.20) and its vector-Jacobian product
# --------------------------------------------------------------------------


def _frames(prob, theta):
    """``p1, p2, p3, p4`` of (4.19), (4.21), (4.32) at ``theta`` in one pass, each ``(..., 2)``."""
    c, sn = np.cos(theta), np.sin(theta)
    cp, sp = math.cos(prob.phi), math.sin(prob.phi)
    ell, e = prob.wheelbase, prob.eps
    q3 = np.stack([c, sn], axis=-1)                              # p3(theta)
    q2 = np.stack([-sn, c], axis=-1)                             # p2(theta)
    r3 = np.stack([c * cp + sn * sp, sn * cp - c * sp], axis=-1)  # p3(theta - phi)
    r2 = np.stack([-(sn * cp - c * sp), c * cp + sn * sp], axis=-1)  # p2(theta - phi)
    return ell * q3 + e * r3, q2, q3, ell * q2 + e * r2


def _positions(prob, s, leader):
    """Full position array ``(..., N, 2)`` from the follower states and the (fixed) leader."""
    leader = np.broadcast_to(leader, s.shape[:-2] + (2,))
    return np.concatenate([s[..., :2], leader[..., None, :]], axis=-2)


def closed_loop(prob, s, leader):
    """
    Right-hand side of (4.20) for stacked states ``s = [x_i, y_i, theta_i]``.

    ``x_i' = v_i p3(theta_i)``, ``theta_i' = omega_i`` with ``v_i = eta p1_i . mu_i``,
    ``omega_i = eta p2_i . mu_i`` and ``mu_i = -(dE/dx_i)^T`` (4.14), i.e.
    ``x_f' = -eta P3 P1^T (dE/dx_f)^T``, ``theta_f' = -eta P2^T (dE/dx_f)^T`` (4.20).
    The leader holds still at ``leader`` (4.25).

    Parameters
    ----------
    prob : Readiness
        The problem.
    s : ndarray, shape (..., N_f, 3)
        Rear-axle positions [m] and headings [rad].
    leader : ndarray, shape (..., 2)
        Leader position ``x_l* + delta x_l`` [m].

    Returns
    -------
    ndarray, shape (..., N_f, 3)

    """
    g = energy_gradient(_positions(prob, s, leader), prob.edges, prob.weights, prob.d,
                        prob.D)[..., :-1, :]
    q1, q2, q3, _ = _frames(prob, s[..., 2])
    out = np.empty_like(s)
    v = -prob.gain * np.sum(q1 * g, axis=-1)                     # Eq. (4.19) [m/s]
    out[..., :2] = v[..., None] * q3                             # Eq. (4.20) [m/s]
    out[..., 2] = -prob.gain * np.sum(q2 * g, axis=-1)           # Eq. (4.20) [rad/s]
    return out


def closed_loop_vjp(prob, s, leader, a):
    """
    ``(d g / d s)^T a`` for the closed loop (4.20); ``a`` has the shape of ``s``.

    This is the right-hand side of the costate equations (4.29)-(4.32) up to sign:
    ``xi_x' = eta H_ff (P1 P3^T xi_x + P2 xi_theta)`` and
    ``xi_theta' = eta [dE/dx_f] ((P1 P2^T + P4 P3^T) xi_x - P3 xi_theta)``.
    """
    x = _positions(prob, s, leader)
    g = energy_gradient(x, prob.edges, prob.weights, prob.d, prob.D)[..., :-1, :]
    q1, q2, q3, q4 = _frames(prob, s[..., 2])
    k = prob.gain
    ax, ath = a[..., :2], a[..., 2]
    v = -k * np.sum(q1 * g, axis=-1)
    av = np.sum(ax * q3, axis=-1)                                  # adjoint of v_i
    gbar = np.zeros(x.shape)
    gbar[..., :-1, :] = -k * (av[..., None] * q1 + ath[..., None] * q2)
    out = np.empty_like(s)
    out[..., :2] = hessian_vector(x, gbar, prob.D, prob.weights, prob.d)[..., :-1, :]  # Eq. (4.31)
    out[..., 2] = (v * np.sum(ax * q2, axis=-1)                    # d p3 / d theta = p2
                   - k * av * np.sum(g * q4, axis=-1)              # Eq. (4.32): P4 P3^T
                   + k * ath * np.sum(g * q3, axis=-1))            # Eq. (4.32): -P3 xi_theta
    return out


def costate_rhs_matrix(prob, s, leader, xi):
    """
    Evaluate the costate dynamics (4.31)-(4.32) for one state ``(N_f, 3)``.

    In the text's block-matrix form, ``xi_x' = eta H_ff (P1 P3^T xi_x + P2 xi_theta)`` (4.31) and
    ``xi_theta' = eta [dE/dx_f] ((P1 P2^T + P4 P3^T) xi_x - P3 xi_theta)`` (4.32,
    middle term corrected from the printed ``P4 P1^T``), with ``P_j`` of (4.21)
    and ``[dE/dx_f] = blkdiag(g_i^T)``.  Dense and slow: for checking
    :func:`closed_loop_vjp`, which is the same map.
    """
    n = prob.n_followers
    x = _positions(prob, s, leader)
    H = energy_hessian(x, prob.edges, prob.weights, prob.d)[:2 * n, :2 * n]   # H_ff
    g = energy_gradient(x, prob.edges, prob.weights, prob.d, prob.D)[:-1]
    q1, q2, q3, q4 = _frames(prob, s[:, 2])

    def blk(q):                                    # P_j = blkdiag(p_j(theta_i)), (2 N_f, N_f)
        P = np.zeros((2 * n, n))
        for i in range(n):
            P[2 * i:2 * i + 2, i] = q[i]
        return P

    P1, P2, P3, P4 = blk(q1), blk(q2), blk(q3), blk(q4)
    dE = blk(g).T                                  # [dE/dx_f], (N_f, 2 N_f)
    xx, xt = xi[:, :2].reshape(-1), xi[:, 2]
    k = prob.gain
    out = np.empty_like(xi)
    out[:, :2] = (k * H @ (P1 @ P3.T @ xx + P2 @ xt)).reshape(n, 2)          # Eq. (4.31)
    out[:, 2] = k * dE @ ((P1 @ P2.T + P4 @ P3.T) @ xx - P3 @ xt)           # Eq. (4.32)
    return out


def costate_rhs(prob, s, leader, xi):
    """Continuous costate dynamics (4.29a): ``xi' = -(dg/ds)^T xi`` (for reference and tests)."""
    return -closed_loop_vjp(prob, s, leader, xi)


def energy_rate_terms(prob, s, leader):
    """
    Per-follower terms ``-eta (g_i . p1_i)(g_i . p3_i)`` of ``V'`` (4.22), shape ``(..., N_f)``.

    ``g_i = (dE/dx_i)^T``.  Each is ``<= 0`` for ``phi = 0`` (it equals
    ``-eta (l + eps) (g_i . p3_i)^2``); for ``phi != 0`` it is positive on a band
    of headings of width ``atan(eps |sin phi| / (l + eps cos phi))`` next to
    each of the two directions perpendicular to ``g_i``, i.e. on the fraction
    ``atan(eps |sin phi| / (l + eps cos phi)) / pi`` of all headings.
    """
    g = energy_gradient(_positions(prob, s, leader), prob.edges, prob.weights, prob.d,
                        prob.D)[..., :-1, :]
    q1, _, q3, _ = _frames(prob, s[..., 2])
    return -prob.gain * np.sum(g * q1, axis=-1) * np.sum(g * q3, axis=-1)   # Eq. (4.22)


def energy_rate(prob, s, leader):
    """``V' = dE/dt = (dE/dx_f) x_f'`` along (4.20) (Prop. 4.1 with ``V = E``), shape ``(...)``."""
    g = energy_gradient(_positions(prob, s, leader), prob.edges, prob.weights, prob.d,
                        prob.D)[..., :-1, :]
    return np.sum(g * closed_loop(prob, s, leader)[..., :2], axis=(-1, -2))  # Eq. (4.22)


def positive_rate_fraction(wheelbase, eps, phi):
    """
    Fraction of headings with a positive per-follower term of ``V'`` (4.22).

    ``atan(eps |sin phi| / (l + eps cos phi)) / pi`` (0 for ``phi = 0``).
    """
    return math.atan(eps * abs(math.sin(phi)) / (wheelbase + eps * math.cos(phi))) / math.pi


def prop41_counterexample(prob, theta_l=0.0, margin=0.5):
    """
    Find a state near ``X*`` with ``V' > 0`` along (4.20) when ``phi != 0``: Prop. 4.1 fails.

    Followers at ``x_f*``, leader jumped by ``delta x_l(theta_l)`` (4.24)-(4.25).
    Follower ``i`` gets the heading ``theta_i = angle(g_i) + psi`` with
    ``cos psi = t = -margin eps sin(phi) / (l + eps cos phi)``: its per-agent
    term of ``V'``, ``-eta |g_i|^2 cos(psi) (l cos(psi) + eps cos(psi - phi))
    = -eta |g_i|^2 t eps sin(phi) (sqrt(1 - t^2) - margin)``, is then > 0 for
    ``0 < margin < sqrt(1 - t^2)`` (heading nearly perpendicular to the gradient,
    turned by ``phi``'s side).  For ``phi = 0`` the state has ``V' = 0``.

    Returns
    -------
    s : ndarray, shape (N_f, 3)
        The state (rear axles [m], headings [rad]).
    leader : ndarray, shape (2,)
    rate : float
        ``V'`` at that state.

    """
    leader = prob.x_star[-1] + leader_perturbation(theta_l, prob.perturbation)
    s = np.zeros((prob.n_followers, 3))
    s[:, :2] = prob.x_star[:-1]
    g = energy_gradient(_positions(prob, s, leader), prob.edges, prob.weights, prob.d,
                        prob.D)[:-1]
    t = -margin * prob.eps * math.sin(prob.phi) / (prob.wheelbase + prob.eps * math.cos(prob.phi))
    s[:, 2] = np.arctan2(g[:, 1], g[:, 0]) + math.acos(t)      # [rad]
    return s, leader, float(energy_rate(prob, s, leader))


# --------------------------------------------------------------------------
# RK4 simulation, readiness cost (4.26)/(4.27) and its exact discrete adjoint
# --------------------------------------------------------------------------


def initial_state(prob, theta0):
    """``s(0) = [x_f*, theta0]`` for every quadrature direction, shape ``(..., K, N_f, 3)``."""
    theta0 = np.asarray(theta0, dtype=float)
    s = np.empty(theta0.shape[:-1] + (prob.n_directions, prob.n_followers, 3))
    s[..., :2] = prob.x_star[:-1]                       # Eq. (4.27): x_f(0) = x_f*
    s[..., 2] = theta0[..., None, :]                    # Eq. (4.27): theta_f(0) = theta0
    return s


def simulate(prob, theta0, record=False):
    """
    Integrate (4.20) over ``[0, T]`` for every direction with RK4.

    Parameters
    ----------
    prob : Readiness
        The problem.
    theta0 : ndarray, shape (..., N_f)
        Initial headings [rad]; leading axes are evaluated together.
    record : bool
        Also return the energy at every step, shape ``(n_steps + 1, ..., K)``.

    Returns
    -------
    s_T : ndarray, shape (..., K, N_f, 3)
    stages : list
        ``(y1, y2, y3, y4)`` stage inputs of every step (for :func:`_adjoint`).
    energies : ndarray or None

    """
    s = initial_state(prob, theta0)
    leader = np.broadcast_to(prob.leader, s.shape[:-2] + (2,))      # Eq. (4.27): x_l(0)
    h = prob.h
    stages = []
    energies = [] if record else None
    for _ in range(prob.n_steps):
        if record:
            energies.append(energy(_positions(prob, s, leader), prob.edges, prob.weights, prob.d))
        k1 = closed_loop(prob, s, leader)
        y2 = s + 0.5 * h * k1
        k2 = closed_loop(prob, y2, leader)
        y3 = s + 0.5 * h * k2
        k3 = closed_loop(prob, y3, leader)
        y4 = s + h * k3
        k4 = closed_loop(prob, y4, leader)
        stages.append((s, y2, y3, y4))
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if record:
        energies.append(energy(_positions(prob, s, leader), prob.edges, prob.weights, prob.d))
        energies = np.array(energies)
    return s, stages, energies


def _adjoint(prob, s_T, stages):
    """Exact discrete adjoint of the RK4 map: ``dJ/d s(0)`` given ``J = mean_k E(s_T)``."""
    leader = np.broadcast_to(prob.leader, s_T.shape[:-2] + (2,))
    lam = np.zeros_like(s_T)
    lam[..., :2] = energy_gradient(_positions(prob, s_T, leader), prob.edges, prob.weights,
                                   prob.d, prob.D)[..., :-1, :] / prob.n_directions  # Eq. (4.30)
    h = prob.h
    for y1, y2, y3, y4 in reversed(stages):
        a4 = (h / 6.0) * lam
        u4 = closed_loop_vjp(prob, y4, leader, a4)
        a3 = (h / 3.0) * lam + h * u4
        u3 = closed_loop_vjp(prob, y3, leader, a3)
        a2 = (h / 3.0) * lam + 0.5 * h * u3
        u2 = closed_loop_vjp(prob, y2, leader, a2)
        a1 = (h / 6.0) * lam + 0.5 * h * u2
        u1 = closed_loop_vjp(prob, y1, leader, a1)
        lam = lam + u1 + u2 + u3 + u4                   # discrete form of (4.29a)
    return lam


def _terminal_energy(prob, s_T):
    leader = np.broadcast_to(prob.leader, s_T.shape[:-2] + (2,))
    return energy(_positions(prob, s_T, leader), prob.edges, prob.weights, prob.d)


def cost(prob, theta0):
    """
    Readiness cost ``J(theta0)`` (4.26)/(4.27), the mean of ``E(x(T))`` over the K directions.

    ``theta0`` may carry leading batch axes; returns shape ``theta0.shape[:-1]``.
    """
    s_T, _, _ = simulate(prob, theta0)
    return np.mean(_terminal_energy(prob, s_T), axis=-1)  # Eq. (4.27) / (2 pi), trapezoid rule


def _forward(prob, theta0):
    """``(J, (s_T, stages))`` for one heading vector: the cost and what the adjoint needs."""
    s_T, stages, _ = simulate(prob, theta0)
    return float(np.mean(_terminal_energy(prob, s_T))), (s_T, stages)


def _gradient(prob, tape):
    s_T, stages = tape
    return np.sum(_adjoint(prob, s_T, stages)[..., 2], axis=-2)        # Eq. (4.28)


def cost_and_gradient(prob, theta0):
    """
    ``J(theta0)`` and ``dJ/d theta0`` (4.28), the exact discrete adjoint of RK4.

    Returns
    -------
    J : float
    grad : ndarray, shape (N_f,)
        ``sum over directions of xi_theta(0)`` (4.28), from the discrete costate.

    """
    J, tape = _forward(prob, np.asarray(theta0, dtype=float))
    return J, _gradient(prob, tape)


def energy_profile(prob, theta0, n_directions=None):
    """
    ``E(x(T), theta_l)`` over the perturbation direction (Figs. 4.3, 4.4).

    Returns ``(theta_l, E)`` on ``n_directions`` (default ``K``) equally spaced directions.
    """
    if n_directions is not None and n_directions != prob.n_directions:
        prob = Readiness(**{**_fields(prob), 'n_directions': n_directions})
    s_T, _, _ = simulate(prob, theta0)
    return prob.directions, _terminal_energy(prob, s_T)


def cost_history(prob, theta0):
    """``(t, J(t))``: the mean energy over the directions at every RK4 step (Fig. 4.5)."""
    _, _, e = simulate(prob, theta0, record=True)
    return prob.h * np.arange(prob.n_steps + 1), np.mean(e, axis=-1)


def _fields(prob):
    return {'n_followers': prob.n_followers, 'radius': prob.radius,
            'wheelbase': prob.wheelbase, 'eps': prob.eps, 'phi': prob.phi,
            'perturbation': prob.perturbation, 'horizon': prob.horizon,
            'n_directions': prob.n_directions, 'dt': prob.dt,
            'edges': prob.edges, 'weights': prob.weights}


def with_horizon(prob, horizon):
    """Return a copy of ``prob`` with another horizon ``T``."""
    return Readiness(**{**_fields(prob), 'horizon': horizon})


# --------------------------------------------------------------------------
# Armijo steepest descent (4.33) and restarts
# --------------------------------------------------------------------------


@dataclass
class DescentResult:
    """Outcome of :func:`armijo_descent`."""

    theta: np.ndarray            #: final headings [rad]
    cost: float                  #: J(theta)
    grad_norm: float             #: |dJ/d theta0| at theta
    iterations: int
    converged: bool
    reason: str                  #: why it stopped
    history: list                #: (J, |grad J|, step) per iteration, the start first (step 0)
    evaluations: int             #: forward solves (cost evaluations)


def armijo_descent(prob, theta0, max_iter=200, gtol=1e-6, xtol=1e-7, sigma=1e-4, shrink=0.5,
                   first_turn=0.05, trial='bb', callback=None):
    """
    Steepest descent ``theta^(c+1) = theta^(c) - s^(c) (dJ/d theta0)^T`` (4.33), Armijo steps.

    The step ``s`` is the largest ``s_try shrink^m`` (``m = 0, 1, ...``) with
    ``J(theta - s grad) <= J(theta) - sigma s |grad|^2`` (the Armijo rule; the
    dissertation gives no constants), so J decreases monotonically.  The trial
    step ``s_try`` is ``first_turn / |grad|`` (a turn of ``first_turn`` rad) at
    the first iteration and then

    * ``trial='bb'`` (default): the Barzilai-Borwein step
      ``(dtheta . dtheta) / (dtheta . dgrad)`` of the last iteration (twice the
      last step when that is not positive): the direction stays the steepest
      descent of (4.33), only the first trial of the Armijo search changes;
    * ``trial='double'``: twice the last accepted step.

    J scales with ``gamma^2``, so a fixed first trial would not fit every problem.
    Stops when ``|grad| <= gtol |grad(theta0)|`` or when the largest heading
    change of an accepted step is below ``xtol`` rad (both "converged"), when no
    step above ``1e-12 s_try`` satisfies Armijo ("step floor", also a stationary
    point to rounding), or after ``max_iter`` iterations (not converged).

    ``callback(iteration, J, grad_norm, step)`` is called after every iteration.
    """
    if trial not in ('bb', 'double'):
        raise ValueError(f"trial must be 'bb' or 'double', got {trial!r}")
    theta = np.array(theta0, dtype=float)
    J, tape = _forward(prob, theta)
    g = _gradient(prob, tape)
    gn = float(np.linalg.norm(g))
    g0 = gn
    history = [(J, gn, 0.0)]
    evals = 1
    step = first_turn / gn if gn > 0 else 0.0
    next_trial = step
    reason, converged, it = 'iteration cap', False, max_iter
    for it in range(1, max_iter + 1):
        if gn == 0.0 or gn <= gtol * g0:
            reason, converged, it = 'gradient tolerance', True, it - 1
            break
        s_try = next_trial
        s_min = 1e-12 * s_try
        accepted = False
        while s_try >= s_min:
            cand = theta - s_try * g                                        # Eq. (4.33)
            Jc, tape = _forward(prob, cand)
            evals += 1
            if Jc <= J - sigma * s_try * gn * gn:                           # Armijo rule
                accepted = True
                break
            s_try *= shrink
        if not accepted:
            reason, converged, it = 'step floor', True, it - 1
            break
        g_new = _gradient(prob, tape)
        change = s_try * float(np.max(np.abs(g)))                           # [rad]
        dth, dg = cand - theta, g_new - g
        curv = float(np.dot(dth, dg))
        step = s_try
        next_trial = (float(np.dot(dth, dth)) / curv if trial == 'bb' and curv > 0
                      else 2.0 * step)
        theta, J, g = cand, Jc, g_new
        gn = float(np.linalg.norm(g))
        history.append((J, gn, step))
        if callback is not None:
            callback(it, J, gn, step)
        if change < xtol:
            reason, converged = 'heading change below xtol', True
            break
    return DescentResult(theta=theta, cost=J, grad_norm=gn, iterations=it, converged=converged,
                         reason=reason, history=history, evaluations=evals)


@dataclass
class LocalMinimum:
    """One distinct local minimum found by :func:`local_minima`."""

    theta: np.ndarray
    cost: float
    starts: list                 #: labels of the starts that ended here
    converged: bool


def _same_minimum(prob, a, b, cost_rtol=1e-4, angle_tol=1e-2):
    """Tell whether J and the headings agree up to a rotation of the follower labels (ring)."""
    if abs(a.cost - b.cost) > cost_rtol * max(abs(a.cost), abs(b.cost), 1e-300):
        return False
    da = deviation_from_tangential(prob, a.theta)
    db = deviation_from_tangential(prob, b.theta)
    return any(np.max(np.abs(wrap(np.roll(da, k) - db))) < angle_tol
               for k in range(prob.n_followers))


def local_minima(prob, restarts, rng, first=None, callback=None, **descent_kw):
    """
    Descend from tangential and from ``restarts`` random headings; every distinct minimum.

    Two ends are the same minimum when their J agree to 1e-4 (relative) and
    their deviations from tangential agree to 0.01 rad up to a rotation of the
    follower labels (the ring's symmetry).

    Parameters
    ----------
    prob : Readiness
        The problem.
    restarts : int
        Number of random starts (uniform headings on ``[0, 2 pi)``).
    rng : numpy.random.Generator
        Source of the random starts.
    first : DescentResult, optional
        An already computed descent from the tangential guess.
    callback : callable, optional
        ``callback(label)`` returns the per-iteration callback of the descent
        labelled ``label`` (``'tangential'``, ``'random 1'``, ...) or ``None``.

    Returns
    -------
    list of LocalMinimum, sorted by cost.

    """
    def run(label, theta):
        cb = callback(label) if callback is not None else None
        return armijo_descent(prob, theta, callback=cb, **descent_kw)

    runs = [('tangential', first if first is not None
             else run('tangential', tangential_headings(prob)))]
    for k in range(restarts):
        runs.append((f'random {k + 1}', run(f'random {k + 1}', random_headings(prob, rng))))
    found = []
    for label, res in runs:
        cand = LocalMinimum(theta=res.theta, cost=res.cost, starts=[label],
                            converged=res.converged)
        for m in found:
            if _same_minimum(prob, m, cand):
                m.starts.append(label)
                m.converged = m.converged and res.converged
                break
        else:
            found.append(cand)
    return sorted(found, key=lambda m: m.cost)
