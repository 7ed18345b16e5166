"""
Predefined leader paths of Sec. 3.7: straight, circle, straight-turn-straight.

A path is a function of time returning the leader's inputs ``(v_L, beta_L)``;
the ``leader`` node and the offline simulator both drive the leader with it.
"""
from dataclasses import dataclass
import math

from merlin_formation.model import finite_errors, yaw_rate

PATHS = ('straight', 'circle', 'straight_turn_straight', 'stop')


@dataclass(frozen=True)
class LeaderPath:
    """
    Leader program.

    Parameters
    ----------
    kind : str
        ``'straight'``, ``'circle'`` (constant ``beta``),
        ``'straight_turn_straight'`` (3.7.2: straight for ``t_straight``,
        turn with ``beta`` through ``turn_angle``, then straight) or
        ``'stop'``.
    v : float
        Speed ``v_L`` [m/s].
    beta : float
        Steering angle ``beta_L`` while turning [rad].
    t_start : float
        The leader stands still before this time [s].
    t_straight : float
        Length of the first straight [s].
    turn_angle : float
        Heading change of the turn [rad] (``pi`` = turnaround).
    wheelbase : float
        ``l`` [m], to time the turn.

    """

    kind: str = 'circle'
    v: float = 1.0
    beta: float = 0.05
    t_start: float = 0.0
    t_straight: float = 10.0
    turn_angle: float = math.pi
    wheelbase: float = 0.25

    def __post_init__(self):
        errors = validate_path(self)
        if errors:
            raise ValueError('; '.join(errors))

    @property
    def t_turn(self):
        """Duration of the turn of ``straight_turn_straight`` [s]."""
        return abs(self.turn_angle / yaw_rate(self.v, self.beta, self.wheelbase))

    def inputs(self, t):
        """``(v_L, beta_L)`` at time ``t`` [s]."""
        if self.kind == 'stop' or t < self.t_start:
            return 0.0, 0.0
        if self.kind == 'straight':
            return self.v, 0.0
        if self.kind == 'circle':
            return self.v, self.beta
        tau = t - self.t_start
        if self.t_straight <= tau < self.t_straight + self.t_turn:
            return self.v, self.beta
        return self.v, 0.0


def validate_path(p):
    """Error strings for a :class:`LeaderPath` (empty = valid)."""
    errors = finite_errors(p, ('v', 'beta', 't_start', 't_straight', 'turn_angle', 'wheelbase'))
    if errors:
        return errors
    if p.kind not in PATHS:
        errors.append(f"path = '{p.kind}' is not one of {', '.join(PATHS)}")
    if not abs(p.beta) < math.pi / 2:
        errors.append(f'beta = {p.beta} rad must satisfy |beta| < pi/2')
    if p.wheelbase <= 0.0:
        errors.append(f'wheelbase = {p.wheelbase} m must be > 0')
    if p.kind == 'straight_turn_straight' and (p.v == 0.0 or p.beta == 0.0):
        errors.append('straight_turn_straight needs v != 0 and beta != 0 to turn')
    return errors
