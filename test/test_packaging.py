"""
Packaging: colcon and venv installs.

colcon builds the package and the install tree is what ``ros2 run`` needs;
a venv install puts nothing but ``merlin`` on PATH.
"""
import ast
import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _setup_executables():
    """Return ``setup.py``'s ``EXECUTABLES`` dict (read, not run: ``setup()`` must not start)."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and [t.id for t in node.targets] == ['EXECUTABLES']:
            return ast.literal_eval(node.value)
    raise AssertionError('setup.py has no EXECUTABLES dict')


EXECUTABLES = sorted(_setup_executables())
# colcon from the venv running the tests, else from PATH
COLCON = shutil.which('colcon', path=os.pathsep.join([str(Path(sys.executable).parent),
                                                      os.environ.get('PATH', '')]))


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if COLCON is None:
        pytest.skip('colcon is not installed (pip install colcon-common-extensions)')
    ws = tmp_path_factory.mktemp('ws')
    files = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    for f in files:
        dst = ws / 'src' / 'merlin' / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst)
    listed = subprocess.run([COLCON, 'list'], cwd=ws, capture_output=True, text=True)
    assert '(ros.ament_python)' in listed.stdout, listed.stdout + listed.stderr
    built = subprocess.run([COLCON, 'build', '--event-handlers', 'console_direct-'], cwd=ws,
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    return ws / 'install' / 'merlin'


def test_executables_are_under_lib_merlin(workspace):
    for name in EXECUTABLES:
        assert (workspace / 'lib' / 'merlin' / name).is_file(), name


def test_share_holds_config_launch_package_xml_and_the_ament_index_entry(workspace):
    share = workspace / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'merlin').is_file()
    assert (share / 'merlin' / 'package.xml').is_file()
    assert (share / 'merlin' / 'launch' / 'scenario.launch.py').is_file()
    shipped = {p.name for p in (ROOT / 'config').glob('*.yaml')}
    assert shipped and shipped <= {p.name for p in (share / 'merlin' / 'config').glob('*.yaml')}
    policies = {p.name for p in (ROOT / 'config' / 'sros2').glob('*.xml')}    # docs/security.md
    assert policies == {'policy.xml', 'convoy_policy.xml'}
    assert policies <= {p.name for p in (share / 'merlin' / 'config' / 'sros2').glob('*.xml')}


def test_installed_executable_runs_and_finds_its_share_dir(workspace):
    ws = workspace.parent.parent
    out = subprocess.run(['bash', '-c', 'source install/local_setup.bash && '
                          'install/merlin/lib/merlin/scenario --list'],
                         cwd=ws, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'v_formation' in out.stdout
    assert str(workspace / 'share' / 'merlin' / 'config') in out.stdout


def test_package_xml_declares_every_runtime_dependency():
    text = (ROOT / 'package.xml').read_text()
    for dep in ['rclpy', 'std_msgs', 'nav_msgs', 'geometry_msgs', 'diagnostic_msgs',
                'rosgraph_msgs', 'rcl_interfaces', 'python3-numpy', 'python3-scipy',
                'python3-yaml', 'python3-matplotlib', 'python3-serial', 'launch_ros']:
        assert f'<exec_depend>{dep}</exec_depend>' in text, dep
    assert '<build_type>ament_python</build_type>' in text


# Every dependency key that package.xml may use, checked against ros/rosdistro at commit
# 8468e88ccd523427f9131e39d2af0938f1c298b2 (2026-08-22): the ROS packages are released in
# jazzy/distribution.yaml, the system keys have an ubuntu entry in rosdep/python.yaml.  Recheck
# with a rosdistro clone:
#     MERLIN_ROSDISTRO_GIT=/path/to/rosdistro/.git pytest test/test_packaging.py
ROSDEP_CHECKED = {
    'ros': {'rclpy', 'builtin_interfaces', 'std_msgs', 'geometry_msgs', 'nav_msgs',
            'diagnostic_msgs', 'rosgraph_msgs', 'rcl_interfaces', 'ament_index_python', 'launch',
            'launch_ros', 'ament_copyright', 'ament_flake8', 'ament_pep257', 'tf2_msgs',
            'visualization_msgs'},
    'system': {'python3-numpy', 'python3-scipy', 'python3-yaml', 'python3-matplotlib',
               'python3-serial', 'python3-rosbags-pip', 'python3-pytest', 'python3-hypothesis'},
}


def _package_xml_keys():
    import xml.etree.ElementTree as ET
    root = ET.parse(ROOT / 'package.xml').getroot()
    tags = ('depend', 'exec_depend', 'build_depend', 'buildtool_depend', 'test_depend',
            'build_export_depend')
    return {e.text.strip() for t in tags for e in root.iter(t)}


def test_package_xml_uses_only_rosdep_keys_that_resolve():
    unknown = _package_xml_keys() - ROSDEP_CHECKED['ros'] - ROSDEP_CHECKED['system']
    assert not unknown, f'{sorted(unknown)}: not checked against rosdistro (see ROSDEP_CHECKED)'


def _rosdistro_keys(gitdir):
    """(ROS packages of jazzy, rosdep keys with an ubuntu entry) of a rosdistro git repository."""
    import yaml

    def show(path):
        return yaml.safe_load(subprocess.run(['git', '--git-dir', gitdir, 'show', f'HEAD:{path}'],
                                             capture_output=True, text=True, check=True).stdout)
    released = set()
    for repo, spec in show('jazzy/distribution.yaml')['repositories'].items():
        if 'release' in spec:
            released.update(spec['release'].get('packages', [repo]))
    system = set()
    for name in ('base.yaml', 'python.yaml'):
        system.update(k for k, v in show(f'rosdep/{name}').items()
                      if isinstance(v, dict) and 'ubuntu' in v)
    return released, system


@pytest.mark.skipif(not os.environ.get('MERLIN_ROSDISTRO_GIT'),
                    reason='set MERLIN_ROSDISTRO_GIT to a ros/rosdistro git directory')
def test_checked_keys_are_in_rosdistro():
    released, system = _rosdistro_keys(os.environ['MERLIN_ROSDISTRO_GIT'])
    assert ROSDEP_CHECKED['ros'] <= released, ROSDEP_CHECKED['ros'] - released
    assert ROSDEP_CHECKED['system'] <= system, ROSDEP_CHECKED['system'] - system
    assert 'python3-rosbags' not in system     # the key package.xml used to name


def test_setup_py_does_not_require_the_ros_wheels():
    text = (ROOT / 'setup.py').read_text()
    req = text[text.index('install_requires'):text.index(']', text.index('install_requires'))]
    assert 'rclpy' not in req and 'ros-' not in req


def test_the_executable_list_holds_the_programs_the_docs_use():
    assert {'follower', 'delay_buffer', 'sim', 'leader', 'monitor', 'scenario', 'tune', 'echo',
            'bridge', 'robot_emulator', 'hil', 'param', 'topic',
            'sros2_policy'} <= set(EXECUTABLES)


def _system_path():
    """PATH without virtual environments' ``bin`` directories (what the system offers)."""
    dirs = [d for d in os.environ.get('PATH', os.defpath).split(os.pathsep) if d]
    dirs += ['/usr/local/bin', '/usr/bin', '/bin', '/usr/sbin', '/sbin']
    return os.pathsep.join(d for d in dirs if not (Path(d).parent / 'pyvenv.cfg').exists())


