"""Scenario files: parsing, rcl key matching, validation, and the node list (no ROS)."""
import math
import subprocess
import sys
import textwrap

from merlin_formation import scenario as S
from merlin_formation.gains import optimal_pd
import pytest

SHIPPED = ['v_formation', 'no_delay', 'uncompensated', 'p_type', 'merlin_experiment']


@pytest.mark.parametrize('name', SHIPPED)
def test_every_shipped_scenario_loads_and_is_listed(name):
    scn = S.load(name)
    assert scn.followers and scn.links
    assert name in S.list_scenarios()


def test_v_formation_is_the_issue_s_main_job():
    scn = S.load('v_formation')
    assert (scn.leader_path.kind, scn.leader_path.v, scn.leader_path.beta) == ('circle', 1.0, 0.05)
    k, d, _ = optimal_pd(0.8)
    want = {'merlin2': (2.0, math.pi / 4), 'merlin3': (2.0, -math.pi / 4),
            'merlin4': (3.5, math.pi / 6), 'merlin5': (3.5, -math.pi / 6)}
    for f, (rho_d, alpha_d) in want.items():
        c = scn.followers[f]
        assert (c.rho_d, c.alpha_d) == pytest.approx((rho_d, alpha_d))
        assert (c.gains.k_rho, c.gains.k_alpha, c.gains.d_rho, c.gains.d_alpha) == \
            pytest.approx((k, k, d, d), abs=1e-12)
        assert c.mode == 'pd' and c.delay_max == 0.8
    assert {(lk.leader, lk.follower) for lk in scn.links} == {
        ('merlin1', 'merlin2'), ('merlin1', 'merlin3'), ('merlin3', 'merlin4'),
        ('merlin3', 'merlin5')}


@pytest.mark.parametrize('key,fqn,match', [
    ('/**/follower', '/merlin2/follower', True), ('/**/follower', '/follower', True),
    ('/merlin2/follower', '/merlin2/follower', True),
    ('/merlin3/follower', '/merlin2/follower', False),
    ('follower', '/merlin2/follower', False), ('follower', '/follower', True),
    ('/**', '/a/b', True), ('/*/follower', '/merlin2/follower', True),
    ('/*/follower', '/a/b/follower', False)])
def test_params_file_keys_match_like_rcl(key, fqn, match):
    assert S.key_matches(key, fqn) is match


def test_specific_entries_override_wildcards_in_file_order():
    doc = {'/**/follower': {'ros__parameters': {'rho_d': 1.0, 'k_rho': 0.5}},
           '/merlin2/follower': {'ros__parameters': {'rho_d': 2.0}}}
    assert S.node_params(doc, '/merlin2/follower') == {'rho_d': 2.0, 'k_rho': 0.5}
    assert S.node_params(doc, '/merlin3/follower') == {'rho_d': 1.0, 'k_rho': 0.5}


def test_node_list_one_process_per_node_with_the_right_wiring():
    scn = S.load('v_formation')
    specs = S.node_specs(scn, summary_file='/tmp/s.json', extra_subscribers=1)
    kinds = [s.executable for s in specs]
    assert kinds.count('follower') == 4 and kinds.count('delay_buffer') == 4
    assert kinds.count('sim') == kinds.count('leader') == kinds.count('monitor') == 1
    buf = next(s for s in specs if s.executable == 'delay_buffer' and s.namespace == '/merlin4')
    assert dict(buf.remappings) == {'input': '/merlin3/odom', 'output': '/merlin4/leader/odom'}
    sim = next(s for s in specs if s.executable == 'sim')
    # merlin1: leader node + 2 buffers + monitor + recorder; merlin3: follower + 2 buffers + ...
    assert dict(sim.parameters)['expect_subscribers'] == [5, 3, 5, 3, 3]
    fol = next(s for s in specs if s.executable == 'follower')
    args = fol.ros_args('f.yaml')
    # lockstep: followers and buffers compute from stamps, no /clock (docs/lockstep.md)
    assert (args[:3] == ['--ros-args', '-r', '__node:=follower']
            and 'use_sim_time:=true' not in args)
    assert dict(fol.parameters) == {'lockstep': True, 'leader_acked': True}
    assert dict(buf.parameters) == {'lockstep': True}
    assert 'use_sim_time:=true' not in sim.ros_args('f.yaml')
    assert dict(sim.parameters)['lockstep'] is True
    leader = next(s for s in specs if s.executable == 'leader')
    assert 'use_sim_time:=true' in leader.ros_args('f.yaml')


