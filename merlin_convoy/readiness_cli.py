"""
``merlin readiness``: optimal initial headings of a ring of car-like followers (Ch. 4).

    merlin readiness                                  # defaults: N_f = 6, R = 1, l = 1, ...
    merlin readiness --followers 12 --horizon 8 --json
    merlin readiness --edges my_graph.txt --restarts 5 --plot out/

Steepest descent with Armijo steps (4.33) from the tangential headings on
the readiness cost (4.27) (mean over ``--directions`` leader-jump
directions), then J for the optimal, tangential, uniform (theta0 = 0) and
random headings (and radial ones, pointing away from the leader).  One
progress line per iteration goes to stderr (``J``, ``|grad J|``, step);
``--json`` prints one JSON object on stdout.  On a ROS install the same
program is ``ros2 run merlin readiness ...``.  Exit codes:
0 done, 2 bad input (one line on stderr, no traceback), 3 numerical failure.
"""
import argparse
import json
import math
import os
import sys

from merlin.argv import join_negative_values, strip_ros_args
from merlin_convoy import graph as G
from merlin_convoy import readiness as R
import numpy as np

PROG = 'merlin readiness'
D = R.DEFAULTS
#: horizons of the deviation-against-T figure (``--plot``) [s]
PLOT_HORIZONS = (1.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0)


class UsageError(Exception):
    """Bad command-line input; the message names the option and the bound."""


