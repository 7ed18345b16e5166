"""
Readiness analysis speed (issue 9, targets in README "Benchmarks").

For N_f = 6, 12 and 24 followers (the other parameters at the defaults of
``merlin readiness``: R = 1, l = 1, eps = 0.1, phi = 0, gamma = 0.1, T = 12,
16 jump directions, RK4 step 0.1):

* one evaluation of J and dJ/d theta0 (forward RK4 + exact discrete adjoint,
  :func:`merlin_convoy.readiness.cost_and_gradient`): median of ``--repeat``;
* one full optimisation from the tangential headings
  (:func:`merlin_convoy.readiness.armijo_descent`, what ``merlin readiness``
  runs): target N_f = 12 in <= 5 s.

    .venv/bin/python bench/bench_readiness.py [--repeat N] [--followers 6,12,24]

Exit code 0 when every target is met, 1 otherwise.
"""
import argparse
import os
import statistics
import sys
import time

from merlin_convoy import readiness as R

import numpy as np

OPT_TARGET_S = {12: 5.0}


def verdict(ok):
    return 'PASS' if ok else 'FAIL'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--repeat', type=int, default=5, help='gradient calls per N (default 5)')
    ap.add_argument('--followers', default='6,12,24', help='comma-separated N_f (default 6,12,24)')
    args = ap.parse_args(argv)
    sizes = [int(n) for n in args.followers.split(',')]
    load = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'{os.cpu_count()} cores, load average {load} (1/5/15 min); defaults of merlin '
          f'readiness except N_f; {args.repeat} gradient calls per N_f')
    print(f'{"N_f":>4} {"grad median s":>14} {"opt wall s":>11} {"iter":>5} {"evals":>6} '
          f'{"J opt":>12} {"J tang":>12} {"mean dev deg":>13}  target')
    ok_all = True
    for n in sizes:
        prob = R.Readiness(n_followers=n)
        th = R.tangential_headings(prob)
        R.cost_and_gradient(prob, th)                       # warm-up
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            R.cost_and_gradient(prob, th)
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res = R.armijo_descent(prob, th)
        wall = time.perf_counter() - t0
        dev = float(np.mean(np.degrees(R.deviation_from_tangential(prob, res.theta))))
        J_tang = float(R.cost(prob, th))
        target = OPT_TARGET_S.get(n)
        ok = (target is None or wall <= target) and res.converged
        ok_all &= ok
        tail = (f'opt <= {target:g} s {verdict(ok)}' if target is not None
                else f'(no target) {"converged" if res.converged else "NOT CONVERGED"}')
        print(f'{n:>4} {statistics.median(times):>14.3f} {wall:>11.2f} {res.iterations:>5} '
              f'{res.evaluations:>6} {res.cost:>12.6e} {J_tang:>12.6e} {dev:>13.3f}  {tail}')
    print(f'overall: {verdict(ok_all)}')
    return 0 if ok_all else 1


if __name__ == '__main__':
    sys.exit(main())
