"""
Does readiness matter in the loop?  Ch. 4's optimal headings under the convoy controller (issue 9).

The readiness optimum of Ch. 4 (:func:`merlin_convoy.offline.readiness_deviation`)
is computed for the gradient controller (4.19)-(4.20) and a jump of the
leader's *position* (4.24).  Here the convoy of Ch. 5 (the offline simulator,
:func:`merlin_convoy.offline.simulate`, decentralized PMPC by default) starts
on the balanced ring around the target with tangential, readiness or uniform
(``theta0 = 0``) headings, and the target gets a **kick** at ``t = 0``: a
step in its velocity ``f_c`` of (5.15) from 0 to ``speed [cos psi, sin psi]``
m/s, held for ``kick_duration`` s (then the target stops again; ``inf``
holds it for the whole run, a sustained step).  A kick of ``speed`` for
``kick_duration`` moves the target by ``speed * kick_duration`` m, the
analogue of the jump (4.24).

Metrics of one run (``e(t) = max_i |d_i(t) - r(t)|``, the worst car's radial
error [m], rear axle to target):

* **peak radial error** ``max_t e(t)`` over the run [m];
* **recovery time** ``t_rec = min { t_k : e(t_j) <= threshold for all
  j >= k }`` [s], the first sample after which the radial error stays below
  ``threshold``; ``None`` (not recovered) when the last sample is above it;
* **settled band** ``max e(t)`` over the last ``settle_window`` s [m].

:func:`compare` runs every heading set against ``directions`` kick
directions ``psi_k = 2 pi k / directions`` per kick and aggregates over the
directions (mean and max).  Command line (docs/readiness.md, "In the loop")::

    python -m merlin_convoy.readiness_loop [--json | --markdown] [--agents N] ...
"""
import argparse
from dataclasses import dataclass
import json
import math
import sys

