"""
``merlin convoy_plan``: Alg. 2 ("locker room"), the centralized gamma* for a schedule.

    merlin convoy_plan config/convoy_experiment.yaml --out gamma.yaml
    merlin convoy_plan convoy_centralized_static --json
    merlin convoy_agent --ros-args --params-file scenario.yaml --params-file gamma.yaml ...

Reads the target's schedule (``/**/target``: ``c0``, ``r0``, the phases) and
the agent count from a convoy scenario file, places the agents evenly on
the initial circle with tangential headings, and runs the Armijo steepest
descent (5.36) on ``gamma = [k_d, k_p, K, u0]`` of the law (5.16)-(5.18),
with dJ/dgamma from the costates of Thm 5.2
(:func:`merlin_convoy.centralized.plan`).  One progress line per iteration
(J, |dJ/dgamma|) goes to stderr.  ``--out FILE`` writes a params file that
the agents load (``/**/convoy_agent: {mode: centralized, gamma_star: [...]}``);
``--json`` prints one object ``{"gamma": [...], "J": [...], "grad_norm":
[...], "iterations": n, "converged": bool, "wall_s": ..., "parameters": {...}}``.
"""
import argparse
import json
import math
import sys
import time

import numpy as np


def parse_args(argv):
    ap = argparse.ArgumentParser(prog='merlin convoy_plan',
                                 description=__doc__.strip().split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('scenario', help='convoy scenario name or YAML file (its target schedule)')
    ap.add_argument('--agents', type=int, help='number of agents (default: the scenario)')
    ap.add_argument('--gamma0', type=float, nargs=4, metavar=('K_D', 'K_P', 'K', 'U0'),
                    help='initial gamma (default: the 5.5.1 static-target gamma_0)')
    ap.add_argument('--t-f', type=float, default=2.0, help='planning horizon [s] (default 2)')
    ap.add_argument('--dt', type=float, default=0.001, help='Euler step [s] (default 0.001)')
    ap.add_argument('--max-iter', type=int, default=30, help='iterations at most (default 30)')
    ap.add_argument('--balance-cost', choices=('cos', 'gap'), default='gap',
                    help='balancing term (default gap; cos = (5.33a) as written)')
    ap.add_argument('--out', help='write gamma* as a params file for the agents')
    ap.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    ap.add_argument('--quiet', action='store_true', help='no progress lines')
    return ap.parse_args(argv)


def check_args(a):
    """Errors for bad arguments, each naming the value and the bound."""
    errors = []
    if a.agents is not None and a.agents < 3:
        errors.append(f'--agents {a.agents} must be >= 3 (a ring)')
    for name in ('t_f', 'dt'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            errors.append(f'--{name.replace("_", "-")} {v} must be > 0 s')
    if math.isfinite(a.t_f) and math.isfinite(a.dt) and a.dt > 0 and a.t_f < a.dt:
        errors.append(f'--t-f {a.t_f} must be >= --dt {a.dt} s')
    if a.max_iter < 1:
        errors.append(f'--max-iter {a.max_iter} must be >= 1')
    if a.gamma0 is not None and not all(math.isfinite(g) for g in a.gamma0):
        errors.append(f'--gamma0 {a.gamma0} must be finite')
    return errors


def gamma_yaml(gamma, source):
    """Return the params file text that puts the agents in centralized mode with ``gamma``."""
    import yaml
    doc = {'/**/convoy_agent': {'ros__parameters': {
        'mode': 'centralized', 'gamma_star': [float(g) for g in gamma]}}}
    return f'# gamma* = [k_d, k_p, K, u0] of (5.16)-(5.18), merlin convoy_plan {source}\n' + \
        yaml.safe_dump(doc, sort_keys=False)


def main(args=None):
    argv = list(sys.argv if args is None else args)[1:]
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    a = parse_args(argv)
    errors = check_args(a)
    if errors:
        sys.stderr.write('merlin convoy_plan: ' + '; '.join(errors) + '\n')
        return 2
    from merlin.sim.scenario import ScenarioError
    from merlin_convoy import centralized as cen
    from merlin_convoy.model import on_circle
    try:
        from merlin.sim import scenario as S
        scn = S.load(a.scenario)
        if not hasattr(scn, 'schedule'):
            raise ScenarioError(f'{scn.name} is not a convoy scenario (controller: convoy)')
        n = a.agents or len(scn.robots)
        P = cen.CentralParams(t_f=a.t_f, dt=a.dt, wheelbase=scn.limits.wheelbase,
                              weights=scn.agents[scn.robots[0]].params.weights,
                              balance_cost=a.balance_cost)
        gamma0 = cen.check_gamma(a.gamma0 if a.gamma0 is not None else cen.GAMMA0_STATIC)
    except (ScenarioError, ValueError) as exc:
        sys.stderr.write(f'merlin convoy_plan: {exc}\n')
        return 2
    sched = scn.schedule
    q0 = on_circle(2.0 * math.pi * np.arange(n) / n, sched.r0, sched.c(0.0))

    def progress(it, J, gn):
        if not a.quiet:
            sys.stderr.write(f'[convoy_plan] iteration {it:3d}  J = {J:.6g}  '
                             f'|dJ/dgamma| = {gn:.3g}\n')
    t0 = time.perf_counter()
    res = cen.plan(q0, gamma0, sched, P, max_iter=a.max_iter, progress=progress)
    wall = time.perf_counter() - t0
    out = {'gamma': [float(g) for g in res.gamma], 'J': [float(j) for j in res.J],
           'grad_norm': [float(g) for g in res.grad_norm], 'iterations': len(res.J) - 1,
           'converged': bool(res.converged), 'wall_s': wall,
           'parameters': {'scenario': scn.name, 'agents': n, 'gamma0': [float(g) for g in gamma0],
                          't_f': a.t_f, 'dt': a.dt, 'balance_cost': a.balance_cost,
                          'weights': list(P.weights), 'wheelbase': P.wheelbase}}
    if a.out:
        with open(a.out, 'w') as fh:
            fh.write(gamma_yaml(res.gamma, f'{scn.name} --agents {n}'))
        out['out'] = a.out
    if a.json:
        print(json.dumps(out))
    else:
        print(f'gamma* = [k_d, k_p, K, u0] = {out["gamma"]}')
        print(f'J: {out["J"][0]:.6g} -> {out["J"][-1]:.6g} in {out["iterations"]} iterations '
              f'({"converged" if res.converged else "max_iter reached"}, {wall:.2f} s)')
        if a.out:
            print(f'written: {a.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
