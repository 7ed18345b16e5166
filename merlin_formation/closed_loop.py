"""
Measured closed-loop decay of the formation, beside the linear theory (3.20).

The stability analysis of Sections 3.4-3.6 is about the linear delay
equation (3.20), ``x'(t) = -k x(t - T) + d x'(t - T)``: its rightmost
characteristic root is the decay rate the theorems optimise.  The
formation itself is nonlinear: the law (3.12) cancels the kinematics (3.2)
with the *delayed* ``alpha^d``, ``phi^d`` and ``v_L^d`` while the robot moves
with the current ones, so coupling terms remain.  This module measures what
the formation really does, with the code the nodes run
(:class:`~merlin_formation.control.Follower`,
:class:`~merlin_formation.delay.DelayLine`, the exact integration
:func:`~merlin_formation.model.step` of (2.20) under the limits (3.5), in
the step order of :func:`merlin_formation.offline.simulate`), and, as a
check of the method, on (3.20) itself, integrated directly.

The measurement
---------------
One leader-follower link.  For ``t <= 0`` the leader drives with its inputs
at ``t = 0`` and the follower moves rigidly with it at ``rho = rho_d + e0``,
``alpha = alpha_d`` (:func:`rigid_follower`): the follower's history and the
delay line hold that motion, so the error is the constant initial function
``e(t) = e0`` on ``[-T, 0]`` of (3.20).  From ``t = 0`` the follower closes the
loop.  The decay rate is the least-squares slope of ``log|e_rho|`` over the
fit window (:func:`fit_decay`): over every sample above the numerical floor
when ``e_rho`` does not oscillate, over the peaks of ``|e_rho|`` (one per
half-cycle) when it changes sign at least four times in the window.

"""
from dataclasses import dataclass, replace
import math
import random
from typing import Optional

from merlin.sim.lockstep import step_time
from merlin_formation import gains as G
from merlin_formation.control import Follower, FollowerConfig, Gains
from merlin_formation.delay import DelayConfig, DelayLine
from merlin_formation.model import formation_outputs, saturate, State, step, wrap, yaw_rate
from merlin_formation.paths import LeaderPath
from merlin_formation.roots import rightmost_root

import numpy as np

FIT_START = 3.0      # [s] default fit window start
FIT_END = 40.0       # [s] default fit window end (and run length)
E0 = 0.2             # [m] default initial error in rho
FLOOR = 1e-9         # [m] |e| below this is not fitted (rounding noise of rho is ~1e-12 m)
TAIL = 10.0          # [s] oscillation amplitude = max |e| over the last TAIL s of the window
SETTLED = 0.1        # settles: amplitude < SETTLED * e0 and a negative decay


@dataclass(frozen=True)
class Link:
    """
    One leader-follower link to measure.

    ``path`` is any object with ``inputs(t) -> (v_L, beta_L)`` (a
    :class:`~merlin_formation.paths.LeaderPath` or :class:`RandomInputs`);
    ``leader0`` the leader's pose at ``t = 0`` [m, m, rad].
    """

    path: object
    rho_d: float                 # [m]
    alpha_d: float               # [rad]
    limits: object               # model.Limits (wheelbase, (3.5))
    ts: float = 0.1              # [s] sampling period
    leader0: tuple = (0.0, 0.0, 0.0)
    name: str = ''


@dataclass(frozen=True)
class RandomInputs:
    """
    Teleop-style leader input: piecewise-constant, uniform, seeded.

    Speed in ``[v_min, v_max]`` [m/s] and steering in ``[-beta_amp, beta_amp]``
    [rad], redrawn every ``hold`` [s]; segment ``j``'s values depend only on
    ``(seed, j)``.  Segment 0 (``t < hold``) is driven at ``(v0, 0)``.
    """

    seed: int = 1
    v_min: float = 0.6
    v_max: float = 1.2
    beta_amp: float = 0.15
    hold: float = 3.0
    v0: float = 1.0

    def inputs(self, t):
        j = math.floor(t / self.hold)
        if j <= 0:
            return self.v0, 0.0
        rng = random.Random((self.seed << 32) ^ j)
        return rng.uniform(self.v_min, self.v_max), rng.uniform(-self.beta_amp, self.beta_amp)


