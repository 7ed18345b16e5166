"""
``merlin sros2_policy SCENARIO``: the SROS2 access-control policy of a scenario.

DDS Security (SROS2) gives every process a signed identity (an *enclave*)
and a signed list of the topics it may publish and subscribe to; with
``ROS_SECURITY_STRATEGY=Enforce`` nothing else is allowed.  This module
writes that list, in SROS2's policy format 0.2.0 (``ros2 security
generate_artifacts -p`` / ``create_permission`` turn it into the DDS
permission files), for the nodes :func:`node_specs` of a scenario would
start (docs/security.md, "DDS security (SROS2)"):

* one enclave per robot, ``/merlin/<robot>``, holding every node in the
  robot's namespace: its controller (``follower``, ``convoy_agent``, or
  the ``leader`` of the formation's leader robot), its ``delay_buffer`` and
  ``camera``: what would run on that robot;
* one enclave per shared node of the station, ``/merlin/station/<node>``:
  ``sim``, ``target``, ``monitor`` / ``convoy_monitor``;
* the enclave :data:`OPERATOR` of ``merlin param`` (``ros2 run merlin
  param``), which may call the parameter services of every node (live
  tuning, docs/tune.md), and nothing else.

Each node's topics come from :data:`INTERFACES`, a static table of what
each executable publishes and subscribes to (as its code creates them),
resolved with the node's namespace, name, remappings and parameters the way
rcl resolves them.  Not from a running graph: ``test/test_sros2_policy.py``
compares the two.  Every node also gets what rclpy creates for any node
(:data:`NODE_TOPICS`, :data:`NODE_SERVICES`): without them a node cannot
even start under ``Enforce``, since DDS refuses to create a reader or
writer that the permissions do not grant.

``merlin sros2_policy SCENARIO --commands`` prints instead each node's
``ros2 run merlin ...`` line (the runner's arguments) with its ``--enclave``;
``merlin sros2_policy --robot merlin2 --leader merlin1`` writes the enclave
of one real robot (the nodes of ``launch/robot.launch.py``: bridge, delay
buffer, follower).

Pure: no rclpy, no lxml; the XML is written with the standard library.
"""
import argparse
from dataclasses import dataclass
import importlib
from pathlib import Path
import sys
import tempfile
from typing import Callable, Optional, Tuple
from xml.etree import ElementTree as ET

import yaml

#: The SROS2 policy format this module writes (sros2/policy/schemas/policy.xsd).
POLICY_VERSION = '0.2.0'
#: Root of every enclave path.
ROOT = '/merlin'
#: Enclaves of the station's shared nodes live below this.
STATION = ROOT + '/station'
#: The enclave of ``merlin param`` (hidden node ``/_merlin_param``).
OPERATOR = STATION + '/operator'
OPERATOR_NODE = ('/', '_merlin_param')

#: What rclpy creates for every node (Jazzy): the log and the parameter events.
NODE_TOPICS = (('pub', '/rosout'), ('pub', '/parameter_events'))
#: The parameter services of every node (``ros2 param`` / ``merlin param`` call them).
PARAMETER_SERVICES = ('~/describe_parameters', '~/get_parameter_types', '~/get_parameters',
                      '~/list_parameters', '~/set_parameters', '~/set_parameters_atomically')
#: Every service a node serves: the parameter services and Jazzy's type description.
NODE_SERVICES = PARAMETER_SERVICES + ('~/get_type_description',)
#: A lockstep source's ack topic is its data topic (resolved) plus this (merlin.sim.lockstep).
ACK = '/lockstep_ack'
#: The lockstep observers' progress topic (merlin.sim.lockstep.OBSERVED_TOPIC).
OBSERVED = '/lockstep/observed'


@dataclass(frozen=True)
class Endpoint:
    """
    One row of :data:`INTERFACES`: a topic an executable publishes or subscribes to.

    ``name`` is the name in the node's code, relative or absolute, with
    ``{x}`` for each element ``x`` of the list :attr:`each` returns (the
    robots of the sim, the neighbours of an agent); ``suffix`` is appended
    after the name is resolved and remapped (the lockstep acks:
    ``resolve_topic_name(name) + '/lockstep_ack'``); ``when`` says whether
    the node creates it, from the node's parameter values; ``note``
    documents the condition (printed in docs/security.md).
    """

    kind: str                                           # 'pub' or 'sub'
    name: str
    when: Optional[Callable[[dict], bool]] = None
    note: str = ''
    each: Optional[Callable[[dict], list]] = None
    suffix: str = ''


