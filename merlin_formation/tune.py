r"""
``merlin tune``: delay-stability analysis and gain design (Sections 3.4-3.6).

    merlin tune --delay 0.8                         # recommended P and PD gains
    merlin tune --delay 0.8 --k 1.2 --d -0.135      # check given gains
    merlin tune --internal --v-leader 0.5 --beta-leader 0.087 --rho-d 1.5 \
        --alpha-d 0.52 --wheelbase 0.25 --delay 0.8  # internal dynamics, Thm 3.6
    merlin tune --delay 0.8 --closed-loop [--k K --d D]  # measured decay of the formation
    merlin tune --delay 0.8 --closed-loop --model linear --k K --d D  # ... of (3.20) itself
    merlin tune --delay 0.8 --optimize closed-loop   # gains with the fastest measured decay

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

from merlin.argv import join_negative_values, strip_ros_args
from merlin_formation import closed_loop as CL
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
                '[--d]: a check of those gains. With --internal: the internal dynamics (Thm 3.6). '
                'With --closed-loop: the decay the formation really shows (nonlinear offline '
                'simulator). With --optimize closed-loop: the gains that decay fastest there.')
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
    cl = p.add_argument_group('closed loop (the formation simulated, not (3.20))')
    cl.add_argument('--closed-loop', action='store_true',
                    help='measure the decay rate of the gains (default: Thm 3.5 for --delay) in '
                    'the nonlinear offline simulator, beside the linear prediction')
    cl.add_argument('--optimize', choices=('closed-loop',),
                    help='search the gains with the fastest measured decay, inside (3.23) for '
                    'every delay up to --delay')
    cl.add_argument('--model', choices=('nonlinear', 'linear'), default='nonlinear',
                    help='nonlinear: the formation (follower code, delay line, (2.20)); '
                    'linear: (3.20) integrated directly (a check of the method)')
    cl.add_argument('--path', metavar='straight|circle|FILE', default='circle',
                    help="leader path and formation: 'circle' (v_formation's first link, "
                    "alpha_d = pi/4), 'straight' (alpha_d = 0) or a scenario file (its first "
                    'link); --rho-d/--alpha-d override (default circle)')
    cl.add_argument('--ts', type=float, metavar='TS',
                    help="sampling period Ts [s], 0.001 <= Ts <= 1 (default: the scenario's, 0.1)")
    cl.add_argument('--delay-min', type=float, metavar='S',
                    help='delay profile: delays drawn uniformly in [S, --delay] and held '
                    '--hold-time (default: the constant --delay)')
    cl.add_argument('--hold-time', type=float, default=2.0, metavar='H',
                    help='how long each drawn delay is held [s] (default 2)')
    cl.add_argument('--loss', type=float, default=0.0, metavar='P',
                    help='probability of losing a leader message, 0 <= P < 1 (default 0)')
    cl.add_argument('--seed', type=int, default=0, metavar='N',
                    help='seed of the delay and loss draws (default 0)')
    cl.add_argument('--initial-error', type=float, default=CL.E0, metavar='E',
                    help=f'initial error in rho [m] (default {CL.E0})')
    cl.add_argument('--fit-start', type=float, default=CL.FIT_START, metavar='T0',
                    help=f'fit window start [s] (default {CL.FIT_START:g})')
    cl.add_argument('--fit-end', type=float, default=CL.FIT_END, metavar='T1',
                    help=f'fit window end = run length [s] (default {CL.FIT_END:g})')
    cl.add_argument('--grid', type=int, default=9, metavar='N',
                    help='--optimize: N x N coarse grid in (d, kT), 2 <= N <= 41 (default 9)')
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


def _profile(v, T, ts):
    """Return the delay profile's :class:`DelayConfig` and its JSON description."""
    dly = CL.delay_profile(T, ts, v['delay_min'], v['hold_time'], v['loss'], v['seed'])
    desc = {'kind': 'constant' if dly.delay_min == dly.delay_max else 'piecewise_constant',
            'delay_min': dly.delay_min, 'delay_max': dly.delay_max,
            'effective_max': dly.effective_max, 'hold_time': dly.hold_time,
            'loss': dly.loss, 'seed': dly.seed}
    return dly, desc


