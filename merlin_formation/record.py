"""
Formation readers of an MCAP recording (the writer is :mod:`merlin.sim.record`); no rclpy.

:func:`read_formation` reads the followers' ``formation`` reports and
:func:`formation_series` computes the true outputs (3.1) from the recorded
odometry, for plots and the lockstep tests.
"""
from merlin.sim.record import read_odometry, read_rows, stamp_of, TYPESTORE  # noqa: F401
from merlin_formation.model import formation_outputs, State

import numpy as np


def read_formation(path, followers, keys=('leader_stamp', 'delay')):
    """
    ``{follower: (K, 1 + len(keys)) array of t, *keys}`` from ``/<f>/formation``.

    The values are the follower's own per-step report (``repr`` floats, so
    exact); a missing or non-numeric value reads as NaN.
    """
    def row(m):
        if not m.status:
            return None
        kv = {v.key: v.value for v in m.status[0].values}
        return (stamp_of(m),) + tuple(_number(kv.get(k, 'nan')) for k in keys)
    rows = read_rows(path, {f'/{f}/formation': f for f in followers}, row)
    return {f: np.array(v).reshape(-1, 1 + len(keys)) for f, v in rows.items()}


def _number(text):
    try:
        return float(text)
    except ValueError:
        return float('nan')


def formation_series(odom, links):
    """Compute the true ``(t, rho, alpha)`` per follower from odometry at equal stamps (3.1)."""
    out = {}
    for lead, fol in links:
        lt = {round(row[0], 6): row for row in odom[lead]}
        t, rho, alpha = [], [], []
        for row in odom[fol]:
            lr = lt.get(round(row[0], 6))
            if lr is None:
                continue
            r, a, _ = formation_outputs(State(*lr), State(*row))
            t.append(row[0])
            rho.append(r)
            alpha.append(a)
        out[fol] = (np.array(t), np.array(rho), np.array(alpha))
    return out


def read_commands(path, robots):
    """
    ``{robot: (K, 4) array of t, v, omega, watchdog}`` from ``/<robot>/cmd_vel``.

    ``watchdog`` is 1 for a watchdog's stop (``frame_id: watchdog``), else 0;
    rows are in stamp order.
    """
    rows = read_rows(path, {f'/{r}/cmd_vel': r for r in robots},
                     lambda m: (stamp_of(m), m.twist.linear.x, m.twist.angular.z,
                                float(m.header.frame_id == 'watchdog')))
    return {r: np.array(v).reshape(-1, 4) for r, v in rows.items()}


def read_status(path, followers):
    """``{follower: [(t, status), ...]}`` from ``/<f>/formation``, in stamp order."""
    def row(m):
        if not m.status:
            return None
        return stamp_of(m), {v.key: v.value for v in m.status[0].values}.get('status', '')
    return read_rows(path, {f'/{f}/formation': f for f in followers}, row)