def _lockstep(v):
    return bool(v.get('lockstep'))


def _robots(v):
    return [str(r) for r in v.get('robots') or [] if str(r)]


def _link_followers(v):
    return [str(lk).split('>', 1)[1].strip() for lk in v.get('links') or [] if '>' in str(lk)]


def _neighbours(v):
    return [str(v[k]) for k in ('ahead', 'behind') if str(v.get(k) or '')]


def _relative(v):
    return v.get('source') == 'relative'


def _twist_topic(v):
    return _relative(v) and v.get('target_speed') == 'topic'


E = Endpoint
#: executable -> every topic it may create (what its node's ``__init__`` creates).  The
#: names are those of the code; :func:`interface` resolves them for one node.
INTERFACES = {
    'sim': (
        E('pub', '/{x}/odom', each=_robots, note='per robot of `robots`'),
        E('sub', '/{x}/cmd_vel', each=_robots, note='per robot of `robots`'),
        E('pub', '/clock', lambda v: bool(v.get('publish_clock')), '`publish_clock`'),
        E('pub', '/diagnostics'),
        E('sub', OBSERVED, lambda v: _lockstep(v) and any(v.get('observers') or []),
          '`lockstep` and `observers`'),
    ),
    'leader': (
        E('pub', 'cmd_vel'),
        E('sub', 'odom'),
        E('sub', 'teleop/cmd_vel'),
    ),
    'follower': (
        E('pub', 'cmd_vel'),
        E('pub', 'formation'),
        E('pub', 'formation/values'),
        E('pub', '/diagnostics'),
        E('pub', '/formation_markers'),
        E('pub', '/tf', note='where tf2_msgs is importable: a ROS install'),
        E('sub', 'odom'),
        E('sub', 'leader/odom', lambda v: not _relative(v), '`source: leader`'),
        E('sub', 'leader/odom', lambda v: not _relative(v) and _lockstep(v)
          and v.get('leader_acked'), '`source: leader`, `lockstep`, `leader_acked`', suffix=ACK),
        E('sub', 'leader/formation', lambda v: bool(v.get('leader_reports')),
          '`leader_reports`'),
        E('sub', 'target/pose', _relative, '`source: relative`'),
        E('sub', 'target/pose', lambda v: _relative(v) and _lockstep(v) and v.get('leader_acked'),
          '`source: relative`, `lockstep`, `leader_acked`', suffix=ACK),
        E('sub', 'target/twist', _twist_topic, '`source: relative`, `target_speed: topic`'),
        E('sub', 'target/twist', lambda v: _twist_topic(v) and _lockstep(v),
          '`source: relative`, `target_speed: topic`, `lockstep`', suffix=ACK),
    ),
    'delay_buffer': (
        E('pub', 'output'),
        E('pub', 'output', _lockstep, '`lockstep`', suffix=ACK),
        E('pub', '/diagnostics'),
        E('sub', 'input'),
        E('sub', '/clock', lambda v: not _lockstep(v) and v.get('use_sim_time'),
          'not `lockstep`, `use_sim_time`'),
    ),
    'camera': (
        E('pub', 'target/pose'),
        E('pub', 'target/pose', _lockstep, '`lockstep`', suffix=ACK),
        E('pub', 'target/twist', lambda v: bool(v.get('publish_twist')), '`publish_twist`'),
        E('pub', 'target/twist', lambda v: bool(v.get('publish_twist')) and _lockstep(v),
          '`publish_twist`, `lockstep`', suffix=ACK),
        E('pub', '/diagnostics'),
        E('sub', 'target/odom'),
        E('sub', 'odom'),
    ),
    'monitor': (
        E('sub', '/{x}/odom', each=_robots, note='per robot of `robots`'),
        E('sub', '/{x}/formation', each=_link_followers, note='per follower of `links`'),
        E('pub', OBSERVED, _lockstep, '`lockstep`'),
    ),
    'convoy_agent': (
        E('pub', 'cmd_vel'),
        E('pub', 'convoy/gamma'),
        E('pub', 'convoy'),
        E('sub', 'odom'),
        E('sub', 'target/odom'),
        E('sub', 'target/radius'),
        E('sub', '/{x}/odom', each=_neighbours, note='per ring neighbour, `ahead` and `behind`'),
        E('sub', '/{x}/convoy/gamma', each=_neighbours,
          note='per ring neighbour, `ahead` and `behind`'),
    ),
    'target': (
        E('pub', 'odom'),
        E('pub', 'radius'),
        E('sub', 'tick', _lockstep, '`lockstep`'),
    ),
    'bridge': (                         # a real robot's link (launch/robot.launch.py)
        E('pub', 'odom'),
        E('pub', '/diagnostics'),
        E('sub', 'cmd_vel'),
        E('sub', 'estop'),
    ),
    'convoy_monitor': (
        E('sub', '/{x}/odom', each=_robots, note='per robot of `robots`'),
        E('sub', '/{x}/cmd_vel', each=_robots, note='per robot of `robots`'),
        E('sub', '/{x}/convoy', each=_robots, note='per robot of `robots`'),
        E('sub', '/target/odom'),
        E('sub', '/target/radius'),
        E('pub', OBSERVED, _lockstep, '`lockstep`'),
    ),
}
del E


