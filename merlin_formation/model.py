"""
Formation outputs (3.1)-(3.2) of a leader-follower pair.

The car model (2.20) and the limits (3.5) live in :mod:`merlin.sim.model`
(shared with the convoy and the simulator); they are imported here under
their old names for the formation library.
"""
import math

from merlin.sim.model import (  # noqa: F401 - re-exported for the formation library
    check_finite, finite_errors, Limits, nonfinite_fields, saturate, State,
    steering_from_yaw_rate, step, wrap, yaw_rate)


def formation_outputs(leader, follower):
    """
    Separation-bearing outputs ``(rho, alpha, phi)`` of Eq. (3.1).

    Parameters
    ----------
    leader, follower : State
        Poses of leader and follower (any objects with ``x, y, theta``).

    Returns
    -------
    rho : float
        Distance between the rear-axle mid-points [m].
    alpha : float
        Bearing of the leader seen from the follower's heading [rad], wrapped.
    phi : float
        ``alpha + theta_F - theta_L + pi`` [rad], wrapped.

    """
    dx = leader.x - follower.x
    dy = leader.y - follower.y
    rho = math.hypot(dx, dy)                                        # Eq. (3.1) [m]
    alpha = wrap(math.atan2(dy, dx) - follower.theta)               # Eq. (3.1) [rad]
    phi = wrap(alpha + follower.theta - leader.theta + math.pi)     # Eq. (3.1) [rad]
    return rho, alpha, phi


def formation_rates(rho, alpha, phi, v_F, omega_F, v_L, omega_L):
    """
    Compute the formation kinematics ``(rho_dot, alpha_dot, phi_dot)`` of Eq. (3.2).

    The steering terms ``v tan(beta) / l`` of (3.2) are written as the yaw
    rates ``omega_F``, ``omega_L`` [rad/s] (Eq. (2.20)), which odometry
    measures directly.
    """
    rho_dot = -v_F * math.cos(alpha) - v_L * math.cos(phi)        # Eq. (3.2) [m/s]
    common = (v_F * math.sin(alpha) + v_L * math.sin(phi)) / rho  # [rad/s]
    alpha_dot = common - omega_F                                  # Eq. (3.2) [rad/s]
    phi_dot = common - omega_L                                    # Eq. (3.2) [rad/s]
    return rho_dot, alpha_dot, phi_dot