def test_free_running_nodes_run_on_sim_time_without_the_step_protocol():
    specs = S.node_specs(S.load('v_formation'), lockstep=False)
    for s in specs:
        if s.executable in ('follower', 'delay_buffer'):
            assert 'lockstep' not in dict(s.parameters)
            assert 'use_sim_time:=true' in s.ros_args('f.yaml')
    assert dict(specs[0].parameters)['lockstep'] is False


def test_composed_specs_keep_each_link_in_one_process_and_every_node():
    from merlin.compose import parse
    scn = S.load('v_formation')
    plain = S.node_specs(scn)
    specs = S.node_specs(scn, compose=2)
    assert [s.executable for s in specs] == ['compose'] * 3 and len({s.label for s in specs}) == 3
    nodes = [parse(s.ros_args('f.yaml')) for s in specs]
    assert [exe for exe, _ in nodes[0]] == ['sim', 'leader', 'monitor']
    assert sum(len(n) for n in nodes) == len(plain)
    for group in nodes[1:]:                  # a link's buffer and follower share a process
        ns = [a for _, args in group for a in args if a.startswith('__ns:=')]
        assert all(ns.count(x) == 2 for x in ns)
    # each node keeps its own arguments (its --ros-args apply to it alone)
    flat = [(exe, args) for group in nodes for exe, args in group]
    assert sorted(flat) == sorted((s.executable, s.ros_args('f.yaml')) for s in plain)


def test_composed_processes_name_their_executor():
    from merlin.compose import parse, parse_executor
    scn = S.load('v_formation')
    for want in ('events', 'single'):
        specs = S.node_specs(scn, compose=1, executor=want)
        for s in specs:
            args = s.ros_args('f.yaml')
            assert args[:2] == ['--executor', want]
            assert parse_executor(args) == (want, args[2:])
            assert parse(args) == parse(args[2:])
    assert parse_executor(['--node', 'sim'])[0] == 'events'       # the default


@pytest.mark.parametrize('argv,needle', [
    ([], 'give one --node'), (['follower'], 'give one --node'),
    (['--node'], 'needs an EXECUTABLE'),
    (['--node', 'tune'], 'not composable'),
    (['--executor', 'multi', '--node', 'sim'], "--executor 'multi' must be one of"),
    (['--executor'], "--executor '' must be one of")])
def test_compose_refuses_bad_arguments(argv, needle):
    from merlin.compose import parse
    with pytest.raises(ValueError, match=needle):
        parse(argv)


def test_zero_delay_link_is_a_direct_link(tmp_path):
    p = _write(tmp_path, BASE + '/**/delay_buffer:\n  ros__parameters: {delay_min: 0.0, '
               'delay_max: 0.0}\n')
    scn = S.load(p)
    assert scn.links[0].delay is None
    assert 'delay_buffer' not in [s.executable for s in S.node_specs(scn)]


def test_grouped_delay_buffers_share_one_process_with_one_link_each():
    from merlin_formation.delay_buffer_node import parse_links
    scn = S.load('v_formation')
    specs = S.node_specs(scn, group_buffers=3)
    buffers = [s for s in specs if s.executable == 'delay_buffer']
    assert sorted(b.nodes for b in buffers) == [1, 3]
    assert len({b.label for b in buffers}) == 2                 # one log file each
    links = []
    for b in buffers:
        got, rest = parse_links(b.ros_args('f.yaml'))
        assert rest[0] == '--ros-args' and 'lockstep:=true' in rest
        # nodes keep their name, so that /merlin4/delay_buffer: keys in the file apply
        assert [a for a in rest if a.startswith('__node:=')] == ['__node:=delay_buffer']
        links += got
    assert ('/merlin4', '/merlin3/odom', '/merlin4/leader/odom') in links and len(links) == 4
    assert any(s.executable == 'sim' for s in specs)
    assert all(dict(b.parameters) == {'lockstep': True} for b in buffers)
    assert len(specs) == len(S.node_specs(scn)) - 2


