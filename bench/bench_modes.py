"""
Every follower mode on the same runs: the table of docs/modes.md (issue 12).

One leader-follower link with the geometry of ``config/v_formation.yaml``'s
first link (``rho_d = 2 m``, ``alpha_d = pi/4``, wheelbase 0.5 m, limits
(3.5) ``v_max = 2 m/s``, ``beta_max = 0.5 rad``, ``Ts = 0.1 s``), simulated
with the nodes' code (:mod:`merlin_formation.closed_loop`, which drives
:class:`~merlin_formation.control.Follower` and
:class:`~merlin_formation.delay.DelayLine` like the offline simulator).
Each mode gets the gains designed for ``T = 0.8 s``:

* ``uncompensated``, ``p``: Thm 3.4, ``k = e^-1 / T``;
* ``pd``: Thm 3.5, ``k = 4 e^-2 / T``, ``d = -e^-2``;
* ``pd (cl-opt)``: the gains of ``merlin tune --delay 0.8 --optimize closed-loop``;
* ``predictor``: the Thm 3.5 ``k`` (``d`` unused); again with the leader's
  odometry carrying no twist (the predictor then estimates it from the last
  two poses, :func:`merlin_formation.control.leader_twist`), and with
  ``k = 2 1/s``, a gain (3.15) refuses for the delayed modes at 0.8 s.

Columns (``|e_rho|`` in m, ``|e_alpha|`` in rad, true outputs (3.1)):

* decay: ``merlin tune --closed-loop`` on the circle, constant 0.8 s, 0.2 m
  initial error, slope of ``log|e_rho|`` over 3-40 s (``-`` = does not
  settle: the error stays above a tenth of the initial one);
* circle steady: max over 60-80 s, same run continued to 80 s;
* s-t-s peak: straight 15 s, a turnaround with ``beta_L = 0.2 rad``,
  straight again (90 s), starting in formation, constant 0.8 s; max over the run;
* teleop peak: seeded random leader input (speed 0.6-1.2 m/s, steering
  +-0.15 rad, redrawn every 3 s, 90 s), starting in formation, constant
  0.8 s: max over the run, mean over ``--seeds`` seeds;
* jitter: the teleop runs with delays drawn in 0.4-0.8 s (held 2 s, seeded);
* jitter + loss: the same with 10 % of the leader messages lost;
* circle jitter + loss: the circle steady error with jitter and 10 % loss;
* sat: saturated steps over all runs of the row.

    .venv/bin/python bench/bench_modes.py [--seeds N] [--grid N]

Prints a Markdown table; exit code 0.
"""
import argparse
import math
import os
import sys
import time

from merlin_formation import closed_loop as C
from merlin_formation import gains as G
from merlin_formation.delay import DelayConfig
from merlin_formation.paths import LeaderPath

import numpy as np

T = 0.8          # [s] design delay bound


def peak(run, t_from=0.0):
    sel = run.t >= t_from
    return float(np.max(np.abs(run.e_rho[sel]))), float(np.max(np.abs(run.e_alpha[sel])))


def cell(pair, fmt='{:.3g}'):
    return f'{fmt.format(pair[0])} / {fmt.format(pair[1])}'


def row(link, name, mode, k, d, seeds, twist=True):
    cfg = C.follower_config(link, k, d, T, mode)
    const = C.constant_delay(T, link.ts)
    sat = 0
    rep = C.measure(link, k, d, T, mode=mode, twist=twist)
    decay = rep['decay_closed_loop']
    circle = C.simulate_link(link, cfg, const, 80.0, twist=twist)
    sat += circle.saturated_steps
    steady = peak(circle, 60.0)
    sts = C.Link(path=LeaderPath('straight_turn_straight', 1.0, 0.2, 0.0, 15.0, math.pi, 0.5),
                 rho_d=link.rho_d, alpha_d=link.alpha_d, limits=link.limits, ts=link.ts)
    r = C.simulate_link(sts, cfg, const, 90.0, e0=0.0, twist=twist)
    sat += r.saturated_steps
    sts_peak = peak(r)
    teleop = {'const': [], 'jitter': [], 'loss': []}
    for s in range(1, seeds + 1):
        tl = C.Link(path=C.RandomInputs(seed=s), rho_d=link.rho_d, alpha_d=link.alpha_d,
                    limits=link.limits, ts=link.ts)
        for key, dly in (('const', const),
                         ('jitter', DelayConfig(0.4, T, 2.0, link.ts, 0.0, s)),
                         ('loss', DelayConfig(0.4, T, 2.0, link.ts, 0.1, s))):
            r = C.simulate_link(tl, cfg, dly, 90.0, e0=0.0, twist=twist)
            sat += r.saturated_steps
            teleop[key].append(peak(r))
    mean = {k_: tuple(np.mean(np.array(v), axis=0)) for k_, v in teleop.items()}
    cj = C.simulate_link(link, cfg, DelayConfig(0.4, T, 2.0, link.ts, 0.1, 7), 80.0,
                         twist=twist)
    sat += cj.saturated_steps
    return [name, f'{k:.4g}, {d:.4g}', '-' if decay is None else f'{decay:.3g}',
            cell(steady, '{:.2g}'), cell(sts_peak), cell(mean['const']), cell(mean['jitter']),
            cell(mean['loss']), cell(peak(cj, 60.0), '{:.2g}'), str(sat)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=5, help='teleop seeds per column (default 5)')
    ap.add_argument('--grid', type=int, default=9,
                    help='grid of the closed-loop optimisation (default 9, as merlin tune)')
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    link = C.named_link('circle')
    k4, _ = G.optimal_p(T)
    k5, d5, _ = G.optimal_pd(T)
    opt = C.optimize(link, T, grid=args.grid)['optimum']
    rows = [('uncompensated', 'uncompensated', k4, 0.0), ('p', 'p', k4, 0.0),
            ('pd', 'pd', k5, d5), ('pd (cl-opt)', 'pd', opt['k'], opt['d']),
            ('predictor', 'predictor', k5, 0.0),
            ('predictor, pose-only odometry', 'predictor', k5, 0.0, False),
            ('predictor, k = 2', 'predictor', 2.0, 0.0)]
    head = ['mode', 'k, d', 'decay 1/s', 'circle steady', 's-t-s peak', 'teleop peak',
            'jitter', 'jitter + loss', 'circle jitter + loss', 'sat']
    table = [row(link, *r[:4], args.seeds, *r[4:]) for r in rows]
    load = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'{os.cpu_count()} cores, load average {load}; T = {T} s, Ts = {link.ts} s, '
          f'{link.name}, {args.seeds} teleop seeds; cells "|e_rho| m / |e_alpha| rad"')
    print('| ' + ' | '.join(head) + ' |')
    print('|' + '---|' * len(head))
    for r in table:
        print('| ' + ' | '.join(r) + ' |')
    print(f'wall {time.perf_counter() - t_start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