class _Parser(argparse.ArgumentParser):
    """Raises :class:`UsageError` instead of exiting; records the options that take a value."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.value_options = set()

    def add_argument(self, *args, **kw):
        action = super().add_argument(*args, **kw)
        if action.nargs is None:
            self.value_options.update(action.option_strings)
        return action

    def error(self, message):
        raise UsageError(message)


def build_parser():
    p = _Parser(prog=PROG, description='Readiness analysis (dissertation Ch. 4): initial '
                'headings of N_f car-like followers on a circle around a leader that recover the '
                'formation fastest after a jump of the leader in any direction.')
    p.add_argument('--followers', type=int, default=D['n_followers'], metavar='N',
                   help='number of followers N_f >= 3, leader not counted '
                        f'(default {D["n_followers"]})')
    p.add_argument('--radius', type=float, default=D['radius'], metavar='R',
                   help=f'circle radius R > 0 [m] (default {D["radius"]:g})')
    p.add_argument('--wheelbase', type=float, default=D['wheelbase'], metavar='L',
                   help=f'wheelbase l > 0 [m] (default {D["wheelbase"]:g})')
    p.add_argument('--epsilon', type=float, default=D['eps'], metavar='E',
                   help='offset eps > 0 of the controlled point (4.17) [m] '
                        f'(default {D["eps"]:g})')
    p.add_argument('--offset-angle', type=float, default=D['phi'], metavar='P',
                   help=f'offset angle phi, |phi| < pi/2 (4.17) [rad] (default {D["phi"]:g})')
    p.add_argument('--perturbation', type=float, default=D['perturbation'], metavar='G',
                   help='size gamma > 0 of the leader jump (4.24) [m] '
                        f'(default {D["perturbation"]:g})')
    p.add_argument('--horizon', type=float, default=D['horizon'], metavar='T',
                   help=f'horizon T > 0 [s] (default {D["horizon"]:g})')
    p.add_argument('--directions', type=int, default=D['n_directions'], metavar='K',
                   help='quadrature nodes over the jump direction, >= 1 '
                        f'(default {D["n_directions"]})')
    p.add_argument('--step', type=float, default=D['dt'], metavar='DT',
                   help=f'largest RK4 step > 0 [s] (default {D["dt"]:g})')
    p.add_argument('--edges', metavar='FILE',
                   help='edge list "i j [c_ij]" per line, followers 0..N-1, leader N or L '
                        '(default: ring with spokes of Fig. 4.1, c_ij = 1)')
    p.add_argument('--restarts', type=int, default=0, metavar='K',
                   help='extra descents from K random headings; every distinct local minimum '
                        'is reported (default 0)')
    p.add_argument('--seed', type=int, default=0, metavar='S',
                   help='seed of the random headings and restarts (default 0)')
    p.add_argument('--max-iter', type=int, default=200, metavar='M',
                   help='iteration cap of each descent, >= 1 (default 200)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--plot', metavar='DIR', help='write PNG figures like Figs. 4.3-4.6 and the '
                   'deviation against T into DIR')
    p.add_argument('--plot-horizons', metavar='T1,T2,...',
                   default=','.join(f'{t:g}' for t in PLOT_HORIZONS),
                   help='horizons [s] of the deviation-against-T figure (default '
                        f'{",".join(f"{t:g}" for t in PLOT_HORIZONS)}; --horizon is added)')
    p.add_argument('--quiet', action='store_true', help='no progress lines on stderr')
    return p


_OPTION = {'n_followers': '--followers', 'radius': '--radius', 'wheelbase': '--wheelbase',
           'eps': '--epsilon', 'phi': '--offset-angle', 'perturbation': '--perturbation',
           'horizon': '--horizon', 'n_directions': '--directions', 'dt': '--step'}


def _problem(ns):
    """Build the :class:`~merlin_convoy.readiness.Readiness` problem; errors name the option."""
    kw = {'n_followers': ns.followers, 'radius': ns.radius, 'wheelbase': ns.wheelbase,
          'eps': ns.epsilon, 'phi': ns.offset_angle, 'perturbation': ns.perturbation,
          'horizon': ns.horizon, 'n_directions': ns.directions, 'dt': ns.step}
    try:
        R.check_parameters(**kw)
    except ValueError as exc:
        msg = str(exc)
        name = msg.split(' ', 1)[0]
        if name == 'offset':
            name = 'phi'
        raise UsageError(f'{_OPTION.get(name, name)}: {msg}') from None
    if ns.restarts < 0:
        raise UsageError(f'--restarts must be >= 0, got {ns.restarts}')
    if ns.seed < 0:
        raise UsageError(f'--seed must be >= 0, got {ns.seed}')
    if ns.max_iter < 1:
        raise UsageError(f'--max-iter must be >= 1, got {ns.max_iter}')
    try:
        ns.plot_horizons = sorted({float(t) for t in ns.plot_horizons.split(',')} | {ns.horizon})
    except ValueError:
        raise UsageError(f'--plot-horizons: expected comma-separated numbers, '
                         f'got {ns.plot_horizons!r}') from None
    if not all(math.isfinite(t) and t > 0 for t in ns.plot_horizons):
        raise UsageError(f'--plot-horizons: every horizon must be finite and > 0, '
                         f'got {ns.plot_horizons}')
    if ns.edges:
        try:
            kw['edges'], kw['weights'] = G.load_edge_list(ns.edges, ns.followers)
        except OSError as exc:
            raise UsageError(f'--edges: cannot read {ns.edges}: {exc.strerror}') from None
        except ValueError as exc:
            raise UsageError(f'--edges: {exc}') from None
    try:
        return R.Readiness(**kw)
    except ValueError as exc:
        raise UsageError(f'--horizon/--step/--directions/--followers: {exc}') from None


def analyse(prob, restarts=0, seed=0, max_iter=200, progress=None):
    """Optimise from the tangential guess, evaluate the comparison headings; a JSON-ready dict."""
    rng = np.random.default_rng(seed)
    theta_random = R.random_headings(prob, rng)

    def cb(label):
        if progress is None:
            return None
        return lambda it, J, gn, step: progress(
            f'[{label}] iter {it}: J = {J:.9e}, |grad J| = {gn:.3e}, step = {step:.3e}')

    best = R.armijo_descent(prob, R.tangential_headings(prob), max_iter=max_iter,
                            callback=cb('tangential'))
    minima = R.local_minima(prob, restarts, rng, first=best, callback=cb, max_iter=max_iter)
    theta = R.wrap(best.theta)
    sets = {'optimal': theta, 'tangential': R.tangential_headings(prob),
            'uniform': R.uniform_headings(prob), 'random': theta_random,
            'radial': R.radial_headings(prob)}
    costs = R.cost(prob, np.stack(list(sets.values())))
    if not np.all(np.isfinite(costs)):
        raise ArithmeticError('non-finite readiness cost')
    dev = np.degrees(R.deviation_from_tangential(prob, theta))
    return {
        'headings': theta.tolist(),
        'deviation_deg': dev.tolist(),
        'cost': {name: float(J) for name, J in zip(sets, costs)},
        'parameters': dict(prob.parameters(), seed=seed, restarts=restarts, max_iter=max_iter,
                           graph='ring with spokes (Fig. 4.1)' if prob_default_graph(prob)
                           else 'edge list', positive_deviation='inward'),
        'descent': {'start': 'tangential', 'iterations': best.iterations,
                    'converged': best.converged, 'reason': best.reason,
                    'evaluations': best.evaluations, 'grad_norm': best.grad_norm,
                    'history': [list(h) for h in best.history]},
        'random_headings': theta_random.tolist(),
        'prop41': prop41_report(prob),
        'minima': [{'cost': m.cost, 'headings': R.wrap(m.theta).tolist(),
                    'deviation_deg':
                        np.degrees(R.deviation_from_tangential(prob, m.theta)).tolist(),
                    'starts': m.starts, 'converged': m.converged} for m in minima],
    }


def prop41_report(prob):
    """Prop. 4.1 (V = E non-increasing along (4.20)) at these parameters: holds iff phi = 0."""
    frac = R.positive_rate_fraction(prob.wheelbase, prob.eps, prob.phi)
    if prob.phi == 0.0:
        rate = change = None
    else:
        s, _, rate = R.prop41_counterexample(prob)
        # integrate (4.20) from that state for 0.1 s: theta_l = 0 is the first direction
        short = R.Readiness(**{**R._fields(prob), 'n_directions': 1, 'horizon': 0.1, 'dt': 0.01})
        _, e = R.cost_history(short, s[:, 2])
        change = float(e[-1] - e[0])
    return {'holds': prob.phi == 0.0, 'positive_heading_fraction': frac,
            'counterexample_rate': rate, 'counterexample_energy_change_0.1s': change,
            'counterexample': 'followers at x_f*, leader jumped by gamma along theta_l = 0, '
                              'headings nearly perpendicular to their energy gradient '
                              '(prop41_counterexample)'}


def prob_default_graph(prob):
    ref = G.ring_with_spokes(prob.n_followers)
    return (prob.edges.shape == ref.shape and np.array_equal(prob.edges, ref)
            and np.all(prob.weights == 1.0))


def format_text(rep):
    p = rep['parameters']
    lines = [f'{PROG}: N_f = {p["n_followers"]} followers, R = {p["radius"]:g} m, '
             f'l = {p["wheelbase"]:g} m, eps = {p["eps"]:g} m, phi = {p["phi"]:g} rad, '
             f'gamma = {p["perturbation"]:g} m, T = {p["horizon"]:g} s',
             f'graph: {p["graph"]} ({p["n_edges"]} edges); J = mean of E(x(T)) over '
             f'{p["n_directions"]} jump directions (trapezoid rule); RK4, {p["n_steps"]} steps '
             f'of {p["dt"]:.4g} s; gradient: exact discrete adjoint',
             f'descent from tangential: {rep["descent"]["iterations"]} iterations, '
             f'{rep["descent"]["reason"]}, |grad J| = {rep["descent"]["grad_norm"]:.3e}',
             'optimal headings:',
             f'  {"follower":>8} {"alpha [deg]":>12} {"heading [deg]":>14} '
             f'{"deviation [deg, + inward]":>26}']
    n = p['n_followers']
    for i, (th, dv) in enumerate(zip(rep['headings'], rep['deviation_deg'])):
        lines.append(f'  {i:>8} {360.0 * i / n:>12.2f} {math.degrees(th):>14.4f} {dv:>26.4f}')
    lines.append('readiness cost J:')
    for name, J in rep['cost'].items():
        extra = {'random': f' (seed {p["seed"]})', 'uniform': ' (theta0 = 0)',
                 'radial': ' (pointing outward)'}.get(name, '')
        lines.append(f'  {name:<11} {J:.9e}{extra}')
    p41 = rep['prop41']
    if p41['holds']:
        lines.append('Prop. 4.1: phi = 0, so dE/dt = -eta (l + eps) sum (g_i . p3_i)^2 <= 0 '
                     'along (4.20)')
    else:
        lines.append(f'Prop. 4.1 fails for phi != 0: dE/dt > 0 on '
                     f'{100 * p41["positive_heading_fraction"]:.2f}% of the headings of each '
                     f'follower; counterexample state has dE/dt = '
                     f'{p41["counterexample_rate"]:+.3e} and E rises by '
                     f'{p41["counterexample_energy_change_0.1s"]:+.3e} in 0.1 s')
    if p['restarts']:
        lines.append(f'local minima from tangential + {p["restarts"]} random starts:')
        for m in rep['minima']:
            dv = np.asarray(m['deviation_deg'])
            lines.append(f'  J = {m["cost"]:.9e}  deviation {dv.min():.2f}..{dv.max():.2f} deg  '
                         f'from {", ".join(m["starts"])}'
                         + ('' if m['converged'] else '  (not converged)'))
    lines += [f'wrote {f}' for f in rep.get('plots', [])]
    return '\n'.join(lines)


# --------------------------------------------------------------------------
# figures (matplotlib, Agg; imported lazily)
# --------------------------------------------------------------------------

def deviation_against_horizon(prob, horizons=PLOT_HORIZONS, max_iter=200):
    """Mean optimal deviation [deg] for each horizon, each descent from the tangential guess."""
    out = []
    for T in horizons:
        pT = R.with_horizon(prob, T)
        res = R.armijo_descent(pT, R.tangential_headings(pT), max_iter=max_iter)
        out.append(float(np.mean(np.degrees(R.deviation_from_tangential(pT, res.theta)))))
    return out


def make_plots(directory, prob, rep, horizons=PLOT_HORIZONS, max_iter=200):
    """Write the four PNG figures into ``directory``; returns their paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    os.makedirs(directory, exist_ok=True)
    sets = {'optimal': rep['headings'], 'tangential': R.tangential_headings(prob).tolist(),
            'uniform': R.uniform_headings(prob).tolist(), 'random': rep['random_headings']}
    colours = {'optimal': 'tab:red', 'tangential': 'tab:blue', 'uniform': 'tab:green',
               'random': 'tab:gray'}
    files = []

    def save(fig, name):
        path = os.path.join(directory, name)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)

    fig, ax = plt.subplots(figsize=(6.4, 4.4))                 # Figs. 4.3, 4.4
    for name, th in sets.items():
        u, e = R.energy_profile(prob, np.asarray(th), n_directions=72)
        ax.plot(np.degrees(u), e, color=colours[name],
                label=f'{name}: J = {rep["cost"][name]:.3e}')
    ax.set_xlabel('jump direction theta_l [deg]')
    ax.set_ylabel('E(x(T)) (4.9)')
    ax.set_title(f'Energy at T = {prob.horizon:g} s over the jump direction (Figs. 4.3-4.4)')
    ax.set_yscale('log')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, 'readiness_energy_direction.png')

    fig, ax = plt.subplots(figsize=(6.4, 4.4))                 # Fig. 4.5
    for name, th in sets.items():
        t, J = R.cost_history(prob, np.asarray(th))
        ax.plot(t, J, color=colours[name], label=name)
    ax.set_xlabel('t [s]')
    ax.set_ylabel('mean energy over the jump directions')
    ax.set_yscale('log')
    ax.set_title('Cost against time (Fig. 4.5)')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, 'readiness_cost_time.png')

    fig, ax = plt.subplots(figsize=(5.6, 5.6))                 # Fig. 4.6
    x = prob.x_star
    for i, j in prob.edges:
        ax.plot(x[[i, j], 0], x[[i, j], 1], color='0.75', lw=1, zorder=1)
    ax.plot(x[:-1, 0], x[:-1, 1], 'ko', ms=6, zorder=3)
    ax.plot([x[-1, 0]], [x[-1, 1]], 'ks', ms=8, zorder=3, label='leader')
    arrow = 0.3 * prob.radius
    for name, style in (('tangential', {'color': 'tab:blue', 'ls': '--'}),
                        ('optimal', {'color': 'tab:red', 'ls': '-'})):
        th = np.asarray(sets[name])
        for k in range(prob.n_followers):
            ax.annotate('', xy=x[k] + arrow * np.array([math.cos(th[k]), math.sin(th[k])]),
                        xytext=x[k], arrowprops=dict(arrowstyle='->', lw=1.5, **style))
        ax.plot([], [], label=name, **style)
    lim = 1.45 * prob.radius
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    dev = np.mean(rep['deviation_deg'])
    ax.set_title(f'Optimal headings, mean {dev:.2f} deg inward (Fig. 4.6)')
    ax.set_aspect('equal')
    ax.legend(fontsize=8, loc='upper right')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    save(fig, 'readiness_ring.png')

    horizons = sorted(set(horizons) | {prob.horizon})
    devs = deviation_against_horizon(prob, horizons, max_iter=max_iter)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(horizons, devs, 'o-', color='tab:red')
    ax.axhline(2.1, color='k', ls=':', label='dissertation: 2.1 deg (parameters not given)')
    ax.set_xlabel('horizon T [s]')
    ax.set_ylabel('mean deviation from tangential [deg, + inward]')
    ax.set_title('Optimal deviation against the horizon (descent from tangential)')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, 'readiness_deviation_horizon.png')
    return files


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------

