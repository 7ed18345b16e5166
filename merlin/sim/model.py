"""
Car-like kinematics (2.20) and actuator limits (3.5), shared by every controller.

Symbols follow the dissertation: ``q = [x, y, theta]`` is the pose of the
mid-point of the rear axle, ``u = [v, beta]`` the speed and the equivalent
front-wheel steering angle, ``l`` the wheelbase.  Angles are in rad, lengths
in m, times in s.
"""
from dataclasses import dataclass
import math
from typing import NamedTuple


class State(NamedTuple):
    """
    A measured robot state, as carried by ``nav_msgs/Odometry``.

    ``t`` is the measurement time [s]; ``v`` [m/s] the speed and ``omega``
    [rad/s] the yaw rate, ``omega = v tan(beta) / l``.
    """

    t: float
    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0


def wrap(angle):
    """Wrap an angle to ``[-pi, pi)`` [rad]."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def check_finite(name, value):
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite real."""
    try:
        ok = math.isfinite(value)
    except TypeError:
        raise ValueError(f'{name} must be a real number, got {value!r}') from None
    if not ok:
        raise ValueError(f'{name} must be finite, got {value!r}')
    return float(value)


def _finite_failures(obj, names):
    """``{name: message}`` for the attributes ``names`` of ``obj`` that are not finite reals."""
    failures = {}
    for name in names:
        try:
            check_finite(name, getattr(obj, name))
        except ValueError as exc:
            failures[name] = str(exc)
    return failures


def finite_errors(obj, names):
    """Error strings for the attributes ``names`` of ``obj`` that are not finite reals."""
    return list(_finite_failures(obj, names).values())


def nonfinite_fields(obj, names):
    """Names among ``names`` of the attributes of ``obj`` that are not finite reals (or none)."""
    return list(_finite_failures(obj, names))


@dataclass(frozen=True)
class Limits:
    """
    Vehicle geometry and the actuator limits of (3.5).

    Parameters
    ----------
    wheelbase : float
        Distance ``l`` between front and rear axle [m], ``> 0``.
    v_max : float
        Largest allowed ``|v|`` [m/s], ``> 0``.
    beta_max : float
        Largest allowed ``|beta|`` [rad], in ``(0, pi/2)``.

    """

    wheelbase: float = 0.25
    v_max: float = 2.0
    beta_max: float = 0.5

    def __post_init__(self):
        for name in ('wheelbase', 'v_max', 'beta_max'):
            value = check_finite(name, getattr(self, name))
            if value <= 0.0:
                raise ValueError(f'{name} must be > 0, got {value}')
        if self.beta_max >= math.pi / 2:
            raise ValueError(f'beta_max must be < pi/2 = {math.pi / 2:.6f} rad, '
                             f'got {self.beta_max}')


def saturate(v, beta, limits):
    """
    Clamp the inputs to ``|v| <= v_max``, ``|beta| <= beta_max``, Eq. (3.5).

    Non-finite inputs become a stop (``v = 0``, ``beta = 0``): a robot is never
    sent a NaN.
    """
    if not (math.isfinite(v) and math.isfinite(beta)):
        return 0.0, 0.0
    v = min(max(v, -limits.v_max), limits.v_max)              # Eq. (3.5) [m/s]
    beta = min(max(beta, -limits.beta_max), limits.beta_max)  # Eq. (3.5) [rad]
    return v, beta


def yaw_rate(v, beta, wheelbase):
    """Yaw rate ``theta_dot = v tan(beta) / l`` [rad/s], third row of Eq. (2.20)."""
    return v * math.tan(beta) / wheelbase  # Eq. (2.20) [rad/s]


def steering_from_yaw_rate(v, omega, wheelbase, beta_last=0.0, v_eps=1e-3):
    """
    Invert Eq. (2.20): ``beta = atan(l * omega / v)`` [rad].

    At ``|v| < v_eps`` the steering angle is not observable from ``omega``;
    ``beta_last`` is kept.
    """
    if abs(v) < v_eps:
        return beta_last
    return math.atan(wheelbase * omega / v)


def step(state, v, beta, dt, wheelbase):
    """
    Integrate Eq. (2.20) exactly over ``dt`` with ``v`` and ``beta`` held.

    With constant inputs the path is a straight line or a circular arc, so
    the update is closed-form (no integration error).

    Returns
    -------
    State
        The state at ``state.t + dt``, with ``v`` and ``omega`` the applied
        inputs.

    """
    omega = yaw_rate(v, beta, wheelbase)
    dtheta = omega * dt
    th = state.theta
    if abs(dtheta) < 1e-9:
        # straight line (second-order term keeps the tiny-curvature case exact)
        x = state.x + v * dt * (math.cos(th) - 0.5 * dtheta * math.sin(th))
        y = state.y + v * dt * (math.sin(th) + 0.5 * dtheta * math.cos(th))
    else:
        r = v / omega                                         # turning radius [m]
        x = state.x + r * (math.sin(th + dtheta) - math.sin(th))
        y = state.y - r * (math.cos(th + dtheta) - math.cos(th))
    return State(state.t + dt, x, y, wrap(th + dtheta), v, omega)


def apply_command(state, v_cmd, omega_cmd, beta_last, limits, dt):
    """
    One simulator step of a robot commanded with ``cmd_vel`` ``(v, omega)``.

    What the ``sim`` node does with a fresh command: the steering angle
    follows from the yaw rate (:func:`steering_from_yaw_rate`, the last
    angle kept at standstill), the inputs are saturated (3.5) and (2.20) is
    integrated exactly over ``dt``.  The offline simulators of the
    controllers call it too, so that a lockstep run equals them bit for bit.

    Returns
    -------
    (State, float)
        The state at ``state.t + dt`` and the steering angle ``beta`` [rad]
        before saturation (the next step's ``beta_last``).

    """
    beta = steering_from_yaw_rate(v_cmd, omega_cmd, limits.wheelbase, beta_last)
    v, b = saturate(v_cmd, beta, limits)                                  # Eq. (3.5)
    return step(state, v, b, dt, limits.wheelbase), beta                  # Eq. (2.20)


def quaternion_z_w(theta):
    """``(z, w)`` of the yaw quaternion that ``nav_msgs/Odometry`` carries for ``theta`` [rad]."""
    return math.sin(theta / 2.0), math.cos(theta / 2.0)


def yaw_of(x, y, z, w):
    """
    Yaw [rad] of a quaternion (what a node reads back from ``nav_msgs/Odometry``).

    NaN when a component is not finite (``atan2`` would turn an infinite one
    into a finite angle), so that the receiver's finiteness check rejects it.
    """
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return yaw if math.isfinite(x + y + z + w) else math.nan


def measured_yaw(theta):
    """
    ``theta`` [rad] as a node reads it from an odometry message: sent as a quaternion, read back.

    Not always bit-identical to ``theta``: an offline simulator that must
    equal a DDS run feeds its controllers this value.
    """
    z, w = quaternion_z_w(theta)
    return yaw_of(0.0, 0.0, z, w)
