"""
The formation's scenarios (Ch. 3): a leader, links and followers.

The scenario file format and what every controller shares live in
:mod:`merlin.sim.scenario`; this module turns a formation file
(``controller: formation``, the default) into its validated library configs
(:func:`from_doc`, :func:`load`), used by the offline simulator and to refuse
bad files before any process starts, and into its node list
(:func:`node_specs`), used by ``merlin scenario`` and by
``launch/scenario.launch.py`` alike.  The plug-in functions that
``merlin scenario`` calls are in :mod:`merlin_formation.scenario_plugin`.
"""
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from merlin.sim.scenario import (  # noqa: F401 - the shared file format, re-exported
    composed, config_dir, key_matches, list_scenarios, META, meta_of, node_params, NodeSpec,
    number, read, resolve, ScenarioBase, ScenarioError, unknown_keys)
from merlin_formation import params as P
from merlin_formation.control import FollowerConfig
from merlin_formation.delay import DelayConfig
from merlin_formation.model import Limits
from merlin_formation.paths import LeaderPath


@dataclass
class Link:
    leader: str
    follower: str
    delay: Optional[DelayConfig]  # None: the follower hears the leader directly


@dataclass
class Scenario(ScenarioBase):
    name: str
    path: Path
    description: str
    duration: float                 # [s] of sim time
    settle_time: float              # [s] statistics start here
    ts: float                       # [s]
    robots: List[str]
    initial: Dict[str, Tuple[float, float, float]]
    leader: str
    leader_path: LeaderPath
    links: List[Link]
    followers: Dict[str, FollowerConfig]
    limits: Limits                  # the simulated robots' geometry and (3.5)
    noise: Tuple[float, float] = (0.0, 0.0)
    noise_seed: int = 0
    cmd_timeout: float = 0.5
    doc: dict = field(default_factory=dict, repr=False)
    cameras: Dict[str, object] = field(default_factory=dict)    # follower -> CameraConfig
    relative: Dict[str, object] = field(default_factory=dict)   # follower -> RelativeConfig
    params_file: Optional[Path] = None      # what the nodes load; None: ``path``
    PLUGIN = 'merlin_formation.scenario_plugin'

    def link_of(self, follower):
        return next(lk for lk in self.links if lk.follower == follower)


def load(name_or_path):
    """Read, merge and validate a formation scenario; :class:`ScenarioError` names the problem."""
    path, doc = read(name_or_path)
    return from_doc(doc, path)


def from_doc(doc, path):
    """Validate the formation scenario ``doc`` read from ``path`` (its :class:`Scenario`)."""
    path = Path(path)
    fname = path.name
    meta = meta_of(doc)
    try:
        sim = node_params(doc, '/sim')
        robots = list(sim.get('robots') or [])
        if not robots:
            raise ScenarioError(f'{fname}: /**/sim: robots is empty')
        check_keys(doc, fname, robots)
        ts = float(sim.get('ts', 0.1))
        initial = {}
        for r in robots:
            pose = sim.get(f'{r}.initial_pose', [0.0, 0.0, 0.0])
            if len(pose) != 3:
                raise ScenarioError(f'{fname}: {r}.initial_pose = {pose} must be [x, y, theta]')
            initial[r] = tuple(float(c) for c in pose)
        leader = meta.get('leader', robots[0])
        if leader not in robots:
            raise ScenarioError(f"{fname}: leader '{leader}' is not in sim robots {robots}")
        path_cfg = P.leader_path(node_params(doc, f'/{leader}/leader'))
        links, followers = [], {}
        buffers = bool(meta.get('delay_buffers', True))
        cam_names = [str(c) for c in (meta.get('cameras') or [])]
        cameras, relative = {}, {}
        for text in meta.get('links') or []:
            lead, _, fol = str(text).partition('>')
            lead, fol = lead.strip(), fol.strip()
            for r in (lead, fol):
                if r not in robots:
                    raise ScenarioError(f"{fname}: link '{text}': robot '{r}' is not in {robots}")
            if fol in followers:
                raise ScenarioError(f"{fname}: robot '{fol}' has two leaders")
            try:
                followers[fol] = P.follower_config(node_params(doc, f'/{fol}/follower'))
                delay = (P.delay_config(node_params(doc, f'/{fol}/delay_buffer')) if buffers
                         else None)
                if delay is not None and delay.delay_max <= 0.0:
                    delay = None        # a zero-delay link is a direct link (no buffer)
                if fol in cam_names or P.relative_config(node_params(doc, f'/{fol}/follower')):
                    from merlin_formation.visual import camera_link
                    cameras[fol], relative[fol] = camera_link(doc, fol, fol in cam_names,
                                                              followers[fol], node_params, ts)
                    delay = None        # the camera is the link: no delay buffer
            except ValueError as exc:
                raise ScenarioError(f'{fname}: {fol}: {exc}') from None
            links.append(Link(lead, fol, delay))
        limits = P.limits_from(sim)
        for c in cam_names:
            if c not in followers:
                raise ScenarioError(f"{fname}: {META}.cameras: '{c}' is not a follower of links")
        _check_tree(fname, leader, links)
        return Scenario(
            name=path.stem, path=path, description=str(meta.get('description', '')),
            duration=number(meta, 'duration', 60.0, fname, low=ts),
            settle_time=number(meta, 'settle_time', 20.0, fname),
            ts=ts, robots=robots, initial=initial, leader=leader, leader_path=path_cfg,
            links=links, followers=followers, limits=limits,
            noise=(float(sim.get('noise_xy', 0.0)), float(sim.get('noise_theta', 0.0))),
            noise_seed=int(sim.get('seed', 0)), cmd_timeout=float(sim.get('cmd_timeout', 0.5)),
            doc=doc, cameras=cameras, relative=relative)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f'{fname}: {exc}') from None


