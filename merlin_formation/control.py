"""
Formation control laws (3.3)-(3.4), (3.11)-(3.12), (3.19) and the follower.

A follower regulates the separation-bearing outputs ``(rho, alpha)`` of
Eq. (3.1) to ``(rho_d, alpha_d)`` by input-output feedback linearization.
Under a communication delay ``T`` it compares the delayed leader state with
its *own* state at the same stamp, Eq. (3.10), so that the delay does not
leave a steady-state error.

Modes
-----
``uncompensated``
    Current follower state against the delayed leader, Eq. (3.9), with the
    P law.  Reproduces the steady-state error of Fig. 3.13.
``p``
    Delay-compensated outputs (3.10) with the P law (3.11).
``pd``
    Delay-compensated outputs (3.10) with the PD law (3.19); the derivative
    ``rho_dot(t - T)``, ``alpha_dot(t - T)`` is taken from the delayed
    signal through the formation kinematics (3.2) at the delayed states.
``predictor``
    Not in the dissertation (a Smith-predictor-type remedy).  The delayed
    leader state is integrated forward over the measured delay with the
    leader's own speed and yaw rate (its odometry twist; when the twist is
    not sent, an estimate from its last two poses, see
    :func:`leader_twist`), assuming they stayed constant, Eq. (2.20); then the
    undelayed P law (3.3) and the undelayed linearization (3.4) are applied
    at the present time with the follower's *current* state.  The feedback
    path carries no delay, so the loop is ``e' = -k e`` whatever the delay;
    the delay only enters as the prediction error, which is zero while the
    leader's inputs are constant (an arc) and nonzero during its
    manoeuvres.  ``d_rho``/``d_alpha`` are not used (as in ``p``).

Bad data (docs/reliability.md)
--------------------------------------
Every message is checked once, where it enters (:meth:`Follower.on_leader`,
:meth:`Follower.on_own`), and a rejected one is counted by reason and never
reaches the law: a non-finite stamp, pose or twist (``*_nonfinite``); a
stamp later than the receiver's time plus ``future_tolerance``
(``*_future``, see :func:`future_stamp`); a stamp not newer than the newest
accepted one (rule 2: ``*_dropped_old``, of which equal stamps are also
counted in ``*_duplicate``).  A measured delay beyond ``delay_max`` is
counted per step (``over_delay_max``) and per episode (``delay_spikes``);
while it lasts :attr:`Follower.guarantee_holds` is false: the gains were
certified by (3.15)/(3.23) for delays up to ``delay_max`` only.

Cascades (docs/reliability.md)
--------------------------------------
A follower whose leader is itself a follower may also be fed the leader's
own ``formation`` report (:meth:`Follower.on_upstream`, an
:class:`Upstream`).  While the newest report is at most ``leader_timeout``
old (by its stamp, against the receiver's time, rule 4) and says that the
leader stopped because it lost *its* data (:data:`LOST_DATA`), the follower
stops too, status :data:`UPSTREAM_STOPPED`, naming the robot where the data
was lost (the root of the chain).  A leader's stop of its own choice
(``too_close``) does not stop its followers: they see the car stop in its
odometry.  Reports silent for longer than ``leader_timeout`` are ignored:
the leader's odometry stays the primary input (a follower whose leader's
controller died follows the stopped car, as without reports).
"""
from dataclasses import dataclass, field
import math
from typing import NamedTuple

from merlin_formation.history import StateHistory
from merlin_formation.model import (finite_errors, formation_outputs, formation_rates, Limits,
                                    nonfinite_fields, saturate, wrap, yaw_rate)

MODES = ('uncompensated', 'p', 'pd', 'predictor')
#: ``Command.status`` of a follower stopped because its leader reported :data:`LOST_DATA`.
UPSTREAM_STOPPED = 'upstream_stopped'
#: The statuses of a leader's report that stop its followers: the leader stopped because it
#: lost its own data, not by its own choice (``too_close`` is its choice; ``target_lost`` is
#: :data:`merlin_formation.relative.TARGET_LOST`).
LOST_DATA = ('stale', 'no_leader', 'no_history', 'target_lost', UPSTREAM_STOPPED)
#: What :func:`upstream_text` says of each status of :data:`LOST_DATA` at the chain's root.
LOST_TEXT = {'stale': 'leader data is stale', 'no_leader': 'leader data has not arrived',
             'no_history': "own state at its leader's stamp is not stored",
             'target_lost': 'target is lost'}