def main(args=None):
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    argv = strip_ros_args(list(sys.argv if args is None else args)[1:])
    want_json = '--json' in argv
    try:
        parser = build_parser()
        ns = parser.parse_args(join_negative_values(argv, parser))
        prob = _problem(ns)
        progress = None if ns.quiet else (lambda line: sys.stderr.write(line + '\n'))
        rep = analyse(prob, restarts=ns.restarts, seed=ns.seed, max_iter=ns.max_iter,
                      progress=progress)
        if ns.plot:
            rep['plots'] = make_plots(ns.plot, prob, rep, horizons=ns.plot_horizons,
                                      max_iter=ns.max_iter)
    except SystemExit as exc:                      # --help
        return int(exc.code or 0)
    except UsageError as exc:
        return _fail(str(exc), want_json, 2)
    except OSError as exc:
        return _fail(f'--plot: {exc}', want_json, 2)
    except (ArithmeticError, FloatingPointError) as exc:
        return _fail(f'numerical failure ({exc}); please report the command line', want_json, 3)
    if want_json:
        _emit(json.dumps(rep))
    else:
        _emit(format_text(rep))
    return 0


def _emit(text):
    """Print to stdout; a closed pipe (``merlin readiness | head -1``) is not an error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def _fail(message, want_json, code):
    if want_json:
        _emit(json.dumps({'error': message}))
    sys.stderr.write(f'{PROG}: error: {message}\n')
    return code


if __name__ == '__main__':
    sys.exit(main())
