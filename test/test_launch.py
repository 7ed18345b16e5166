"""
Both launch files, checked without executing ``launch`` (PyPI has no launch_ros).

``launch_ros`` comes only with a ROS install, so these tests parse the
launch files (``ast``) and check what they would start: the arguments they
declare, the merlin executables they name, and the pure node lists they
build from (``scenario.node_specs`` for ``scenario.launch.py``,
``scenario.robot_specs`` for ``robot.launch.py``).  Where ``launch_ros`` is
importable, the last test also builds both launch descriptions.
"""
import ast
import importlib.util
from pathlib import Path

from merlin_formation import scenario as S
import pytest

ROOT = Path(__file__).resolve().parent.parent
LAUNCH = ROOT / 'launch'


def _setup_executables():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == 'EXECUTABLES' for t in node.targets):
            return set(ast.literal_eval(node.value))
    raise AssertionError('setup.py has no EXECUTABLES')


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def _declared_arguments(tree):
    return {c.args[0].value for c in _calls(tree, 'DeclareLaunchArgument')}


@pytest.mark.parametrize('name,arguments', [
    ('scenario.launch.py', {'scenario', 'summary_file'}),
    ('robot.launch.py', {'ns', 'leader', 'params_file', 'bridge_params_file', 'delay',
                         'leader_reports'}),
])
def test_launch_file_parses_and_declares_its_arguments(name, arguments):
    tree = ast.parse((LAUNCH / name).read_text(), filename=name)
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in funcs
    assert _declared_arguments(tree) == arguments
    # every name read with LaunchConfiguration is declared
    read = {c.args[0].value for c in _calls(tree, 'LaunchConfiguration')
            if c.args and isinstance(c.args[0], ast.Constant)}
    assert read <= arguments
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module.startswith('merlin') for a in n.names}
    for mod in [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module.startswith('merlin')]:
        assert importlib.util.find_spec(mod) is not None, mod
    assert imported


def test_robot_launch_reads_every_argument():
    tree = ast.parse((LAUNCH / 'robot.launch.py').read_text())
    read = {c.args[0].value for c in _calls(tree, 'arg')}
    assert read == _declared_arguments(tree)


@pytest.mark.parametrize('delay', [True, False])
def test_robot_specs_start_bridge_follower_and_the_delay_buffer(delay):
    specs = S.robot_specs('merlin2', 'merlin1', delay)
    assert {s.executable for s in specs} <= _setup_executables()
    by_exe = {s.executable: s for s in specs}
    assert set(by_exe) == ({'bridge', 'follower', 'delay_buffer'} if delay
                           else {'bridge', 'follower'})
    assert all(s.namespace == '/merlin2' and not s.sim_time for s in specs)
    assert dict(by_exe['bridge'].parameters)['child_frame_id'] == 'merlin2/base_link'
    follower_remaps = dict(by_exe['follower'].remappings)
    if delay:
        assert dict(by_exe['delay_buffer'].remappings) == {
            'input': '/merlin1/odom', 'output': '/merlin2/leader/odom'}
        assert follower_remaps == {}             # leader/odom = the buffer's output
    else:
        assert follower_remaps == {'leader/odom': '/merlin1/odom'}
    assert all(('lockstep', True) not in s.parameters for s in specs)


@pytest.mark.parametrize('delay', [True, False])
def test_robot_specs_with_leader_reports_read_the_leaders_formation_report(delay):
    follower = next(s for s in S.robot_specs('merlin4', 'merlin3', delay, leader_reports=True)
                    if s.executable == 'follower')
    assert dict(follower.remappings)['leader/formation'] == '/merlin3/formation'
    assert ('leader_reports', True) in follower.parameters
    plain = next(s for s in S.robot_specs('merlin4', 'merlin3', delay)
                 if s.executable == 'follower')
    assert 'leader/formation' not in dict(plain.remappings) and not plain.parameters


@pytest.mark.parametrize('lockstep', [True, False])
def test_scenario_followers_of_followers_read_their_leaders_report_in_free_run(lockstep):
    scn = S.load('v_formation')
    fol = {s.namespace.strip('/'): s for s in S.node_specs(scn, lockstep=lockstep)
           if s.executable == 'follower'}
    for f, s in fol.items():
        leader = scn.link_of(f).leader
        # merlin3 > merlin4, merlin5; the lockstep ignores reports, so none subscribes
        reports = leader in scn.followers and not lockstep
        assert (('leader_reports', True) in s.parameters) == reports, (f, s.parameters)
        assert dict(s.remappings).get('leader/formation') == (
            f'/{leader}/formation' if reports else None), (f, s.remappings)
    assert sorted(f for f, s in fol.items() if ('leader_reports', True) in s.parameters) == \
        ([] if lockstep else ['merlin4', 'merlin5'])


@pytest.mark.parametrize('ns,leader,needle', [
    ('merlin2', 'merlin2', 'cannot follow itself'), ('', 'merlin1', "ns = ''"),
    ('a/b', 'merlin1', "ns = 'a/b'"), ('merlin2', 'me rlin1', "leader = 'me rlin1'")])
def test_robot_specs_refuse_bad_names(ns, leader, needle):
    with pytest.raises(ValueError, match=needle):
        S.robot_specs(ns, leader)


def test_robot_launch_defaults_are_shipped_files():
    text = (LAUNCH / 'robot.launch.py').read_text()
    for name in ('merlin_experiment.yaml', 'bridge_example.yaml'):
        assert name in text and (ROOT / 'config' / name).is_file()
    S.load(ROOT / 'config' / 'merlin_experiment.yaml')


def test_scenario_launch_uses_the_runner_s_node_list():
    tree = ast.parse((LAUNCH / 'scenario.launch.py').read_text())
    assert _calls(tree, 'scenario_actions')
    src = (ROOT / 'merlin' / 'sim' / 'launch_actions.py').read_text()
    assert 'plug.node_specs(' in src and 'S.load(' in src and 'plug.params_file(' in src


def test_launch_descriptions_build_where_launch_ros_is_installed():
    pytest.importorskip('launch_ros', reason='launch_ros is not on PyPI (ROS installs only); '
                                             'the files are checked with ast above')
    from merlin.sim.launch_actions import scenario_actions
    assert len(scenario_actions('v_formation')) == len(S.node_specs(S.load('v_formation')))
    assert len(scenario_actions('convoy_experiment')) == 6     # sim, target, 3 agents, monitor
    for name in ('scenario.launch.py', 'robot.launch.py'):
        spec = importlib.util.spec_from_file_location(name.replace('.', '_'), LAUNCH / name)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        assert mod.generate_launch_description().entities
