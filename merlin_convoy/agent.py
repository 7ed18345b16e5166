"""
One convoy agent over time: set-points, neighbour messages, rates in steps (no rclpy).

:class:`ConvoyAgent` wraps the decentralized PMPC step
(:func:`merlin_convoy.decentralized.agent_step`, Alg. 3) with what a robot
needs between steps, so that the ``convoy_agent`` node and the offline
simulator of a convoy scenario (:mod:`merlin_convoy.sim`) run the same
code:

* its own set-points ``gamma_i = [v_i, beta_i]``, starting at ``gamma0``;
* the communication rate in sim steps: it sends its message (pose and new
  ``gamma_i``) at steps ``k`` with ``k % comm_every == 0``
  (:meth:`ConvoyAgent.sends`); the control runs every step;
* which neighbour message step ``k`` uses (:func:`message_step`): the
  neighbours' message of the last sending step before ``k`` (issue 5's
  rule: data of step ``k - 1`` or older, so a ring cannot deadlock), and at
  step 0 the neighbours' initial poses with ``gamma0``;
* stale or missing neighbours (older than ``stale_after``): their terms are
  dropped, so the agent holds its circle, and it says so (``status``);
* bad data (docs/reliability.md): :meth:`ConvoyAgent.screen` checks a
  message where it enters (non-finite values, a stamp beyond the receiver's
  time plus ``future_tolerance``, rule 2) and counts the reason; inside
  :meth:`ConvoyAgent.step` a non-finite own pose or target stops the robot,
  and a non-finite or future neighbour message is dropped like a missing
  one, each counted, so no NaN reaches the command.
"""
from dataclasses import dataclass
import math
from typing import NamedTuple, Tuple

from merlin_convoy import centralized as cen
from merlin_convoy.decentralized import agent_step, AgentParams, Neighbour, Pose, Target
from merlin_convoy.model import polar
import numpy as np


@dataclass(frozen=True)
class AgentConfig:
    """
    A convoy agent's settings.

    Parameters
    ----------
    params : AgentParams
        PMPC horizon, weights, limits and variants.
    gamma0 : (float, float)
        Initial set-points ``[v, beta]`` [m/s, rad], within the limits (5.5.2: [0.4, 0]).
    comm_every : int
        Sim steps between two messages, ``>= 1`` (5 Hz at ``ts`` = 0.01 s is 20).
    stale_after : float
        A neighbour message older than this [s] is dropped, ``> 0``.
    ts : float
        Control (sim) step [s], ``> 0``.
    mode : str
        ``'decentralized'`` (Alg. 3) or ``'centralized'``: the law
        (5.16)-(5.18) with ``gamma_star`` (Alg. 2's output), evaluated by
        each agent from its own pose and its neighbours' headings.
    gamma_star : tuple of 4 floats
        ``[k_d, k_p, K, u0]`` of the centralized law.
    future_tolerance : float
        A stamp later than the receiver's time by more than this [s] is
        rejected, ``>= 0``; it must cover one step and the hosts' clock offset.

    """

    params: AgentParams = AgentParams()
    gamma0: Tuple[float, float] = (0.4, 0.0)
    comm_every: int = 1
    stale_after: float = 0.5
    ts: float = 0.01
    mode: str = 'decentralized'
    gamma_star: Tuple[float, ...] = cen.GAMMA0_STATIC
    future_tolerance: float = 0.2

    def __post_init__(self):
        P = self.params
        if not (isinstance(self.future_tolerance, (int, float))
                and math.isfinite(self.future_tolerance) and self.future_tolerance >= 0):
            raise ValueError(f'future_tolerance = {self.future_tolerance!r} must be >= 0 s')
        if self.mode not in ('decentralized', 'centralized'):
            raise ValueError(f"mode = '{self.mode}' is not one of decentralized, centralized")
        object.__setattr__(self, 'gamma_star', tuple(float(g) for g in
                                                     cen.check_gamma(self.gamma_star)))
        if isinstance(self.comm_every, bool) or not isinstance(self.comm_every, int) \
                or self.comm_every < 1:
            raise ValueError(f'comm_every = {self.comm_every!r} must be an integer >= 1 step')
        for name in ('stale_after', 'ts'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} = {value!r} must be > 0 s')
        if len(self.gamma0) != 2:
            raise ValueError(f'gamma0 = {self.gamma0!r} must be [v, beta]')
        v0, b0 = (float(g) for g in self.gamma0)
        if not P.v_min <= v0 <= P.v_max:
            raise ValueError(f'gamma0 v = {v0} is outside [v_min, v_max] = '
                             f'[{P.v_min}, {P.v_max}] m/s')
        if not abs(b0) <= P.beta_max:
            raise ValueError(f'gamma0 beta = {b0} is outside +-beta_max = +-{P.beta_max} rad')
        if self.stale_after < self.comm_every * self.ts:
            raise ValueError(f'stale_after = {self.stale_after} s must be >= comm_every * ts = '
                             f'{self.comm_every * self.ts:g} s, or every message is stale')