def closed_loop(v, T):
    """``--closed-loop``: measured decay of ``(k, d)`` beside the rightmost root of (3.21)."""
    k, d = v['k'], v['d']
    common = {'mode': 'closed_loop', 'model': v['model'], 'gains_from': v['gains_from'],
              'initial_error': v['e0']}
    if v['model'] == 'linear':
        rep = CL.measure(None, k, d, T, model='linear', e0=v['e0'], t0=v['t0'], t1=v['t1'])
        common.update(path=None, ts=None, delay_profile={'kind': 'constant', 'delay_min': T,
                                                         'delay_max': T})
    else:
        link = v['link']
        dly, desc = _profile(v, T, link.ts)
        rep = CL.measure(link, k, d, T, delay=dly if T > 0.0 else None, e0=v['e0'],
                         t0=v['t0'], t1=v['t1'])
        common.update(path=link.name, rho_d=link.rho_d, alpha_d=link.alpha_d, ts=link.ts,
                      delay_profile=desc)
    rep = dict(rep, **common)
    rep['rightmost_root'] = _up(rep['rightmost_root'])
    rep['stable'] = rep['settles']
    return rep


def optimize(v, T):
    """``--optimize closed-loop``: the gains with the fastest measured decay, beside Thm 3.5."""
    link = v['link']
    dly, desc = _profile(v, T, link.ts)
    res = CL.optimize(link, T, grid=v['grid'], delay=dly, e0=v['e0'], t0=v['t0'], t1=v['t1'])
    opt = res['optimum']
    smaller = []
    for frac in (0.25, 0.5, 0.75):
        tau = frac * T
        dl = CL.delay_profile(tau, link.ts, None, v['hold_time'], v['loss'], v['seed'])
        m = CL.measure(link, opt['k'], opt['d'], tau, delay=dl, e0=v['e0'], t0=v['t0'],
                       t1=v['t1'], mode='pd')
        smaller.append({'delay': tau, 'effective_delay': dl.effective_max,
                        'decay_closed_loop': m['decay_closed_loop'], 'settles': m['settles'],
                        'decay_linear': m['decay_linear']})
    for key in ('optimum', 'thm_3_5', 'thm_3_4'):
        res[key]['rightmost_root'] = _up(res[key]['rightmost_root'])
    d35 = res['thm_3_5']['decay_closed_loop']
    res.update(mode='optimize', objective='closed-loop', delay=T, path=link.name,
               rho_d=link.rho_d, alpha_d=link.alpha_d, ts=link.ts, delay_profile=desc,
               initial_error=v['e0'], optimum_at_smaller_delays=smaller,
               speedup_over_thm_3_5=(opt['decay_closed_loop'] / d35
                                     if opt['decay_closed_loop'] is not None and d35 else None),
               stable=bool(opt['settles']))
    return res


# --------------------------------------------------------------------------
# text output
# --------------------------------------------------------------------------

def _rate(x):
    return 'does not settle' if x is None else f'{x:.4g} 1/s'


def _closed_loop_lines(r):
    z = r['rightmost_root']
    src = {'given': 'given', 'thm_3_5': f"Thm 3.5 for T = {r['delay']:g} s"}[r['gains_from']]
    out = [f"Closed-loop decay, k = {r['k']:.6g} 1/s, d = {r['d']:.6g} ({src}), "
           f"delay bound T = {r['delay']:g} s"]
    if r['model'] == 'linear':
        out.append(f'  model: (3.20) integrated directly (method of steps), e = '
                   f"{r['initial_error']:g} on [-T, 0]")
    else:
        p = r['delay_profile']
        prof = (f"constant {p['effective_max']:g} s" if p['kind'] == 'constant' else
                f"{p['delay_min']:g}-{p['delay_max']:g} s held {p['hold_time']:g} s")
        if p['loss']:
            prof += f", loss {p['loss']:g}"
        out.append(f"  formation: {r['path']}, rho_d {r['rho_d']:g} m, alpha_d "
                   f"{r['alpha_d']:.6g} rad, Ts {r['ts']:g} s, delay {prof}, initial error "
                   f"{r['initial_error']:g} m in rho")
    out.append(f'  linear (3.20): rightmost root {z.real:.6g}{z.imag:+.6g}j 1/s -> decay '
               f"{r['decay_linear']:.6g} 1/s")
    f = r['fit']
    out.append(f"  measured: {_rate(r['decay_closed_loop'])} (slope of log|e_rho| over "
               f"{f['window'][0]:g}-{f['window'][1]:g} s, {f['method']}, {f['points']} points"
               + (f", fitted {f['rate']:.4g} 1/s" if r['decay_closed_loop'] is None and
                  f['rate'] is not None and math.isfinite(f['rate']) else '') + ')')
    if r['ratio'] is not None:
        out.append(f"  ratio measured/linear: {r['ratio']:.4g}")
    amp = r['oscillation_amplitude']
    amp_s = 'unbounded' if amp is None or not math.isfinite(amp) else f'{amp:.3g} m'
    out.append(f"  settles: {'yes' if r['settles'] else 'NO'}; max |e_rho| over the last "
               f"{CL.TAIL:g} s: {amp_s}; saturated steps: {r['saturated_steps']}"
               + (f"; stopped steps: {r['stopped_steps']}" if r['stopped_steps'] else ''))
    return out