#: The fields of a :class:`~merlin_formation.model.State` that must be finite.
STATE_FIELDS = ('t', 'x', 'y', 'theta', 'v', 'omega')


def receiver_time(newest_own, now=None, clock=None):
    """
    Return the receiver's time [s] that stamps are compared with (``None``: unknown).

    ``now`` is the step time when it is known exactly (the simulators, the
    lockstep path): the later of it and the newest accepted own odometry
    stamp ``newest_own``.  Otherwise the newest own stamp; the receiver's
    ``clock`` (the node clock) only while there is no own odometry yet: a
    clock read on receipt includes the transport and processing latency,
    which would hide a skew of the sender's clock, an own stamp does not.
    Any of them may be ``None``.
    """
    times = [t for t in (newest_own, now) if t is not None]
    return max(times) if times else clock


def future_stamp(t, reference, tolerance):
    """
    Whether the stamp ``t`` [s] lies beyond ``reference + tolerance`` [s].

    ``reference`` is :func:`receiver_time` (``None``: nothing to compare
    with, never future).  A stamp exactly ``tolerance`` ahead is accepted.
    The tolerance covers the legitimate lead of a sender: in free run the
    leader's odometry of step ``k`` may arrive before the own odometry of
    step ``k`` (one period ``ts`` ahead), plus the clock offset of two
    synchronised hosts.
    """
    return reference is not None and t > reference + tolerance + 1e-9


def p_law(y_d, y_delayed, k):
    """P-type linear closed loop, Eq. (3.11): ``y_dot = k (y_d - y(t - T))``."""
    return k * (y_d - y_delayed)  # Eq. (3.11)


def pd_law(y_d, y_delayed, y_dot_delayed, k, d):
    """PD-type closed loop, Eq. (3.19): ``y_dot = k (y_d - y(t-T)) + d y_dot(t-T)``."""
    return k * (y_d - y_delayed) + d * y_dot_delayed  # Eq. (3.19)


def cos_corrected(alpha, eps):
    """``cos(alpha)``, kept at least ``eps`` away from zero (remark (b) of 3.3.2)."""
    c = math.cos(alpha)
    if abs(c) < eps:
        return math.copysign(eps, c) if c != 0.0 else eps  # 3.3.2 remark (b)
    return c


def _away_from_zero(x, eps):
    if abs(x) < eps:
        return math.copysign(eps, x) if x != 0.0 else eps
    return x


def io_linearization(rho_dot, alpha_dot, rho, alpha, phi, v_L, wheelbase, eps=1e-3):
    """
    Follower inputs ``(v_F, beta_F)`` realising ``(rho_dot, alpha_dot)``, Eq. (3.4)/(3.12).

    Parameters
    ----------
    rho_dot, alpha_dot : float
        Desired output rates from (3.3), (3.11) or (3.19) [m/s], [rad/s].
    rho, alpha, phi : float
        Outputs (3.1), (3.9) or (3.10) [m], [rad], [rad]; ``rho > 0``.
    v_L : float
        Leader speed (delayed in (3.12)) [m/s].
    wheelbase : float
        ``l`` [m].
    eps : float
        Floor for ``|cos(alpha)|`` (remark (b) of 3.3.2) and for the
        denominator ``rho_dot + v_L cos(phi)`` (which vanishes with ``v_F``).

    Returns
    -------
    v_F : float  [m/s]
    beta_F : float  [rad], before the limits (3.5).

    """
    ca = cos_corrected(alpha, eps)
    den = _away_from_zero(rho_dot + v_L * math.cos(phi), eps)   # [m/s]
    v_F = -den / ca                                              # Eq. (3.4)/(3.12) [m/s]
    beta_F = math.atan(wheelbase * (math.sin(alpha) / rho       # Eq. (3.4)/(3.12) [rad]
                                    + alpha_dot * ca / den
                                    - v_L * math.sin(phi) * ca / (rho * den)))
    return v_F, beta_F