def message_step(k, comm_every):
    """
    Step of the neighbour messages that step ``k`` uses, or ``None`` at ``k = 0``.

    The last sending step before ``k``: ``comm_every * floor((k - 1) / comm_every)``.
    At ``k = 0`` the agent starts from its neighbours' initial poses and ``gamma0``.
    """
    if k <= 0:
        return None
    return comm_every * ((k - 1) // comm_every)


def missed_steps(t_prev, t, ts):
    """
    Own odometry steps between two received stamps that never reached the agent.

    ``round((t - t_prev) / ts) - 1``, at least 0: the periods ``ts`` [s]
    between the stamps ``t_prev`` and ``t`` [s], less the one that ``t``
    ends.  In free run the own odometry reader keeps the newest samples, so
    an agent slower than its odometry (a long optimisation, a loaded host)
    skips steps; they are counted, never lost silently.
    """
    return max(0, int(round((t - t_prev) / ts)) - 1)


class Message(NamedTuple):
    """A neighbour's message: pose at ``t`` [s, m, m, rad] and its ``gamma_j``."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    beta: float


class StepOut(NamedTuple):
    """One step's command and diagnostics."""

    v: float            # [m/s]
    beta: float         # [rad]
    J: float            # J_i at the old gamma_i
    status: str         # 'ok', or what is missing or stale
    age_ahead: float    # [s], nan when missing
    age_behind: float   # [s]


class ConvoyAgent:
    """
    One agent's decentralized PMPC over time (the node and the offline simulator).

    Call :meth:`step` once per sim step with the own pose, the two
    neighbours' messages (or ``None``) and the target measurement.
    """

    def __init__(self, cfg):
        self.cfg = cfg
        self.gamma = (float(cfg.gamma0[0]), float(cfg.gamma0[1]))
        self.counts = {'steps': 0, 'stale_ahead': 0, 'stale_behind': 0, 'held_nonfinite': 0,
                       'own_nonfinite': 0, 'target_nonfinite': 0,
                       'ahead_nonfinite': 0, 'behind_nonfinite': 0,
                       'ahead_future': 0, 'behind_future': 0}

    def screen(self, name, t, values, reference=None, newest=None):
        """
        Check one incoming message where it enters; return why it is rejected, or ``''``.

        Parameters
        ----------
        name : str
            The input, e.g. ``'own'``, ``'target'``, ``'ahead_gamma'``: the
            reason is counted in ``counts['<name>_<reason>']``.
        t : float
            Its stamp [s].
        values : iterable of float
            Its numbers (pose, twist, set-points).
        reference : float or None
            The receiver's time [s] (the newest own stamp or the clock);
            ``None``: no future check.
        newest : float or None
            The stamp of the newest accepted message of this input; ``None``:
            no rule 2 check.

        Returns
        -------
        str
            ``'nonfinite'``, ``'future'`` (``t > reference + future_tolerance``),
            ``'old'`` (rule 2: ``t <= newest``, duplicates included) or ``''``.

        """
        if not all(math.isfinite(x) for x in (t, *values)):
            reason = 'nonfinite'
        elif reference is not None and t > reference + self.cfg.future_tolerance + 1e-9:
            reason = 'future'
        elif newest is not None and t <= newest:
            reason = 'old'
        else:
            return ''
        key = f'{name}_{reason}'
        self.counts[key] = self.counts.get(key, 0) + 1
        return reason

    def sends(self, k):
        """Whether the agent sends its message at step ``k``."""
        return k % self.cfg.comm_every == 0

    def initial_message(self, t, x, y, theta):
        """Return a neighbour's step-0 message: its initial pose with ``gamma0``."""
        return Message(float(t), float(x), float(y), float(theta),
                       float(self.cfg.gamma0[0]), float(self.cfg.gamma0[1]))

    def _neighbour(self, t, m, which):
        if m is not None and not all(math.isfinite(x) for x in m):
            self.counts[f'{which}_nonfinite'] += 1         # dropped like a missing message
            return Neighbour(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False), math.nan, False
        if m is not None and m.t > t + self.cfg.future_tolerance + 1e-9:
            self.counts[f'{which}_future'] += 1
            return Neighbour(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False), math.nan, False
        if m is None:
            self.counts[f'stale_{which}'] += 1
            return Neighbour(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False), math.nan, False
        age = t - m.t
        valid = age <= self.cfg.stale_after + 1e-9
        if not valid:
            self.counts[f'stale_{which}'] += 1
        return Neighbour(m.x, m.y, m.theta, m.v, m.beta, age, valid), age, valid

    def step(self, t, own, ahead, behind, target):
        """
        Run one control step at time ``t`` [s].

        Parameters
        ----------
        t : float
            Step time [s] (the stamp of the own odometry).
        own : (x, y, theta)
            Own pose at ``t`` [m, m, rad].
        ahead, behind : Message or None
            The neighbours' messages of :func:`message_step` (``None`` if missing).
        target : Target
            Target position, velocity, radius and radius rate at ``t``.

        Returns
        -------
        StepOut
            The new set-points, to apply during the step, and why not ``ok``.
            A non-finite ``t``, own pose or target stops the robot (``v = beta
            = 0``, the set-points kept), counted in ``own_nonfinite`` or
            ``target_nonfinite``.

        """
        for name, numbers in (('own', (t, *own)), ('target', target)):
            if not all(math.isfinite(x) for x in numbers):
                self.counts[f'{name}_nonfinite'] += 1
                return StepOut(0.0, 0.0, math.nan, f'stopped: {name} data not finite',
                               math.nan, math.nan)
        a, age_a, ok_a = self._neighbour(t, ahead, 'ahead')
        b, age_b, ok_b = self._neighbour(t, behind, 'behind')
        if self.cfg.mode == 'centralized':
            v, beta, J = self._central(own, a, b, target)
        else:
            res = agent_step(Pose(*own), self.gamma, a, b, target, self.cfg.params)
            v, beta, J = float(res.v), float(res.beta), float(res.J)
        if not math.isfinite(J):
            self.counts['held_nonfinite'] += 1
        self.gamma = (v, beta)
        self.counts['steps'] += 1
        missing = [w for w, ok in (('ahead', ok_a), ('behind', ok_b)) if not ok]
        status = 'ok' if not missing else 'holding circle: no fresh data from ' + \
            ' and '.join(missing)
        return StepOut(v, beta, J, status, age_a, age_b)

    def _central(self, own, a, b, target):
        """
        Evaluate the law (5.16)-(5.18) for this agent, on the ring ``[behind, own, ahead]``.

        A missing neighbour takes the own heading (no coupling from its side).
        """
        P = self.cfg.params
        th_b = b.theta if b.valid else own[2]
        th_a = a.theta if a.valid else own[2]
        lp = cen.law(np.array([own[0]] * 3), np.array([own[1]] * 3),
                     np.array([th_b, own[2], th_a]), self.cfg.gamma_star,
                     (target.cx, target.cy), target.r, (target.vx, target.vy), target.r_rate,
                     P.wheelbase)
        v = float(np.clip(lp.v[1], -P.v_max, P.v_max))
        beta = float(np.clip(lp.beta[1], -P.beta_max, P.beta_max))
        if not math.isfinite(v + beta):
            return 0.0, 0.0, math.nan          # never a NaN to the wheels: stop
        return v, beta, 0.0


def convoy_values(own, target, ahead, behind, out, n_agents):
    """
    Diagnostics of one step: radial error [m], polar gaps [rad], ``gamma`` and ``J``.

    ``ahead``/``behind`` are the messages used (``None`` when missing); the
    gaps are measured to their poses, ``nan`` when missing.
    """
    c = (target.cx, target.cy)
    d, ang = polar(own[0], own[1], c)
    vals = {'radial_error': float(d - target.r), 'radius': float(target.r),
            'v': out.v, 'beta': out.beta, 'J': out.J,
            'gap_desired': 2.0 * math.pi / n_agents,
            'age_ahead': out.age_ahead, 'age_behind': out.age_behind}
    for name, m, sign in (('gap_ahead', ahead, 1.0), ('gap_behind', behind, -1.0)):
        if m is None:
            vals[name] = math.nan
        else:
            _, a = polar(m.x, m.y, c)
            vals[name] = float((sign * (a - ang)) % (2.0 * math.pi))
    return vals


def target_of(cx, cy, vx, vy, r, r_rate):
    """Return the :class:`~merlin_convoy.decentralized.Target` of one measurement (floats)."""
    return Target(float(cx), float(cy), float(vx), float(vy), float(r), float(r_rate))
