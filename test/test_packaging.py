"""colcon builds the package and the install tree is what ``ros2 run`` needs."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
EXECUTABLES = ['follower', 'delay_buffer', 'sim', 'leader', 'monitor', 'scenario', 'tune',
               'echo', 'bridge', 'robot_emulator', 'hil']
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


def test_installed_executable_runs_and_finds_its_share_dir(workspace):
    ws = workspace.parent.parent
    out = subprocess.run(['bash', '-c', 'source install/local_setup.bash && '
                          'install/merlin/lib/merlin/scenario --list'],
                         cwd=ws, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'v_formation' in out.stdout and str(workspace / 'share' / 'merlin' / 'config') in out.stdout


def test_package_xml_declares_every_runtime_dependency():
    text = (ROOT / 'package.xml').read_text()
    for dep in ['rclpy', 'std_msgs', 'nav_msgs', 'geometry_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
                'rcl_interfaces', 'python3-numpy', 'python3-scipy', 'python3-yaml',
                'python3-matplotlib', 'python3-serial', 'launch_ros']:
        assert f'<exec_depend>{dep}</exec_depend>' in text, dep
    assert '<build_type>ament_python</build_type>' in text


def test_setup_py_does_not_require_the_ros_wheels():
    text = (ROOT / 'setup.py').read_text()
    req = text[text.index('install_requires'):text.index(']', text.index('install_requires'))]
    assert 'rclpy' not in req and 'ros-' not in req
