"""
The SROS2 policy of a scenario (issue 13, "Secured DDS"; docs/security.md).

``merlin.sros2`` writes the policy from a static table of what each
executable publishes and subscribes to.  Checked here:

* the shipped ``config/sros2/*.xml`` are what ``merlin sros2_policy`` writes
  now, valid against sros2's own schema (vendored in ``test/data/sros2``),
  and sros2's permissions template turns every enclave into a DDS
  permissions document valid against its schema, in which only robot i's
  enclave may publish ``rt/<i>/cmd_vel``;
* against the live ROS graph (``ros``): every node of ``v_formation``,
  ``convoy_experiment`` and ``visual_tracking`` (cameras) started as the
  runner starts it (lockstep, one process per node), and the nodes of one
  real robot as ``launch/robot.launch.py`` starts them (bridge, delay
  buffer, follower); each node's publishers, subscriptions, services and
  clients equal exactly what its enclave's profile grants, and the operator
  enclave (``merlin param``) may call exactly the parameter services the
  nodes serve.

DDS security itself cannot run here: the Fast DDS of the PyPI wheels has no
security plugins (docs/security.md says how that was checked).
"""
import dataclasses
import importlib.util
from pathlib import Path
import shlex
import subprocess
import sys
import time

from merlin import sros2
from merlin.sim import scenario as S
import pytest
from rosutil import runner_environment

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / 'data' / 'sros2'
SHIPPED = {'v_formation': ROOT / 'config' / 'sros2' / 'policy.xml',
           'convoy_experiment': ROOT / 'config' / 'sros2' / 'convoy_policy.xml'}
KINDS = ('publish', 'subscribe', 'reply', 'request')


def grants(text):
    """``{fqn: (enclave, {kind: set})}`` of a policy's profiles."""
    out = {}
    for enclave, profiles in sros2.read_policy(text).items():
        for (ns, node), g in profiles.items():
            fqn = ns.rstrip('/') + '/' + node
            assert fqn not in out, f'{fqn} has two profiles'
            out[fqn] = (enclave, g)
    return out


