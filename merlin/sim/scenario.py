"""
Scenario files: one YAML that is both a ROS 2 params file and a scenario.

A scenario file is an ordinary ``--params-file`` for every node (keys like
``/**/follower`` or ``/merlin2/follower`` with ``ros__parameters``) plus a
``merlin_scenario`` entry, which no node is named after, that says which
controller runs (``controller: formation``, the default, or ``convoy``),
which robots exist, how long to run and when the run has settled.

This module holds what every controller shares: finding and reading files,
matching keys to nodes as rcl does, refusing unknown keys, the process list
(:class:`NodeSpec`) and its composition.  A controller package plugs in
through the ``merlin.scenario_controllers`` entry point group (see
:func:`controller`): it turns the file into its validated scenario, its node
list, its offline run, its summary and its plots.
"""
from dataclasses import dataclass
import fnmatch
from importlib import metadata
import os
from pathlib import Path
import sys
from typing import Tuple

import yaml

META = 'merlin_scenario'


class ScenarioError(ValueError):
    """A scenario file is unusable; the message names the file, key and bound."""


def config_dir():
    """Where the shipped scenario files live (ROS share dir, venv share dir or source)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('merlin')) / 'config')
    except Exception:  # noqa: BLE001 - not a ROS install, or merlin not in the index
        pass
    candidates.append(Path(sys.prefix) / 'share' / 'merlin' / 'config')
    candidates.append(Path(__file__).resolve().parents[2] / 'config')
    for c in candidates:
        if c.is_dir() and any(c.glob('*.yaml')):
            return c
    return candidates[-1]


def list_scenarios():
    """``{name: description}`` of the shipped scenario files."""
    out = {}
    for f in sorted(config_dir().glob('*.yaml')):
        try:
            doc = yaml.safe_load(f.read_text())
        except yaml.YAMLError:
            continue
        if isinstance(doc, dict) and META in doc:
            out[f.stem] = (doc[META].get('ros__parameters') or {}).get('description', '')
    return out


def resolve(name_or_path):
    """Path of a scenario given by shipped name (``v_formation``) or file path."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') or os.sep in str(name_or_path):
        if not p.is_file():
            raise ScenarioError(f'scenario file {name_or_path} does not exist')
        return p.resolve()
    f = config_dir() / f'{name_or_path}.yaml'
    if not f.is_file():
        names = ', '.join(list_scenarios()) or 'none found'
        raise ScenarioError(f"no scenario named '{name_or_path}' (shipped: {names})")
    return f


def key_matches(key, fqn):
    """Match a params-file key to a node name as rcl does (``/**``, ``/*``, exact)."""
    key = key if key.startswith('/') else '/' + key
    if key == fqn:
        return True
    if '*' not in key:
        return False
    if key == '/**':
        return True
    if key.startswith('/**/'):
        tail = key[4:]
        return fnmatch.fnmatchcase(fqn.rsplit('/', 1)[-1], tail) or \
            fnmatch.fnmatchcase(fqn, '/*/' + tail) or fnmatch.fnmatchcase(fqn, '/' + tail)
    return fnmatch.fnmatchcase(fqn, key) and fqn.count('/') == key.count('/')


def _flatten(d, prefix=''):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


def node_params(doc, fqn):
    """Parameters a node with fully qualified name ``fqn`` gets from ``doc`` (file order)."""
    out = {}
    for key, body in doc.items():
        if key == META or not isinstance(body, dict):
            continue
        if key_matches(str(key), fqn):
            out.update(_flatten(body.get('ros__parameters') or {}))
    return out


def number(meta, key, default, fname, low=0.0):
    v = meta.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= low:
        raise ScenarioError(f'{fname}: {META}.{key} = {v!r} must be a number >= {low}')
    return float(v)