def interfaces_table():
    """
    Return :data:`INTERFACES` as a markdown table (docs/security.md holds it, a test checks).

    Names as in the code (relative ones resolve in the node's namespace,
    after its remappings); each conditional row says when, and ``{x}``
    what it is repeated for.
    """
    def cell(rows):
        out = []
        for r in rows:
            name = f'`{r.name}`' + (f' + `{r.suffix}`' if r.suffix else '')
            out.append(name + (f' ({r.note})' if r.note else ''))
        return '<br>'.join(out) or '-'
    lines = ['| executable | publishes | subscribes to |', '|---|---|---|']
    for exe, rows in INTERFACES.items():
        lines.append(f'| `{exe}` | {cell(r for r in rows if r.kind == "pub")} | '
                     f'{cell(r for r in rows if r.kind == "sub")} |')
    return '\n'.join(lines) + '\n'


#: executable -> its parameter table (``module:attribute``): the defaults the conditions
#: read.  An executable whose topics depend on no parameter needs none (``bridge``).
PARAM_TABLES = {
    'sim': 'merlin.sim.params:SIM',
    'leader': 'merlin_formation.params:LEADER',
    'follower': 'merlin_formation.params:FOLLOWER',
    'delay_buffer': 'merlin_formation.params:DELAY_BUFFER',
    'camera': 'merlin_formation.params:CAMERA',
    'monitor': 'merlin_formation.params:MONITOR',
    'convoy_agent': 'merlin_convoy.params:AGENT',
    'target': 'merlin_convoy.params:TARGET',
    'convoy_monitor': 'merlin_convoy.params:MONITOR',
}

#: Granted for a ROS install, not created in a venv (tf2_msgs is not on PyPI).
ROS_INSTALL_ONLY = ('/tf',)

#: The executables that drive a robot: the only ones granted to publish its ``cmd_vel``.
CONTROLLERS = ('follower', 'convoy_agent', 'leader')


class PolicyError(ValueError):
    """A scenario's nodes cannot be given a policy; the message names the node and why."""


@dataclass(frozen=True)
class NodeInterface:
    """What one node may do: fully qualified topic and service names."""

    enclave: str
    namespace: str                  # '/' for the root namespace
    name: str
    executable: str
    publish: Tuple[str, ...]
    subscribe: Tuple[str, ...]
    reply: Tuple[str, ...]          # services it serves
    request: Tuple[str, ...] = ()   # services it calls

    @property
    def fqn(self):
        """Return the fully qualified node name (``/merlin2/follower``)."""
        return self.namespace.rstrip('/') + '/' + self.name


def expand(name, namespace, node):
    """
    Fully qualified ``name`` of a node ``node`` in ``namespace``, as rcl expands it.

    ``/x`` stays, ``~/x`` is ``<ns>/<node>/x``, ``x`` is ``<ns>/x``.
    """
    ns = namespace.rstrip('/')
    if name.startswith('/'):
        return name
    if name == '~' or name.startswith('~/'):
        return f'{ns}/{node}{name[1:]}'
    return f'{ns}/{name}'


def resolve(name, namespace, node, remappings=()):
    """
    Expand ``name`` and apply the first remapping rule that matches (rcl's order).

    Both sides of a rule ``src:=dst`` are expanded in the node's namespace
    before they are compared, as ``rcl_remap_topic_name`` does.
    """
    full = expand(name, namespace, node)
    for src, dst in remappings:
        if expand(src, namespace, node) == full:
            return expand(dst, namespace, node)
    return full


def _table(executable):
    if executable not in PARAM_TABLES:
        return ()
    module, attr = PARAM_TABLES[executable].split(':')
    return getattr(importlib.import_module(module), attr)


