"""
The convoy's scenarios (Ch. 5): a virtual target, a ring of agents, a schedule.

A convoy scenario file (``merlin_scenario.controller: convoy``) is, like a
formation file, a ROS 2 params file for every node (``/**/convoy_agent``,
``/**/target``, ``/**/sim``, ...) plus the ``merlin_scenario`` entry.  The
entry says how many agents ride on the ring (``agents``), how they start
(``placement``: ``jitter`` = balanced angles each moved by up to ``jitter *
pi / N``, ``random`` = uniform angles at least ``min_gap`` apart, or
``given`` = the sim's ``<robot>.initial_pose``), with which ``seed``, and,
for the cases that have no cars (Kuramoto deployment, joining, the
centralized planning cases of 5.5.1), which offline case runs
(``offline_case``).

:func:`from_doc` validates it into a :class:`ConvoyScenario`;
:func:`params_file` writes the params file the nodes load, with the drawn
initial poses and every agent's ring neighbours; :func:`node_specs` lists the
processes.  No rclpy.
"""
from dataclasses import dataclass, field, replace
import math
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from merlin.sim import params as SP
from merlin.sim.model import Limits
from merlin.sim.scenario import (composed, meta_of, node_params, NodeSpec, number,
                                 ScenarioBase, ScenarioError, unknown_keys)
from merlin_convoy import params as CP
from merlin_convoy.agent import AgentConfig
from merlin_convoy.model import on_circle, Schedule
import yaml

#: Keys of the ``merlin_scenario`` entry of a convoy file.
META_KEYS = ('controller', 'description', 'duration', 'agents', 'robots', 'placement', 'seed',
             'jitter', 'min_gap', 'radius0', 'settle', 'offline_case', 'headings',
             'heading_deviation')
PLACEMENTS = ('jitter', 'random', 'given')
#: Cases of :func:`merlin_convoy.offline.run_case` that run offline only (no cars, or a
#: centralized plan).
OFFLINE_CASES = ('deploy', 'join', 'centralized_static', 'centralized_shrink',
                 'centralized_moving')
NODE_TABLES = {'convoy_agent': CP.AGENT, 'target': CP.TARGET, 'sim': SP.SIM,
               'convoy_monitor': CP.MONITOR}
STATION = ('sim', 'target', 'convoy_monitor')


@dataclass
class ConvoyScenario(ScenarioBase):
    """A validated convoy scenario (see the module docstring)."""

    name: str
    path: Path
    description: str
    duration: float                       # [s] of sim time
    ts: float                             # [s] sim and control step
    robots: List[str]                     # the agents in ring order (CCW)
    initial: Dict[str, Tuple[float, float, float]]
    schedule: Schedule
    agents: Dict[str, AgentConfig]
    limits: Limits
    settle: float = 5.0                   # [s] a window starts this long after a phase start
    seed: int = 0
    offline_case: Optional[str] = None
    doc: dict = field(default_factory=dict, repr=False)
    params_file: Optional[Path] = None
    PLUGIN = 'merlin_convoy.scenario_plugin'

    def neighbours(self, robot):
        """``(ahead, behind)`` of ``robot`` on the ring (CCW order of :attr:`robots`)."""
        i = self.robots.index(robot)
        n = len(self.robots)
        return self.robots[(i + 1) % n], self.robots[(i - 1) % n]

    @property
    def offline_only(self):
        """Why the scenario runs with ``--offline`` only, or ``None``."""
        if self.offline_case is None:
            return None
        return (f"offline_case '{self.offline_case}' has no cars to run as nodes (Kuramoto "
                'phases, or a centralized plan): use --offline')


def _placement(meta, fname, n, sched, seed, sim, robots):
    from merlin_convoy.offline import initial_angles
    kind = meta.get('placement', 'jitter')
    if kind not in PLACEMENTS:
        raise ScenarioError(f"{fname}: merlin_scenario.placement = '{kind}' is not one of "
                            f"{', '.join(PLACEMENTS)}")
    if kind == 'given':
        out = {}
        for r in robots:
            pose = sim.get(f'{r}.initial_pose')
            if pose is None or len(pose) != 3:
                raise ScenarioError(f'{fname}: placement given: {r}.initial_pose = {pose} must '
                                    'be [x, y, theta]')
            out[r] = tuple(float(c) for c in pose)
        return out
    jitter = number(meta, 'jitter', 0.5, fname) if kind == 'jitter' else None
    if jitter is not None and not jitter < 1.0:
        raise ScenarioError(f'{fname}: merlin_scenario.jitter = {jitter} must be < 1')
    min_gap = number(meta, 'min_gap', min(0.2, math.pi / n), fname)
    if kind == 'random' and not 0.0 < min_gap < 2.0 * math.pi / n:
        raise ScenarioError(f'{fname}: merlin_scenario.min_gap = {min_gap} must lie in '
                            f'(0, 2 pi / N = {2.0 * math.pi / n:.4f}) rad')
    angles = initial_angles(n, seed, min_gap, jitter)
    r0 = number(meta, 'radius0', sched.r0, fname)
    x, y, th = on_circle(angles, r0, sched.c(0.0))
    return {r: (float(x[i]), float(y[i]), float(th[i])) for i, r in enumerate(robots)}