@dataclass
class Run:
    """Time series of one link run (one row per step, ``t >= 0``)."""

    t: np.ndarray            # [s]
    e_rho: np.ndarray        # true rho - rho_d [m]
    e_alpha: np.ndarray      # true wrap(alpha - alpha_d) [rad]
    status: list             # Command.status per step
    counts: dict             # Follower counts + link counts
    saturated_steps: int


@dataclass(frozen=True)
class Fit:
    """Result of :func:`fit_decay`."""

    rate: float              # [1/s] slope of log|e|; nan when it cannot be fitted
    method: str              # 'samples', 'peaks' or 'none'
    points: int              # samples (or peaks) fitted
    amplitude: float         # [m] max |e| over the last TAIL s of the window
    settles: bool


def rigid_follower(leader, v_L, omega_L, rho, alpha, iterations=60):
    """
    Follower state moving rigidly with the leader at ``(rho, alpha)`` of Eq. (3.1).

    In the leader's frame the follower sits at ``c = -rho (cos g, sin g)``
    and moves with velocity ``u = (v_L - omega_L c_y, omega_L c_x)``; as a
    car it heads along ``u`` (``delta = atan2(u_y, u_x)`` relative to the
    leader), and its bearing is ``alpha = g - delta``.  ``g`` is found by
    fixed-point iteration ``g = alpha + delta(g)`` (a contraction for
    ``|omega_L| rho < |v_L|``).

    Returns
    -------
    State
        Pose, ``v_F = |u|`` [m/s] and ``omega_F = omega_L`` [rad/s], stamped
        like ``leader``.

    """
    g = alpha
    for _ in range(iterations):
        cx, cy = -rho * math.cos(g), -rho * math.sin(g)        # [m] in the leader frame
        ux, uy = v_L - omega_L * cy, omega_L * cx                # [m/s]
        g_new = alpha + math.atan2(uy, ux)
        if abs(g_new - g) < 1e-15:
            break
        g = g_new
    cx, cy = -rho * math.cos(g), -rho * math.sin(g)
    ux, uy = v_L - omega_L * cy, omega_L * cx
    delta = math.atan2(uy, ux)
    c, s = math.cos(leader.theta), math.sin(leader.theta)
    return State(leader.t, leader.x + c * cx - s * cy, leader.y + s * cx + c * cy,
                 wrap(leader.theta + delta), math.hypot(ux, uy), omega_L)


def follower_config(link, k, d, T, mode=None, leader_timeout=None):
    """
    Return the :class:`FollowerConfig` of a measurement: both channels get ``(k, d)``.

    ``mode`` defaults to ``'pd'`` for ``d != 0`` and ``'p'`` otherwise.
    """
    mode = mode or ('pd' if d != 0.0 else 'p')
    lt = max(1.5, 2.0 * T) if leader_timeout is None else leader_timeout
    return FollowerConfig(rho_d=link.rho_d, alpha_d=link.alpha_d, gains=Gains(k, k, d, d),
                          mode=mode, limits=link.limits, delay_max=T, leader_timeout=lt)


def constant_delay(T, ts, hold_time=2.0):
    """Return a :class:`DelayConfig` of delay ``T`` [s] (rounded up to ``N ts``, rule 1)."""
    return DelayConfig(delay_min=T, delay_max=T, hold_time=hold_time, ts=ts)


