"""``merlin tune``: delay-stability analysis and gain design (Sections 3.4-3.6).

    merlin tune --delay 0.8                         # recommended P and PD gains
    merlin tune --delay 0.8 --k 1.2 --d -0.135      # check given gains
    merlin tune --internal --v-leader 0.5 --beta-leader 0.087 --rho-d 1.5 \\
        --alpha-d 0.52 --wheelbase 0.25 --delay 0.8  # internal dynamics, Thm 3.6

On a ROS install the same program is ``ros2 run merlin tune ...``.  Every
call takes ``--json`` (one JSON object on stdout) and ``--plot DIR`` (PNG
figures like Figs. 3.7-3.11).  Exit codes: 0 done, 1 not stable with
``--fail-unstable``, 2 bad input (one clear line on stderr, no traceback),
3 numerical failure of a root finder (a bug: please report the command).
"""
import argparse
import json
import math
import os
import sys

from merlin_formation import gains
from merlin_formation import stability as S

PROG = 'merlin tune'

class UsageError(Exception):
    """Bad command-line input; the message names the option and the bound."""


class _Parser(argparse.ArgumentParser):
    """Raises :class:`UsageError` instead of exiting; records the options that take a value."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.value_options = set()

    def add_argument(self, *args, **kw):
        action = super().add_argument(*args, **kw)
        if action.nargs is None:                   # one value (not store_true, not --help)
            self.value_options.update(action.option_strings)
        return action

    def error(self, message):
        raise UsageError(message)


def build_parser():
    p = _Parser(prog=PROG, description='Delay-stability analysis and gain design for the '
                'delay-compensated formation controller (dissertation Sections 3.4-3.6).',
                epilog='Without --k: recommended P and PD gains for the delay bound. With --k '
                '[--d]: a check of those gains. With --internal: the internal dynamics (Thm 3.6).')
    p.add_argument('--delay', type=float, required=True, metavar='T',
                   help='delay bound T [s] (> 0 for recommendations, >= 0 otherwise)')
    p.add_argument('--k', type=float, metavar='K', help='proportional gain k [1/s] to check')
    p.add_argument('--d', type=float, metavar='D',
                   help='derivative gain d [-] to check, -1 < d < 1 (default 0: P-type)')
    p.add_argument('--internal', action='store_true',
                   help='analyse the internal dynamics (3.41) instead of gains')
    p.add_argument('--v-leader', type=float, metavar='V', help='leader speed v_L [m/s], != 0')
    p.add_argument('--beta-leader', type=float, metavar='B',
                   help='leader steering angle beta_L [rad], |beta_L| < pi/2')
    p.add_argument('--rho-d', type=float, metavar='R', help='desired separation rho_d [m], > 0')
    p.add_argument('--alpha-d', type=float, metavar='A',
                   help='desired bearing alpha_d [rad], |alpha_d| < pi/2')
    p.add_argument('--wheelbase', type=float, metavar='L', help='wheelbase l [m], > 0')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--plot', metavar='DIR', help='write PNG figures (Figs. 3.7-3.10, or 3.11 '
                   'with --internal) into DIR')
    p.add_argument('--fail-unstable', action='store_true',
                   help='exit with code 1 when the result is not stable')
    return p


# --------------------------------------------------------------------------
# reports (plain dicts, JSON-ready after _clean)
# --------------------------------------------------------------------------

def _clean(obj):
    """Complex -> ``[re, im]``, non-finite floats -> ``None``, recursively."""
    if isinstance(obj, complex):
        return [_clean(obj.real), _clean(obj.imag)]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, 'item'):                      # numpy scalars
        return _clean(obj.item())
    return obj


def _up(z):
    z = complex(z)
    return complex(z.real, abs(z.imag))


def gain_report(k, d, T):
    """Everything ``merlin tune`` says about one gain pair ``(k, d)`` for the delay ``T``."""
    mg = S.margins(k, d, T)
    if T > 0.0:
        rep = S.verify_rightmost(k, d, T, count=4)
        root = rep.rightmost
        extra = {'supremum_attained': rep.attained, 'multiplicity': rep.multiplicity,
                 'chain_abscissa': rep.chain_abscissa,
                 'dominant_roots': [_up(z) for z in rep.roots],
                 'verification': {'residual': rep.residual, 'roots_right_of_supremum': rep.n_right,
                                  'line_offset': rep.margin, 'ok': rep.verified}}
    else:
        root = S.rightmost_root(k, d, T)
        extra = {'supremum_attained': True, 'multiplicity': 1, 'chain_abscissa': None,
                 'dominant_roots': [root], 'verification': None}
    stable = bool(mg.in_region and root.real < 0.0)
    out = {'k': k, 'd': d, 'delay': T, 'kT': mg.kT, 'kT_bound': mg.kT_bound,
           'equation': '3.15' if d == 0.0 else '3.23', 'stable': stable,
           'margin': mg.relative if math.isfinite(mg.relative) else None,
           'k_max': mg.k_max, 'delay_max': mg.delay_max,
           'rightmost_root': _up(root),
           'time_constant': -1.0 / root.real if root.real < 0.0 else None,
           'damping': -root.real / abs(root) if root != 0 else None,
           'oscillatory': abs(root.imag) > 1e-9}
    out.update(extra)
    if mg.in_region != (root.real < 0.0):
        out['warning'] = ('closed-form region and rightmost root disagree: the point is on the '
                          'stability boundary to numerical precision')
    return out


def recommend(T):
    """Optimal P (Thm 3.4) and PD (Thm 3.5) gains for the delay bound ``T``."""
    k_p, lam_p = gains.optimal_p(T)
    k_pd, d_pd, lam_pd = gains.optimal_pd(T)
    p = gain_report(k_p, 0.0, T)
    p.update(theorem='3.4', lambda0=lam_p)
    pd = gain_report(k_pd, d_pd, T)
    pd.update(theorem='3.5', lambda0=lam_pd)
    return {'mode': 'recommend', 'delay': T, 'recommended': 'pd', 'p': p, 'pd': pd,
            'stable': pd['stable'], 'rightmost_root': pd['rightmost_root']}


def check(k, d, T):
    """Check of given gains ``(k, d)`` for the delay bound ``T``."""
    rep = gain_report(k, d, T)
    if d != 0.0:
        k_opt, lam = S.optimal_k(d, T) if T > 0.0 else (None, None)
    else:
        k_opt, lam = gains.optimal_p(T) if T > 0.0 else (None, None)
    rep.update(mode='check', optimal_k_for_d=k_opt, optimal_lambda0_for_d=lam)
    return rep


def internal(v_leader, beta_leader, rho_d, alpha_d, wheelbase, T):
    """Thm 3.6 for one formation: ``M``, ``N``, equilibria, steering bound, ``T_a``."""
    M, N = S.internal_coefficients(v_leader, beta_leader, rho_d, alpha_d, wheelbase)
    case, eqs = S.internal_equilibria(M, N, T)
    bound = S.leader_steering_bound(rho_d, alpha_d, wheelbase)
    att = S.attraction_delay(M, N)
    stable_eqs = [e for e in eqs if e.stability == 'stable']
    best = min(eqs, key=lambda e: e.rightmost_root.real, default=None)
    C = math.copysign(T * math.sqrt(M * M - N * N), M) if case == '|M|>|N|' else None  # Eq. (3.42)
    return {
        'mode': 'internal', 'delay': T, 'M': M, 'N': N, 'case': case, 'C': C,
        'equilibria': [{'name': e.name, 'x': e.x, 'heading_offset': S.heading_offset(e.x),
                        'stability': e.stability, 'slope': e.slope,
                        'rightmost_root': _up(e.rightmost_root)} for e in eqs],
        'steering_bound': bound, 'steering_ok': abs(beta_leader) < bound,
        'T_local': att.T_local if att else None, 'T_a': att.T_a if att else None,
        'globally_attracting': bool(att and stable_eqs and T <= att.T_a),
        'stable': bool(stable_eqs),
        'rightmost_root': _up(best.rightmost_root) if best else None}


# --------------------------------------------------------------------------
# text output
# --------------------------------------------------------------------------

def _fmt_root(z):
    return f'{z.real:.6g}{z.imag:+.6g}j 1/s'


def _gain_lines(r):
    z = r['rightmost_root']
    bound = 'pi/2' if r['equation'] == '3.15' else 'r sin(r)'
    lines = [f"  k = {r['k']:.6g} 1/s, d = {r['d']:.6g}:  kT = {r['kT']:.6g}, bound {bound} = "
             f"{r['kT_bound']:.6g} (Eq. {r['equation']})"]
    if r['k'] <= 0.0:
        lines.append('  NOT stable: k <= 0 (Thm 3.2 needs k > 0)')
    elif r['margin'] is not None:
        lines.append(f"  {'stable' if r['stable'] else 'NOT stable'}, margin {r['margin']:.1%} "
                     f"(k < {r['k_max']:.6g} 1/s at this delay; delay < {r['delay_max']:.6g} s "
                     f"at this k)")
    else:
        lines.append('  NOT stable: |d| >= 1')
    note = '' if r['supremum_attained'] else ' (supremum of the neutral chain ln|d|/T)'
    if r['multiplicity'] > 1:
        note = f" (multiplicity {r['multiplicity']})"
    lines.append(f'  rightmost root {_fmt_root(z)}{note}')
    if r['time_constant'] is not None:
        lines.append(f"  time constant {r['time_constant']:.4g} s, damping {r['damping']:.4g}, "
                     f"{'oscillatory' if r['oscillatory'] else 'not oscillatory'}")
    v = r['verification']
    if v is not None:
        lines.append(f"  verified: residual {v['residual']:.1e}, {v['roots_right_of_supremum']} roots "
                     f"right of Re s = {z.real + v['line_offset']:.6g} (argument principle)")
    if 'warning' in r:
        lines.append('  warning: ' + r['warning'])
    return lines


def format_text(rep):
    """Human-readable report."""
    if rep['mode'] == 'recommend':
        T = rep['delay']
        out = [f'Gains for delays up to T = {T:g} s']
        out.append(f"P-type (Thm 3.4): k = e^-1/T, lambda0 = -1/T = {rep['p']['lambda0']:.6g} 1/s")
        out += _gain_lines(rep['p'])
        out.append(f"PD-type (Thm 3.5): k = 4e^-2/T, d = -e^-2, lambda0 = -2/T = "
                   f"{rep['pd']['lambda0']:.6g} 1/s")
        out += _gain_lines(rep['pd'])
        out.append('Recommended: the PD gains (twice the decay rate of the P gains). Both optima '
                   'sit on a multiple root: a delay above T moves the roots right quickly; '
                   'check the gains with --k/--d for the real delay bound.')
        return '\n'.join(out)
    if rep['mode'] == 'check':
        out = [f"Check for delays up to T = {rep['delay']:g} s"] + _gain_lines(rep)
        if rep['optimal_k_for_d'] is not None:
            out.append(f"  for this d the fastest k is {rep['optimal_k_for_d']:.6g} 1/s "
                       f"(lambda0 = {rep['optimal_lambda0_for_d']:.6g} 1/s, Lemma 3.2 / Thm 3.3)")
        return '\n'.join(out)
    out = [f"Internal dynamics (3.41), x = e3 - alpha_d, T = {rep['delay']:g} s",
           f"  M = {rep['M']:.6g} 1/s, N = {rep['N']:.6g} 1/s: {rep['case']}",
           f"  leader steering bound |beta_L| < {rep['steering_bound']:.6g} rad (remark (a), 3.3.2): "
           f"{'ok' if rep['steering_ok'] else 'VIOLATED'}"]
    if rep['C'] is not None:
        out.append(f"  C = sgn(M) T sqrt(M^2 - N^2) = {rep['C']:.6g} (3.42)")
    for e in rep['equilibria']:
        out.append(f"  {e['name']} = {e['x']:.6g} rad: {e['stability']}, linearization root "
                   f"{_fmt_root(e['rightmost_root'])}, heading offset theta_F - theta_L = "
                   f"{e['heading_offset']:.6g} rad")
    if not rep['equilibria']:
        out.append('  no equilibrium: the follower heading drifts (|M| < |N|)')
    if rep['T_a'] is not None:
        out.append(f"  local stability for T < {rep['T_local']:.6g} s (Thm 3.6); every constant "
                   f"initial function converges for T <= {rep['T_a']:.4g} s (numerical T_a, Fig. 3.11)")
    out.append(f"  at T = {rep['delay']:g} s: {'stable' if rep['stable'] else 'NOT stable'}"
               + (', globally attracting' if rep['globally_attracting'] else ''))
    return '\n'.join(out)


# --------------------------------------------------------------------------
# input checks with option names
# --------------------------------------------------------------------------

def _finite(opt, x):
    if x is None:
        raise UsageError(f'{opt} is required')
    if not math.isfinite(x):
        raise UsageError(f'{opt} must be a finite number, got {x}')
    return x


def _opt(name):
    return '--' + name.replace('_', '-')


def _validate(ns):
    T = _finite('--delay', ns.delay)
    if T < 0.0:
        raise UsageError(f'--delay must be >= 0 s, got {T}')
    internal_opts = ('v_leader', 'beta_leader', 'rho_d', 'alpha_d', 'wheelbase')
    if ns.internal:
        if ns.k is not None or ns.d is not None:
            raise UsageError('--k/--d are not used with --internal')
        vals = {n: _finite(_opt(n), getattr(ns, n)) for n in internal_opts}
        try:                                       # the library checks the ranges
            S.internal_coefficients(**vals)
        except ValueError as exc:
            msg = str(exc)
            for n in internal_opts:
                msg = msg.replace(n, _opt(n))
            raise UsageError(msg) from None
        return 'internal', vals, T
    used = [n for n in internal_opts if getattr(ns, n) is not None]
    if used:
        raise UsageError(f'{_opt(used[0])} needs --internal')
    if ns.k is None:
        if ns.d is not None:
            raise UsageError('--d needs --k')
        if T == 0.0:
            raise UsageError('--delay must be > 0 s to recommend gains (optimal k = e^-1/T)')
        return 'recommend', {}, T
    k = _finite('--k', ns.k)
    d = 0.0 if ns.d is None else _finite('--d', ns.d)
    if not -1.0 < d < 1.0:
        raise UsageError(f'--d must satisfy -1 < d < 1 (Eq. 3.23), got {d}')
    return 'check', {'k': k, 'd': d}, T


def _join_negative_values(argv, parser):
    """``--d -1e-3`` -> ``--d=-1e-3``.

    argparse takes only ``-1`` / ``-0.5``-like tokens for negative numbers;
    ``-1e-3``, ``-inf`` or ``-nan`` after an option would be read as an
    unknown option ("expected one argument").
    """
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in parser.value_options and i + 1 < len(argv) and argv[i + 1].startswith('-'):
            try:
                float(argv[i + 1])
            except ValueError:
                pass
            else:
                out.append(f'{a}={argv[i + 1]}')
                i += 2
                continue
        out.append(a)
        i += 1
    return out


def _strip_ros_args(argv):
    """Drop ``--ros-args ... [--]`` (``ros2 run`` may pass them; this is not a node)."""
    out, skip = [], False
    for a in argv:
        if a == '--ros-args':
            skip = True
        elif skip and a == '--':
            skip = False
        elif not skip:
            out.append(a)
    return out


def main(args=None):
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    argv = _strip_ros_args(list(sys.argv if args is None else args)[1:])
    want_json = '--json' in argv
    try:
        parser = build_parser()
        ns = parser.parse_args(_join_negative_values(argv, parser))
        mode, vals, T = _validate(ns)
        if mode == 'recommend':
            rep = recommend(T)
        elif mode == 'check':
            rep = check(vals['k'], vals['d'], T)
        else:
            rep = internal(T=T, **vals)
        if ns.plot:
            from merlin_formation import tune_plots  # lazy: matplotlib
            if mode == 'internal':
                files = tune_plots.internal_figures(ns.plot, rep['M'], rep['N'])
            elif mode == 'recommend':
                files = tune_plots.gain_figures(ns.plot, T, rep['pd']['k'], rep['pd']['d'],
                                                k_p=rep['p']['k'])
            else:
                files = tune_plots.gain_figures(ns.plot, max(T, 1e-3), vals['k'], vals['d'])
            rep['plots'] = [str(f) for f in files]
    except SystemExit as exc:                      # --help
        return int(exc.code or 0)
    except (UsageError, ValueError, OSError) as exc:
        return _fail(str(exc), want_json, 2)
    except ArithmeticError as exc:                 # a root finder gave up: not the user's fault
        return _fail(f'numerical failure ({exc}); please report the command line', want_json, 3)
    if want_json:
        _emit(json.dumps(_clean(rep)))
    else:
        _emit('\n'.join([format_text(rep)] + [f'wrote {f}' for f in rep.get('plots', [])]))
    return 1 if ns.fail_unstable and not rep['stable'] else 0


def _emit(text):
    """Print to stdout; a closed pipe (``merlin tune ... | head -1``) is not an error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit


def _fail(message, want_json, code):
    if want_json:
        _emit(json.dumps({'error': message}))
    sys.stderr.write(f'{PROG}: error: {message}\n')
    return code


if __name__ == '__main__':
    sys.exit(main())