def _headings(meta, fname, initial, robots, sched, wheelbase):
    """
    Apply ``merlin_scenario.headings`` to the initial poses (issue 9).

    ``tangential`` (default) keeps the poses; ``uniform`` sets every heading
    to 0 (Fig. 4.4); ``readiness`` turns each car from tangential by Ch. 4's
    optimal deviation (positive inward), ``heading_deviation`` [rad] if given
    (one value or one per agent), else
    :func:`merlin_convoy.offline.readiness_deviation` for this N, initial
    radius and wheelbase.
    """
    from merlin_convoy import offline as off
    kind = meta.get('headings', 'tangential')
    if kind not in off.HEADINGS:
        raise ScenarioError(f"{fname}: merlin_scenario.headings = '{kind}' is not one of "
                            f"{', '.join(off.HEADINGS)}")
    dev = meta.get('heading_deviation')
    if dev is not None and kind != 'readiness':
        raise ScenarioError(f'{fname}: heading_deviation is only used with headings: readiness')
    if kind == 'tangential':
        return initial
    c = sched.c(0.0)
    ang = [math.atan2(initial[r][1] - c[1], initial[r][0] - c[0]) for r in robots]
    if kind == 'uniform':
        th = [0.0] * len(robots)
    else:
        r0 = math.hypot(initial[robots[0]][0] - c[0], initial[robots[0]][1] - c[1])
        if dev is None:
            dev = off.readiness_deviation(len(robots), r0, wheelbase)
        try:
            dev = off._check_deviation(dev, len(robots), kind)
        except ValueError as exc:
            raise ScenarioError(f'{fname}: {exc}') from None
        th = [a + 0.5 * math.pi + d for a, d in zip(ang, dev)]        # positive inward
    return {r: (initial[r][0], initial[r][1], float(th[i])) for i, r in enumerate(robots)}


def from_doc(doc, path, seed=None, agents=None):
    """Validate the convoy scenario ``doc`` read from ``path`` (a :class:`ConvoyScenario`)."""
    path = Path(path)
    fname = path.name
    meta = meta_of(doc)
    try:
        n = int(agents if agents is not None else meta.get('agents', 4))
        if n < 3:
            raise ScenarioError(f'{fname}: agents = {n} must be >= 3 (a ring)')
        seed = int(seed if seed is not None else meta.get('seed', 0))
        if seed < 0:
            raise ScenarioError(f'{fname}: seed = {seed} must be >= 0')
        robots = [str(r) for r in (meta.get('robots') or [])] or \
            [f'merlin{i + 1}' for i in range(n)]
        if agents is not None and meta.get('robots'):
            robots = [f'merlin{i + 1}' for i in range(n)]
        if len(robots) != n:
            raise ScenarioError(f'{fname}: robots = {robots} must name agents = {n} robots')
        unknown_keys(doc, fname, robots, {k: [p.name for p in t] for k, t in
                                          NODE_TABLES.items()}, META_KEYS)
        case = meta.get('offline_case')
        if case is not None and case not in OFFLINE_CASES:
            raise ScenarioError(f"{fname}: offline_case = '{case}' is not one of "
                                f"{', '.join(OFFLINE_CASES)}")
        sim = node_params(doc, '/sim')
        ts = float(sim.get('ts', 0.1))
        sched = CP.schedule(node_params(doc, '/target'))
        cfgs = {}
        for r in robots:
            try:
                cfgs[r] = CP.agent_config(node_params(doc, f'/{r}/convoy_agent'))
            except ValueError as exc:
                raise ScenarioError(f'{fname}: {r}: {exc}') from None
            if cfgs[r].ts != ts and case is None:
                raise ScenarioError(f'{fname}: {r}: convoy_agent ts = {cfgs[r].ts} s must equal '
                                    f'the sim ts = {ts} s (rates are counted in sim steps)')
        initial = _placement(meta, fname, n, sched, seed, sim, robots)
        initial = _headings(meta, fname, initial, robots, sched,
                            cfgs[robots[0]].params.wheelbase)
        return ConvoyScenario(
            name=path.stem, path=path, description=str(meta.get('description', '')),
            duration=number(meta, 'duration', 60.0, fname, low=ts), ts=ts, robots=robots,
            initial=initial, schedule=sched, agents=cfgs, limits=SP.limits_from(sim),
            settle=number(meta, 'settle', 5.0, fname), seed=seed, offline_case=case, doc=doc)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f'{fname}: {exc}') from None


