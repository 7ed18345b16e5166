"""
Parameter tables and pure validators of the convoy nodes.

The nodes are ``convoy_agent``, ``target`` and ``convoy_monitor``.

As for the formation (:mod:`merlin_formation.params`): each node declares
exactly the parameters listed here, with description, unit and range, and
turns their values into a validated library object with the converters
below; ``merlin scenario`` runs the same converters on the YAML file, so a
bad value is refused with the same message before any process starts.
"""
from dataclasses import replace
import math

from merlin.sim.params import (  # noqa: F401 - re-exported for the convoy nodes
    build, check_ranges, defaults, LIMITS, limits_from, LOCKSTEP, merged, Param)
from merlin_convoy import centralized as cen
from merlin_convoy.agent import AgentConfig
from merlin_convoy.decentralized import (AgentParams, BALANCE_COSTS, CONSENSUS,
                                         TARGET_PREDICTION)
from merlin_convoy.model import Phase, Schedule

MODES = ('decentralized', 'centralized')
_A = AgentParams()
_C = AgentConfig()

#: The limits (3.5) with the convoy's defaults (5.5.2 / Fig. 5.12: steering within +-0.3 rad;
#: l = 0.25 m and v <= 2 m/s are the project's choices, the text gives neither).
CONVOY_LIMITS = tuple(replace(p, default={'wheelbase': _A.wheelbase, 'v_max': _A.v_max,
                                          'beta_max': _A.beta_max}[p.name]) for p in LIMITS)

#: ``convoy_agent`` (one per robot).
AGENT = CONVOY_LIMITS + (
    Param('ts', _C.ts, 'control step: the sim step, or the period of the own odometry', 's',
          0.0001, 10.0),
    Param('ahead', '', 'the ring neighbour ahead (counter-clockwise), a robot namespace'),
    Param('behind', '', 'the ring neighbour behind (clockwise), a robot namespace'),
    Param('agents', 4, 'number N of agents on the ring (the desired gap is 2 pi / N)', None,
          3, 10000),
    Param('mode', 'decentralized', 'decentralized PMPC (Alg. 3) or the centralized law '
          '(5.16)-(5.18) with gamma_star (Alg. 2, merlin convoy_plan)', choices=MODES),
    Param('t_f', _A.t_f, 'PMPC horizon', 's', 0.0001, 100.0),
    Param('mu', _A.mu, 'gradient step of (5.37)', None, 1e-12, 10.0),
    Param('weights', list(_A.weights), 'cost weights [rho1..rho5] of (5.29b)-(5.33b)'),
    Param('v_min', _A.v_min, 'smallest speed set-point', 'm/s', 0.0, 50.0),
    Param('balance_cost', _A.balance_cost, 'balancing term: cos = (5.33b) as written '
          '(balances N = 3 only), gap = the corrected one (docs/convoy.md)',
          choices=BALANCE_COSTS),
    Param('consensus', _A.consensus, 'consensus of (5.37): metropolis (1/3, freezes the '
          'spacing), scaled (alpha) or none', choices=CONSENSUS),
    Param('target_prediction', _A.target_prediction, 'target and radius over the horizon: '
          'hold or constant_velocity', choices=TARGET_PREDICTION),
    Param('alpha', -1.0, 'consensus weight in [0, 0.5]; -1 = the variant default', None,
          -1.0, 0.5),
    Param('radius_floor', _A.r_min, 'floor of the predicted radius', 'm', 1e-6, 1000.0),
    Param('gamma0', list(_C.gamma0), 'initial set-points [v, beta] [m/s, rad]'),
    Param('gamma_star', list(cen.GAMMA0_STATIC), 'centralized mode: [k_d, k_p, K, u0] of '
          '(5.16)-(5.18) (merlin convoy_plan writes it)'),
    Param('comm_every', _C.comm_every, 'sim steps between two messages on convoy/gamma '
          '(5 Hz at ts = 0.01 s: 20)', None, 1, 100000),
    Param('stale_after', _C.stale_after, "a neighbour's message older than this is dropped: "
          'the agent holds its circle and says so', 's', 1e-6, 3600.0),
    Param('own_timeout', 0.5, 'own odometry older than this (node clock) stops the robot', 's',
          0.0, 60.0),
    Param('target_timeout', 1.0, 'target data older than this stops the robot', 's',
          0.0, 3600.0),
    Param('future_tolerance', _C.future_tolerance, "a stamp later than the receiver's time "
          '(newest own odometry stamp or node clock) by more than this is rejected and counted',
          's', 0.0, 10.0),
    Param('stamp_offset', 0.0, 'fault injection (free run only): act as if this host clock '
          'were offset by this much (own odometry stamps and node clock shifted); 0 on robots',
          's', -5.0, 5.0),
) + LOCKSTEP

