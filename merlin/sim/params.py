"""
Parameter tables and pure validators shared by every node of a simulation.

A table lists the parameters a node declares (name, default, description,
unit, range or choices); :func:`check_ranges` gives the errors of values
against it, naming the value and the bound, and :func:`build` turns values
into a validated library object.  The controller packages (formation,
convoy) add their own tables on top of :data:`LIMITS` and :data:`LOCKSTEP`.
"""
from dataclasses import dataclass
import math
from typing import Any, Optional, Tuple

from merlin.sim.model import Limits


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    description: str
    unit: Optional[str] = None
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Optional[Tuple[str, ...]] = None


_L = Limits()
LIMITS = (
    Param('wheelbase', _L.wheelbase, 'distance l between front and rear axle', 'm', 0.01, 10.0),
    Param('v_max', _L.v_max, 'speed limit |v| <= v_max of Eq. (3.5)', 'm/s', 0.0, 50.0),
    Param('beta_max', _L.beta_max, 'steering limit |beta| <= beta_max of Eq. (3.5)', 'rad',
          0.0, math.pi / 2),
)

LOCKSTEP = (
    Param('lockstep', False, 'take part in the lockstep of a simulation (docs/lockstep.md): '
          'compute a step only when its inputs are complete; never on robots'),
)

#: The simulator (sim node).
SIM = LIMITS + (
    Param('robots', ['merlin1'], 'robot names; each has <name>.initial_pose [x, y, theta]'),
    Param('ts', 0.1, 'integration and odometry period Ts', 's', 0.001, 10.0),
    Param('cmd_timeout', 0.5, 'a robot whose command is older than this stops', 's',
          0.0, 60.0),
    Param('lockstep', True, 'advance only when every robot has answered the last odometry'),
    Param('lockstep_timeout', 10.0, 'wall time to wait for every answer of a step; then the sim '
          'names the silent controller and exits with code 3', 's', 0.0, 60.0),
    Param('lockstep_drop_after', 0, 'drop a robot from the lockstep after this many timeouts '
          'in a row and log it (0 = every timeout is an error)', None, 0, 1000000),
    Param('rate', 0.0, 'sim seconds per wall second; 0 = as fast as lockstep allows', None,
          0.0, 1000.0),
    Param('publish_clock', True, 'publish /clock (run other nodes with use_sim_time)'),
    Param('noise_xy', 0.0, 'std of the odometry position noise', 'm', 0.0, 10.0),
    Param('noise_theta', 0.0, 'std of the odometry heading noise', 'rad', 0.0, 3.2),
    Param('seed', 0, 'seed of the odometry noise', None, 0, 2 ** 31 - 1),
    Param('duration', 0.0, 'stop publishing after this sim time; 0 = run forever', 's',
          0.0, 1e7),
    Param('expect_subscribers', [0], 'per robot: odom subscribers to wait for before the '
          'clock starts (0 = at least one)'),
    Param('expect_clock_subscribers', 0, '/clock subscribers to wait for before the clock '
          "starts (the runner's recorder: a short lockstep run can end before a late "
          'reader matches)', None, 0, 10000),
    Param('observers', [''], 'lockstep: nodes that report on /lockstep/observed (monitor, '
          'recorder); the sim stays at most observer_window steps ahead of each'),
    Param('observer_window', 25, 'steps the sim may run ahead of its slowest observer', None,
          1, 100000),
    Param('start_timeout', 30.0, 'start anyway after this wall time without full discovery',
          's', 0.0, 3600.0),
)


def defaults(table):
    return {p.name: p.default for p in table}


def merged(table, values):
    out = defaults(table)
    out.update({k: v for k, v in values.items() if k in out})
    return out


def check_ranges(table, values):
    """Errors for values outside the declared ranges/choices (names the bound)."""
    errors = []
    by_name = {p.name: p for p in table}
    for name, value in values.items():
        p = by_name.get(name)
        if p is None:
            continue
        if p.choices is not None and value not in p.choices:
            errors.append(f"{name} = '{value}' is not one of {', '.join(p.choices)}")
        elif isinstance(value, bool) or isinstance(p.default, (bool, str, list)):
            continue
        elif not isinstance(value, (int, float)) or not math.isfinite(value):
            errors.append(f'{name} = {value!r} must be a finite number')
        elif p.low is not None and not p.low <= value <= p.high:
            errors.append(f'{name} = {value} is outside [{p.low}, {p.high}] '
                          f'{p.unit or ""}'.rstrip())
    return errors


def build(table, values, factory):
    values = merged(table, values)
    errors = check_ranges(table, values)
    if errors:
        raise ValueError('; '.join(errors))
    return factory(values)


def limits_from(values):
    return build(LIMITS, values, lambda m: Limits(float(m['wheelbase']), float(m['v_max']),
                                                  float(m['beta_max'])))
