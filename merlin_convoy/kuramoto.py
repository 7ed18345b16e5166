"""
Balanced circular deployment: cycle graph, Kuramoto and cosine-Kuramoto (Sec. 5.2-5.3).

Symbols follow the dissertation: ``D`` is the cycle incidence matrix (5.3),
``psi`` Kuramoto phases, ``phi`` the polar angles of the agents on their
circle, ``x = D^T phi mod 2 pi`` the gaps between consecutive agents and
``V = 1/2 ||x||^2`` the Lyapunov function (5.8).  Angles are in rad, times
in s, ``K`` in 1/s.

Agents are indexed counter-clockwise: ``phi_1 < phi_2 < ... < phi_N`` after
reduction to ``[0, 2 pi)``, and agent ``N``'s successor is agent 1.
"""
import math

import numpy as np

TWO_PI = 2.0 * math.pi

#: smallest gap [rad] between two agents that counts as distinct
MIN_GAP = 1e-9


def cycle_incidence(N):
    """
    Cycle incidence matrix ``D`` in R^{N x N}, Eq. (2.14)/(5.3).

    Column ``j`` is the edge ``v_j -> v_{j+1}`` (``v_N -> v_1`` for the last):
    ``-1`` in row ``j`` (tail) and ``+1`` in row ``j+1`` (head).  Hence
    ``(D^T psi)_j = psi_{j+1} - psi_j`` and ``(D y)_i = y_{i-1} - y_i``.

    Parameters
    ----------
    N : int
        Number of agents, ``>= 3`` (a cycle needs three vertices).

    """
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 3:
        raise ValueError(f'N must be an integer >= 3, got {N!r}')
    D = -np.eye(N)
    D[(np.arange(N) + 1) % N, np.arange(N)] = 1.0   # Eq. (5.3): head of e_j is v_{j+1}
    return D


def laplacian(N):
    """Ring Laplacian ``L = D D^T = D^T D = 2 I - P - P^T``, Eq. (2.15)/(5.4)."""
    D = cycle_incidence(N)
    return D @ D.T                                     # Eq. (5.4)


def _as_angles(name, values):
    a = np.asarray(values, dtype=float)
    if a.ndim != 1 or a.size < 3:
        raise ValueError(f'{name} must be a 1-D array of >= 3 angles, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite, got {values!r}')
    return a


def kuramoto_rate(psi, omega, K):
    """
    Ring Kuramoto phase rates ``psi_dot = omega - K D sin(D^T psi)``, Eq. (5.5).

    Per agent ``psi_dot_i = omega_i - K [sin(psi_i - psi_{i-1}) + sin(psi_i - psi_{i+1})]``
    [rad/s]: nearest-neighbour coupling with gain ``K`` [1/s].
    """
    psi = np.asarray(psi, dtype=float)
    ahead = np.roll(psi, -1) - psi                     # (D^T psi)_j = psi_{j+1} - psi_j
    s = np.sin(ahead)
    return np.asarray(omega, dtype=float) - K * (np.roll(s, 1) - s)   # Eq. (5.5) [rad/s]


def cosine_kuramoto_rate(phi, K):
    """
    Cosine-Kuramoto rates ``phi_dot = K D cos(D^T phi)``, Eq. (5.7).

    Per agent ``phi_dot_i = K [cos(phi_i - phi_{i-1}) - cos(phi_{i+1} - phi_i)]``
    [rad/s]: an agent moves toward its larger neighbouring gap.
    """
    phi = np.asarray(phi, dtype=float)
    c = np.cos(np.roll(phi, -1) - phi)                 # cos(D^T phi)
    return K * (np.roll(c, 1) - c)                     # Eq. (5.7): (D y)_i = y_{i-1} - y_i


def gaps(phi):
    """
    Gaps ``x = D^T phi mod 2 pi`` [rad] between consecutive agents (proof of Thm 5.1).

    ``x_i`` is the CCW angle from agent ``i`` to agent ``i+1``; for ordered,
    distinct angles ``sum(x) = 2 pi``.
    """
    phi = np.asarray(phi, dtype=float)
    return (np.roll(phi, -1) - phi) % TWO_PI


def check_ordered(phi, name='phi'):
    """
    Refuse angles that Thm 5.1 does not cover: fewer than 3, not CCW ordered, or coincident.

    Returns the angles as a float array.  Raises ``ValueError`` naming
    ``name`` and the smallest gap, when two agents coincide or the order
    winds more than once around the circle.
    """
    a = _as_angles(name, phi)
    x = gaps(a)
    if abs(x.sum() - TWO_PI) > 1e-6:
        raise ValueError(f'{name} must be ordered counter-clockwise and wind once around '
                         f'the circle (sum of gaps {x.sum():.6f} rad, must be 2 pi)')
    k = int(np.argmin(x))
    if x[k] < MIN_GAP:
        raise ValueError(f'{name} has coincident agents {k} and {(k + 1) % a.size}: gap '
                         f'{x[k]:.3g} rad, must be >= {MIN_GAP:g} rad '
                         '(Thm 5.1 needs distinct angles)')
    return a