@pytest.fixture(scope='module')
def fresh_venv(tmp_path_factory):
    """Install merlin with ``pip install --no-deps .`` into a new, empty venv."""
    venv = tmp_path_factory.mktemp('fresh') / 'venv'
    subprocess.run([sys.executable, '-m', 'venv', '--without-pip', str(venv)], check=True,
                   timeout=120)
    py = venv / 'bin' / 'python'
    # the running pip installs into the new interpreter (pip >= 22.3: --python)
    out = subprocess.run([sys.executable, '-m', 'pip', '--python', str(py), 'install', '-q',
                          '--no-deps', '--no-input', str(ROOT)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return venv


def test_venv_install_shadows_no_system_command(fresh_venv):
    records = list(fresh_venv.glob('lib/python*/site-packages/merlin-*.dist-info/RECORD'))
    assert len(records) == 1, records
    site = records[0].parent.parent
    bindir = (fresh_venv / 'bin').resolve()
    entries = [line.rsplit(',', 2)[0] for line in records[0].read_text().splitlines() if line]
    on_path = sorted(Path(os.path.normpath(site / e)).name for e in entries
                     if Path(os.path.normpath(site / e)).parent.resolve() == bindir)
    assert 'merlin' in on_path
    system = _system_path()
    shadowing = [n for n in on_path if shutil.which(n, path=system) is not None]
    assert not shadowing, f'{shadowing} shadow commands on {system}'
    assert all(n == 'merlin' or n.startswith('merlin-') for n in on_path), on_path
    assert not set(on_path) & set(EXECUTABLES), on_path


def test_venv_dispatcher_lists_every_executable_through_the_private_group(fresh_venv):
    # --help only reads the entry points (the venv has no numpy or rclpy: --no-deps)
    out = subprocess.run([str(fresh_venv / 'bin' / 'merlin'), '--help'], capture_output=True,
                         text=True, timeout=60, env=dict(os.environ, PYTHONPATH=''))
    assert out.returncode == 0, out.stderr
    listed = {line.strip() for line in out.stdout.splitlines() if line.startswith('  ')}
    assert set(EXECUTABLES) <= listed, out.stdout


@pytest.mark.parametrize('path', ['figs/fig3_7_p_chart.png', 'runs/v_formation-20260101/bag',
                                  'runs/hil-v_formation-x/summary.json', '.venv/bin/merlin',
                                  'build/lib/merlin/cli.py', 'install/merlin/lib/merlin/echo',
                                  'log/latest_build', 'merlin.egg-info/PKG-INFO'])
def test_outputs_of_documented_commands_are_ignored(path):
    if not (ROOT / '.git').exists():
        pytest.skip('not a git work tree')
    out = subprocess.run(['git', 'check-ignore', '-q', '--no-index', path], cwd=ROOT)
    assert out.returncode == 0, f'{path} is not ignored by .gitignore'


def test_no_tracked_file_is_ignored():
    if not (ROOT / '.git').exists():
        pytest.skip('not a git work tree')
    out = subprocess.run(['git', 'ls-files', '-ci', '--exclude-standard'], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    assert out.stdout == ''


def test_license_file_is_the_apache_2_0_text_that_setup_py_and_package_xml_declare():
    text = (ROOT / 'LICENSE').read_text()
    assert text.lstrip().startswith('Apache License')
    assert 'Version 2.0, January 2004' in text and 'END OF TERMS AND CONDITIONS' in text
    assert "license='Apache-2.0'" in (ROOT / 'setup.py').read_text()
    assert '<license>Apache-2.0</license>' in (ROOT / 'package.xml').read_text()
