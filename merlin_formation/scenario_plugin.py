"""
The formation's plug-in for ``merlin scenario`` (:func:`merlin.sim.scenario.controller`).

What the scenario machinery of :mod:`merlin.sim` asks of a controller:
its validated scenario (:func:`from_doc`), the start-up check, the node
list, the offline run, the topics to record and to wait for, the plot of a
recording and the text form of the summary.  No rclpy here.
"""
from merlin.sim.lockstep import ACK_SUFFIX
from merlin.sim.scenario import base_topics
from merlin_formation import scenario as S
from merlin_formation.params import gain_errors
from merlin_formation.summary import format_table

from_doc = S.from_doc
node_specs = S.node_specs
#: The nodes of one real robot (``launch/robot.launch.py``): bridge, delay buffer, follower.
robot_specs = S.robot_specs
#: The executables of the ground station (``--compose`` keeps them in one process).
STATION = ('sim', 'leader', 'monitor')


def check(scn):
    """Refuse a scenario whose followers' gains are outside their stability region."""
    errors = []
    for f, cfg in scn.followers.items():
        errs, _, _ = gain_errors(cfg)
        errors += [f'{f}: {e}' for e in errs]
    if errors:
        raise S.ScenarioError(f'{scn.path.name}: ' + '; '.join(errors))


def params_file(scn, out):
    """Return the ``--params-file`` of every node: the scenario file itself."""
    return scn.path


def _desired(scn):
    return {f: (c.rho_d, c.alpha_d) for f, c in scn.followers.items()}


def run_offline(scn, duration, out, plot=True):
    """Run the offline simulator (:func:`merlin_formation.offline.simulate`); its summary."""
    from merlin_formation.offline import simulate
    res = simulate(scn, duration)
    summary = res.summary(scn)
    summary['counts'] = res.counts
    if plot:
        from merlin_formation.plots import plot_formation
        paths = {r: (res.states[r][:, 0], res.states[r][:, 1]) for r in scn.robots}
        series = {f: (res.t, res.rho[f], res.alpha[f]) for f in res.rho}
        summary['plot'] = str(plot_formation(out / 'formation.png', f'{scn.name} (offline)',
                                             paths, series, _desired(scn), scn.settle_time))
    return summary


def recorded_topics(scn):
    """``[(topic, ros type name, paced)]`` a formation run publishes."""
    out = base_topics(scn.robots)
    for lk in scn.links:
        if lk.delay is not None:    # delayed: does not keep step with the sim
            out.append((f'/{lk.follower}/leader/odom', 'nav_msgs/msg/Odometry', False))
        out.append((f'/{lk.follower}/formation', 'diagnostic_msgs/msg/DiagnosticArray', True))
    return out


def station_topics(scn):
    """Topics of the station process, which starts after the recorder matched the rest."""
    return {'/clock', '/diagnostics', f'/{scn.leader}/cmd_vel'} | {
        f'/{r}/odom' for r in scn.robots}


def durable_topics(scn):
    """Return the station's topics that are transient local in lockstep: the odometry."""
    return {f'/{r}/odom' for r in scn.robots}


def per_step_topics(scn):
    """Topics with one message per step that a complete recording holds."""
    return [f'/{lk.follower}/formation' for lk in scn.links]


def source_ack_topics(scn):
    """
    Return the ack topics of the lockstep sources (docs/lockstep.md): buffers, cameras.

    A source acks ``t_{k+1}`` once it has handled its input of step ``k``;
    the runner stops the nodes only when every source acked the step after
    the last one, so that no source's final counts miss the last input.
    """
    out = []
    for lk in scn.links:
        if lk.follower in scn.cameras:
            out.append(f'/{lk.follower}/target/pose{ACK_SUFFIX}')
        elif lk.delay is not None:
            out.append(f'/{lk.follower}/leader/odom{ACK_SUFFIX}')
    return out


def plot_bag(scn, bag, out):
    """Paths and rho/alpha over time from a recording; the plot's path."""
    from merlin_formation.plots import plot_formation
    from merlin_formation.record import formation_series, read_odometry
    odom = read_odometry(bag, scn.robots)
    series = formation_series(odom, [(lk.leader, lk.follower) for lk in scn.links])
    paths = {r: (a[:, 1], a[:, 2]) for r, a in odom.items()}
    return plot_formation(out / 'formation.png', scn.name, paths, series, _desired(scn),
                          scn.settle_time)


def add_from_bag(scn, summary, bag):
    """Add the camera links' estimates (Sec. 3.7.3) from a recording to ``summary``."""
    from merlin_formation.visual import add_camera_estimates
    add_camera_estimates(summary, scn, bag)


def format_summary(summary):
    """Return Table 3.1's form: each follower's mean +- std of rho and alpha (and cameras)."""
    text = format_table(summary['followers'], summary['settle_time'])
    if any('camera' in v for v in summary['followers'].values()):
        from merlin_formation.visual import format_camera_table
        text += '\n' + format_camera_table(summary['followers'])
    return text