def _opt_line(name, r):
    return (f"  {name}: k = {r['k']:.6g} 1/s, d = {r['d']:.6g}, kT = {r['kT']:.4g} "
            f"(bound {r['kT_bound']:.4g}, margin {r['margin']:.1%}): measured "
            f"{_rate(r['decay_closed_loop'])}, linear {r['decay_linear']:.4g} 1/s")


def _optimize_lines(r):
    p = r['delay_profile']
    prof = (f"constant {p['effective_max']:g} s" if p['kind'] == 'constant' else
            f"{p['delay_min']:g}-{p['delay_max']:g} s")
    out = [f"Gains with the fastest measured decay for delays up to T = {r['delay']:g} s",
           f"  formation: {r['path']}, Ts {r['ts']:g} s, delay {prof}; {r['evaluations']} runs "
           f"({r['grid']} x {r['grid']} grid in (d, kT), {r['rounds']} refinements), kT kept "
           f"{r['margin']:.0%} inside (3.23)",
           _opt_line('optimum', r['optimum']), _opt_line('Thm 3.5', r['thm_3_5']),
           _opt_line('Thm 3.4', r['thm_3_4'])]
    if r['speedup_over_thm_3_5'] is not None:
        out.append(f"  the optimum decays {r['speedup_over_thm_3_5']:.3g} times as fast as "
                   'the Thm 3.5 gains in the formation')
    out.append('  optimum at smaller delays: ' + ', '.join(
        f"{s['effective_delay']:g} s: {_rate(s['decay_closed_loop'])}"
        for s in r['optimum_at_smaller_delays']))
    return out


def _fmt_root(z):
    return f'{z.real:.6g}{z.imag:+.6g}j 1/s'


def _fmt_d(d):
    """``d`` with 6 digits, or all of them where 6 would print the excluded ``|d| = 1``."""
    text = f'{d:.6g}'
    return repr(d) if abs(float(text)) >= 1.0 > abs(d) else text


def _gain_lines(r):
    z = r['rightmost_root']
    bound = 'pi/2' if r['equation'] == '3.15' else 'r sin(r)'
    lines = [f"  k = {r['k']:.6g} 1/s, d = {_fmt_d(r['d'])}:  kT = {r['kT']:.6g}, bound {bound} = "
             f"{r['kT_bound']:.6g} (Eq. {r['equation']})"]
    if r['k'] <= 0.0:
        lines.append('  NOT stable: k <= 0 (Thm 3.2 needs k > 0)')
    elif r['margin'] is not None:
        lines.append(f"  {'stable' if r['stable'] else 'NOT stable'}, margin {r['margin']:.1%} "
                     f"(k < {r['k_max']:.6g} 1/s at this delay; delay < {r['delay_max']:.6g} s "
                     f'at this k)')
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
        lines.append(f"  {'verified' if v['ok'] else 'NOT verified'}: "
                     f"residual {v['residual']:.1e}, "
                     f"{v['roots_right_of_supremum']} roots "
                     f"right of Re s = {z.real + v['line_offset']:.6g} (argument principle)")
    if 'warning' in r:
        lines.append('  warning: ' + r['warning'])
    return lines


