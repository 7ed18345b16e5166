"""
Offline convoy simulator (no ROS, deterministic) and its command line.

:func:`simulate` runs N cars around a target that follows a
:class:`~merlin_convoy.model.Schedule`, with either

* the decentralized PMPC (Alg. 3): every step ``k`` each agent calls
  :func:`merlin_convoy.decentralized.agent_step` with its own pose at ``k``,
  its two ring neighbours' last messages and the target measurement at
  ``k``.  The message an agent sends at step ``k`` holds its pose at ``t_k``
  and its new ``gamma_i``; its neighbours use it from step ``k + 1`` on with
  ``age = t - t_k`` (``dt`` when messages go out every step, up to
  ``comm_every dt`` otherwise), so step ``k`` only uses data of step
  ``k - 1`` or older (issue 5's rule).  At step 0 the neighbours' initial
  poses and ``gamma0`` are known.  The agents are batched in one numpy
  call, which gives the same numbers bit for bit as one call per agent
  (``simulate(config, batch=False)``, the calls one node per robot makes); or
* the centralized law (5.16)-(5.18) with a fixed ``gamma`` (Alg. 2's output),

and integrates every car exactly over the step with its inputs held (the
arcs of (5.19)).  The per-step arrays of :class:`Result` feed
:func:`summarize`, which gives the metrics of ``docs/convoy.md``.

Command line (prints one JSON object with ``--json``)::

    python -m merlin_convoy.offline CASE [--json] [--agents N] [--seed S] ...

with ``CASE`` one of ``deploy``, ``join``, ``centralized_static``,
``centralized_shrink``, ``centralized_moving``, ``static``, ``decentralized``,
``experiment`` (see :data:`CASES` and docs/convoy.md), and
``--headings tangential|readiness|uniform`` for the initial headings
(:data:`HEADINGS`, docs/readiness.md).
"""
import argparse
from dataclasses import dataclass, field
import json
import math
import sys
import time
from typing import Optional, Tuple

from merlin_convoy import centralized as cen
from merlin_convoy import kuramoto as kur
from merlin_convoy import readiness as rd
from merlin_convoy.decentralized import agent_step, AgentParams, Neighbour, Pose, Target
from merlin_convoy.model import arc, on_circle, Phase, Schedule
import numpy as np

TWO_PI = 2.0 * math.pi
STRATEGIES = ('decentralized', 'centralized')
#: Initial headings: tangential (CCW, the default), Ch. 4's readiness optimum, all 0.
HEADINGS = ('tangential', 'readiness', 'uniform')