@pytest.mark.parametrize('lockstep', [True, False])
def test_without_buffers_followers_hear_the_leader_directly(lockstep):
    specs = S.node_specs(S.load('no_delay'), lockstep=lockstep)
    assert 'delay_buffer' not in [s.executable for s in specs]
    f4 = next(s for s in specs if s.executable == 'follower' and s.namespace == '/merlin4')
    # the leader's report only in free run (the lockstep ignores it)
    assert dict(f4.remappings) == {'leader/odom': '/merlin3/odom', **(
        {} if lockstep else {'leader/formation': '/merlin3/formation'})}


def _write(tmp_path, body):
    p = tmp_path / 'mine.yaml'
    p.write_text(textwrap.dedent(body))
    return p


BASE = """
merlin_scenario:
  ros__parameters: {links: ["a>b"], leader: a}
/**/sim:
  ros__parameters: {robots: [a, b]}
/**/follower:
  ros__parameters: {k_rho: 0.5, k_alpha: 0.5, d_rho: 0.0, d_alpha: 0.0, mode: p, delay_max: 0.8}
"""


@pytest.mark.parametrize('extra,needle', [
    ('/**/follower:\n  ros__parameters: {rho_d: -1.0}\n', 'rho_d = -1.0 is outside'),
    ('/**/delay_buffer:\n  ros__parameters: {delay_min: 0.9}\n', 'must be >= delay_min'),
    ('/**/leader:\n  ros__parameters: {path: zigzag}\n', "path = 'zigzag' is not one of"),
])
def test_bad_values_are_refused_naming_file_value_and_bound(tmp_path, extra, needle):
    with pytest.raises(S.ScenarioError, match=needle) as exc:
        S.load(_write(tmp_path, BASE + extra))
    assert 'mine.yaml' in str(exc.value)


@pytest.mark.parametrize('links,needle', [('["a>c"]', "robot 'c' is not in"),
                                          ('["b>a"]', "leader 'a' cannot also be a follower")])
def test_bad_topology_is_refused(tmp_path, links, needle):
    with pytest.raises(S.ScenarioError, match=needle):
        S.load(_write(tmp_path, BASE.replace('["a>b"]', links)))


def _runner(*args):
    return subprocess.run([sys.executable, '-m', 'merlin', 'scenario', *args],
                          capture_output=True, text=True, timeout=120)


def test_runner_lists_scenarios():
    out = _runner('--list')
    assert out.returncode == 0
    for name in SHIPPED:
        assert name in out.stdout


def test_runner_refuses_unstable_gains_before_starting_anything(tmp_path):
    p = _write(tmp_path, BASE.replace('k_rho: 0.5', 'k_rho: 2.5'))
    out = _runner(str(p))
    assert out.returncode == 2 and 'Traceback' not in out.stderr
    assert 'k_rho = 2.5' in out.stderr and 'k_rho*T < 1.5708' in out.stderr


def test_runner_unknown_scenario_is_a_clear_error():
    out = _runner('no_such_scenario')
    assert out.returncode == 2 and "no scenario named 'no_such_scenario'" in out.stderr


def test_runner_offline_mode_writes_summary_and_plot(tmp_path):
    import json
    out = _runner('v_formation', '--offline', '--json', '--out', str(tmp_path / 'run'))
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    row = s['followers']['merlin4']
    assert set(row) >= {'rho_mean', 'rho_std', 'alpha_mean', 'alpha_std', 'rho_d', 'alpha_d'}
    assert row['rho_mean'] == pytest.approx(3.5, abs=0.01)
    assert (tmp_path / 'run' / 'formation.png').stat().st_size > 10000