def simulate_link(link, cfg, delay, duration=FIT_END, e0=E0, twist=True, history=True,
                  follower0=None):
    """
    Nonlinear closed loop of one link, with the nodes' code (see the module doc).

    Parameters
    ----------
    link : Link
        The leader path, desired ``(rho_d, alpha_d)``, limits and start pose.
    cfg : FollowerConfig
        The follower's gains and mode, as the follower node takes them.
    delay : DelayConfig or None
        The link's delay process (``None``: the follower hears the leader
        directly, no delay).
    duration : float
        Closed-loop time [s].
    e0 : float
        Initial error in ``rho`` [m] (the constant initial function).
    twist : bool
        ``False``: the leader's odometry carries no twist (``v = omega = 0``
        in its messages), as from a source that sends only the pose.
    history : bool
        ``False``: no pre-history; both robots start at rest (the follower at
        the rigid position, or at ``follower0``) and the follower hears
        nothing before the first delayed message: the start of
        :func:`merlin_formation.offline.simulate`.
    follower0 : tuple, optional
        ``(x, y, theta)`` of the follower at ``t = 0`` (``history=False`` only).

    Returns
    -------
    Run

    """
    ts, lim = link.ts, link.limits
    fol = Follower(cfg)
    line = DelayLine(delay) if delay is not None else None
    v0, b0 = saturate(*link.path.inputs(0.0), lim)
    w0 = yaw_rate(v0, b0, lim.wheelbase)                          # [rad/s]
    lead = State(0.0, *link.leader0, v0, w0)
    me = rigid_follower(lead, v0, w0, link.rho_d + e0, link.alpha_d)

    def measured(s):
        return s if twist else s._replace(v=0.0, omega=0.0)

    def hear(t, s):
        if line is None:
            fol.on_leader(measured(s), t)
            return
        line.push(t, measured(s))
        for m in line.pop_due(t):
            fol.on_leader(m, t)

    if history:
        n_hist = int(math.ceil((cfg.leader_timeout + cfg.delay_max) / ts)) + 1
        for j in range(n_hist, 0, -1):                            # t = -j ts, oldest first
            t = -j * ts
            lq = step(lead, v0, b0, t, lim.wheelbase)._replace(t=t)
            hear(t, lq)
            fol.on_own(rigid_follower(lq, v0, w0, link.rho_d + e0, link.alpha_d))
    else:
        lead = lead._replace(v=0.0, omega=0.0)
        me = State(0.0, *follower0) if follower0 is not None else me._replace(v=0.0, omega=0.0)
    steps = int(round(duration / ts)) + 1
    e_rho, e_alpha, status = np.empty(steps), np.empty(steps), []
    for k in range(steps):
        t = step_time(k, ts)          # as offline.simulate and the nodes read it [s]
        lead, me = lead._replace(t=t), me._replace(t=t)
        rho, alpha, _ = formation_outputs(lead, me)               # Eq. (3.1), truth
        e_rho[k] = rho - link.rho_d                               # [m]
        e_alpha[k] = wrap(alpha - link.alpha_d)                   # [rad]
        hear(t, lead)
        fol.on_own(me)
        cmd = fol.command()
        status.append(cmd.status)
        v_L, b_L = saturate(*link.path.inputs(t), lim)            # Eq. (3.5)
        v_F, b_F = saturate(cmd.v, cmd.beta, lim)                 # Eq. (3.5)
        lead = step(lead, v_L, b_L, ts, lim.wheelbase)            # Eq. (2.20)
        me = step(me, v_F, b_F, ts, lim.wheelbase)                # Eq. (2.20)
    counts = dict(fol.counts)
    if line is not None:
        counts.update({f'link_{k}': v for k, v in line.counts.items()})
    return Run(np.arange(steps) * ts, e_rho, e_alpha, status, counts,
               counts['saturated_steps'])


def integrate_linear(k, d, T, e0=E0, duration=FIT_END, n_per_delay=400, h_max=0.002):
    """
    Integrate the delay equation (3.20) directly, ``e(t) = e0`` on ``[-T, 0]``.

    Method of steps on a grid ``h = T / N`` (``N >= n_per_delay`` and
    ``h <= h_max``): the right side ``e'(t) = -k e(t - T) + d e'(t - T)`` is
    known from the previous delay interval, and ``e`` follows by the
    trapezoidal rule.  The neutral equation's derivative jumps (at
    ``t = 0``, ``T``, ``2T``, ... by ``-k e0 d^j``) fall on grid nodes, where
    the left and right limits of ``e'`` are kept apart.  For ``T = 0``:
    ``(1 - d) e' = -k e``, solved exactly.

    Returns
    -------
    t, e : ndarray  [s], [m]

    """
    if T == 0.0:
        t = np.linspace(0.0, duration, int(duration / h_max) + 1)
        return t, e0 * np.exp(-k / (1.0 - d) * t)                 # Eq. (3.20), T = 0
    N = max(n_per_delay, int(math.ceil(T / h_max)))
    h = T / N                                                     # [s]
    n = int(math.ceil(duration / h)) + 1
    e = np.empty(n + N)            # index i <-> t = (i - N) h
    left = np.zeros(n + N)         # e'(t-) [m/s]
    right = np.zeros(n + N)        # e'(t+)
    e[:N + 1] = e0
    right[N] = -k * e0                                            # Eq. (3.20) at t = 0+
    for j0 in range(N + 1, n + N, N):                             # one delay interval at a time
        j1 = min(j0 + N, n + N)
        src = slice(j0 - N, j1 - N)
        left[j0:j1] = -k * e[src] + d * left[src]                 # Eq. (3.20)
        right[j0:j1] = -k * e[src] + d * right[src]               # Eq. (3.20)
        incr = 0.5 * h * (right[j0 - 1:j1 - 1] + left[j0:j1])     # trapezoid [m]
        e[j0:j1] = e[j0 - 1] + np.cumsum(incr)
    return (np.arange(n) * h), e[N:]