# -- the policy files ------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(SHIPPED))
def test_shipped_policy_is_what_the_command_writes(name, tmp_path):
    out = tmp_path / 'p.xml'
    assert sros2.main(['sros2_policy', name, '--out', str(out)]) == 0
    assert out.read_text() == SHIPPED[name].read_text(), (
        f'{SHIPPED[name]} is stale: run merlin sros2_policy {name} --out {SHIPPED[name]}')
    # the command as installed prints the same on stdout
    run = subprocess.run([sys.executable, '-m', 'merlin', 'sros2_policy', name],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout == out.read_text()


def test_commands_run_each_node_with_the_enclave_of_its_profile(tmp_path, capsys):
    assert sros2.main(['sros2_policy', 'convoy_experiment', '--commands',
                       '--params-dir', str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    specs = sros2.scenario_specs(S.load('convoy_experiment'))
    assert len(lines) == len(specs)
    g = grants(SHIPPED['convoy_experiment'].read_text())
    for line, spec in zip(lines, specs):
        argv = shlex.split(line)
        assert argv[:5] == ['ros2', 'run', 'merlin', spec.executable, '--ros-args']
        assert argv[-2] == '--enclave'
        assert argv[-1] == g[spec.namespace.rstrip('/') + '/' + spec.name][0]
        assert argv[argv.index('--params-file') + 1] == str((tmp_path / 'params.yaml').resolve())
    assert (tmp_path / 'params.yaml').is_file()


def test_command_refuses_what_it_cannot_cover(tmp_path, capsys):
    assert sros2.main(['sros2_policy', 'no_such_scenario']) == 2
    assert "no scenario named 'no_such_scenario'" in capsys.readouterr().err
    scn = S.load('v_formation')
    grouped = scn.controller.node_specs(scn, group_buffers=2)
    with pytest.raises(sros2.PolicyError, match='2 nodes in one process'):
        sros2.interfaces(scn, grouped)
    emulator = S.NodeSpec('robot_emulator', 'robot_emulator', '/merlin2')
    with pytest.raises(sros2.PolicyError, match="executable 'robot_emulator' has no row"):
        sros2.interfaces(scn, [emulator])


@pytest.mark.parametrize('delay', [True, False])
def test_a_real_robots_policy_is_its_enclave_alone(delay, tmp_path, capsys):
    etree, xsd = _schema('policy.xsd')
    args = ['sros2_policy', '--robot', 'merlin2', '--leader', 'merlin1']
    assert sros2.main(args + ([] if delay else ['--no-delay'])) == 0
    text = capsys.readouterr().out
    xsd.assertValid(etree.fromstring(text.encode()))
    g = grants(text)
    assert set(g) == {'/merlin2/bridge', '/merlin2/follower'} | (
        {'/merlin2/delay_buffer'} if delay else set())
    assert {e for e, _ in g.values()} == {'/merlin/merlin2'}
    assert [f for f, (_, k) in g.items() if '/merlin2/cmd_vel' in k['publish']] == \
        ['/merlin2/follower']
    assert [f for f, (_, k) in g.items() if '/merlin2/cmd_vel' in k['subscribe']] == \
        ['/merlin2/bridge']
    assert g['/merlin2/bridge'][1]['publish'] >= {'/merlin2/odom'}
    lead = g['/merlin2/delay_buffer' if delay else '/merlin2/follower'][1]['subscribe']
    assert '/merlin1/odom' in lead
    # no lockstep and wall time on a robot: no acks, no clock
    assert not any('lockstep' in t or t == '/clock' for _, k in g.values()
                   for t in k['publish'] | k['subscribe'])
    assert sros2.main(['sros2_policy', '--robot', 'merlin2']) == 2
    assert sros2.main(['sros2_policy', 'v_formation', '--robot', 'merlin2',
                       '--leader', 'merlin1']) == 2
    assert sros2.main(args[:3] + ['--leader', 'merlin2']) == 2
    assert 'cannot follow itself' in capsys.readouterr().err


def test_a_robot_following_a_follower_may_read_its_leaders_report_only_with_the_flag(capsys):
    args = ['sros2_policy', '--robot', 'merlin4', '--leader', 'merlin3']
    got = {}
    for flag in ([], ['--leader-reports']):
        assert sros2.main(args + flag) == 0
        text = capsys.readouterr().out
        got[bool(flag)] = grants(text)['/merlin4/follower'][1]['subscribe']
        assert ('leader reports' in text) == bool(flag)
    assert got[True] - got[False] == {'/merlin3/formation'}


def test_a_file_name_with_a_double_hyphen_still_makes_valid_xml(tmp_path):
    f = tmp_path / 'my--robots.yaml'
    f.write_text((ROOT / 'config' / 'v_formation.yaml').read_text())
    text = sros2.policy_xml(S.load(str(f)))
    assert '/merlin2/follower' in set(grants(text))


def _schema(name):
    etree = pytest.importorskip('lxml.etree')
    return etree, etree.XMLSchema(etree.parse(str(DATA / name)))


@pytest.mark.parametrize('name', sorted(SHIPPED))
def test_shipped_policy_is_valid_against_the_sros2_schema(name):
    etree, xsd = _schema('policy.xsd')
    doc = etree.parse(str(SHIPPED[name]))
    xsd.assertValid(doc)
    # the schema is not vacuous: a profile without its node attribute, or a topic list
    # without topics, is refused
    bad = etree.parse(str(SHIPPED[name]))
    del bad.find('.//profile').attrib['node']
    assert not xsd.validate(bad)
    bad = etree.parse(str(SHIPPED[name]))
    topics = bad.find('.//topics')
    for t in list(topics):
        topics.remove(t)
    assert not xsd.validate(bad)


def dds_permissions(etree, policy, enclave, domain='30'):
    """
    Make the DDS ``permissions.xml`` of ``enclave`` as ``ros2 security create_permission`` does.

    sros2's ``get_policy_from_tree`` + ``create_permission_file`` with rmw_fastrtps_cpp
    (``allow_ros_discovery_topic``), without the signature.
    """
    el = policy.find(f'enclaves/enclave[@path="{enclave}"]')
    assert el is not None, enclave
    root = etree.Element('policy')
    etree.SubElement(root, 'enclaves').append(el)
    xsl = etree.XSLT(etree.parse(str(DATA / 'permissions.xsl')))
    out = xsl(root, allow_ros_discovery_topic=etree.XSLT.strparam('1'))
    for d in out.findall('permissions/grant/*/domains/id'):
        d.text = domain
    return out


@pytest.mark.parametrize('name', sorted(SHIPPED))
def test_sros2_template_makes_valid_permissions_with_cmd_vel_for_its_robot_only(name):
    etree, xsd = _schema('permissions.xsd')
    scn = S.load(name)
    policy = etree.parse(str(SHIPPED[name]))
    writers = {}
    for enclave in sros2.read_policy(SHIPPED[name].read_text()):
        perms = dds_permissions(etree, etree.parse(str(SHIPPED[name])), enclave)
        xsd.assertValid(perms)
        grant = perms.find('permissions/grant')
        assert grant.get('name') == enclave
        assert grant.findtext('subject_name') == f'CN={enclave}'
        assert grant.findtext('default') == 'DENY'
        for t in grant.findall('allow_rule/publish/topics/topic'):
            writers.setdefault(t.text, set()).add(enclave)
    assert policy.getroot().get('version') == sros2.POLICY_VERSION
    for r in scn.robots:
        # the DDS topic of /<r>/cmd_vel is rt/<r>/cmd_vel: one writer enclave, the robot's
        assert writers[f'rt/{r}/cmd_vel'] == {f'/merlin/{r}'}, (r, writers[f'rt/{r}/cmd_vel'])
    assert writers['ros_discovery_info'] == set(sros2.read_policy(SHIPPED[name].read_text()))


@pytest.mark.parametrize('name', sorted(SHIPPED) + ['visual_tracking', 'no_delay'])
def test_only_the_own_controller_may_publish_a_robots_cmd_vel(name):
    scn = S.load(name)
    g = grants(sros2.policy_xml(scn))
    robots = [str(r) for r in scn.robots]
    for r in robots:
        pubs = sorted(f for f, (_, k) in g.items() if f'/{r}/cmd_vel' in k['publish'])
        assert len(pubs) == 1, (r, pubs)
        enclave, _ = g[pubs[0]]
        assert enclave == f'/merlin/{r}'
        assert pubs[0].rsplit('/', 1)[1] in sros2.CONTROLLERS
    for fqn, (enclave, k) in g.items():
        own = enclave.rsplit('/', 1)[1]
        if enclave.startswith('/merlin/station'):
            assert not any(t.endswith('/cmd_vel') for t in k['publish']), (fqn, k['publish'])
            continue
        assert own in robots and fqn.startswith(f'/{own}/'), (enclave, fqn)
        for other in robots:
            if other != own:
                assert f'/{other}/cmd_vel' not in k['publish'] | k['subscribe'], (fqn, other)


def test_the_docs_hold_the_current_table_of_topics():
    assert sros2.interfaces_table() in (ROOT / 'docs' / 'security.md').read_text(), (
        'docs/security.md: paste merlin.sros2.interfaces_table() over the old table')


def test_names_resolve_as_rcl_resolves_them():
    assert sros2.expand('cmd_vel', '/merlin2', 'follower') == '/merlin2/cmd_vel'
    assert sros2.expand('/clock', '/merlin2', 'follower') == '/clock'
    assert sros2.expand('~/get_parameters', '/', 'monitor') == '/monitor/get_parameters'
    assert sros2.expand('odom', '/', 'sim') == '/odom'
    rules = (('input', '/merlin1/odom'), ('output', 'leader/odom'))
    assert sros2.resolve('input', '/merlin3', 'delay_buffer', rules) == '/merlin1/odom'
    assert sros2.resolve('output', '/merlin3', 'delay_buffer', rules) == '/merlin3/leader/odom'
    # a rule matches the expanded name only: /merlin3/input/x is not 'input'
    assert sros2.resolve('input/x', '/merlin3', 'delay_buffer', rules) == '/merlin3/input/x'
    # the first matching rule wins
    assert sros2.resolve('a', '/', 'n', (('a', '/b'), ('/a', '/c'))) == '/b'


def test_camera_links_grant_the_camera_topics_and_their_acks():
    g = grants(sros2.policy_xml(S.load('visual_tracking')))
    cams = [f for f in g if f.endswith('/camera')]
    assert cams
    for cam in cams:
        ns = cam.rsplit('/', 1)[0]
        enclave, k = g[cam]
        assert enclave == '/merlin' + ns
        assert {f'{ns}/target/pose', f'{ns}/target/pose/lockstep_ack'} <= k['publish']
        assert f'{ns}/odom' in k['subscribe']
        _, fk = g[f'{ns}/follower']
        assert {f'{ns}/target/pose', f'{ns}/target/pose/lockstep_ack'} <= fk['subscribe']
        assert f'{ns}/leader/odom' not in fk['subscribe']


# -- against the live graph --------------------------------------------------------------

def _tf2():
    return importlib.util.find_spec('tf2_msgs') is not None


def live_interface(node, fqn):
    """``{kind: set}`` of node ``fqn`` on the graph; ``None`` while it is not discovered."""
    ns, _, name = fqn.rpartition('/')
    ns = ns or '/'
    try:
        return {
            'publish': {t for t, _ in node.get_publisher_names_and_types_by_node(name, ns)},
            'subscribe': {t for t, _ in node.get_subscriber_names_and_types_by_node(name, ns)},
            'reply': {t for t, _ in node.get_service_names_and_types_by_node(name, ns)},
            'request': {t for t, _ in node.get_client_names_and_types_by_node(name, ns)},
        }
    except Exception as exc:    # rclpy's NodeNameNonExistentError: not discovered yet
        if type(exc).__name__ != 'NodeNameNonExistentError':
            raise
        return None


def expected_live(k):
    """Return what a node creates here of what its profile grants (no TF without tf2_msgs)."""
    k = {kind: set(v) for kind, v in k.items()}
    if not _tf2():
        k['publish'] -= set(sros2.ROS_INSTALL_ONLY)
    return k


VERBS = {'publish': 'publishes', 'subscribe': 'subscribes to', 'reply': 'serves',
         'request': 'calls'}


def differences(policy, live):
    """Lines naming every endpoint a node uses without a grant, and every unused grant."""
    out = []
    for fqn, want in policy.items():
        got = live.get(fqn)
        if got is None:
            out.append(f'{fqn}: not on the graph')
            continue
        for kind in KINDS:
            extra, missing = got[kind] - want[kind], want[kind] - got[kind]
            if extra:
                out.append(f'{fqn} {VERBS[kind]} {sorted(extra)}: not granted by its profile')
            if missing:
                out.append(f'{fqn}: granted {kind} {sorted(missing)} it does not use')
    return out


def test_the_comparison_names_both_directions():
    want = {'/a/n': {'publish': {'/a/x'}, 'subscribe': set(), 'reply': set(), 'request': set()},
            '/b/n': {'publish': set(), 'subscribe': set(), 'reply': set(), 'request': set()}}
    got = {'/a/n': {'publish': {'/a/y'}, 'subscribe': set(), 'reply': set(), 'request': set()},
           '/b/n': None}
    assert differences(want, got) == [
        "/a/n publishes ['/a/y']: not granted by its profile",
        "/a/n: granted publish ['/a/x'] it does not use", '/b/n: not on the graph']
    assert differences(want, {'/a/n': want['/a/n'], '/b/n': want['/b/n']}) == []


def wait_for_graph(ex, node, want, procs, ready=lambda: True, timeout=50.0):
    """
    Spin until ``ready()`` and the graph shows each node of ``want`` exactly; ``(live, diff)``.

    Every node creates all its endpoints in its constructor, before it spins, so
    once the graph equals ``want`` nothing more comes; a node that uses more
    than its profile never gets there and ``diff`` names what differs.
    """
    end = time.monotonic() + timeout
    live, diff = {}, ['not read yet']
    while time.monotonic() < end and not procs.dead():
        ex.spin_once(timeout_sec=0.05)
        if not ready():
            continue
        live = {fqn: live_interface(node, fqn) for fqn in want}
        diff = differences(want, live)
        if not diff:
            break
    return live, diff


def log_tails(procs):
    for label, _, _ in procs.procs:
        print(f'--- log of {label} (last lines) ---\n{procs.tail(label)}')


@pytest.mark.ros
@pytest.mark.parametrize('name', sorted(SHIPPED) + ['visual_tracking'])
def test_live_graph_is_exactly_what_the_policy_grants(name, tmp_path, monkeypatch):
    rclpy = pytest.importorskip('rclpy')
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from merlin.sim.runner import Processes
    scn = S.load(name)
    policy = grants(SHIPPED[name].read_text() if name in SHIPPED else sros2.policy_xml(scn))
    specs = sros2.scenario_specs(scn)           # as the runner's, without its recorder
    runner_environment(monkeypatch, tmp_path, len(specs) + 1)
    params_file = scn.controller.params_file(scn, tmp_path)
    procs = Processes(tmp_path)
    rclpy.init()
    ex = SingleThreadedExecutor()
    ok = False
    try:
        # the test node is merlin param's node (the operator enclave's profile); a second
        # node waits for the clock
        me = rclpy.create_node(sros2.OPERATOR_NODE[1], namespace=sros2.OPERATOR_NODE[0])
        probe = rclpy.create_node('sros2_probe')
        clock = []
        probe.create_subscription(Clock, '/clock', lambda m: clock.append(
            m.clock.sec + m.clock.nanosec * 1e-9), 10)
        ex.add_node(me)
        ex.add_node(probe)
        for spec in specs:
            procs.start(spec, params_file)
        want = {fqn: expected_live(k) for fqn, (_, k) in policy.items()}
        mine = me.get_fully_qualified_name()
        want[mine]['request'] = set()           # it calls nothing now (see below)
        # every node has finished building itself once the lockstep clock advanced (the sim
        # steps only when every controller answered, every source acked, every observer
        # reported); then the graph must show each node's endpoints completely.  The sim does
        # not wait for the probe: a fast run (visual_tracking, 700 steps in 2.3 s) can end
        # before the probe's /clock reader matches (stress on ab02622, pass 2), and then the
        # sim's log says it reached its duration, which in lockstep took every node's answers

        def advanced():
            return (bool(clock) and max(clock) >= 2 * scn.ts - 1e-9) or \
                'reached after' in procs.tail('sim')
        live, diff = wait_for_graph(ex, me, want, procs, advanced)
        assert not procs.dead(), f'node processes exited: {procs.dead()}'
        assert advanced(), f'the lockstep clock did not advance within 50 s (newest {clock[-1:]})'
        assert not diff, '\n'.join(diff)
        # no node on the graph without a profile (but the probe)
        on_graph = {ns.rstrip('/') + '/' + n for n, ns in me.get_node_names_and_namespaces()}
        assert on_graph - {probe.get_fully_qualified_name()} == set(policy)
        # the operator may call exactly the parameter services the nodes serve
        names = {p[2:] for p in sros2.PARAMETER_SERVICES}
        served = {s for fqn, k in live.items() if fqn != mine
                  for s in k['reply'] if s.rsplit('/', 1)[1] in names}
        assert policy[mine][1]['request'] == served
        # on the graph, each robot's cmd_vel has one publisher: its controller, whose
        # profile is in the robot's enclave
        for r in scn.robots:
            pubs = {(i.node_namespace.rstrip('/') + '/' + i.node_name)
                    for i in me.get_publishers_info_by_topic(f'/{r}/cmd_vel')}
            assert len(pubs) == 1, (r, pubs)
            (fqn,) = pubs
            assert policy[fqn][0] == f'/merlin/{r}' and fqn.startswith(f'/{r}/'), (r, fqn)
        ok = True
    finally:
        shut_down(rclpy, ex, procs, ok)


def shut_down(rclpy, ex, procs, ok):
    """Destroy the probe's nodes, stop every process; print their log tails after a failure."""
    for n in ex.get_nodes():
        n.destroy_node()
    ex.shutdown()
    rclpy.try_shutdown()
    procs.stop(grace=5.0)
    if not ok:
        log_tails(procs)


@pytest.mark.ros
def test_live_graph_of_a_real_robot_is_exactly_its_enclave(tmp_path, monkeypatch):
    # the nodes of launch/robot.launch.py (wall time, no lockstep), the bridge on a free
    # local port with no robot behind it
    rclpy = pytest.importorskip('rclpy')
    from rclpy.executors import SingleThreadedExecutor

    from merlin.sim.runner import Processes
    from merlin.sim.scenario import config_dir
    policy = grants(sros2.robot_policy_xml('merlin2', 'merlin1'))
    specs = sros2.robot_specs('merlin2', 'merlin1')
    runner_environment(monkeypatch, tmp_path, len(specs) + 1)
    procs = Processes(tmp_path)
    rclpy.init()
    ex = SingleThreadedExecutor()
    ok = False
    try:
        me = rclpy.create_node('sros2_probe')
        ex.add_node(me)
        for spec in specs:
            if spec.executable == 'bridge':
                spec = dataclasses.replace(spec, parameters=spec.parameters + (
                    ('bind_address', '127.0.0.1'), ('bind_port', 0)))
                procs.start(spec, config_dir() / 'bridge_example.yaml')
            else:
                procs.start(spec, config_dir() / 'merlin_experiment.yaml')
        want = {fqn: expected_live(k) for fqn, (_, k) in policy.items()}
        assert set(want) == {'/merlin2/bridge', '/merlin2/delay_buffer', '/merlin2/follower'}
        live, diff = wait_for_graph(ex, me, want, procs)
        assert not procs.dead(), f'node processes exited: {procs.dead()}'
        assert not diff, '\n'.join(diff)
        assert {e for e, _ in policy.values()} == {'/merlin/merlin2'}
        assert live['/merlin2/bridge']['subscribe'] >= {'/merlin2/cmd_vel'}
        assert live['/merlin2/bridge']['publish'] >= {'/merlin2/odom'}
        pubs = {(i.node_namespace.rstrip('/') + '/' + i.node_name)
                for i in me.get_publishers_info_by_topic('/merlin2/cmd_vel')}
        assert pubs == {'/merlin2/follower'}
        ok = True
    finally:
        shut_down(rclpy, ex, procs, ok)