@dataclass(frozen=True)
class ConvoyConfig:
    """
    One offline convoy run.

    Parameters
    ----------
    N : int
        Number of cars, ``>= 3``.
    duration : float
        Sim time [s], ``> 0``.
    dt : float
        Sim and control step [s], ``> 0`` (the decentralized agents use
        ``params.dt`` for their horizon grid; 5.5.2 uses 0.01 for both).
    strategy : str
        ``'decentralized'`` (Alg. 3) or ``'centralized'`` ((5.16)-(5.18) with ``gamma``).
    schedule : Schedule
        Target motion and radius.
    angles : tuple or None
        Initial polar angles [rad] about ``c0``, CCW ordered and distinct;
        ``None`` draws them at random (``seed``, see ``jitter``).
    min_gap : float or None
        Smallest initial gap [rad] of the uniform draw, in ``(0, 2 pi / N)``;
        ``None`` is ``min(0.2, pi / N)``.
    jitter : float or None
        ``None``: uniform ordered draw at least ``min_gap`` apart; a value in
        ``[0, 1)``: balanced angles each moved by up to ``jitter * pi / N``.
    radius0 : float or None
        Initial distance to the target [m]; ``None`` is ``schedule.r0``.
    gamma0 : (float, float)
        Initial decentralized set-points ``[v, beta]`` (5.5.2: [0.4, 0]).
    params : AgentParams
        Decentralized PMPC parameters and variants.
    gamma : tuple
        Centralized ``[k_d, k_p, K, u0]``.
    central_wheelbase : float
        ``l`` [m] of the centralized law.
    comm_every : int
        Steps between two neighbour messages, ``>= 1`` (5 Hz at 0.01 s is 20).
    stale_after : float
        Age [s] beyond which a neighbour's message is dropped (the agent
        holds its circle), ``> 0``.
    silent : tuple of (int, float)
        ``(agent, t)`` pairs: from ``t`` [s] the agent stops sending (its
        neighbours see its data age).
    headings : str
        Initial headings, one of :data:`HEADINGS`: ``'tangential'`` (CCW,
        ``theta_i = phi_i + pi/2``), ``'readiness'`` (tangential plus the
        deviations ``heading_deviation``), ``'uniform'`` (``theta_i = 0``,
        the comparison of Fig. 4.4).
    heading_deviation : float, tuple of N floats or None
        With ``headings = 'readiness'`` only: deviation of each heading from
        tangential [rad], **positive inward** (as ``merlin readiness``
        prints it, in degrees there); one value applies to every car.
        ``None`` computes the readiness optimum with
        :func:`readiness_deviation` for this ``N``, the initial radius and
        the wheelbase (docs/readiness.md).

    """

    N: int = 4
    duration: float = 20.0
    dt: float = 0.01
    strategy: str = 'decentralized'
    schedule: Schedule = field(default_factory=Schedule)
    angles: Optional[Tuple[float, ...]] = None
    seed: int = 0
    min_gap: Optional[float] = None
    jitter: Optional[float] = None
    radius0: Optional[float] = None
    gamma0: Tuple[float, float] = (0.4, 0.0)
    params: AgentParams = field(default_factory=AgentParams)
    gamma: Tuple[float, ...] = cen.GAMMA0_STATIC
    central_wheelbase: float = 0.25
    comm_every: int = 1
    stale_after: float = 0.5
    silent: Tuple[Tuple[int, float], ...] = ()
    headings: str = 'tangential'
    heading_deviation: Optional[Tuple[float, ...]] = None

    def __post_init__(self):
        if isinstance(self.N, bool) or not isinstance(self.N, int) or self.N < 3:
            raise ValueError(f'N must be an integer >= 3, got {self.N!r}')
        for name in ('duration', 'dt', 'stale_after', 'central_wheelbase'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be > 0, got {value!r}')
        if self.strategy not in STRATEGIES:
            raise ValueError(f'strategy must be one of {"|".join(STRATEGIES)}, '
                             f'got {self.strategy!r}')
        if not isinstance(self.comm_every, int) or self.comm_every < 1:
            raise ValueError(f'comm_every must be an integer >= 1 step, got {self.comm_every!r}')
        if self.angles is not None and len(self.angles) != self.N:
            raise ValueError(f'angles must hold N = {self.N} values, got {len(self.angles)}')
        if self.jitter is not None and not 0 <= self.jitter < 1:
            raise ValueError(f'jitter must be in [0, 1), got {self.jitter}')
        if self.min_gap is None:
            object.__setattr__(self, 'min_gap', min(0.2, math.pi / self.N))
        if not 0 < self.min_gap < TWO_PI / self.N:
            raise ValueError(f'min_gap must be in (0, 2 pi / N = {TWO_PI / self.N:.4f}) rad, '
                             f'got {self.min_gap}')
        if not isinstance(self.headings, str) or self.headings not in HEADINGS:
            raise ValueError(f'headings must be one of {"|".join(HEADINGS)}, '
                             f'got {self.headings!r}')
        if self.heading_deviation is not None:
            object.__setattr__(self, 'heading_deviation',
                               _check_deviation(self.heading_deviation, self.N, self.headings))


def _check_deviation(dev, N, headings):
    """``heading_deviation`` as a tuple of N finite floats in ``(-pi/2, pi/2)`` [rad], or raise."""
    if headings != 'readiness':
        raise ValueError(f'heading_deviation is only used with headings = readiness, '
                         f'got headings = {headings!r}')
    vals = [dev] * N if isinstance(dev, (int, float, np.integer, np.floating)) else dev
    try:
        vals = tuple(float(v) for v in vals)
    except (TypeError, ValueError):
        raise ValueError(f'heading_deviation must be a number or N = {N} numbers [rad], '
                         f'got {dev!r}') from None
    if len(vals) != N:
        raise ValueError(f'heading_deviation must hold N = {N} values [rad], got {len(vals)}')
    for i, v in enumerate(vals):
        if not (math.isfinite(v) and abs(v) < math.pi / 2):
            raise ValueError(f'heading_deviation[{i}] must be finite with |dev| < pi/2 rad, '
                             f'got {v}')
    return vals


#: Parameters of the readiness problem behind ``headings = 'readiness'`` besides N, R and l:
#: the defaults of ``merlin readiness`` (eps = 0.1 m, phi = 0, jump 0.1 m, T = 12 s,
#: 16 directions, RK4 step 0.1 s).
READINESS_FIXED = {k: rd.DEFAULTS[k]
                   for k in ('eps', 'phi', 'perturbation', 'horizon', 'n_directions', 'dt')}
_READINESS_CACHE = {}


def readiness_deviation(N, radius, wheelbase):
    """
    Readiness-optimal deviations from tangential [rad], positive inward, for N cars on a ring.

    The problem of Ch. 4 (4.27) with ``N_f = N`` followers at radius
    ``radius`` [m] around the leader (the target), car wheelbase
    ``wheelbase`` [m] and the rest of :data:`READINESS_FIXED`; the Armijo
    descent (4.33) from tangential, as ``merlin readiness`` runs it.  The
    optimum is for the gradient controller (4.19)-(4.20), not for the
    convoy's PMPC.  Cached per ``(N, radius, wheelbase)``.
    """
    key = (int(N), float(radius), float(wheelbase))
    if key not in _READINESS_CACHE:
        prob = rd.Readiness(n_followers=key[0], radius=key[1], wheelbase=key[2],
                            **READINESS_FIXED)
        res = rd.armijo_descent(prob, rd.tangential_headings(prob))
        _READINESS_CACHE[key] = tuple(float(d) for d in
                                      rd.deviation_from_tangential(prob, res.theta))
    return _READINESS_CACHE[key]


def start_headings(config, angles, r0):
    """Return the initial headings [rad] of ``config.headings`` at the polar ``angles`` [rad]."""
    angles = np.asarray(angles, dtype=float)
    if config.headings == 'uniform':
        return np.zeros_like(angles)                                  # Fig. 4.4: theta0 = 0
    tangential = angles + 0.5 * math.pi
    if config.headings == 'tangential':
        return tangential
    dev = config.heading_deviation
    if dev is None:
        ell = (config.params.wheelbase if config.strategy == 'decentralized'
               else config.central_wheelbase)
        dev = readiness_deviation(config.N, r0, ell)
    return tangential + np.asarray(dev)                               # positive inward (CCW)


def initial_angles(N, seed, min_gap, jitter=None):
    """
    Random CCW-ordered polar angles [rad] (seeded, repeatable).

    ``jitter = None``: uniform, at least ``min_gap`` apart; else balanced
    angles ``2 pi i / N`` moved by uniform offsets in ``+-jitter pi / N``.
    """
    rng = np.random.default_rng(seed)
    if jitter is not None:
        return TWO_PI / N * np.arange(N) + rng.uniform(-1.0, 1.0, N) * jitter * math.pi / N
    for _ in range(10000):
        a = np.sort(rng.uniform(0.0, TWO_PI, N))
        if kur.gaps(a).min() >= min_gap:
            return a
    raise ValueError(f'no {N} angles at least min_gap = {min_gap} rad apart after 10000 draws')


@dataclass
class Result:
    """Per-step arrays of one run (row ``k`` is time ``t[k]``; inputs are those applied after)."""

    t: np.ndarray              # (T,) [s]
    x: np.ndarray              # (T, N) [m]
    y: np.ndarray              # (T, N) [m]
    theta: np.ndarray          # (T, N) [rad]
    v: np.ndarray              # (T, N) applied speed [m/s]
    beta: np.ndarray           # (T, N) applied steering [rad]
    omega: np.ndarray          # (T, N) yaw rate v tan(beta) / l [rad/s]
    c: np.ndarray              # (T, 2) target [m]
    r: np.ndarray              # (T,) desired radius [m]
    radial_error: np.ndarray   # (T, N) d_i - r [m]
    gaps: np.ndarray           # (T, N) polar gap to the agent ahead [rad]
    spacing_error: np.ndarray  # (T,) max_i |gap_i - 2 pi / N| [rad]
    min_distance: np.ndarray   # (T,) smallest inter-vehicle distance [m]
    effort: np.ndarray         # (T,) sum_i (v_i^2 + omega_i^2) [m^2/s^2 + rad^2/s^2]
    J: np.ndarray              # (T, N) decentralized J_i (nan for centralized)
    dt: float = 0.01
    phases: tuple = ()

    @property
    def positions(self):
        """``(T, N, 2)`` positions [m]."""
        return np.stack([self.x, self.y], axis=-1)


def min_distances(x, y, chunk=256):
    """Smallest inter-vehicle distance [m] per row of ``(T, N)`` position arrays (all pairs)."""
    out = np.empty(x.shape[0])
    i, j = np.triu_indices(x.shape[1], 1)
    for a in range(0, x.shape[0], chunk):
        dx = x[a:a + chunk, i] - x[a:a + chunk, j]
        dy = y[a:a + chunk, i] - y[a:a + chunk, j]
        dx *= dx
        dy *= dy
        dx += dy
        out[a:a + chunk] = dx.min(axis=1)
    return np.sqrt(out, out=out)


def keep_heap(limit=64 << 20):
    """
    Ask glibc's ``malloc`` not to return freed heap memory below ``limit`` bytes to the system.

    The batched step allocates a few MB of ``(N, K)`` temporaries per call
    and frees them again; by default glibc trims the heap top beyond
    128 kB on every free, so each step page-faults them back in (about
    1000 faults and a quarter of the CPU time per step at N = 64,
    ``bench/bench_convoy.py --no-keep-heap``).  Process-wide: the
    benchmark and the command line call it, :func:`simulate` does not.
    Returns ``True`` if it was applied (glibc only).
    """
    try:
        import ctypes
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD = -1                                            # glibc <malloc.h>
    return bool(mallopt(M_TRIM_THRESHOLD, int(limit)))


def _step_one_by_one(x, y, th, v, b, msg, age, valid, ahead, behind, target, params):
    """Alg. 3 step as N separate :func:`agent_step` calls on Python floats (one per node)."""
    N = x.size
    out = np.empty((3, N))
    for i in range(N):
        a, h = int(ahead[i]), int(behind[i])
        res = agent_step(Pose(float(x[i]), float(y[i]), float(th[i])), (float(v[i]), float(b[i])),
                         Neighbour(*(float(m[a]) for m in msg[:5]), float(age[a]), bool(valid[a])),
                         Neighbour(*(float(m[h]) for m in msg[:5]), float(age[h]), bool(valid[h])),
                         target, params)
        out[:, i] = res.v, res.beta, res.J
    return out[0], out[1], out[2]


def simulate(config, batch=True):
    """
    Run one offline convoy; returns a :class:`Result`.

    ``batch=True`` makes one :func:`agent_step` call per step for all agents
    (numpy over the agent axis); ``batch=False`` makes one call per agent
    with scalar inputs, as one node per robot does.  Both give bit-identical
    results (``test/test_convoy_offline.py``).
    """
    cfg = config
    N, dt, sch = cfg.N, cfg.dt, cfg.schedule
    steps = int(round(cfg.duration / dt))
    angles = (kur.check_ordered(cfg.angles, 'angles') if cfg.angles is not None
              else initial_angles(N, cfg.seed, cfg.min_gap, cfg.jitter))
    r0 = sch.r0 if cfg.radius0 is None else cfg.radius0
    c0 = sch.c(0.0)
    x, y, th = on_circle(angles, r0, c0)
    if cfg.headings != 'tangential':
        th = start_headings(cfg, angles, r0)
    T = steps + 1
    X, Y, TH, V, B, JJ = (np.empty((T, N)) for _ in range(6))
    C = np.empty((T, 2))
    R = np.empty(T)
    P = cfg.params
    ell = P.wheelbase if cfg.strategy == 'decentralized' else cfg.central_wheelbase
    v = np.full(N, float(cfg.gamma0[0]))
    b = np.full(N, float(cfg.gamma0[1]))
    # last message of every agent: pose, gamma, time stamp [s]
    msg = [x.copy(), y.copy(), th.copy(), v.copy(), b.copy(), np.zeros(N)]
    silent_from = np.full(N, np.inf)
    for agent, t_s in cfg.silent:
        if not 0 <= int(agent) < N:
            raise ValueError(f'silent agent must be in [0, N - 1 = {N - 1}], got {agent}')
        silent_from[int(agent)] = float(t_s)
    gam = cen.check_gamma(cfg.gamma)
    ahead = (np.arange(N) + 1) % N
    behind = (np.arange(N) - 1) % N
    for k in range(T):
        t = k * dt
        c, r = sch.c(t), sch.r(t)
        fc, fr = sch.f_c(t), sch.f_r(t)
        if cfg.strategy == 'decentralized':
            age = t - msg[5]
            valid = age <= cfg.stale_after + 1e-9
            tg = Target(c[0], c[1], fc[0], fc[1], r, fr)
            if batch:
                res = agent_step(Pose(x, y, th), (v, b),
                                 Neighbour(*(m[ahead] for m in msg[:5]), age[ahead], valid[ahead]),
                                 Neighbour(*(m[behind] for m in msg[:5]), age[behind],
                                           valid[behind]), tg, P)
                v, b, J = res.v, res.beta, res.J
            else:
                # one call per agent, as the nodes make them (agent 0 first; each call uses
                # only step k - 1 messages, so the order does not change the numbers)
                v, b, J = _step_one_by_one(x, y, th, v, b, msg, age, valid, ahead, behind, tg, P)
            if cfg.silent:
                v = np.where(t < silent_from, v, 0.0)         # a silent agent has stopped
        else:
            lp = cen.law(x, y, th, gam, c, r, fc, fr, ell)
            v, b, J = lp.v, lp.beta, np.nan
        X[k], Y[k], TH[k], V[k], B[k], JJ[k] = x, y, th, v, b, J
        C[k], R[k] = c, r
        if cfg.strategy == 'decentralized' and k % cfg.comm_every == 0:
            # message of step k (used from step k + 1 on): pose at t_k and the new gamma_i
            send = t < silent_from
            for m, val in zip(msg, (x, y, th, v, b, np.full(N, t))):
                m[send] = val[send]
        if k == T - 1:
            break
        x, y, th = arc(x, y, th, v, b, dt, ell)               # exact (2.20) over the step
    dx, dy = X - C[:, :1], Y - C[:, 1:]
    err = np.hypot(dx, dy) - R[:, None]
    ang = np.arctan2(dy, dx)
    gp = (np.roll(ang, -1, axis=1) - ang) % TWO_PI
    spacing = np.abs(gp - TWO_PI / N).max(axis=1)
    mind = min_distances(X, Y)
    omega = V * np.tan(B) / ell
    out = {'x': X, 'y': Y, 'theta': TH, 'v': V, 'beta': B, 'omega': omega, 'radial_error': err,
           'gaps': gp, 'J': JJ}
    effort = (out['v'] ** 2 + out['omega'] ** 2).sum(axis=1)
    return Result(np.arange(T) * dt, out['x'], out['y'], out['theta'], out['v'], out['beta'],
                  out['omega'], C, R, out['radial_error'], out['gaps'], spacing, mind, effort,
                  out['J'], dt, tuple(sch.phase_starts()))


def default_windows(phase_starts, duration, settle=5.0):
    """Settled windows: from ``settle`` s after each phase start to the next start (or the end)."""
    ends = [min(e, duration) for e in list(phase_starts[1:]) + [duration]]
    return [[float(s + settle), float(e)] for s, e in zip(phase_starts, ends) if s + settle < e]


def summarize(result, windows=None, settle=5.0):
    """
    Compute the convoy metrics of docs/convoy.md as a JSON-ready dict.

    ``radial_rms``/``radial_max`` [m] pool all agents against ``r(t)`` and,
    with ``spacing_max`` [rad] (max ``|gap - 2 pi / N|``), are taken over the
    settled ``windows``; ``min_distance`` [m] over the whole run; ``effort``
    is ``sum_i int (v_i^2 + omega_i^2) dt``.
    """
    t = result.t
    if windows is None:
        windows = default_windows(result.phases or (0.0,), float(t[-1]), settle)
    mask = np.zeros(t.size, bool)
    for t0, t1 in windows:
        mask |= (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    err = result.radial_error[mask]
    nan = float('nan')
    dt = result.dt
    agents = {}
    for i in range(result.x.shape[1]):
        e = result.radial_error[mask, i]
        agents[str(i)] = {
            'radial_rms': float(np.sqrt(np.mean(e * e))) if e.size else nan,
            'effort': float(dt * (result.v[:-1, i] ** 2 + result.omega[:-1, i] ** 2).sum()),
            'beta_max_abs': float(np.abs(result.beta[:, i]).max())}
    return {'radial_rms': float(np.sqrt(np.mean(err * err))) if err.size else nan,
            'radial_max': float(np.abs(err).max()) if err.size else nan,
            'spacing_max': float(result.spacing_error[mask].max()) if mask.any() else nan,
            'min_distance': float(result.min_distance.min()),
            'effort': float(dt * result.effort[:-1].sum()),
            'agents': agents, 'windows': [list(w) for w in windows]}


# ---------------------------------------------------------------- cases

#: 5.5.2's four phases with the choices the text leaves open (docs/convoy.md):
#: target speed 0.05 m/s, headings 0, 90, 180, 270 deg, linear radius ramps of 0.1 m/s.
def phases_552(speed=0.05):
    """Return the four phases of 5.5.2 as a :class:`Schedule` (r0 = 2.5 m)."""
    def vel(deg):
        a = math.radians(deg)
        return (speed * math.cos(a), speed * math.sin(a))
    return Schedule(r0=2.5, phases=(
        Phase(0.0, name='1 deploy (static target)'),
        Phase(10.0, vel(0.0), 0.1, '2 target moves, radius 2.5 -> 3.5'),
        Phase(20.0, vel(90.0), 0.0, '3a heading 90 deg'),
        Phase(30.0, vel(180.0), 0.0, '3b heading 180 deg'),
        Phase(40.0, vel(270.0), 0.0, '3c heading 270 deg'),
        Phase(50.0, (0.0, 0.0), -0.1, '4 pause, radius 3.5 -> 2.5'),
        Phase(60.0, name='4 still')))


def phases_experiment():
    """Return the three steps of 5.6 on a 6 m x 6 m field, 3 robots (choices in docs/convoy.md)."""
    return Schedule(c0=(0.0, 0.0), r0=2.0, phases=(
        Phase(0.0, name='1 balanced deployment'),
        Phase(10.0, (0.0, 0.0), -0.05, '2 shrink 2.0 -> 1.5 while static'),
        Phase(20.0, (0.05, 0.0), 0.05, '3 target moves, radius 1.5 -> 2.0'),
        Phase(30.0, name='3 target stops, convoy settles')))


def _variant_params(args):
    kw = {}
    for name in ('balance_cost', 'consensus', 'target_prediction', 'alpha'):
        value = getattr(args, name)
        if value is not None:
            kw[name] = value
    return kw


def run_case(name, agents=None, seed=0, duration=None, target_speed=0.05, headings='tangential',
             **variants):
    """Run one named case; returns a JSON-ready dict (and the Result when there is one)."""
    if name in ('deploy', 'join') and headings != 'tangential':
        raise ValueError(f'headings apply to the car cases, not to {name!r} (phases only), '
                         f'got headings = {headings!r}')
    if name == 'deploy':
        N = agents or 10
        phi0 = initial_angles(N, seed, 0.05)
        phi, V = kur.deploy(phi0, K=10.0, dt=0.01, steps=200)
        x = kur.gaps(phi[-1])
        return {'case': name, 'N': N, 'K': 10.0, 'dt': 0.01, 'steps': 200,
                'spacing_max_initial': float(np.abs(kur.gaps(phi0) - TWO_PI / N).max()),
                'spacing_max': float(np.abs(x - TWO_PI / N).max()),
                'V_initial': float(V[0]), 'V_final': float(V[-1]), 'V_min': 2 * math.pi ** 2 / N,
                'V_nonincreasing': bool(np.all(np.diff(V) <= 1e-12))}, None
    if name == 'join':
        n_old, n_new = 4, agents - 4 if agents else 4
        old = np.arange(n_old) * TWO_PI / n_old
        rng = np.random.default_rng(seed)
        while True:
            new = rng.uniform(0, TWO_PI, n_new)
            phi, is_new = kur.join(old, new)
            if kur.gaps(phi).min() > 0.05:
                break
        traj, V = kur.deploy(phi, K=10.0, dt=0.01, steps=300)
        N = phi.size
        return {'case': name, 'settled': n_old, 'newcomers': n_new,
                'spacing_max_initial': float(np.abs(kur.gaps(phi) - TWO_PI / N).max()),
                'spacing_max': float(np.abs(kur.gaps(traj[-1]) - TWO_PI / N).max()),
                'V_initial': float(V[0]), 'V_final': float(V[-1]),
                'V_nonincreasing': bool(np.all(np.diff(V) <= 1e-12))}, None
    if name.startswith('centralized_'):
        N = agents or 5
        which = name[len('centralized_'):]
        angles = np.arange(N) * TWO_PI / N
        if which == 'static':
            sch, g0, r0 = Schedule(r0=2.5), cen.GAMMA0_STATIC, 2.5
        elif which == 'shrink':
            sch, g0, r0 = Schedule(r0=4.5, phases=(Phase(0.0, (0.0, 0.0), -0.5),), r_min=2.0), \
                cen.GAMMA0_SHRINK, 4.5
        elif which == 'moving':
            sch, g0, r0 = Schedule(r0=3.0, phases=(Phase(0.0, (2.0, 2.0), 0.0),)), \
                cen.GAMMA0_MOVING, 3.0
        else:
            raise ValueError(f'unknown case {name!r}')
        # the text's gamma_0 of the moving case makes the Euler loop stiff (k_d v^2 / l
        # ~ 2000 1/s at v = 30 m/s): it needs dt = 2e-4 (docs/convoy.md)
        dt_plan, tf_plan = (2e-4, 1.0) if which == 'moving' else (1e-3, 2.0)
        P = cen.CentralParams(t_f=tf_plan, dt=dt_plan,
                              **{k: v for k, v in variants.items() if k == 'balance_cost' and v})
        x, y, th = on_circle(angles, r0, sch.c(0.0))
        t0 = time.perf_counter()
        res = cen.plan((x, y, th), g0, sch, P, max_iter=10 if which == 'moving' else 30)
        wall = time.perf_counter() - t0
        cfg = ConvoyConfig(N=N, duration=duration or tf_plan, dt=dt_plan, strategy='centralized',
                           schedule=sch, angles=tuple(angles), gamma=tuple(res.gamma),
                           headings=headings)
        sim = simulate(cfg)
        out = {'case': name, 'N': N, 'gamma0': list(g0), 'gamma': [float(g) for g in res.gamma],
               'iterations': len(res.J) - 1, 'J': [float(j) for j in res.J],
               'grad_norm': res.grad_norm, 'converged': res.converged, 'plan_wall_s': wall}
        if headings != 'tangential':
            out['headings'] = headings
        out.update(summarize(sim, [[0.0, float(sim.t[-1])]]))
        return out, sim
    if name == 'static':
        N = agents or 4
        cfg = ConvoyConfig(N=N, duration=duration or 20.0, seed=seed,
                           params=AgentParams(**variants), headings=headings)
    elif name == 'decentralized':
        cfg = ConvoyConfig(N=agents or 4, duration=duration or 75.0, seed=seed, jitter=0.5,
                           schedule=phases_552(target_speed), params=AgentParams(**variants),
                           headings=headings)
    elif name == 'experiment':
        cfg = ConvoyConfig(N=agents or 3, duration=duration or 40.0, seed=seed, comm_every=20,
                           jitter=0.5, headings=headings,
                           schedule=phases_experiment(), params=AgentParams(**variants))
    else:
        raise ValueError(f'unknown case {name!r}; one of {", ".join(CASES)}')
    sim = simulate(cfg)
    out = {'case': name, 'N': cfg.N, 'seed': seed,
           'variants': {k: getattr(cfg.params, k) for k in ('balance_cost', 'consensus',
                                                            'target_prediction', 'alpha')}}
    if headings != 'tangential':
        out['headings'] = headings
    out.update(summarize(sim))
    out['spacing_initial'] = float(sim.spacing_error[0])
    out['spacing_final'] = float(sim.spacing_error[-1])
    out['per_window'] = [dict(zip(('t0', 't1', 'radial_rms', 'spacing_max'), (w[0], w[1], *(
        summarize(sim, [w])[k] for k in ('radial_rms', 'spacing_max'))))) for w in out['windows']]
    out['beta_max_abs'] = float(np.abs(sim.beta).max())
    out['duration'] = float(sim.t[-1])
    return out, sim


CASES = ('deploy', 'join', 'centralized_static', 'centralized_shrink', 'centralized_moving',
         'static', 'decentralized', 'experiment')


def plot(sim, path, title=''):
    """Figs. 5.8-5.12 style: paths, radial error, spacing error, steering."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 2, figsize=(10, 8))
    ax[0, 0].plot(sim.x, sim.y, lw=0.8)
    ax[0, 0].plot(sim.c[:, 0], sim.c[:, 1], 'k--', lw=1.0, label='target')
    ax[0, 0].set_aspect('equal')
    ax[0, 0].set_title('paths [m]')
    ax[0, 1].plot(sim.t, sim.radial_error, lw=0.8)
    ax[0, 1].set_title('radial error d_i - r [m]')
    ax[1, 0].plot(sim.t, np.degrees(sim.spacing_error))
    ax[1, 0].set_title('spacing error max |gap - 2pi/N| [deg]')
    ax[1, 1].plot(sim.t, sim.beta, lw=0.8)
    ax[1, 1].set_title('steering beta [rad]')
    for a in ax.flat[1:]:
        a.set_xlabel('t [s]')
        a.grid(True)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _json_safe(obj):
    """NaN/inf (a statistic over an empty window) become ``null`` so the output is strict JSON."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def main(args=None):
    ap = argparse.ArgumentParser(prog='python -m merlin_convoy.offline',
                                 description='Offline convoy runs (Ch. 5): prints the metrics.')
    ap.add_argument('case', choices=CASES)
    ap.add_argument('--json', action='store_true', help='print one JSON object')
    ap.add_argument('--agents', type=int, default=None, help='number of agents N (>= 3)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the initial angles')
    ap.add_argument('--duration', type=float, default=None, help='sim time [s]')
    ap.add_argument('--balance-cost', dest='balance_cost', choices=('cos', 'gap'))
    ap.add_argument('--consensus', choices=('metropolis', 'scaled', 'none'))
    ap.add_argument('--alpha', type=float, default=None, help='consensus weight in [0, 0.5]')
    ap.add_argument('--target-prediction', dest='target_prediction',
                    choices=('hold', 'constant_velocity'))
    ap.add_argument('--target-speed', dest='target_speed', type=float, default=0.05,
                    help='target speed in the decentralized case [m/s] (default 0.05)')
    ap.add_argument('--headings', choices=HEADINGS, default='tangential',
                    help='initial headings: tangential (default), readiness (the Ch. 4 optimum '
                         'for this N, radius and wheelbase) or uniform (theta0 = 0)')
    ap.add_argument('--plot', metavar='PNG', help='write a Fig. 5.8-5.12 style plot')
    ns = ap.parse_args(args)
    keep_heap()
    try:
        if ns.agents is not None and ns.agents < 3:
            raise ValueError(f'--agents must be >= 3, got {ns.agents}')
        if ns.duration is not None and not ns.duration > 0:
            raise ValueError(f'--duration must be > 0 s, got {ns.duration}')
        if not 0 <= ns.target_speed <= 1.0:
            raise ValueError(f'--target-speed must be in [0, 1] m/s, got {ns.target_speed}')
        out, sim = run_case(ns.case, ns.agents, ns.seed, ns.duration, ns.target_speed,
                            ns.headings, **_variant_params(ns))
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if ns.plot and sim is not None:
        plot(sim, ns.plot, f'{ns.case} N={out.get("N")}')
    if ns.json:
        print(json.dumps(_json_safe(out), allow_nan=False))
    else:
        for k, val in out.items():
            if k != 'agents' or not isinstance(val, dict):
                print(f'{k}: {val}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