def lyapunov(phi):
    """
    Lyapunov function ``V = 1/2 ||x||^2`` of the gaps, Eq. (5.8) [rad^2].

    Its minimum on the simplex ``sum(x) = 2 pi`` is ``2 pi^2 / N`` at equal gaps.
    """
    x = gaps(phi)
    return 0.5 * float(x @ x)                          # Eq. (5.8)


def deploy(phi0, K=10.0, dt=0.01, steps=200):
    """
    Euler integration of the cosine-Kuramoto deployment (5.7), (5.14).

    ``phi^{k+1} = phi^k + dt K D cos(D^T phi^k)``.  The linearisation at
    balance is stable for ``dt < 1 / (2 K sin(2 pi / N))``.

    Parameters
    ----------
    phi0 : array_like
        Initial polar angles [rad], CCW ordered and distinct (Thm 5.1).
    K : float
        Coupling gain [1/s], ``> 0`` (5.14 uses 10).
    dt : float
        Step [s], ``> 0``.
    steps : int
        Number of steps, ``>= 0`` (Sec. 5.3 uses 200).

    Returns
    -------
    phi : ndarray, shape (steps + 1, N)
        Polar angles [rad] (not wrapped).
    V : ndarray, shape (steps + 1,)
        Lyapunov function (5.8) at each step [rad^2].

    """
    phi = check_ordered(phi0, 'phi0')
    if not (math.isfinite(K) and K > 0):
        raise ValueError(f'K must be > 0, got {K!r}')
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be > 0, got {dt!r}')
    if int(steps) != steps or steps < 0:
        raise ValueError(f'steps must be an integer >= 0, got {steps!r}')
    out = np.empty((int(steps) + 1, phi.size))
    out[0] = phi
    for k in range(int(steps)):
        out[k + 1] = out[k] + dt * cosine_kuramoto_rate(out[k], K)   # Eq. (5.14)
    V = np.array([lyapunov(p) for p in out])
    return out, V


def kuramoto(psi0, omega, K, dt=0.01, steps=1000):
    """
    Euler integration of the ring Kuramoto model (5.5); returns ``(psi, psi_dot)`` per step.

    ``psi`` has shape ``(steps + 1, N)``; ``psi_dot`` the rates (5.5) at each row [rad/s].
    """
    psi = _as_angles('psi0', psi0)
    omega = np.broadcast_to(np.asarray(omega, dtype=float), psi.shape)
    if not (math.isfinite(K) and K > 0):
        raise ValueError(f'K must be > 0, got {K!r}')
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be > 0, got {dt!r}')
    out = np.empty((int(steps) + 1, psi.size))
    rate = np.empty_like(out)
    out[0] = psi
    for k in range(int(steps) + 1):
        rate[k] = kuramoto_rate(out[k], omega, K)     # Eq. (5.5)
        if k < steps:
            out[k + 1] = out[k] + dt * rate[k]
    return out, rate


def join(phi_settled, phi_new):
    """
    Insert newcomers into the ring, keeping the cycle topology (Fig. 5.5).

    The settled agents and the newcomers are merged and re-indexed CCW by
    polar angle, so each agent's two neighbours are its angular neighbours
    in the merged ring; the deployment (5.7) then re-spreads all of them.

    Parameters
    ----------
    phi_settled, phi_new : array_like
        Polar angles [rad] of the settled agents and of the newcomers.

    Returns
    -------
    phi : ndarray
        Merged angles in ``[0, 2 pi)``, CCW ordered.
    is_new : ndarray of bool
        ``True`` where the merged agent is a newcomer.

    Raises
    ------
    ValueError
        When a newcomer coincides with another agent (Fig. 5.5 draws them
        "non-overlapping") or the merged ring has fewer than 3 agents.

    """
    old = np.asarray(phi_settled, dtype=float).ravel() % TWO_PI
    new = np.asarray(phi_new, dtype=float).ravel() % TWO_PI
    allp = np.concatenate([old, new])
    if not np.all(np.isfinite(allp)):
        raise ValueError('phi_settled and phi_new must be finite')
    flag = np.concatenate([np.zeros(old.size, bool), np.ones(new.size, bool)])
    order = np.argsort(allp, kind='stable')
    phi, is_new = allp[order], flag[order]
    check_ordered(phi, 'merged angles (phi_settled + phi_new)')
    return phi, is_new