def predict_arc(state, v, omega, tau):
    """
    Pose after ``tau`` [s] with speed ``v`` [m/s] and yaw rate ``omega`` [rad/s] held.

    Closed-form solution of Eq. (2.20) with constant inputs (an arc, or a
    line for ``omega = 0``), written with the yaw rate so that it needs
    neither the leader's wheelbase nor ``v != 0``.  ``tau`` may be negative.

    Returns
    -------
    State
        Stamped ``state.t + tau``, carrying ``v`` and ``omega``.

    """
    th = state.theta
    dth = omega * tau                                              # Eq. (2.20) [rad]
    if abs(dth) < 1e-9:
        x = state.x + v * tau * (math.cos(th) - 0.5 * dth * math.sin(th))  # [m]
        y = state.y + v * tau * (math.sin(th) + 0.5 * dth * math.cos(th))  # [m]
    else:
        r = v / omega                                              # turning radius [m]
        x = state.x + r * (math.sin(th + dth) - math.sin(th))     # Eq. (2.20) [m]
        y = state.y - r * (math.cos(th + dth) - math.cos(th))     # Eq. (2.20) [m]
    return state._replace(t=state.t + tau, x=x, y=y, theta=wrap(th + dth), v=v, omega=omega)


def estimate_twist(older, newer):
    """
    Speed and yaw rate ``(v, omega)`` of the constant-input arc through two poses.

    ``omega = wrap(theta_b - theta_a) / dt`` and ``v = s / dt`` with the arc
    length ``s = c (dtheta / 2) / sin(dtheta / 2)`` over the chord ``c``; the
    sign of ``v`` is that of the chord's projection on the mean heading.
    Exact when the leader's inputs were constant between the two stamps.
    Returns ``(0, 0)`` for ``dt <= 0``.
    """
    dt = newer.t - older.t                                         # [s]
    if not dt > 0.0:
        return 0.0, 0.0
    dth = wrap(newer.theta - older.theta)                          # [rad]
    dx, dy = newer.x - older.x, newer.y - older.y
    chord = math.hypot(dx, dy)                                     # [m]
    half = 0.5 * dth
    arc = chord * (half / math.sin(half) if abs(half) > 1e-9 else 1.0)   # [m]
    mean_heading = older.theta + half
    sign = 1.0 if dx * math.cos(mean_heading) + dy * math.sin(mean_heading) >= 0.0 else -1.0
    return sign * arc / dt, dth / dt                               # [m/s], [rad/s]


def leader_twist(previous, newest, moved_tol=1e-6):
    """
    Return the leader's ``(v, omega)`` for the predictor, and whether it was estimated.

    The odometry twist is used as sent.  A twist of exactly ``(0, 0)`` while
    the pose moved by more than ``moved_tol`` (m or rad) since the previous
    accepted message means the twist is not sent (an odometry source that
    fills only the pose): then the arc through the two poses,
    :func:`estimate_twist`, is used.  ``previous`` may be ``None``.
    """
    if newest.v != 0.0 or newest.omega != 0.0 or previous is None:
        return newest.v, newest.omega, False
    moved = max(abs(newest.x - previous.x), abs(newest.y - previous.y),
                abs(wrap(newest.theta - previous.theta)))
    if moved <= moved_tol:
        return 0.0, 0.0, False
    v, omega = estimate_twist(previous, newest)
    return v, omega, True


class UpstreamReport(NamedTuple):
    """
    One formation report of the leader (itself a follower), as :class:`Upstream` keeps it.

    ``t`` [s] its stamp (the leader's step), ``source`` the leader robot,
    ``status`` its ``Command.status``; ``root``, ``root_status`` the robot
    where the data was lost and its status (the leader's own for a direct
    loss, its report's ``upstream_root`` when it is itself
    :data:`UPSTREAM_STOPPED`).
    """

    t: float
    source: str
    status: str
    root: str
    root_status: str