def format_text(rep):
    """Human-readable report."""
    if rep['mode'] == 'closed_loop':
        return '\n'.join(_closed_loop_lines(rep))
    if rep['mode'] == 'optimize':
        return '\n'.join(_optimize_lines(rep))
    if rep['mode'] == 'recommend':
        T = rep['delay']
        out = [f'Gains for delays up to T = {T:g} s']
        out.append(f"P-type (Thm 3.4): k = e^-1/T, lambda0 = -1/T = {rep['p']['lambda0']:.6g} 1/s")
        out += _gain_lines(rep['p'])
        out.append(f'PD-type (Thm 3.5): k = 4e^-2/T, d = -e^-2, lambda0 = -2/T = '
                   f"{rep['pd']['lambda0']:.6g} 1/s")
        out += _gain_lines(rep['pd'])
        out.append('Recommended: the PD gains (for the linear loop (3.20) twice the decay rate '
                   'of the P gains; the formation itself decays slower, measure it with '
                   '--closed-loop). Both optima sit on a multiple root: a delay above T moves '
                   'the roots right quickly; check the gains with --k/--d for the real delay '
                   'bound.')
        return '\n'.join(out)
    if rep['mode'] == 'check':
        out = [f"Check for delays up to T = {rep['delay']:g} s"] + _gain_lines(rep)
        if rep['optimal_k_for_d'] is not None:
            out.append(f"  for this d the fastest k is {rep['optimal_k_for_d']:.6g} 1/s "
                       f"(lambda0 = {rep['optimal_lambda0_for_d']:.6g} 1/s, Lemma 3.2 / Thm 3.3)")
        return '\n'.join(out)
    out = [f"Internal dynamics (3.41), x = e3 - alpha_d, T = {rep['delay']:g} s",
           f"  M = {rep['M']:.6g} 1/s, N = {rep['N']:.6g} 1/s: {rep['case']}",
           f"  leader steering bound |beta_L| < {rep['steering_bound']:.6g} rad "
           '(remark (a), 3.3.2): '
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
                   f"initial function converges for T <= {rep['T_a']:.4g} s "
                   '(numerical T_a, Fig. 3.11)')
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
    if ns.closed_loop or ns.optimize:
        return _validate_closed_loop(ns, T)
    for name, default in _CL_DEFAULTS.items():
        if getattr(ns, name) != default:
            raise UsageError(f'{_opt(name)} needs --closed-loop or --optimize closed-loop')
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
        also = (' (or --closed-loop / --optimize closed-loop)'
                if used[0] in ('rho_d', 'alpha_d') else '')
        raise UsageError(f'{_opt(used[0])} needs --internal{also}')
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


_CL_DEFAULTS = {'model': 'nonlinear', 'path': 'circle', 'ts': None, 'delay_min': None,
                'hold_time': 2.0, 'loss': 0.0, 'seed': 0, 'initial_error': CL.E0,
                'fit_start': CL.FIT_START, 'fit_end': CL.FIT_END, 'grid': 9}
_NONLINEAR_ONLY = ('path', 'ts', 'delay_min', 'hold_time', 'loss', 'seed')