def with_options(scn, seed=None, agents=None):
    """Return the same scenario with ``--seed`` and ``--agents`` applied."""
    out = from_doc(scn.doc, scn.path, seed=seed, agents=agents)
    return replace(out, params_file=None) if scn.params_file == scn.path else out


def params_doc(scn):
    """
    Return the params file of every node: the scenario file plus what the run decided.

    Appended after the file's own keys (rcl applies later keys last): the
    sim's robots and initial poses, every agent's neighbours and ``agents``.
    """
    doc = dict(scn.doc)
    sim = {'robots': list(scn.robots)}
    for r in scn.robots:
        sim[r] = {'initial_pose': [float(c) for c in scn.initial[r]]}
    doc['/sim'] = {'ros__parameters': sim}
    for r in scn.robots:
        ahead, behind = scn.neighbours(r)
        doc[f'/{r}/convoy_agent'] = {'ros__parameters': dict(
            (doc.get(f'/{r}/convoy_agent') or {}).get('ros__parameters') or {},
            ahead=ahead, behind=behind, agents=len(scn.robots))}
    return doc


def write_params(scn, out):
    """Write :func:`params_doc` to ``out/params.yaml``; return its path."""
    path = Path(out) / 'params.yaml'
    path.write_text('# written by merlin scenario from ' + str(scn.path) + '\n'
                    + yaml.safe_dump(params_doc(scn), sort_keys=False))
    return path.resolve()


def node_specs(scn, summary_file=None, sim_overrides=(), extra_subscribers=0, group_buffers=0,
               lockstep=True, compose=0, observers=(), executor='events'):
    """
    Every node of a convoy scenario, each in its own process (or composed).

    The sim (the agents' cars), the ``target`` (paced in lockstep by the
    first agent's odometry), one ``convoy_agent`` per robot and the
    ``convoy_monitor``.  ``group_buffers`` has no effect (no delay buffers).
    """
    if scn.offline_case is not None:
        raise ScenarioError(f"{scn.name}: offline_case '{scn.offline_case}' runs with "
                            '--offline only (no cars, or a centralized plan)')
    step = (('lockstep', True),) if lockstep else ()
    first = scn.robots[0]
    expect = dict.fromkeys(scn.robots, 4)     # own agent, its two neighbours, the monitor
    if lockstep:
        expect[first] += 1                    # the target's tick
    specs = [NodeSpec('target', 'target', '/target',
                      remappings=(('tick', f'/{first}/odom'),), parameters=step,
                      sim_time=not lockstep)]
    for r in scn.robots:
        specs.append(NodeSpec('convoy_agent', 'convoy_agent', f'/{r}',
                              remappings=(('target/odom', '/target/odom'),
                                          ('target/radius', '/target/radius')),
                              parameters=step, sim_time=not lockstep))
    lim = scn.limits
    mon = (('robots', list(scn.robots)), ('duration', scn.duration), ('settle', scn.settle),
           ('phase_starts', [float(s) for s in scn.schedule.phase_starts()]),
           ('wheelbase', lim.wheelbase), ('v_max', lim.v_max), ('beta_max', lim.beta_max))
    if summary_file:
        mon += (('summary_file', str(summary_file)),)
    specs.append(NodeSpec('convoy_monitor', 'convoy_monitor', '', parameters=mon + step))
    sim_params = (('duration', scn.duration),
                  ('expect_subscribers', [expect[r] + extra_subscribers for r in scn.robots]),
                  ('lockstep', bool(lockstep)))
    if lockstep:
        sim_params += (('observers', ['/convoy_monitor'] + list(observers)),)
    specs = [NodeSpec('sim', 'sim', '', parameters=sim_params + tuple(sim_overrides),
                      sim_time=False)] + specs
    if compose > 0:
        specs = composed(specs, compose, STATION, executor)
    return specs