#: The parameters each node that a scenario starts declares (the tables of params.py).
NODE_TABLES = {'follower': P.FOLLOWER, 'delay_buffer': P.DELAY_BUFFER, 'sim': P.SIM,
               'leader': P.LEADER, 'monitor': P.MONITOR, 'camera': P.CAMERA}
#: The keys of the ``merlin_scenario`` entry.
META_KEYS = ('controller', 'description', 'duration', 'settle_time', 'leader', 'links',
             'delay_buffers', 'cameras')


def check_keys(doc, fname, robots):
    """Refuse keys that no node of the scenario declares (see :func:`unknown_keys`)."""
    unknown_keys(doc, fname, robots, {n: [p.name for p in t] for n, t in NODE_TABLES.items()},
                 META_KEYS)


def _check_tree(fname, root, links):
    parent = {lk.follower: lk.leader for lk in links}
    if root in parent:
        raise ScenarioError(f"{fname}: the leader '{root}' cannot also be a follower")
    for f in parent:
        seen, r = set(), f
        while r in parent:
            if r in seen:
                raise ScenarioError(f"{fname}: links form a cycle through '{f}'")
            seen.add(r)
            r = parent[r]
        if r != root:
            raise ScenarioError(f"{fname}: '{f}' is not connected to the leader '{root}'")


def order(scn):
    """Followers ordered so that every leader comes before its followers."""
    done, out = {scn.leader}, []
    pending = [lk.follower for lk in scn.links]
    while pending:
        for f in list(pending):
            if scn.link_of(f).leader in done:
                out.append(f)
                done.add(f)
                pending.remove(f)
    return out