def node_values(spec, doc, use_sim_time=True):
    """
    Return the parameter values node ``spec`` starts with: defaults, params file, ``-p``.

    In the order rcl applies them (``NodeSpec.ros_args``: the params file,
    then each ``-p``, then ``use_sim_time`` as the runner sets it).
    """
    from merlin.sim.params import defaults
    from merlin.sim.scenario import node_params
    ns = spec.namespace.rstrip('/')
    values = dict(defaults(_table(spec.executable)), use_sim_time=False)
    values.update(node_params(doc, f'{ns}/{spec.name}'))
    values.update(dict(spec.parameters))
    if use_sim_time and spec.sim_time and spec.executable != 'sim':
        values['use_sim_time'] = True
    return values


def enclave_of(spec, robots):
    """``/merlin/<robot>`` for a node in a robot's namespace, else ``/merlin/station/<node>``."""
    ns = spec.namespace.strip('/')
    if ns in robots:
        return f'{ROOT}/{ns}'
    return f'{STATION}/{spec.name}'


def interface(spec, doc, robots):
    """Return the :class:`NodeInterface` of one node, resolved from :data:`INTERFACES`."""
    if spec.executable not in INTERFACES:
        raise PolicyError(f"{spec.label or spec.name}: executable '{spec.executable}' has no "
                          f"row in merlin.sros2.INTERFACES (known: {', '.join(INTERFACES)})")
    if spec.nodes != 1 or spec.arguments:
        raise PolicyError(f'{spec.label or spec.name}: {spec.nodes} nodes in one process '
                          f'({spec.executable} {" ".join(map(str, spec.arguments))}); the policy '
                          'covers one node per process (no --group-buffers, no --compose)')
    values = node_values(spec, doc)
    ns = spec.namespace or '/'
    pub, sub = set(), set()
    for kind, name in NODE_TOPICS:
        (pub if kind == 'pub' else sub).add(name)
    if values.get('use_sim_time'):
        sub.add('/clock')                       # rclpy's TimeSource
    for row in INTERFACES[spec.executable]:
        if row.when is not None and not row.when(values):
            continue
        names = [row.name.format(x=x) for x in row.each(values)] if row.each else [row.name]
        for n in names:
            full = resolve(n, ns, spec.name, spec.remappings) + row.suffix
            (pub if row.kind == 'pub' else sub).add(full)
    reply = {expand(s, ns, spec.name) for s in NODE_SERVICES}
    return NodeInterface(enclave_of(spec, robots), ns, spec.name, spec.executable,
                         tuple(sorted(pub)), tuple(sorted(sub)), tuple(sorted(reply)))


def operator_interface(nodes):
    """``merlin param``'s node: its own node topics and services; may call every node's."""
    ns, name = OPERATOR_NODE
    request = {expand(s, n.namespace, n.name) for n in nodes for s in PARAMETER_SERVICES}
    return NodeInterface(OPERATOR, ns, name, 'param',
                         tuple(sorted(t for k, t in NODE_TOPICS if k == 'pub')),
                         tuple(sorted(t for k, t in NODE_TOPICS if k == 'sub')),
                         tuple(sorted(expand(s, ns, name) for s in NODE_SERVICES)),
                         tuple(sorted(request)))