def upstream_text(report):
    """``leader merlin3 stopped (its leader data is stale)``: why a report stops the follower."""
    what = LOST_TEXT.get(report.root_status, f'status {report.root_status}')
    if report.root == report.source:
        return f'leader {report.source} stopped (its {what})'
    return f"leader {report.source} stopped (upstream: {report.root}'s {what})"


class Upstream:
    """
    The leader's formation reports, for a follower whose leader is itself a follower.

    :attr:`counts`: ``upstream_received``, ``upstream_nonfinite``,
    ``upstream_future``, ``upstream_dropped_old`` (rule 2: not newer than the
    newest accepted) for every report not used, ``upstream_stops`` (episodes
    of :data:`UPSTREAM_STOPPED`) and ``upstream_silences`` (episodes of
    reports older than ``leader_timeout``).
    """

    def __init__(self):
        self.report = None      # the newest accepted UpstreamReport
        self.stopping = False   # the newest check stopped the follower
        self.silent = False     # the newest check found the newest report too old
        self.counts = {'upstream_received': 0, 'upstream_nonfinite': 0, 'upstream_future': 0,
                       'upstream_dropped_old': 0, 'upstream_stops': 0, 'upstream_silences': 0}

    def on_report(self, report, reference, tolerance):
        """
        Keep ``report`` if its stamp is finite, not beyond ``reference + tolerance``, and newer.

        ``reference`` [s]: :func:`receiver_time` (``None``: no future check);
        ``tolerance`` [s]: ``future_tolerance``.  Returns whether it was kept.
        """
        c = self.counts
        c['upstream_received'] += 1
        if nonfinite_fields(report, ('t',)):
            c['upstream_nonfinite'] += 1
            return False
        if future_stamp(report.t, reference, tolerance):
            c['upstream_future'] += 1
            return False
        if self.report is not None and report.t <= self.report.t:
            c['upstream_dropped_old'] += 1
            return False
        self.report = report
        return True

    def reject(self):
        """Count a received report that holds nothing to use (as ``upstream_nonfinite``)."""
        self.counts['upstream_received'] += 1
        self.counts['upstream_nonfinite'] += 1

    def check(self, now, timeout):
        """
        Return the report that stops the follower at ``now`` [s], or ``None``.

        It stops it while it is at most ``timeout`` (``leader_timeout``) [s]
        old and its status is in :data:`LOST_DATA`; older, it is ignored
        (silence: the leader's odometry alone is followed).
        """
        r = self.report
        silent = r is not None and now - r.t > timeout + 1e-9
        if silent and not self.silent:
            self.counts['upstream_silences'] += 1
        self.silent = silent
        stop = r is not None and not silent and r.status in LOST_DATA
        if stop and not self.stopping:
            self.counts['upstream_stops'] += 1
        self.stopping = stop
        return r if stop else None


@dataclass(frozen=True)
class Gains:
    """Gains of the laws (3.11)/(3.19): ``k`` [1/s], ``d`` [-] per channel."""

    k_rho: float
    k_alpha: float
    d_rho: float = 0.0
    d_alpha: float = 0.0


class Command(NamedTuple):
    """
    One control step's result.

    ``status`` is ``'ok'`` or why the robot is stopped: ``'no_own_state'``,
    ``'no_leader'``, ``'stale'`` (leader older than leader_timeout),
    ``'no_history'`` (own state at the leader stamp not stored),
    ``'too_close'`` (``rho < rho_min``), :data:`UPSTREAM_STOPPED` (the
    leader, itself a follower, reported that it lost its data).
    """

    t: float
    v: float              # [m/s] after (3.5)
    beta: float           # [rad] after (3.5)
    omega: float          # [rad/s] = v tan(beta) / l
    status: str
    rho: float = math.nan     # outputs used by the law [m]
    alpha: float = math.nan   # [rad]
    phi: float = math.nan     # [rad]
    delay: float = math.nan   # measured delay t - t_L [s] (rule 4)
    saturated: bool = False