def fit_decay(t, e, e0=E0, t0=FIT_START, t1=FIT_END, floor=FLOOR):
    """
    Decay rate of ``e(t)``: least-squares slope of ``log|e|`` over ``[t0, t1]``.

    ``e`` oscillating (at least four sign changes among the samples above
    ``floor`` in the window): the slope through the interior local maxima of
    ``|e|`` (one per half-cycle), which for ``e^{sigma t} cos(omega t)`` is
    ``sigma`` exactly.  Otherwise: through every sample with
    ``|e| > floor``.  Samples below ``floor`` (rounding noise) are never
    fitted; fewer than two points give ``nan`` (method ``'none'``).  A
    diverging ``e`` (``|e| >= 1e100`` or not finite) is fitted up to there
    and its amplitude is ``inf``.

    Returns
    -------
    Fit
        ``settles`` is true when the rate is negative and the amplitude (max
        ``|e|`` over the last ``TAIL`` s of the window) is below
        ``SETTLED * |e0|``.

    """
    t, e = np.asarray(t, float), np.asarray(e, float)
    win = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    tw, ew = t[win], e[win]
    bad = np.nonzero(~(np.abs(ew) < 1e100))[0]                   # diverged (inf, nan, huge)
    if len(bad):
        tw, ew = tw[:bad[0]], ew[:bad[0]]
        if len(tw) < 2:
            return Fit(math.inf, 'none', 0, math.inf, False)
    if not len(tw):
        return Fit(math.nan, 'none', 0, math.nan, False)
    tail = tw >= tw[-1] - TAIL
    amplitude = float(np.max(np.abs(ew[tail]))) if not len(bad) else math.inf
    above = np.abs(ew) > floor
    sgn = np.sign(ew[above])
    changes = int(np.count_nonzero(sgn[1:] != sgn[:-1]))
    if changes >= 4:
        a = np.abs(ew)
        peak = np.zeros(len(a), bool)
        peak[1:-1] = (a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:]) & above[1:-1]
        px, py = tw[peak], np.log(a[peak])
        method = 'peaks'
    else:
        px, py = tw[above], np.log(np.abs(ew[above]))
        method = 'samples'
    if len(px) < 2:
        rate, method = math.nan, 'none'
    else:
        rate = float(np.polyfit(px, py, 1)[0])                   # [1/s]
    settles = bool(rate < 0.0 and amplitude < SETTLED * abs(e0))
    return Fit(rate, method, len(px), amplitude, settles)


def linear_decay(k, d, T):
    """Rightmost root of (3.21) for ``(k, d, T)`` [1/s] (complex)."""
    if T == 0.0:
        return complex(-k / (1.0 - d), 0.0)                          # Eq. (3.20), T = 0
    return rightmost_root(k, d, T)


