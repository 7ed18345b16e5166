"""
The convoy's plug-in for ``merlin scenario`` (:func:`merlin.sim.scenario.controller`).

The same interface as :mod:`merlin_formation.scenario_plugin`: the validated
scenario, the node list, the offline run, the topics to record and to wait
for, the plot of a recording and the text form of the summary.  No rclpy.
"""
import json
import math

from merlin.sim.scenario import base_topics
from merlin_convoy import scenario as S

from_doc = S.from_doc
node_specs = S.node_specs
with_options = S.with_options
STATION = S.STATION


def check(scn):
    """Start-up checks beyond the parameter ranges (done when loading): none needed."""
    return None


def params_file(scn, out):
    """Write the params file with the drawn poses and the ring (``out/params.yaml``)."""
    return S.write_params(scn, out)


def summary_of(robots, settle, res, counts=None):
    """
    Return the summary of docs/convoy.md for a run's :class:`~merlin_convoy.offline.Result`.

    The offline simulator and the ``convoy_monitor`` of a DDS run both call it.
    """
    from merlin_convoy.offline import summarize
    s = summarize(res, settle=settle)
    s['agents'] = {r: s['agents'][str(i)] for i, r in enumerate(robots)}
    if counts is not None:
        for r, c in counts.items():
            s['agents'][r]['counts'] = c
    s['duration'] = float(res.t[-1])
    s['samples'] = int(res.t.size)
    s['spacing_final'] = float(res.spacing_error[-1])
    s['radial_final_max'] = float(abs(res.radial_error[-1]).max())
    from merlin_convoy.offline import _json_safe
    return _json_safe(s)


def run_offline(scn, duration, out, plot=True):
    """Run the offline simulator (:func:`merlin_convoy.sim.simulate`); return its summary."""
    from merlin_convoy import offline as off
    if scn.offline_case is not None:
        summary, res = off.run_case(scn.offline_case, agents=len(scn.robots), seed=scn.seed,
                                    duration=duration)
        summary = off._json_safe(summary)
    else:
        from merlin_convoy.sim import simulate
        res, counts = simulate(scn, duration)
        summary = summary_of(scn.robots, scn.settle, res, counts)
    if plot and res is not None:
        off.plot(res, out / 'convoy.png', f'{scn.name} (offline)')
        summary['plot'] = str(out / 'convoy.png')
    return summary


def recorded_topics(scn):
    """``[(topic, ros type name, paced)]`` a convoy run publishes."""
    out = base_topics(scn.robots)
    out += [('/target/odom', 'nav_msgs/msg/Odometry', True),
            ('/target/radius', 'geometry_msgs/msg/Vector3Stamped', True)]
    for r in scn.robots:
        # gamma goes out every comm_every steps only: it does not set the pace
        out.append((f'/{r}/convoy/gamma', 'geometry_msgs/msg/Vector3Stamped',
                    scn.agents[r].comm_every == 1))
        out.append((f'/{r}/convoy', 'diagnostic_msgs/msg/DiagnosticArray', True))
    return out


def station_topics(scn):
    """Topics of the station process (sim, target, monitor)."""
    return {'/clock', '/diagnostics', '/target/odom', '/target/radius'} | {
        f'/{r}/odom' for r in scn.robots}


def durable_topics(scn):
    """Return the station's topics that are transient local in lockstep: odom, target."""
    return {'/target/odom', '/target/radius'} | {f'/{r}/odom' for r in scn.robots}


def per_step_topics(scn):
    """Topics with one message per step that a complete recording holds."""
    return [f'/{r}/convoy' for r in scn.robots]


def source_ack_topics(scn):
    """Return the lockstep sources' ack topics: none (a convoy's agents read the sim)."""
    return []


def plot_bag(scn, bag, out):
    """Paths, radial and spacing errors from a recording; the plot's path."""
    from merlin.sim.record import read_odometry
    from merlin_convoy.offline import plot
    from merlin_convoy.sim import result_of
    import numpy as np
    odom = read_odometry(bag, scn.robots + ['target'])
    n = min(len(odom[r]) for r in odom)
    X = np.stack([odom[r][:n, 1] for r in scn.robots], axis=1)
    Y = np.stack([odom[r][:n, 2] for r in scn.robots], axis=1)
    TH = np.stack([odom[r][:n, 3] for r in scn.robots], axis=1)
    V = np.stack([odom[r][:n, 4] for r in scn.robots], axis=1)
    OM = np.stack([odom[r][:n, 5] for r in scn.robots], axis=1)
    C = odom['target'][:n, 1:3]
    R = np.array([scn.schedule.r(t) for t in odom['target'][:n, 0]])
    # the steering the odometry implies, beta = atan(l omega / v) (for the plot only)
    B = np.where(np.abs(V) > 1e-3, np.arctan(scn.limits.wheelbase * OM / np.where(
        np.abs(V) > 1e-3, V, 1.0)), 0.0)
    res = result_of(odom['target'][:n, 0], X, Y, TH, V, B, OM, C, R,
                    np.full_like(V, np.nan), scn.ts, scn.schedule.phase_starts())
    plot(res, out / 'convoy.png', scn.name)
    return out / 'convoy.png'


def format_summary(summary):
    """Return the convoy metrics as a short table (lengths in m, angles in deg)."""
    if 'radial_rms' not in summary:
        return json.dumps(summary, indent=2)
    deg = 180.0 / math.pi

    def f(x, scale=1.0, fmt='.3f'):
        return 'n/a' if x is None else format(x * scale, fmt)
    lines = [f"radial error RMS {f(summary['radial_rms'])} m, max {f(summary['radial_max'])} m "
             f"(settled windows {summary['windows']})",
             f"spacing error max {f(summary['spacing_max'], deg, '.2f')} deg",
             f"min inter-vehicle distance {f(summary['min_distance'])} m",
             f"control effort {f(summary['effort'], 1.0, '.2f')}",
             f"{'agent':<12}{'radial RMS [m]':>16}{'effort':>10}{'|beta| max [rad]':>18}"]
    for r, a in summary['agents'].items():
        lines.append(f"{r:<12}{f(a['radial_rms']):>16}{f(a['effort'], 1.0, '.2f'):>10}"
                     f"{f(a['beta_max_abs']):>18}")
    return '\n'.join(lines)