@dataclass
class FollowerConfig:
    """Everything a follower needs; validated once, on construction."""

    rho_d: float
    alpha_d: float
    gains: Gains
    mode: str = 'pd'
    limits: Limits = field(default_factory=Limits)
    delay_max: float = 0.8        # [s] bound the gains are certified for
    leader_timeout: float = 1.5   # [s] older leader data stops the robot
    rho_min: float = 0.3          # [m] closer than this stops the robot
    eps: float = 1e-3
    future_tolerance: float = 0.2  # [s] stamps later than the receiver's time by more: rejected

    def __post_init__(self):
        errors = validate_follower(self)
        if errors:
            raise ValueError('; '.join(errors))


def validate_follower(cfg):
    """Return a list of error strings (empty = valid), each naming value and bound."""
    errors = finite_errors(cfg, ('rho_d', 'alpha_d', 'delay_max', 'leader_timeout', 'rho_min',
                                 'eps', 'future_tolerance'))
    if errors:
        return errors
    if cfg.mode not in MODES:
        errors.append(f"mode = '{cfg.mode}' is not one of {', '.join(MODES)}")
    if cfg.rho_d <= cfg.rho_min:
        errors.append(f'rho_d = {cfg.rho_d} m must be > rho_min = {cfg.rho_min} m')
    if not -math.pi / 2 < cfg.alpha_d < math.pi / 2:
        errors.append(f'alpha_d = {cfg.alpha_d} rad must lie in (-pi/2, pi/2) '
                      '(Sec. 3.3.2: the leader is ahead of the follower)')
    if cfg.delay_max < 0.0:
        errors.append(f'delay_max = {cfg.delay_max} s must be >= 0')
    if cfg.leader_timeout <= cfg.delay_max:
        errors.append(f'leader_timeout = {cfg.leader_timeout} s must be > delay_max = '
                      f'{cfg.delay_max} s, or every delayed message would count as stale')
    if cfg.rho_min <= 0.0:
        errors.append(f'rho_min = {cfg.rho_min} m must be > 0')
    if not 0.0 < cfg.eps < 0.5:
        errors.append(f'eps = {cfg.eps} must lie in (0, 0.5)')
    if cfg.future_tolerance < 0.0:
        errors.append(f'future_tolerance = {cfg.future_tolerance} s must be >= 0')
    return errors