def measure(link, k, d, T, model='nonlinear', delay=None, e0=E0, t0=FIT_START, t1=FIT_END,
            mode=None, twist=True):
    """
    Measured decay of ``(k, d)`` beside the linear prediction (3.21).

    Parameters
    ----------
    link : Link
        Used for ``model='nonlinear'`` only.
    k, d, T : float
        Gains [1/s], [-] and the delay bound [s] (the follower's ``delay_max``
        and, unless ``delay`` is given, the constant delay of the link).
    model : {'nonlinear', 'linear'}
        The formation (:func:`simulate_link`) or (3.20) itself
        (:func:`integrate_linear`).
    delay : DelayConfig, optional
        The delay profile (default: the constant ``T``).
    e0 : float
        Initial error in ``rho`` [m].
    t0, t1 : float
        Fit window [s]; ``t1`` is also the run length.
    mode : str, optional
        Follower mode (default ``'pd'``, or ``'p'`` for ``d = 0``); for
        ``'predictor'`` the linear prediction is the undelayed (3.3), ``-k``.
    twist : bool
        ``False``: the leader's odometry carries no twist (see
        :func:`simulate_link`).

    Returns
    -------
    dict
        ``decay_linear`` (real part of the rightmost root) and
        ``decay_closed_loop`` (``None`` when the loop does not settle) in
        1/s, their ``ratio``, ``settles``, ``oscillation_amplitude`` [m],
        ``saturated_steps``, the fit details.

    """
    root = complex(-k, 0.0) if mode == 'predictor' else linear_decay(k, d, T)  # (3.3) / (3.21)
    if model == 'linear':
        t, e = integrate_linear(k, d, T, e0, t1)
        sat, stopped = 0, 0
    else:
        cfg = follower_config(link, k, d, T, mode)
        dly = constant_delay(T, link.ts) if delay is None else delay
        run = simulate_link(link, cfg, dly if T > 0.0 or delay is not None else None, t1, e0,
                            twist=twist)
        t, e = run.t, run.e_rho
        sat, stopped = run.saturated_steps, run.counts['stopped_steps']
    fit = fit_decay(t, e, e0, t0, t1)
    settles = fit.settles and stopped == 0
    measured = fit.rate if settles else None
    return {'model': model, 'k': k, 'd': d, 'delay': T,
            'decay_linear': root.real, 'rightmost_root': root,
            'decay_closed_loop': measured,
            'ratio': measured / root.real if measured is not None and root.real != 0 else None,
            'settles': settles, 'oscillation_amplitude': fit.amplitude,
            'saturated_steps': int(sat), 'stopped_steps': int(stopped),
            'fit': {'method': fit.method, 'points': fit.points, 'window': [t0, t1],
                    'rate': fit.rate, 'floor': FLOOR}}


def in_region(k, d, T, margin=0.0):
    """
    ``(k, d)`` inside (3.15)/(3.23) for every delay up to ``T``, with a relative margin.

    The region ``0 < k tau < r sin r`` (``r = arccos d``) shrinks with
    ``tau``, so ``tau = T`` is the binding case.
    """
    return -1.0 < d < 1.0 and k > 0.0 and k * T < (1.0 - margin) * G.kt_bound(d)