def params_doc(scn):
    """Return the params file every node of ``scn`` loads, as a dict (what its plug-in writes)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = scn.controller.params_file(scn, Path(tmp))
        return yaml.safe_load(Path(path).read_text())


def scenario_specs(scn):
    """Return the node specs the runner starts for ``scn`` (lockstep, one per process, no bag)."""
    return scn.controller.node_specs(scn)


def interfaces(scn, specs=None):
    """Every node's :class:`NodeInterface`, then the operator's; checks the enclave names."""
    robots = [str(r) for r in scn.robots]
    if 'station' in robots:
        raise PolicyError(f"{scn.name}: a robot named 'station' would share the enclave path "
                          f'{STATION} of the shared nodes; rename it')
    doc = params_doc(scn)
    specs = scenario_specs(scn) if specs is None else specs
    nodes = [interface(s, doc, robots) for s in specs]
    seen = {}
    for n in nodes:
        if n.fqn in seen:
            raise PolicyError(f'{scn.name}: two nodes named {n.fqn}')
        seen[n.fqn] = n
    return nodes + [operator_interface(nodes)]


def robot_specs(robot, leader, delay=True, leader_reports=False):
    """Return the node specs of one real robot (``launch/robot.launch.py``): bridge, follower."""
    from merlin.sim.scenario import controller
    try:
        # the formation's plug-in: merlin/ imports no controller package (test_layout)
        return controller('formation').robot_specs(robot, leader, delay, leader_reports)
    except ValueError as exc:
        raise PolicyError(str(exc)) from None


def robot_interfaces(robot, leader, delay=True, params_file=None, bridge_params_file=None,
                     leader_reports=False):
    """
    Every node of one real robot, as ``launch/robot.launch.py`` starts it, in its enclave.

    The files default to the launch file's (``merlin_experiment.yaml``,
    ``bridge_example.yaml``); the robot's enclave is ``/merlin/<robot>``.
    """
    from merlin.sim.scenario import config_dir
    files = {'bridge': Path(bridge_params_file or config_dir() / 'bridge_example.yaml'),
             '': Path(params_file or config_dir() / 'merlin_experiment.yaml')}
    docs = {}
    for k, f in files.items():
        if not f.is_file():
            raise PolicyError(f'params file {f} does not exist')
        docs[k] = yaml.safe_load(f.read_text()) or {}
    name = str(robot).strip('/')
    return [interface(s, docs['bridge' if s.executable == 'bridge' else ''], [name])
            for s in robot_specs(robot, leader, delay, leader_reports)]


def _topics(profile, names, **attrs):
    if names:
        el = ET.SubElement(profile, 'topics', attrs)
        for n in names:
            ET.SubElement(el, 'topic').text = n


def _services(profile, names, **attrs):
    if names:
        el = ET.SubElement(profile, 'services', attrs)
        for n in names:
            ET.SubElement(el, 'service').text = n


def policy_element(nodes):
    """Return the ``<policy>`` element of ``nodes``: one enclave per path, a profile per node."""
    policy = ET.Element('policy', version=POLICY_VERSION)
    enclaves = ET.SubElement(policy, 'enclaves')
    by_enclave = {}
    for n in nodes:
        by_enclave.setdefault(n.enclave, []).append(n)
    for path in sorted(by_enclave):
        enclave = ET.SubElement(enclaves, 'enclave', path=path)
        profiles = ET.SubElement(enclave, 'profiles')
        for n in sorted(by_enclave[path], key=lambda n: (n.namespace, n.name)):
            profile = ET.SubElement(profiles, 'profile', ns=n.namespace, node=n.name)
            profile.append(ET.Comment(f' {n.executable} '))
            both = sorted(set(n.publish) & set(n.subscribe))
            _services(profile, n.reply, reply='ALLOW')
            _services(profile, n.request, request='ALLOW')
            _topics(profile, both, publish='ALLOW', subscribe='ALLOW')
            _topics(profile, [t for t in n.publish if t not in both], publish='ALLOW')
            _topics(profile, [t for t in n.subscribe if t not in both], subscribe='ALLOW')
    return policy


def _xml(nodes, what, command, enclaves):
    root = policy_element(nodes)
    ET.indent(root, space='  ')
    comment = (f'SROS2 policy of {what}: written by {command}, do not edit.\n'
               f'     {enclaves}  docs/security.md says how to\n'
               '     make the keystore and the permission files from it.')
    while '--' in comment:          # not allowed in an XML comment (a file name may hold it)
        comment = comment.replace('--', '-_')
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<!-- {comment} -->\n' + ET.tostring(root, encoding='unicode') + '\n')


def policy_xml(scn):
    """Return the policy file of scenario ``scn`` as text (what ``merlin sros2_policy`` writes)."""
    return _xml(interfaces(scn), f'scenario {scn.name}', f'`merlin sros2_policy {scn.name}`',
                'One enclave per robot (its controller, delay buffers, camera), one per shared\n'
                '     node of the station, one for merlin param.')


def robot_policy_xml(robot, leader, delay=True, params_file=None, bridge_params_file=None,
                     leader_reports=False):
    """Return the policy of one real robot's enclave (``merlin sros2_policy --robot``)."""
    nodes = robot_interfaces(robot, leader, delay, params_file, bridge_params_file,
                             leader_reports)
    # an XML comment may not hold a double hyphen: the options are named, not quoted
    command = f'merlin sros2_policy (robot {robot}, leader {leader}' + (
        '' if delay else ', no delay buffer') + (', leader reports)' if leader_reports else ')')
    return _xml(nodes, f'robot {robot} (launch/robot.launch.py)', command,
                f"The enclave {nodes[0].enclave}: {', '.join(n.name for n in nodes)}.")