def _unknown(fname, where, key, known):
    import difflib
    close = difflib.get_close_matches(key, sorted(known), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ''
    return ScenarioError(f"{fname}: {where}: unknown parameter '{key}'{hint}")


#: The entry point group where controller packages register their scenario plug-in.
GROUP = 'merlin.scenario_controllers'
#: The executables of a formation's ground station (overridden by a plug-in's ``STATION``).
STATION = ('sim', 'leader', 'monitor')


def base_topics(robots):
    """
    ``[(topic, ros type name, paced)]`` that every scenario publishes.

    ``paced`` topics carry one message per sim step and set the pace of the
    lockstep observer (the recorder); the 1 Hz diagnostics do not.
    """
    out = [('/clock', 'rosgraph_msgs/msg/Clock', True),
           ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', False)]
    for r in robots:
        out.append((f'/{r}/odom', 'nav_msgs/msg/Odometry', True))
        out.append((f'/{r}/cmd_vel', 'geometry_msgs/msg/TwistStamped', True))
    return out


def controllers():
    """``{name: entry point}`` of the installed scenario controllers."""
    return {ep.name: ep for ep in metadata.entry_points(group=GROUP)}


def controller(name):
    """
    Return the plug-in module of controller ``name`` (``formation``, ``convoy``).

    A plug-in module provides ``from_doc(doc, path)`` (the validated
    scenario; it has ``name``, ``path``, ``duration``, ``ts``, ``robots``
    and ``controller``), ``check(scn)``, ``node_specs(scn, **options)``,
    ``run_offline(scn, duration, out, plot)``, ``recorded_topics(scn)``,
    ``per_step_topics(scn)``, ``source_ack_topics(scn)``, ``station_topics(scn)``,
    ``plot_bag(scn, bag, out)`` and ``format_summary(summary)``; optionally
    ``durable_topics(scn)``: the station's topics that are transient local in
    lockstep (the recorder reads them so, and paces on them; see
    :class:`merlin.sim.recorder.Recorder`).
    """
    eps = controllers()
    if name not in eps:
        raise ScenarioError(f"{META}.controller = '{name}' is not one of "
                            f"{', '.join(sorted(eps)) or 'none installed'}")
    return eps[name].load()


def read(name_or_path):
    """``(path, doc)`` of a scenario file; :class:`ScenarioError` if it is not one."""
    path = resolve(name_or_path)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{path.name}: not valid YAML: {exc}') from None
    if not isinstance(doc, dict) or META not in doc:
        raise ScenarioError(f'{path.name}: no {META} entry; see config/v_formation.yaml')
    return path, doc


def meta_of(doc):
    """Return the ``ros__parameters`` of the ``merlin_scenario`` entry."""
    return doc[META].get('ros__parameters') or {}


def load(name_or_path):
    """Read and validate a scenario of any controller; :class:`ScenarioError` names the problem."""
    path, doc = read(name_or_path)
    name = str(meta_of(doc).get('controller', 'formation'))
    return controller(name).from_doc(doc, path)


def unknown_keys(doc, fname, robots, tables, meta_keys, rcl_params=('use_sim_time',),
                 per_robot=('sim', ('initial_pose',))):
    """
    Refuse keys that no node of the scenario declares, with a "did you mean" hint.

    ``tables`` maps each node name a scenario starts to the names it
    declares.  A section for one of them (``/**/follower``,
    ``/merlin2/delay_buffer``, ...) may set only that node's parameters,
    rcl's ``use_sim_time`` and, for the node ``per_robot[0]``,
    ``<robot>.<name>`` of a listed robot; a shared section (``/**``,
    ``/**/*``) those of any scenario node.  Sections of other nodes (a
    bridge, ...) are not checked.
    """
    meta = meta_of(doc)
    for key in meta:
        if key not in meta_keys:
            raise _unknown(fname, META, key, meta_keys)
    robot_node, robot_keys = per_robot

    def known(node):
        names = set(rcl_params)
        for n, t in tables.items():
            if node is None or n == node:
                names |= set(t)
        if node in (None, robot_node):
            names |= {f'{r}.{k}' for r in robots for k in robot_keys}
        return names

    for key, body in doc.items():
        if key == META or not isinstance(body, dict):
            continue
        node = str(key).rstrip('/').rsplit('/', 1)[-1]
        if '*' in node:
            node = None
        elif node not in tables:
            continue
        names = known(node)
        for name in _flatten(body.get('ros__parameters') or {}):
            if name not in names:
                raise _unknown(fname, key, name, names)


@dataclass(frozen=True)
class NodeSpec:
    """One process to start: ``ros2 run merlin <executable>`` with these arguments."""

    executable: str
    name: str
    namespace: str
    remappings: Tuple[Tuple[str, str], ...] = ()
    parameters: Tuple[Tuple[str, object], ...] = ()
    arguments: Tuple[str, ...] = ()      # program arguments before --ros-args
    nodes: int = 1                       # nodes in the process (delay_buffer --link ...)
    label: str = ''                      # log name, when namespace + name do not tell
    sim_time: bool = True                # run on /clock (use_sim_time)
    executor: str = ''                   # compose: --executor (merlin.compose.EXECUTORS)

    def ros_args(self, params_file, use_sim_time=True):
        """
        Arguments, then ``--ros-args ...``; the simulator itself never uses sim time.

        A ``compose`` spec holds its node specs in ``arguments``; its
        arguments are ``--node EXECUTABLE ARGS...`` for each of them.
        """
        if self.executable == 'compose':
            return (['--executor', self.executor] if self.executor else []) + [
                a for spec in self.arguments
                for a in ['--node', spec.executable] + spec.ros_args(params_file, use_sim_time)]
        use_sim_time = use_sim_time and self.sim_time and self.executable != 'sim'
        args = list(self.arguments) + ['--ros-args', '-r', f'__node:={self.name}']
        if self.namespace:
            args += ['-r', f'__ns:={self.namespace}']
        args += ['--params-file', str(params_file)]
        for src, dst in self.remappings:
            args += ['-r', f'{src}:={dst}']
        params = list(self.parameters)
        if use_sim_time:
            params.append(('use_sim_time', True))
        for k, v in params:
            args += ['-p', f'{k}:={_param_text(v)}']
        return args


def _param_text(v):
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_param_text(x) for x in v) + ']'
    if isinstance(v, str):
        return f"'{v}'" if v == '' else v
    return repr(v)


def composed(specs, n, station=STATION, executor=''):
    """
    Group the specs into ``merlin compose`` processes: the station, then ``n`` for the rest.

    ``station`` names the executables of the ground station (the sim, the
    leader or target, the monitor).  The nodes of one namespace (a link's
    delay buffer and follower, say) stay in the same process.  Each process
    spins its nodes with ``executor`` (``''``: compose's default).

    """
    station = [s for s in specs if s.executable in station]
    rest = [s for s in specs if s not in station]
    by_ns = {}
    for s in rest:
        by_ns.setdefault(s.namespace, []).append(s)
    groups = [station] + [[s for ns in list(by_ns)[i::n] for s in by_ns[ns]] for i in range(n)]
    return [NodeSpec('compose', 'compose', '', arguments=tuple(g), nodes=len(g),
                     label=f'compose{i}', executor=executor) for i, g in enumerate(groups) if g]


def write_summary(path, summary):
    """
    Write a run's summary as JSON to ``path`` (the one writer of ``summary.json``).

    Written to a temporary file first and renamed: a reader (the runner
    waiting for the monitor) never sees half a file.
    """
    import json
    path = str(path)
    tmp = path + '.tmp'
    with open(tmp, 'w') as fh:
        json.dump(summary, fh, indent=2)
    os.replace(tmp, path)
    return summary


class ScenarioBase:
    """
    What ``merlin scenario`` reads of any controller's scenario (a dataclass mixin).

    The dataclass has ``name``, ``path``, ``duration`` [s], ``ts`` [s],
    ``robots`` and ``params_file`` (what the nodes load; ``None`` means the
    scenario file itself); :attr:`PLUGIN` names the plug-in module.
    """

    PLUGIN = ''

    def __post_init__(self):
        if self.params_file is None:
            self.params_file = self.path

    @property
    def controller(self):
        """Return the plug-in module that ``merlin scenario`` calls (:attr:`PLUGIN`)."""
        import importlib
        return importlib.import_module(self.PLUGIN)