class Follower:
    """
    Delay-compensating follower: history, rules 2-4 of 3.7, and the law.

    Feed it the leader's messages with :meth:`on_leader` and its own
    odometry with :meth:`on_own`; :meth:`command` returns the saturated
    inputs for the current step.  Counters in :attr:`counts` account for
    every message not used: ``leader_nonfinite``, ``leader_future``,
    ``leader_dropped_old`` (rule 2; ``leader_duplicate`` the equal stamps
    among them), and the same for ``own_*``; ``over_delay_max`` (steps) and
    ``delay_spikes`` (episodes) for delays beyond ``delay_max``.

    :attr:`upstream` (``None`` unless set to an :class:`Upstream`) holds the
    leader's own formation reports, fed by :meth:`on_upstream`.
    """

    def __init__(self, cfg, upstream=None):
        self.cfg = cfg
        self.upstream = upstream
        self.history = StateHistory(cfg.leader_timeout + 1.0)
        self.leader = None
        self.leader_previous = None   # the accepted message before self.leader (predictor)
        self.over_delay = False       # the newest computed step's delay exceeded delay_max
        self.counts = {'leader_received': 0, 'leader_dropped_old': 0,
                       'own_received': 0, 'own_dropped_old': 0,
                       'steps': 0, 'stopped_steps': 0, 'saturated_steps': 0,
                       'over_delay_max': 0, 'delay_spikes': 0,
                       'leader_nonfinite': 0, 'leader_future': 0, 'leader_duplicate': 0,
                       'own_nonfinite': 0, 'own_future': 0, 'own_duplicate': 0}

    @property
    def guarantee_holds(self):
        """
        Whether the stability guarantee the gains were chosen for covers the newest step.

        False while the measured delay exceeds ``delay_max`` in a mode whose
        certificate (3.15)/(3.23) is for ``delay_max`` (not ``predictor``,
        whose loop has no delay, see :func:`merlin_formation.params.certified_text`).
        """
        return not (self.over_delay and self.cfg.mode != 'predictor')

    def reject(self, who, state, now=None, clock=None):
        """
        Return why the message ``state`` of ``who`` (``'leader'``, ``'own'``) is rejected.

        ``'nonfinite'``, ``'future'`` (beyond :func:`receiver_time` plus
        ``future_tolerance``; the own odometry against ``now``, else
        ``clock``, alone), ``'old'`` (rule 2: not newer than the newest
        accepted), or ``''``; counted in ``counts['<who>_<reason>']``
        (``'old'`` as ``<who>_dropped_old``, equal stamps also in
        ``<who>_duplicate``).  ``now``: the step time when known exactly
        (simulators, lockstep); ``clock``: the node clock (free run).
        """
        if nonfinite_fields(state, STATE_FIELDS):
            reason = 'nonfinite'
        else:
            own = self.history.newest
            if who == 'leader':
                ref = receiver_time(own.t if own is not None else None, now, clock)
            else:       # the own odometry is the newest own stamp: against the clock only
                ref = now if now is not None else clock
            if future_stamp(state.t, ref, self.cfg.future_tolerance):
                reason = 'future'
            else:
                newest = self.leader if who == 'leader' else own
                if newest is None or state.t > newest.t:
                    return ''
                reason = 'old'                                # rule 2
                if state.t == newest.t:
                    self.counts[f'{who}_duplicate'] += 1
        self.counts[f'{who}_dropped_old' if reason == 'old' else f'{who}_{reason}'] += 1
        return reason

    def on_leader(self, state, now=None, clock=None):
        """
        Accept the leader message if it is valid and the newest so far (rules 2 and 3).

        ``now``, ``clock`` [s]: the receiver's time, see :meth:`reject`.
        Returns whether it was accepted.
        """
        self.counts['leader_received'] += 1
        if self.reject('leader', state, now, clock):
            return False
        self.leader_previous = self.leader
        self.leader = state  # rule 3: keep the newest packet
        return True

    def on_own(self, state, now=None, clock=None):
        """Store the own odometry ``state`` if valid and newer (``now``, ``clock``: see reject)."""
        self.counts['own_received'] += 1
        if self.reject('own', state, now, clock):
            return False
        accepted = self.history.append(state)
        assert accepted, state                # reject() checked that it is newer
        return True

    def on_upstream(self, t, source, status, root='', root_status='', now=None, clock=None):
        """
        Feed the leader's formation report (stamp ``t`` [s], robot ``source``, its ``status``).

        ``root``, ``root_status``: what the report names as the robot where
        the data was lost, when ``status`` is :data:`UPSTREAM_STOPPED`
        (otherwise the leader itself is the root).  ``now``, ``clock``: the
        receiver's time, see :meth:`reject`.  Returns whether it was kept;
        ``ValueError`` if :attr:`upstream` is not set.
        """
        if self.upstream is None:
            raise ValueError('on_upstream: this follower has no Upstream (upstream = None)')
        if status != UPSTREAM_STOPPED or not root:
            root, root_status = source, status
        own = self.history.newest
        ref = receiver_time(own.t if own is not None else None, now, clock)
        return self.upstream.on_report(UpstreamReport(t, source, status, root, root_status),
                                       ref, self.cfg.future_tolerance)

    def _stop(self, now, status, **kw):
        self.counts['stopped_steps'] += 1
        return Command(now, 0.0, 0.0, 0.0, status, **kw)

    def command(self, now=None):
        """Compute the inputs for the step at ``now`` [s] (default: newest own stamp)."""
        cfg = self.cfg
        self.counts['steps'] += 1
        own = self.history.newest
        if own is None:
            return self._stop(math.nan if now is None else now, 'no_own_state')
        now = own.t if now is None else now
        lead = self.leader
        if lead is None:
            self.over_delay = False
            return self._stop(now, 'no_leader')
        delay = now - lead.t                                  # rule 4 [s]
        if delay > cfg.leader_timeout:
            self.over_delay = False                           # stopped: nothing to guarantee
            return self._stop(now, 'stale', delay=delay)
        if self.upstream is not None and self.upstream.check(now, cfg.leader_timeout):
            self.over_delay = False                           # stopped: nothing to guarantee
            return self._stop(now, UPSTREAM_STOPPED, delay=delay)
        over = delay > cfg.delay_max + 1e-9
        if over:
            self.counts['over_delay_max'] += 1
            if not self.over_delay:
                self.counts['delay_spikes'] += 1
        self.over_delay = over
        if cfg.mode == 'predictor':
            return self._predictor(now, own, lead, delay)
        if cfg.mode == 'uncompensated':
            me = own                                          # Eq. (3.9)
        else:
            me = self.history.at(lead.t, max_extrapolation=0.5 * cfg.leader_timeout)
            if me is None:
                return self._stop(now, 'no_history', delay=delay)
        rho, alpha, phi = formation_outputs(lead, me)         # Eq. (3.9)/(3.10)
        if rho < cfg.rho_min:
            return self._stop(now, 'too_close', rho=rho, alpha=alpha, phi=phi, delay=delay)
        g = cfg.gains
        e_alpha = wrap(cfg.alpha_d - alpha)
        if cfg.mode == 'pd':
            rho_dot_d, alpha_dot_d, _ = formation_rates(rho, alpha, phi, me.v, me.omega,
                                                        lead.v, lead.omega)  # Eq. (3.2) at t-T
            rho_dot = pd_law(cfg.rho_d, rho, rho_dot_d, g.k_rho, g.d_rho)          # Eq. (3.19)
            alpha_dot = g.k_alpha * e_alpha + g.d_alpha * alpha_dot_d              # Eq. (3.19)
        else:
            rho_dot = p_law(cfg.rho_d, rho, g.k_rho)                                # Eq. (3.11)
            alpha_dot = g.k_alpha * e_alpha                                         # Eq. (3.11)
        v_raw, beta_raw = io_linearization(rho_dot, alpha_dot, rho, alpha, phi, lead.v,
                                           cfg.limits.wheelbase, cfg.eps)           # Eq. (3.12)
        v, beta = saturate(v_raw, beta_raw, cfg.limits)                             # Eq. (3.5)
        sat = (v != v_raw) or (beta != beta_raw)
        if sat:
            self.counts['saturated_steps'] += 1
        return Command(now, v, beta, yaw_rate(v, beta, cfg.limits.wheelbase), 'ok',
                       rho, alpha, phi, delay, sat)

    def _predictor(self, now, own, lead, delay):
        """Mode ``predictor``: leader predicted to ``now``, then (3.3)-(3.4) undelayed."""
        cfg = self.cfg
        v_L, omega_L, estimated = leader_twist(self.leader_previous, lead)   # [m/s], [rad/s]
        if estimated:
            self.counts['twist_estimated'] = self.counts.get('twist_estimated', 0) + 1
        lead_now = predict_arc(lead, v_L, omega_L, now - lead.t)   # Eq. (2.20) over the delay
        rho, alpha, phi = formation_outputs(lead_now, own)         # Eq. (3.1), own state now
        if rho < cfg.rho_min:
            return self._stop(now, 'too_close', rho=rho, alpha=alpha, phi=phi, delay=delay)
        g = cfg.gains
        rho_dot = p_law(cfg.rho_d, rho, g.k_rho)                    # Eq. (3.3)
        alpha_dot = g.k_alpha * wrap(cfg.alpha_d - alpha)          # Eq. (3.3)
        v_raw, beta_raw = io_linearization(rho_dot, alpha_dot, rho, alpha, phi, v_L,
                                           cfg.limits.wheelbase, cfg.eps)   # Eq. (3.4)
        v, beta = saturate(v_raw, beta_raw, cfg.limits)             # Eq. (3.5)
        sat = (v != v_raw) or (beta != beta_raw)
        if sat:
            self.counts['saturated_steps'] += 1
        return Command(now, v, beta, yaw_rate(v, beta, cfg.limits.wheelbase), 'ok',
                       rho, alpha, phi, delay, sat)