def optimize(link, T, grid=9, rounds=2, margin=0.05, delay=None, e0=E0, t0=FIT_START,
             t1=FIT_END):
    """
    Gains maximising the measured decay rate, inside (3.23) for every delay up to ``T``.

    A ``grid x grid`` search over ``d`` in ``[-0.9, 0.9]`` and ``kT`` in
    ``[0.05, 1 - margin]`` times the bound ``r sin r`` (3.23) of that ``d``,
    plus the Thm 3.4 and 3.5 gains as candidates, then ``rounds`` local
    3 x 3 refinements around the best point with the spacing halved each
    time.  A candidate that does not settle counts as not decaying.

    Returns
    -------
    dict
        ``optimum`` and ``thm_3_5``/``thm_3_4`` (each a :func:`measure`
        report plus ``kT``, ``kT_bound``, ``margin``), ``evaluations``.

    """
    cache = {}

    def score(k, d):
        key = (round(k, 12), round(d, 12))
        if key not in cache:
            rep = measure(link, k, d, T, delay=delay, e0=e0, t0=t0, t1=t1, mode='pd')
            cache[key] = rep
        rep = cache[key]
        return rep['decay_closed_loop'] if rep['decay_closed_loop'] is not None else math.inf

    def k_of(frac, d):
        return frac * G.kt_bound(d) / T

    fr_hi = 1.0 - margin
    fracs = np.linspace(0.05, fr_hi, grid)
    ds = np.linspace(-0.9, 0.9, grid)
    cands = [(k_of(f, d), d, f) for d in ds for f in fracs]
    k35, d35, _ = G.optimal_pd(T)
    k34, _ = G.optimal_p(T)
    for k_, d_ in ((k35, d35), (k34, 0.0)):
        cands.append((k_, d_, k_ * T / G.kt_bound(d_)))
    best = min(cands, key=lambda c: score(c[0], c[1]))
    df, dd = (fracs[1] - fracs[0]) if grid > 1 else 0.1, (ds[1] - ds[0]) if grid > 1 else 0.2
    for _ in range(rounds):
        df, dd = 0.5 * df, 0.5 * dd
        _, d_b, f_b = best
        local = []
        for dd_i in (-dd, 0.0, dd):
            for df_i in (-df, 0.0, df):
                d_n = min(max(d_b + dd_i, -0.95), 0.95)
                f_n = min(max(f_b + df_i, 0.01), fr_hi)
                local.append((k_of(f_n, d_n), d_n, f_n))
        best = min(local + [best], key=lambda c: score(c[0], c[1]))

    def report(k, d):
        score(k, d)
        rep = dict(cache[(round(k, 12), round(d, 12))])
        bound = G.kt_bound(d)
        rep.update(kT=k * T, kT_bound=bound, margin=1.0 - k * T / bound,
                   in_region=in_region(k, d, T))
        return rep

    opt = report(best[0], best[1])
    return {'optimum': opt, 'thm_3_5': report(k35, d35), 'thm_3_4': report(k34, 0.0),
            'evaluations': len(cache), 'grid': grid, 'rounds': rounds, 'margin': margin}


# --------------------------------------------------------------------------
# the links the CLI names
# --------------------------------------------------------------------------

def scenario_link(name_or_path, follower=None, ts=None):
    """Return the :class:`Link` of a scenario file's first link (or of ``follower``)."""
    from merlin_formation import scenario as SC       # lazy: yaml
    scn = SC.load(name_or_path)
    lk = scn.link_of(follower) if follower else scn.links[0]
    cfg = scn.followers[lk.follower]
    return Link(path=scn.leader_path, rho_d=cfg.rho_d, alpha_d=cfg.alpha_d, limits=scn.limits,
                ts=scn.ts if ts is None else ts, leader0=tuple(scn.initial[lk.leader]),
                name=f'{scn.name}:{lk.leader}>{lk.follower}')


def named_link(path='circle', ts=None):
    """
    Return the :class:`Link` named ``name``.

    ``'circle'``: v_formation's first link (leader circle, ``alpha_d = pi/4``);
    ``'straight'``: the same leader speed on a straight line with ``alpha_d = 0``;
    anything else: a scenario name or file (:func:`scenario_link`).
    """
    if path in ('circle', 'straight'):
        base = scenario_link('v_formation', ts=ts)
        if path == 'circle':
            return replace(base, name='circle (v_formation merlin1>merlin2)')
        p = base.path
        return replace(base, path=LeaderPath('straight', p.v, 0.0, p.t_start, p.t_straight,
                                             p.turn_angle, p.wheelbase),
                       alpha_d=0.0, name='straight (alpha_d = 0)')
    return scenario_link(path, ts=ts)


def with_overrides(link, rho_d=None, alpha_d=None) -> Link:
    """``link`` with ``rho_d`` [m] / ``alpha_d`` [rad] replaced when given."""
    out = link
    if rho_d is not None:
        out = replace(out, rho_d=rho_d)
    if alpha_d is not None:
        out = replace(out, alpha_d=alpha_d)
    return out


def delay_profile(T, ts, delay_min=None, hold_time=2.0, loss=0.0, seed=0) -> Optional[DelayConfig]:
    """
    Return the delay profile: constant ``T`` or uniform ``[delay_min, T]``.

    Constant when ``delay_min`` is None or equal to ``T``; a uniform draw is held
    ``hold_time``.
    """
    if (delay_min is None or delay_min == T) and loss == 0.0:
        return constant_delay(T, ts)
    lo = T if delay_min is None else delay_min
    return DelayConfig(delay_min=lo, delay_max=T, hold_time=hold_time, ts=ts, loss=loss, seed=seed)