#: ``target``: a virtual target following a schedule of phases.
TARGET = (
    Param('ts', 0.01, 'sim step (lockstep), or the publishing period (node clock)', 's',
          0.0001, 10.0),
    Param('c0', [0.0, 0.0], 'target position at t = 0 [m, m]'),
    Param('r0', 2.5, 'desired radius at t = 0', 'm', 1e-6, 1000.0),
    Param('r_min', 0.5, 'floor of the desired radius (a shrink stops there)', 'm',
          1e-6, 1000.0),
    Param('phase_t0', [0.0], 'start time of each phase (the first is 0) [s]'),
    Param('phase_vx', [0.0], 'target velocity f_c, x, in each phase [m/s]'),
    Param('phase_vy', [0.0], 'target velocity f_c, y, in each phase [m/s]'),
    Param('phase_r_rate', [0.0], 'radius rate f_r in each phase [m/s]'),
    Param('phase_names', [''], 'a name per phase (for the summary windows); may be empty'),
) + LOCKSTEP

#: ``convoy_monitor``: the convoy's metrics and summary.
MONITOR = LIMITS + (
    Param('robots', ['merlin1'], 'the agents, in ring order (counter-clockwise)'),
    Param('phase_starts', [0.0], 'start times of the target phases [s] (for the windows)'),
    Param('settle', 5.0, 'a settled window starts this long after each phase start', 's',
          0.0, 1e6),
    Param('summary_file', '', 'write the JSON summary here at the end (empty = no file)'),
    Param('duration', 0.0, 'write the summary once every odometry reached this sim time', 's',
          0.0, 1e7),
    Param('ts', 0.01, 'sim step', 's', 0.0001, 10.0),
) + LOCKSTEP


def _floats(name, value, n=None):
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} = {value!r} must be a list of numbers') from None
    if n is not None and len(out) != n:
        raise ValueError(f'{name} = {list(value)} must hold {n} numbers')
    if not all(math.isfinite(x) for x in out):
        raise ValueError(f'{name} = {list(value)} must be finite')
    return out


def agent_config(values):
    """Return the validated :class:`~merlin_convoy.agent.AgentConfig` (or ``ValueError``)."""
    def make(m):
        alpha = None if m['alpha'] < 0 else float(m['alpha'])
        params = AgentParams(
            t_f=float(m['t_f']), dt=float(m['ts']), mu=float(m['mu']),
            weights=_floats('weights', m['weights'], 5), wheelbase=float(m['wheelbase']),
            v_min=float(m['v_min']), v_max=float(m['v_max']), beta_max=float(m['beta_max']),
            balance_cost=m['balance_cost'], consensus=m['consensus'],
            target_prediction=m['target_prediction'], alpha=alpha,
            r_min=float(m['radius_floor']))
        return AgentConfig(params=params, gamma0=_floats('gamma0', m['gamma0'], 2),
                           comm_every=int(m['comm_every']), stale_after=float(m['stale_after']),
                           ts=float(m['ts']), mode=m['mode'],
                           gamma_star=_floats('gamma_star', m['gamma_star'], 4),
                           future_tolerance=float(m['future_tolerance']))
    return build(AGENT, values, make)


def schedule(values):
    """Return the validated target :class:`~merlin_convoy.model.Schedule` (or ``ValueError``)."""
    def make(m):
        t0 = _floats('phase_t0', m['phase_t0'])
        n = len(t0)
        vx = _floats('phase_vx', m['phase_vx'], n)
        vy = _floats('phase_vy', m['phase_vy'], n)
        rr = _floats('phase_r_rate', m['phase_r_rate'], n)
        names = [str(x) for x in (m['phase_names'] or [])]
        if names in ([], ['']):
            names = [''] * n
        if len(names) != n:
            raise ValueError(f'phase_names holds {len(names)} names for {n} phases')
        return Schedule(c0=_floats('c0', m['c0'], 2), r0=float(m['r0']),
                        phases=tuple(Phase(t0[i], (vx[i], vy[i]), rr[i], names[i])
                                     for i in range(n)),
                        r_min=float(m['r_min']))
    return build(TARGET, values, make)
