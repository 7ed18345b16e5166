"""Formation statistics in the form of Table 3.1 (mean +- std after settling)."""
import math

import numpy as np


def summarize(t, rho, alpha, settle_time, rho_d, alpha_d):
    """
    Mean and standard deviation of ``rho`` [m] and ``alpha`` [rad] for ``t >= settle_time``.

    Returns
    -------
    dict
        ``rho_mean, rho_std, alpha_mean, alpha_std, rho_d, alpha_d`` (m, rad)
        and ``samples``, the number of samples used.  With no samples the
        statistics are ``nan``.

    """
    t = np.asarray(t, dtype=float)
    mask = t >= settle_time
    r = np.asarray(rho, dtype=float)[mask]
    a = np.asarray(alpha, dtype=float)[mask]
    # bearing statistics around alpha_d, so a wrap at +-pi does not split them
    a = alpha_d + (a - alpha_d + math.pi) % (2 * math.pi) - math.pi
    n = int(r.size)
    nan = float('nan')
    return {'rho_mean': float(r.mean()) if n else nan, 'rho_std': float(r.std()) if n else nan,
            'alpha_mean': float(a.mean()) if n else nan,
            'alpha_std': float(a.std()) if n else nan,
            'rho_d': float(rho_d), 'alpha_d': float(alpha_d), 'samples': n}


def format_table(followers, settle_time):
    """Plain-text table like Table 3.1: rho in m, alpha in deg, mean +- std."""
    lines = [f'Formation after t >= {settle_time:g} s (mean +- std)',
             f'{"follower":<12} {"rho [m]":>20} {"rho_d":>7} {"alpha [deg]":>20} {"alpha_d":>8}'
             f' {"n":>6}']
    for name, s in followers.items():
        lines.append(f'{name:<12} {s["rho_mean"]:>11.4f} +- {s["rho_std"]:<6.4f}'
                     f' {s["rho_d"]:>7.3f} {math.degrees(s["alpha_mean"]):>11.3f} +- '
                     f'{math.degrees(s["alpha_std"]):<6.3f} {math.degrees(s["alpha_d"]):>8.2f}'
                     f' {s["samples"]:>6d}')
    return '\n'.join(lines)
