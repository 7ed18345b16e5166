"""
Parameters are never silently wrong (issue 11, items 1, 2 and 19).

* The scenario loader refuses keys no node declares, with a "did you mean".
* A node warns about node-specific overrides it does not declare; keys of
  the shared sections (``/**``, ``/**/*``) are exempt.
* ``-p`` after ``--params-file`` wins over the shipped files (their shared
  section is ``/**/*``, not ``/**``); ``-p`` before the file loses to it, as
  for any params file (rcl: the later one wins).
* Mode ``uncompensated`` says its (3.15) check is conservative.
"""
from pathlib import Path
import textwrap

from merlin.ros_util import shared_section, undeclared_overrides
from merlin_formation import params as P
from merlin_formation import scenario as S
from merlin_formation.control import FollowerConfig, Gains
import pytest

ROOT = Path(__file__).resolve().parent.parent
V_FORMATION = ROOT / 'config' / 'v_formation.yaml'
ONE_FOLLOWER = ROOT / 'config' / 'one_follower.yaml'

BASE = """
merlin_scenario:
  ros__parameters: {links: ["a>b"], leader: a}
/**/*:
  ros__parameters: {ts: 0.1}
/**/sim:
  ros__parameters: {robots: [a, b]}
/**/follower:
  ros__parameters: {k_rho: 0.5, k_alpha: 0.5, d_rho: 0.0, d_alpha: 0.0, mode: p, delay_max: 0.8}
"""


def _write(tmp_path, extra):
    p = tmp_path / 'mine.yaml'
    p.write_text(textwrap.dedent(BASE) + textwrap.dedent(extra))
    return p


# (section, key: value) just inside (declared) / just outside (one letter off)
CASES = [
    ('/b/follower', 'k_rho: 0.5', 'k_rh0: 0.5', 'k_rho'),
    ('/**/follower', 'mode: p', 'mdoe: p', 'mode'),
    ('/**/delay_buffer', 'seed: 3', 'sed: 3', 'seed'),
    ('/**/leader', 'path: circle', 'pathh: circle', 'path'),
    ('/**/monitor', 'settle_time: 1.0', 'settle_tme: 1.0', 'settle_time'),
    ('/sim', 'b: {initial_pose: [0.0, 0.0, 0.0]}', 'c: {initial_pose: [0.0, 0.0, 0.0]}',
     '.initial_pose'),                      # c is not in robots [a, b]
    ('/**/*', 'wheelbase: 0.5', 'wheelbse: 0.5', 'wheelbase'),
    ('/**', 'use_sim_time: true', 'use_sim_tim: true', 'use_sim_time'),
]


@pytest.mark.parametrize('section,good,bad,hint', CASES)
def test_declared_key_loads_and_misspelled_key_is_refused_with_a_hint(
        tmp_path, section, good, bad, hint):
    S.load(_write(tmp_path, f'{section}:\n  ros__parameters: {{{good}}}\n'))
    with pytest.raises(S.ScenarioError) as exc:
        S.load(_write(tmp_path, f'{section}:\n  ros__parameters: {{{bad}}}\n'))
    text = str(exc.value)
    assert 'mine.yaml' in text and section in text and 'unknown parameter' in text
    assert "did you mean '" in text and f"{hint}'?)" in text


def test_misspelled_scenario_key_is_refused():
    with pytest.raises(S.ScenarioError, match="did you mean 'settle_time'"):
        S.check_keys({S.META: {'ros__parameters': {'setle_time': 3.0}}}, 'f.yaml', ['a'])


def test_sections_of_other_nodes_are_not_checked(tmp_path):
    scn = S.load(_write(tmp_path, '/**/bridge:\n  ros__parameters: {anything: 1}\n'))
    assert scn.robots == ['a', 'b']


@pytest.mark.parametrize('key,shared', [('/**', True), ('/**/*', True), ('/*', True),
                                        ('/**/follower', False), ('/merlin2/follower', False),
                                        ('follower', False)])
def test_shared_sections_are_those_that_name_no_node(key, shared):
    assert shared_section(key) is shared


# -- the node side: what rclpy hands a node -------------------------------------------------