def read_policy(text):
    """
    ``{enclave: {(ns, node): {'publish'|'subscribe'|'reply'|'request': set}}}`` of a policy.

    Reads what :func:`policy_xml` writes (and any policy without XInclude).
    Relative and ``~`` names are expanded with the profile's ``ns`` and
    ``node``, as sros2's permissions template does.
    """
    root = ET.fromstring(text)
    if root.tag != 'policy' or root.get('version') != POLICY_VERSION:
        version = root.get('version')
        raise PolicyError(f'not an SROS2 policy {POLICY_VERSION}: <{root.tag} '
                          f'version={version!r}>')
    out = {}
    for enclave in root.iter('enclave'):
        grants = out.setdefault(enclave.get('path'), {})
        for profile in enclave.iter('profile'):
            ns, node = profile.get('ns'), profile.get('node')
            g = grants.setdefault((ns, node), {k: set() for k in
                                               ('publish', 'subscribe', 'reply', 'request')})
            for group in profile:
                if not isinstance(group.tag, str):
                    continue                    # a comment
                for attr in ('publish', 'subscribe', 'reply', 'request'):
                    if group.get(attr) == 'ALLOW':
                        g[attr] |= {expand(e.text.strip(), ns, node) for e in group}
    return out


def parse_args(argv):
    ap = argparse.ArgumentParser(prog='merlin sros2_policy',
                                 description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('scenario', nargs='?', help='shipped scenario name or a YAML file')
    ap.add_argument('--robot', help='instead: the enclave of one real robot, the nodes of '
                    'launch/robot.launch.py (bridge, delay buffer, follower)')
    ap.add_argument('--leader', help='with --robot: the robot it follows')
    ap.add_argument('--no-delay', action='store_true', help='with --robot: no delay buffer '
                    '(robot.launch.py delay:=false)')
    ap.add_argument('--leader-reports', action='store_true', help='with --robot: the leader is '
                    'itself a follower; read its formation report (robot.launch.py '
                    'leader_reports:=true)')
    ap.add_argument('--params-file', help='with --robot: of the follower and delay buffer '
                    '(default: config/merlin_experiment.yaml)')
    ap.add_argument('--bridge-params-file', help='with --robot: of the bridge (default: '
                    'config/bridge_example.yaml)')
    ap.add_argument('--out', help='write the policy to this file (default: stdout)')
    ap.add_argument('--commands', action='store_true',
                    help="print each node's `ros2 run merlin` line with its --enclave instead")
    ap.add_argument('--params-dir', default='.', help='with --commands: where a scenario that '
                    'writes its params file (convoy) writes it (default: .)')
    return ap.parse_args(argv)


def commands(scn, params_dir):
    """
    Return each node's ``ros2 run merlin ...`` line with its ``--enclave`` (shell-quoted).

    The arguments are the runner's (:meth:`NodeSpec.ros_args`); the params
    file is the scenario's, or the one its plug-in writes into ``params_dir``.
    """
    import shlex
    robots = [str(r) for r in scn.robots]
    params_file = scn.controller.params_file(scn, Path(params_dir))
    return [' '.join(['ros2', 'run', 'merlin', s.executable]
                     + [shlex.quote(a) for a in s.ros_args(params_file)]
                     + ['--enclave', enclave_of(s, robots)]) for s in scenario_specs(scn)]


def main(args=None):
    argv = list(sys.argv if args is None else args)[1:]
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    a = parse_args(argv)
    from merlin.sim import scenario as S
    if (a.scenario is None) == (a.robot is None) or (a.robot is None) != (a.leader is None) \
            or (a.robot is not None and a.commands):
        sys.stderr.write('merlin sros2_policy: give a SCENARIO, or --robot NAME --leader NAME '
                         '(without --commands: robot.launch.py starts those nodes)\n')
        return 2
    try:
        if a.robot is not None:
            text = robot_policy_xml(a.robot, a.leader, not a.no_delay, a.params_file,
                                    a.bridge_params_file, a.leader_reports)
            return _write(text, a.out)
        scn = S.load(a.scenario)
        text = policy_xml(scn)
        if a.commands:
            Path(a.params_dir).mkdir(parents=True, exist_ok=True)
            text = '\n'.join(commands(scn, a.params_dir)) + '\n'
    except (S.ScenarioError, PolicyError) as exc:
        sys.stderr.write(f'merlin sros2_policy: {exc}\n')
        return 2
    return _write(text, a.out)


def _write(text, out):
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        sys.stderr.write(f'merlin sros2_policy: wrote {out}\n')
    else:
        sys.stdout.write(text)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
