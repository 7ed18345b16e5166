"""
Pure helpers of the follower's monitoring outputs (numeric values, markers, frames).

No rclpy here: the follower node fills standard messages from these plain
numbers (``std_msgs/Float64MultiArray``, ``visualization_msgs/MarkerArray``,
``tf2_msgs/TFMessage``).
"""
import math

#: Index order of ``formation/values`` (``std_msgs/Float64MultiArray``, ``data[i]``).
#: ``layout.dim[0].label`` carries these names joined by commas.
VALUE_FIELDS = (
    ('t', 's', 'stamp of the own odometry this step answers'),
    ('rho', 'm', 'separation rho the law used, Eq. (3.1)'),
    ('alpha', 'rad', 'bearing alpha the law used, Eq. (3.1)'),
    ('phi', 'rad', 'relative heading phi, Eq. (3.1)'),
    ('rho_d', 'm', 'desired separation'),
    ('alpha_d', 'rad', 'desired bearing'),
    ('e_rho', 'm', 'rho - rho_d'),
    ('e_alpha', 'rad', 'alpha - alpha_d'),
    ('delay', 's', 'measured delay t - t_L of the leader data (rule 4)'),
    ('v', 'm/s', 'commanded speed after (3.5)'),
    ('beta', 'rad', 'commanded steering angle after (3.5)'),
    ('omega', 'rad/s', 'commanded yaw rate v tan(beta) / l'),
    ('ok', '1', '1 = tracking, 0 = stopped (the reason is on formation and /diagnostics)'),
    ('saturated', '1', '1 = the command was clipped by (3.5)'),
)
VALUE_NAMES = tuple(name for name, _, _ in VALUE_FIELDS)


def values_vector(cmd, rho_d, alpha_d):
    """
    ``formation/values`` data of one control step, in :data:`VALUE_FIELDS` order.

    Parameters
    ----------
    cmd : merlin_formation.control.Command
        The step's result (nan outputs while stopped stay nan).
    rho_d, alpha_d : float
        Desired separation [m] and bearing [rad].

    """
    return [float(cmd.t), float(cmd.rho), float(cmd.alpha), float(cmd.phi), float(rho_d),
            float(alpha_d), cmd.rho - rho_d, cmd.alpha - alpha_d, float(cmd.delay),
            float(cmd.v), float(cmd.beta), float(cmd.omega), 1.0 if cmd.status == 'ok' else 0.0,
            1.0 if cmd.saturated else 0.0]


def desired_position(leader, theta_f, rho_d, alpha_d):
    """
    Where the follower would have ``rho = rho_d``, ``alpha = alpha_d`` (Eq. (3.1) inverted).

    With heading ``theta_f`` [rad] the leader is seen at bearing ``alpha``, so
    ``x_L - x_F = rho cos(theta_F + alpha)``, ``y_L - y_F = rho sin(theta_F + alpha)``.

    Returns
    -------
    (x, y) : tuple of float
        The desired slot [m] in the leader's odometry frame.

    """
    a = theta_f + alpha_d
    return (leader.x - rho_d * math.cos(a), leader.y - rho_d * math.sin(a))   # Eq. (3.1)


def frame_prefix(param, namespace):
    """Frame-id prefix: the ``frame_prefix`` parameter; empty -> the namespace; ``/`` -> none."""
    if param == '/':
        return ''
    if param:
        return param.strip('/') + '/'
    ns = namespace.strip('/')
    return ns + '/' if ns else ''


class Every:
    """At most one ``True`` per ``period`` [s] of the caller's clock; ``period = 0``: always."""

    __slots__ = ('period', 'next')

    def __init__(self, period):
        self.period = float(period)
        self.next = -math.inf

    def due(self, now):
        if now < self.next:
            return False
        self.next = now + self.period
        return True