def _validate_closed_loop(ns, T):
    """``--closed-loop`` / ``--optimize closed-loop``: options, bounds, the link."""
    what = '--optimize closed-loop' if ns.optimize else '--closed-loop'
    if ns.closed_loop and ns.optimize:
        raise UsageError('--closed-loop and --optimize are exclusive (--optimize measures '
                         'every candidate in closed loop)')
    for bad in ('internal', 'plot'):
        if getattr(ns, bad):
            raise UsageError(f'{_opt(bad)} is not used with {what}')
    for n in ('v_leader', 'beta_leader', 'wheelbase'):
        if getattr(ns, n) is not None:
            raise UsageError(f'{_opt(n)} needs --internal')
    if ns.optimize:
        if ns.k is not None or ns.d is not None:
            raise UsageError('--k/--d are not used with --optimize (it searches them)')
        if T == 0.0:
            raise UsageError('--delay must be > 0 s for --optimize closed-loop')
        if ns.model == 'linear':
            raise UsageError('--optimize closed-loop measures the formation: --model linear '
                             'is not used (for (3.20) the optimum is Thm 3.5)')
        if not 2 <= ns.grid <= 41:
            raise UsageError(f'--grid must satisfy 2 <= N <= 41, got {ns.grid}')
    elif ns.grid != _CL_DEFAULTS['grid']:
        raise UsageError('--grid needs --optimize closed-loop')
    if T > 10.0:
        raise UsageError(f"--delay must be <= 10 s with {what} (the follower's delay_max "
                         f'range), got {T}')
    if ns.k is None:
        if ns.d is not None:
            raise UsageError('--d needs --k')
        if T == 0.0 and not ns.optimize:
            raise UsageError('--delay 0 needs --k (the default gains are Thm 3.5 for --delay)')
        k, d, _ = gains.optimal_pd(T) if T > 0.0 else (None, None, None)
        src = 'thm_3_5'
    else:
        k = _finite('--k', ns.k)
        d = 0.0 if ns.d is None else _finite('--d', ns.d)
        src = 'given'
        if not 0.0 < k <= 100.0:
            raise UsageError(f'--k must satisfy 0 < k <= 100 1/s with {what}, got {k}')
        if not -1.0 < d < 1.0:
            raise UsageError(f'--d must satisfy -1 < d < 1 (Eq. 3.23), got {d}')
    e0 = _finite('--initial-error', ns.initial_error)
    t0 = _finite('--fit-start', ns.fit_start)
    t1 = _finite('--fit-end', ns.fit_end)
    if e0 == 0.0 or abs(e0) > 10.0:
        raise UsageError(f'--initial-error must satisfy 0 < |E| <= 10 m, got {e0}')
    if not 0.0 <= t0:
        raise UsageError(f'--fit-start must be >= 0 s, got {t0}')
    if not t0 + 1.0 <= t1 <= 600.0:
        raise UsageError(f'--fit-end must satisfy --fit-start + 1 = {t0 + 1.0:g} s <= T1 <= '
                         f'600 s, got {t1}')
    vals = {'k': k, 'd': d, 'gains_from': src, 'model': ns.model, 'e0': e0, 't0': t0,
            't1': t1, 'grid': ns.grid, 'delay_min': ns.delay_min, 'hold_time': ns.hold_time,
            'loss': ns.loss, 'seed': ns.seed, 'link': None}
    if ns.model == 'linear':
        for n in _NONLINEAR_ONLY + ('rho_d', 'alpha_d'):
            if getattr(ns, n) != _CL_DEFAULTS.get(n):
                raise UsageError(f'{_opt(n)} is not used with --model linear ((3.20) has no '
                                 'path, sampling or delay profile)')
        return 'closed_loop', vals, T
    if ns.ts is not None and not 0.001 <= _finite('--ts', ns.ts) <= 1.0:
        raise UsageError(f'--ts must satisfy 0.001 <= Ts <= 1 s, got {ns.ts}')
    if ns.delay_min is not None and not 0.0 <= _finite('--delay-min', ns.delay_min) <= T:
        raise UsageError(f'--delay-min must satisfy 0 <= S <= --delay = {T:g} s, '
                         f'got {ns.delay_min}')
    if not 0.0 < _finite('--hold-time', ns.hold_time) <= 1e6:
        raise UsageError(f'--hold-time must satisfy 0 < H <= 1e6 s, got {ns.hold_time}')
    if not 0.0 <= _finite('--loss', ns.loss) < 1.0:
        raise UsageError(f'--loss must satisfy 0 <= P < 1, got {ns.loss}')
    if not 0 <= ns.seed <= 2 ** 31 - 1:
        raise UsageError(f'--seed must satisfy 0 <= N <= 2^31 - 1, got {ns.seed}')
    link = CL.with_overrides(CL.named_link(ns.path, ns.ts),
                             None if ns.rho_d is None else _finite('--rho-d', ns.rho_d),
                             None if ns.alpha_d is None else _finite('--alpha-d', ns.alpha_d))
    if not link.rho_d + min(e0, 0.0) > 0.3 or link.rho_d > 100.0:
        raise UsageError(f'--rho-d + --initial-error must stay above rho_min = 0.3 m and '
                         f'rho_d <= 100 m, got rho_d = {link.rho_d}, initial error {e0}')
    if not abs(link.alpha_d) < math.pi / 2:
        raise UsageError(f'--alpha-d must satisfy |alpha_d| < pi/2 (the leader ahead, '
                         f'Sec. 3.3.2), got {link.alpha_d}')
    vals['link'] = link
    return ('optimize' if ns.optimize else 'closed_loop'), vals, T


def main(args=None):
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    argv = strip_ros_args(list(sys.argv if args is None else args)[1:])
    want_json = '--json' in argv
    try:
        parser = build_parser()
        ns = parser.parse_args(join_negative_values(argv, parser))
        mode, vals, T = _validate(ns)
        if mode == 'closed_loop':
            rep = closed_loop(vals, T)
        elif mode == 'optimize':
            rep = optimize(vals, T)
        elif mode == 'recommend':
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
    failed = unverified(rep)
    if failed:                                     # the report is printed, but not trusted
        sys.stderr.write(f'{PROG}: error: numerical failure: the rightmost root of '
                         f'{", ".join(failed)} is NOT verified (residual or argument-principle '
                         'count); please report the command line\n')
        return 3
    return 1 if ns.fail_unstable and not rep['stable'] else 0


def unverified(rep):
    """Names of the gain reports in ``rep`` whose root verification failed (item 17)."""
    parts = [('p', rep.get('p')), ('pd', rep.get('pd'))] if rep.get('mode') == 'recommend' \
        else [('the gains', rep)]
    return [f"{name} (k = {r['k']:.6g}, d = {_fmt_d(r['d'])})" for name, r in parts
            if isinstance(r, dict) and isinstance(r.get('verification'), dict)
            and not r['verification'].get('ok', True)]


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