from merlin_convoy import offline as off
from merlin_convoy.decentralized import AgentParams
from merlin_convoy.model import Phase, Schedule
import numpy as np

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Kick:
    """
    A step in the target velocity at ``t = 0``.

    Parameters
    ----------
    speed : float
        Size of the step [m/s], ``>= 0`` (0 is no kick).
    duration : float
        How long the velocity is held [s], ``> 0``; ``inf`` is a sustained step.
    threshold : float
        Recovery threshold on the worst radial error [m], ``> 0``.

    """

    speed: float
    duration: float = 2.0
    threshold: float = 0.05

    def __post_init__(self):
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f'kick speed must be >= 0 m/s, got {self.speed}')
        if not self.duration > 0:
            raise ValueError(f'kick duration must be > 0 s (inf: sustained), got {self.duration}')
        if not (math.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(f'threshold must be > 0 m, got {self.threshold}')

    @property
    def label(self):
        """Short name of the kick for tables."""
        if self.speed == 0:
            return 'none'
        if math.isinf(self.duration):
            return f'step {self.speed:g} m/s (held)'
        return f'{self.speed:g} m/s for {self.duration:g} s ({self.speed * self.duration:g} m)'


#: Kicks of the docs/readiness.md table: none, two pulses (0.2 m and 0.4 m moves) and a
#: sustained step (its threshold sits above the ~0.11 m band the PMPC keeps around a target
#: moving at 0.1 m/s, see the table's settled band).
DEFAULT_KICKS = (Kick(0.0), Kick(0.1, 2.0), Kick(0.2, 2.0), Kick(0.1, math.inf, 0.12))


def kick_schedule(r0, speed, direction, duration):
    """Return the target schedule: velocity ``speed`` along ``direction`` until ``duration``."""
    vel = (speed * math.cos(direction), speed * math.sin(direction))      # f_c [m/s]
    phases = (Phase(0.0, vel, 0.0, 'kick'),)
    if math.isfinite(duration):
        phases += (Phase(float(duration), (0.0, 0.0), 0.0, 'still'),)
    return Schedule(r0=r0, phases=phases)


def worst_radial_error(result):
    """``e(t) = max_i |d_i(t) - r(t)|`` [m], shape ``(T,)``."""
    return np.abs(result.radial_error).max(axis=1)


def recovery_time(t, e, threshold):
    """
    First time after which ``e`` stays ``<= threshold`` [s]; ``None`` if ``e[-1] > threshold``.

    ``t_rec = min { t_k : e_j <= threshold for all j >= k }`` (0 when ``e``
    never exceeds the threshold).
    """
    above = np.nonzero(np.asarray(e) > threshold)[0]
    if above.size == 0:
        return 0.0
    if above[-1] == len(e) - 1:
        return None
    return float(t[above[-1] + 1])


def run_one(N, radius, headings, kick, direction, duration, strategy='decentralized',
            heading_deviation=None, settle_window=5.0, params=None, angles=None):
    """One kicked run (from the balanced ring unless ``angles``); returns ``(metrics, Result)``."""
    if angles is None:
        angles = TWO_PI * np.arange(N) / N
    cfg = off.ConvoyConfig(N=N, duration=duration, strategy=strategy,
                           schedule=kick_schedule(radius, kick.speed, direction, kick.duration),
                           angles=tuple(float(a) for a in angles), headings=headings,
                           heading_deviation=heading_deviation,
                           params=params or AgentParams())
    sim = off.simulate(cfg)
    e = worst_radial_error(sim)
    tail = sim.t >= sim.t[-1] - settle_window - 1e-9
    return {'direction_deg': math.degrees(direction), 'peak': float(e.max()),
            'recovery': recovery_time(sim.t, e, kick.threshold),
            'band': float(e[tail].max()),
            'spacing_final_deg': math.degrees(float(sim.spacing_error[-1])),
            'v_final_min': float(sim.v[-1].min())}, sim


def _aggregate(runs):
    peaks = [r['peak'] for r in runs]
    rec = [r['recovery'] for r in runs if r['recovery'] is not None]
    return {'peak_mean': float(np.mean(peaks)), 'peak_max': float(np.max(peaks)),
            'recovered': len(rec), 'runs': len(runs),
            'recovery_mean': float(np.mean(rec)) if len(rec) == len(runs) else None,
            'recovery_max': float(np.max(rec)) if len(rec) == len(runs) else None,
            'band_max': float(max(r['band'] for r in runs))}


def compare(N=4, radius=2.5, kicks=DEFAULT_KICKS, directions=8, duration=30.0,
            headings=off.HEADINGS, strategy='decentralized', settle_window=5.0, jitter=None,
            seeds=(0,)):
    """
    Kick the convoy from each heading set in each direction; aggregate per (kick, headings).

    The start is the balanced ring, or with ``jitter`` in ``(0, 1)`` the
    balanced angles each moved by up to ``jitter pi / N`` (one draw per
    seed of ``seeds``, :func:`merlin_convoy.offline.initial_angles`); every
    direction runs with every draw.

    Returns a JSON-ready dict: ``parameters``, ``deviation_deg`` (the
    readiness deviations used, positive inward), and ``rows``, one per
    (kick, headings) with the aggregates of :func:`_aggregate` and the
    per-direction ``runs``.  A kick of speed 0 runs once (no direction).
    """
    if isinstance(directions, bool) or not isinstance(directions, int) or directions < 1:
        raise ValueError(f'directions must be an integer >= 1, got {directions!r}')
    for h in headings:
        if h not in off.HEADINGS:
            raise ValueError(f'headings must be among {"|".join(off.HEADINGS)}, got {h!r}')
    if jitter is not None and not 0 < jitter < 1:
        raise ValueError(f'jitter must be in (0, 1), got {jitter}')
    starts = ([None] if jitter is None else
              [off.initial_angles(N, int(sd), min(0.2, math.pi / N), jitter) for sd in seeds])
    P = AgentParams()
    ell = P.wheelbase if strategy == 'decentralized' else off.ConvoyConfig.central_wheelbase
    dev = off.readiness_deviation(N, radius, ell)
    rows = []
    for kick in kicks:
        psis = [0.0] if kick.speed == 0 else [TWO_PI * k / directions for k in range(directions)]
        for h in headings:
            runs = [run_one(N, radius, h, kick, psi, duration, strategy,
                            settle_window=settle_window, params=P, angles=a)[0]
                    for psi in psis for a in starts]
            row = {'kick': kick.label, 'speed': kick.speed,
                   'kick_duration': kick.duration if math.isfinite(kick.duration) else None,
                   'threshold': kick.threshold, 'headings': h}
            row.update(_aggregate(runs))
            row['per_direction'] = runs
            rows.append(row)
    params = {'N': N, 'radius': radius, 'duration': duration, 'dt': P.dt,
              'directions': directions, 'strategy': strategy, 'wheelbase': ell,
              'settle_window': settle_window, 'jitter': jitter,
              'seeds': list(seeds) if jitter is not None else None,
              'readiness_problem': dict(off.READINESS_FIXED, n_followers=N, radius=radius,
                                        wheelbase=ell)}
    return {'parameters': params, 'deviation_deg': [math.degrees(d) for d in dev],
            'rows': rows, 'paired': paired(rows)}


def paired(rows, a='readiness', b='tangential'):
    """
    Return the per-direction differences ``a - b`` of each kick that ran both heading sets.

    ``peak_diff_mean`` / ``peak_diff_max_abs`` [m], ``peak_rel_max_abs``
    (``max |peak_a - peak_b| / peak_b``; ``None`` when a ``peak_b`` is below
    1 mm, where a ratio means nothing) and ``recovery_diff_max_abs`` [s]
    (``None`` unless both recovered in every direction).
    """
    by = {(r['kick'], r['headings']): r for r in rows}
    out = []
    for r in rows:
        if r['headings'] != b or (r['kick'], a) not in by:
            continue
        ra, rb = by[(r['kick'], a)]['per_direction'], r['per_direction']
        dp = [x['peak'] - y['peak'] for x, y in zip(ra, rb)]
        rel = (max(abs(d) / y['peak'] for d, y in zip(dp, rb))
               if min(y['peak'] for y in rb) >= 1e-3 else None)
        rec = [(x['recovery'], y['recovery']) for x, y in zip(ra, rb)]
        drec = (max(abs(x - y) for x, y in rec)
                if all(x is not None and y is not None for x, y in rec) else None)
        out.append({'kick': r['kick'], 'pair': f'{a} - {b}', 'peak_diff_mean': float(np.mean(dp)),
                    'peak_diff_max_abs': float(np.max(np.abs(dp))),
                    'peak_rel_max_abs': rel, 'recovery_diff_max_abs': drec})
    return out


def _fmt(x, spec='.3f'):
    return '—' if x is None else format(x, spec)


def markdown(out):
    """Format the comparison as markdown tables (what docs/readiness.md shows)."""
    dur = out['parameters']['duration']
    lines = ['| kick | headings | peak radial error mean / max [m] | recovery time mean / max [s] '
             '| recovered | settled band max [m] |', '|---|---|---|---|---|---|']
    for r in out['rows']:
        rec = (f'{_fmt(r["recovery_mean"], ".2f")} / {_fmt(r["recovery_max"], ".2f")}'
               if r['recovery_mean'] is not None else f'not all within {dur:g} s')
        lines.append(f'| {r["kick"]}, threshold {r["threshold"]:g} m | {r["headings"]} | '
                     f'{_fmt(r["peak_mean"])} / {_fmt(r["peak_max"])} | {rec} | '
                     f'{r["recovered"]}/{r["runs"]} | {_fmt(r["band_max"])} |')
    if out.get('paired'):
        lines += ['', '| kick | per direction | mean Δpeak [m] | max \\|Δpeak\\| [m] '
                  '| max \\|Δpeak\\| / peak | max \\|Δrecovery\\| [s] |',
                  '|---|---|---|---|---|---|']
        for p in out['paired']:
            rel = '—' if p['peak_rel_max_abs'] is None else f'{p["peak_rel_max_abs"]:.1%}'
            lines.append(f'| {p["kick"]} | {p["pair"]} | {p["peak_diff_mean"]:+.4f} | '
                         f'{p["peak_diff_max_abs"]:.4f} | {rel} | '
                         f'{_fmt(p["recovery_diff_max_abs"], ".2f")} |')
    return '\n'.join(lines)


def _kick_list(text):
    kicks = []
    for item in text.split(','):
        parts = item.split(':')
        if not 1 <= len(parts) <= 3:
            raise ValueError(f'--kicks items are SPEED[:DURATION[:THRESHOLD]], got {item!r}')
        vals = [float(p) for p in parts]
        kicks.append(Kick(*vals))
    return tuple(kicks)


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog='python -m merlin_convoy.readiness_loop',
        description='Kick the target of the offline convoy and compare the recovery from '
                    'tangential, readiness-optimal and uniform initial headings.')
    ap.add_argument('--json', action='store_true', help='print one JSON object')
    ap.add_argument('--markdown', action='store_true', help='print the markdown table only')
    ap.add_argument('--agents', type=int, default=4, help='cars N (default 4, as in 5.5.2)')
    ap.add_argument('--radius', type=float, default=2.5, help='ring radius [m] (default 2.5)')
    ap.add_argument('--directions', type=int, default=8,
                    help='kick directions 2 pi k / K per kick (default 8)')
    ap.add_argument('--duration', type=float, default=30.0, help='sim time [s] (default 30)')
    ap.add_argument('--kicks', default=None,
                    help='comma-separated SPEED[:DURATION[:THRESHOLD]] in m/s, s (inf: held), '
                         'm; default 0,0.1:2,0.2:2,0.1:inf:0.12')
    ap.add_argument('--strategy', choices=off.STRATEGIES, default='decentralized')
    ap.add_argument('--jitter', type=float, default=None,
                    help='start from balanced angles moved by up to JITTER pi / N (0 < J < 1), '
                         'one draw per seed; default: the balanced ring')
    ap.add_argument('--seeds', default='0', help='comma-separated seeds of --jitter (default 0)')
    ns = ap.parse_args(argv)
    try:
        if ns.agents < 3:
            raise ValueError(f'--agents must be >= 3, got {ns.agents}')
        if not ns.radius > 0:
            raise ValueError(f'--radius must be > 0 m, got {ns.radius}')
        if not ns.duration > 0:
            raise ValueError(f'--duration must be > 0 s, got {ns.duration}')
        kicks = _kick_list(ns.kicks) if ns.kicks else DEFAULT_KICKS
        seeds = tuple(int(x) for x in ns.seeds.split(','))
        out = compare(ns.agents, ns.radius, kicks, ns.directions, ns.duration,
                      strategy=ns.strategy, jitter=ns.jitter, seeds=seeds)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if ns.json:
        print(json.dumps(off._json_safe(out), allow_nan=False))
    else:
        if not ns.markdown:
            p = out['parameters']
            start = ('balanced ring' if p['jitter'] is None
                     else f'jitter {p["jitter"]:g}, seeds {p["seeds"]}')
            print(f'N = {p["N"]}, R = {p["radius"]} m, {p["strategy"]}, {p["duration"]:g} s, '
                  f'{start}, {p["directions"]} kick directions; readiness deviation '
                  + ', '.join(f'{d:.3f}' for d in out['deviation_deg']) + ' deg (inward)')
        print(markdown(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
