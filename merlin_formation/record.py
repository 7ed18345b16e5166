"""
Formation readers of an MCAP recording (the writer is :mod:`merlin.sim.record`); no rclpy.

:func:`read_formation` reads the followers' ``formation`` reports and
:func:`formation_series` computes the true outputs (3.1) from the recorded
odometry, for plots and the lockstep tests.
"""
from pathlib import Path

from merlin.sim.record import read_odometry, TYPESTORE  # noqa: F401 - re-exported
from merlin_formation.model import formation_outputs, State

import numpy as np
from rosbags.highlevel import AnyReader


def read_formation(path, followers, keys=('leader_stamp', 'delay')):
    """
    ``{follower: (K, 1 + len(keys)) array of t, *keys}`` from ``/<f>/formation``.

    The values are the follower's own per-step report (``repr`` floats, so
    exact); a missing or non-numeric value reads as NaN.
    """
    rows = {f: [] for f in followers}
    topics = {f'/{f}/formation': f for f in followers}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            if not m.status:
                continue
            kv = {v.key: v.value for v in m.status[0].values}
            row = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9]
            for k in keys:
                try:
                    row.append(float(kv.get(k, 'nan')))
                except ValueError:
                    row.append(float('nan'))
            rows[topics[conn.topic]].append(row)
    return {f: np.array(sorted(v)).reshape(-1, 1 + len(keys)) for f, v in rows.items()}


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
    rows = {r: [] for r in robots}
    topics = {f'/{r}/cmd_vel': r for r in robots}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            rows[topics[conn.topic]].append((
                m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.twist.linear.x,
                m.twist.angular.z, float(m.header.frame_id == 'watchdog')))
    return {r: np.array(sorted(v)).reshape(-1, 4) for r, v in rows.items()}


def read_status(path, followers):
    """``{follower: [(t, status), ...]}`` from ``/<f>/formation``, in stamp order."""
    rows = {f: [] for f in followers}
    topics = {f'/{f}/formation': f for f in followers}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            if m.status:
                kv = {v.key: v.value for v in m.status[0].values}
                rows[topics[conn.topic]].append(
                    (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, kv.get('status', '')))
    return {f: sorted(v) for f, v in rows.items()}