def node_specs(scn, summary_file=None, sim_overrides=(), extra_subscribers=0,
               group_buffers=0, lockstep=True, compose=0, observers=(), executor='events'):
    """
    Every node of the scenario, each to run in its own process.

    With ``group_buffers = n > 0`` the delay buffers share processes, up to
    ``n`` per process (one node per link, ``delay_buffer --link
    NS:INPUT:OUTPUT ...``), which saves a process and a DDS participant per
    link in large formations.  With ``compose = n > 0`` the nodes run
    together the way a component container runs them (``merlin compose``):
    sim, leader and monitor in one process, the followers and delay buffers
    in ``n`` more, each process with one ``executor`` (``merlin compose
    --executor``).

    The same list feeds the ``scenario`` runner and the launch file.  The
    simulator is told how many subscribers each ``odom`` topic will have
    (own controller, delay buffers or direct followers, the monitor and
    ``extra_subscribers`` such as a recorder), so that it starts the clock
    only when every node is listening.  With ``lockstep`` the followers and
    delay buffers take part in the step protocol (docs/lockstep.md) and need
    no sim time: they compute from the stamps of their inputs.  A follower
    whose leader is itself a follower (not through a camera) gets, without
    lockstep, ``leader_reports: true`` and ``leader/formation`` remapped to
    the leader's ``formation`` (docs/reliability.md; a lockstep follower
    would only count and ignore them, so it does not subscribe).
    """
    expect = dict.fromkeys(scn.robots, 1)        # the monitor
    expect[scn.leader] += 1                      # the leader node
    step = (('lockstep', True),) if lockstep else ()
    specs = [NodeSpec('leader', 'leader', f'/{scn.leader}')]
    for f in order(scn):
        lk = scn.link_of(f)
        expect[f] += 1                           # its follower node
        # leader reports only in free run: the lockstep would ignore them, and each costs a
        # DiagnosticArray delivery per step and sub-follower (docs/lockstep.md)
        reports = ((('leader/formation', f'/{lk.leader}/formation'),), (('leader_reports', True),)
                   ) if lk.leader in scn.followers and not lockstep else ((), ())
        expect[lk.leader] += 1                   # its delay buffer, camera, or the follower
        if f in scn.cameras:
            from merlin_formation.visual import camera_specs
            expect[f] += 1                       # the camera watches its own robot too
            specs += camera_specs(NodeSpec, f, lk.leader, step, lockstep)
        elif lk.delay is not None:
            specs.append(NodeSpec('delay_buffer', 'delay_buffer', f'/{f}',
                                  remappings=(('input', f'/{lk.leader}/odom'),
                                              ('output', f'/{f}/leader/odom')),
                                  parameters=step, sim_time=not lockstep))
            specs.append(NodeSpec('follower', 'follower', f'/{f}', remappings=reports[0],
                                  parameters=step + ((('leader_acked', True),) if lockstep
                                                     else ()) + reports[1],
                                  sim_time=not lockstep))
        else:
            specs.append(NodeSpec('follower', 'follower', f'/{f}',
                                  remappings=(('leader/odom', f'/{lk.leader}/odom'),)
                                  + reports[0], parameters=step + reports[1],
                                  sim_time=not lockstep))
    mon = [('robots', list(scn.robots)),
           ('links', [f'{lk.leader}>{lk.follower}' for lk in scn.links]),
           ('settle_time', scn.settle_time), ('duration', scn.duration)]
    if summary_file:
        mon.append(('summary_file', str(summary_file)))
    specs.append(NodeSpec('monitor', 'monitor', '', parameters=tuple(mon) + step))
    buffers = [s for s in specs if s.executable == 'delay_buffer']
    if group_buffers > 0 and buffers and not compose:
        specs = [s for s in specs if s.executable != 'delay_buffer']
        for i in range(0, len(buffers), group_buffers):
            group = buffers[i:i + group_buffers]
            links = tuple(a for b in group
                          for a in ('--link', f'{b.namespace}:{dict(b.remappings)["input"]}:'
                                              f'{dict(b.remappings)["output"]}'))
            # the node name stays delay_buffer: the params file's keys must match
            specs.insert(1, NodeSpec('delay_buffer', 'delay_buffer', '', arguments=links,
                                     nodes=len(group), label=f'delay_buffers{i // group_buffers}',
                                     parameters=group[0].parameters,
                                     sim_time=group[0].sim_time))
    sim_params = (('duration', scn.duration),
                  ('expect_subscribers', [expect[r] + extra_subscribers for r in scn.robots]),
                  ('lockstep', bool(lockstep)))
    if lockstep:
        sim_params += (('observers', ['/monitor'] + list(observers)),)
    sim = NodeSpec('sim', 'sim', '', parameters=sim_params + tuple(sim_overrides),
                   sim_time=False)
    specs = [sim] + specs
    if compose > 0:
        specs = composed(specs, compose, ('sim', 'leader', 'monitor'), executor)
    return specs


def robot_specs(ns, leader, delay=True, leader_reports=False):
    """
    Return the nodes of one real robot (``launch/robot.launch.py``), without ``launch``.

    ``bridge`` (the robot's odometry and commands, docs/bridge.md), the
    ``follower`` of ``leader`` and, with ``delay``, a ``delay_buffer`` on the
    leader link that delays the leader's odometry as in the MERLIN experiment
    (3.7.2).  The follower measures the delay of whatever it receives from
    the stamps (rule 4): ``delay`` on ``formation`` and ``formation/values``.
    Robots run on wall time (no ``use_sim_time``), never in lockstep.  The
    frame ids get the robot's prefix (``merlin2/odom``).  With
    ``leader_reports`` (the leader is itself a follower robot) the follower
    also reads the leader's ``formation`` report and stops while the leader
    reports that it lost its data (docs/reliability.md).  Raises
    ``ValueError`` for a bad name.
    """
    for what, name in (('ns', ns), ('leader', leader)):
        name = str(name).strip('/')
        if not name or '/' in name or not name.replace('_', 'a').isalnum():
            raise ValueError(f"{what} = '{name}' must be one robot name such as merlin2")
    ns, leader = ns.strip('/'), leader.strip('/')
    if ns == leader:
        raise ValueError(f"ns = '{ns}' and leader = '{leader}': a robot cannot follow itself")
    frames = (('frame_id', f'{ns}/odom'), ('child_frame_id', f'{ns}/base_link'))
    specs = [NodeSpec('bridge', 'bridge', f'/{ns}', parameters=frames, sim_time=False)]
    remap, params = ((('leader/formation', f'/{leader}/formation'),),
                     (('leader_reports', True),)) if leader_reports else ((), ())
    if delay:
        specs.append(NodeSpec('delay_buffer', 'delay_buffer', f'/{ns}',
                              remappings=(('input', f'/{leader}/odom'),
                                          ('output', f'/{ns}/leader/odom')), sim_time=False))
        specs.append(NodeSpec('follower', 'follower', f'/{ns}', remappings=remap,
                              parameters=params, sim_time=False))
    else:
        specs.append(NodeSpec('follower', 'follower', f'/{ns}',
                              remappings=(('leader/odom', f'/{leader}/odom'),) + remap,
                              parameters=params, sim_time=False))
    return specs