@pytest.fixture
def rcl():
    rclpy = pytest.importorskip('rclpy')
    rclpy.init(args=[])
    nodes = []

    def make(name, namespace, *ros_args):
        from rclpy.node import Node
        node = Node(name, namespace=namespace, cli_args=['--ros-args', *ros_args],
                    use_global_arguments=False)
        nodes.append(node)
        return node
    yield make
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()


def test_node_reports_node_specific_undeclared_keys_but_not_shared_ones(rcl, tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text('/**/*:\n  ros__parameters: {shared_extra: 1.0}\n'
                 '/**/follower:\n  ros__parameters: {k_rho: 0.5, k_rh0: 0.5}\n')
    args = ['--params-file', str(f), '-p', 'mdoe:=p']
    node = rcl('follower', '/merlin2', *args)
    node.declare_parameter('k_rho', 0.1)
    assert undeclared_overrides(node, ['--ros-args', *args]) == ['k_rh0', 'mdoe']


def test_follower_node_warns_with_a_hint(rcl, tmp_path):
    from merlin.ros_util import warn_undeclared
    from merlin_formation.follower_node import FollowerNode
    args = ['--ros-args', '--params-file', str(V_FORMATION), '-p', 'k_rh0:=0.5']
    node = FollowerNode(namespace='/merlin2', cli_args=args, use_global_arguments=False)
    try:
        assert warn_undeclared(node, args) == ['k_rh0']
    finally:
        node.destroy_node()


def _file_value(key, name):
    return S.node_params(__import__('yaml').safe_load(V_FORMATION.read_text()), key)[name]


@pytest.mark.parametrize('name,namespace,param,value', [
    ('follower', '/merlin2', 'k_rho', 0.5),        # /**/follower in the file
    ('follower', '/merlin2', 'rho_d', 1.5),        # /merlin2/follower in the file
    ('sim', '', 'ts', 0.05),                       # /**/* in the file
])
def test_p_after_the_file_wins_and_p_before_it_loses(rcl, name, namespace, param, value):
    fqn = f'{namespace}/{name}'
    in_file = _file_value(fqn, param)
    assert in_file != value
    after = rcl(name, namespace, '--params-file', str(V_FORMATION), '-p', f'{param}:={value}')
    assert after._parameter_overrides[param].value == value
    before = rcl(name, namespace, '-p', f'{param}:={value}', '--params-file', str(V_FORMATION))
    assert before._parameter_overrides[param].value == in_file


def test_an_explicit_robot_list_overrides_the_file(rcl):
    sim = rcl('sim', '', '--params-file', str(ONE_FOLLOWER), '-p', 'robots:=[merlin1]')
    assert list(sim._parameter_overrides['robots'].value) == ['merlin1']


# -- item 19 -------------------------------------------------------------------------------

def _cfg(mode, k=0.5, T=0.8):
    return FollowerConfig(rho_d=2.0, alpha_d=0.0, gains=Gains(k, k, 0.0, 0.0), mode=mode,
                          delay_max=T)


@pytest.mark.parametrize('k', [0.5, 2.5])       # inside / outside k T < pi/2 for T = 0.8 s
def test_uncompensated_check_says_it_is_conservative(k):
    errors, _, checks = P.gain_errors(_cfg('uncompensated', k))
    assert (len(errors) == 2) is (k * 0.8 >= 1.5707963)
    assert all(c.message.endswith(P.UNCOMPENSATED_NOTE) for c in checks)
    assert '(3.9) has no delay' in P.UNCOMPENSATED_NOTE and 'conservative' in P.UNCOMPENSATED_NOTE
    _, _, p_checks = P.gain_errors(_cfg('p', k))
    assert not any('conservative' in c.message for c in p_checks)


@pytest.mark.parametrize('mode,needle', [
    ('uncompensated', 'checked against (3.15) for delays up to 0.8 s'),
    ('predictor', 'certified for any delay'),
    ('p', 'certified for delays up to 0.8 s'),
    ('pd', 'certified for delays up to 0.8 s'),
])
def test_the_start_log_says_what_the_gains_were_checked_for(mode, needle):
    text = P.certified_text(_cfg(mode))
    assert needle in text
    assert ('certified' in text) is (mode != 'uncompensated')
