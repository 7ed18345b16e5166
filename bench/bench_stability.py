"""
Delay-stability toolkit speed (issue 3, targets in README "Benchmarks").

* rightmost root of (3.21) at one ``(k, d, T)`` point: median <= 1 ms
  (:func:`merlin_formation.stability.rightmost_root`, what ``merlin tune``
  and the follower's start-up check call), for ``d = 0`` (Lambert W) and
  several ``d != 0`` (neutral) points, plus
  :func:`merlin_formation.stability.verify_rightmost` (the same root with
  its argument-principle verification, also printed by ``merlin tune``);
* full 200 x 200 ``(kT, d)`` stability chart with root counts
  (:func:`merlin_formation.stability.root_count_chart`, Fig. 3.8): <= 10 s.

    .venv/bin/python bench/bench_stability.py [--repeat N] [--grid N]

Exit code 0 when every target is met, 1 otherwise.
"""
import argparse
import math
import os
import statistics
import sys
import time

from merlin_formation import gains
from merlin_formation import stability as S

import numpy as np

E2 = math.exp(-2.0)

#: ``(label, k [1/s], d [-], T [s])``
POINTS = [
    ('d = 0, k = 1.2, T = 0.8', 1.2, 0.0, 0.8),
    ('d = 0, Thm 3.4 (double root)', math.exp(-1.0) / 0.8, 0.0, 0.8),
    ('d = -0.135, k = 1.2, T = 0.8', 1.2, -0.135, 0.8),
    ('d = -e^-2, Thm 3.5 (triple root)', 4.0 * E2 / 0.8, -E2, 0.8),
    ('d = -0.5, Lemma 3.2 point', 2.0 * -0.5 * math.log(0.5), -0.5, 1.0),
    ('d = 0.5, k = 1.0, T = 1.0', 1.0, 0.5, 1.0),
    ('d = -0.9, k = 0.3, T = 1.0', 0.3, -0.9, 1.0),
]

ROOT_TARGET_MS = 1.0
CHART_TARGET_S = 10.0


def median_ms(fn, repeat):
    fn()                                           # warm-up (imports, caches)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - t0)
    times.sort()
    return statistics.median(times) / 1e6, times[int(0.99 * (len(times) - 1))] / 1e6


def verdict(ok):
    return 'PASS' if ok else 'FAIL'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--repeat', type=int, default=300, help='calls per point (default 300)')
    ap.add_argument('--grid', type=int, default=200, help='chart size N x N (default 200)')
    args = ap.parse_args(argv)
    ok_all = True
    load = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'{os.cpu_count()} cores, load average {load} (1/5/15 min); '
          f'{args.repeat} calls per point for rightmost_root, {max(args.repeat // 5, 5)} for '
          'verify_rightmost')
    print(f'{"function":<17} {"point (k, d, T)":<34} {"median ms":>10} {"p99 ms":>8}  target')
    for fn_name, repeat in (('rightmost_root', args.repeat),
                            ('verify_rightmost', max(args.repeat // 5, 5))):
        fn = getattr(S, fn_name)
        for label, k, d, T in POINTS:
            med, p99 = median_ms(lambda: fn(k, d, T), repeat)
            target = ROOT_TARGET_MS if fn_name == 'rightmost_root' else None
            ok = target is None or med <= target
            ok_all &= ok
            tail = f'<= {target:g} ms {verdict(ok)}' if target else '(no target: verification)'
            print(f'{fn_name:<17} {label:<34} {med:>10.3f} {p99:>8.3f}  {tail}')

    n = args.grid
    ks = np.linspace(0.0, 4.0, n + 1)[1:]          # Fig. 3.8 window: 0 < kT <= 4
    ds = np.linspace(-1.0, 1.0, n + 2)[1:-1]       # -1 < d < 1
    t0 = time.perf_counter()
    counts = S.root_count_chart(ks, ds)
    wall = time.perf_counter() - t0
    # the chart must agree with the closed-form region (3.23) off its boundary
    bound = np.array([gains.kt_bound(float(d)) for d in ds])[:, None]
    off_boundary = np.abs(ks[None, :] - bound) > 1e-9
    agree = np.all((counts == 0)[off_boundary] == (ks[None, :] < bound)[off_boundary])
    ok = wall <= CHART_TARGET_S and agree
    ok_all &= ok
    print(f'root_count_chart  {n} x {n} (kT, d) grid, sigma = 0      wall {wall:.2f} s  '
          f'<= {CHART_TARGET_S:g} s {verdict(wall <= CHART_TARGET_S)}; '
          f'{int((counts == 0).sum())} stable points, max count {int(counts.max())}, '
          f'{int((counts < 0).sum())} on the boundary, region (3.23) '
          f'{"agrees" if agree else "DISAGREES"}')
    print(f'overall: {verdict(ok_all)}')
    return 0 if ok_all else 1


if __name__ == '__main__':
    sys.exit(main())
