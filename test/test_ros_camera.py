"""
The ``camera`` node and a ``source: relative`` follower refuse what cannot be certified.

Each bad start-up value gives one line naming the value and the bound, and
exit code 2 (as every merlin node, test/test_startup_errors.py); live
changes go through the same checks, and ``source`` is fixed at start.
"""
import subprocess

import pytest

rclpy = pytest.importorskip('rclpy')

from merlin.param import PatientCall  # noqa: E402,I100
from rosutil import merlin_cmd, spin_until  # noqa: E402,I100

pytestmark = pytest.mark.ros


def _refused(*argv):
    out = subprocess.run(merlin_cmd(*argv), capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in out.stderr, out.stderr
    return lines[0]


@pytest.mark.parametrize('argv, words', [
    (('camera', '--ros-args', '-p', 'dropout:=1.0'),
     ['/camera: dropout = 1.0 must lie in [0, 1)']),
    (('camera', '--ros-args', '-p', 'delay_min:=0.7'),
     ['delay_max = 0.6 s must be >= delay_min = 0.7 s']),
    (('camera', '--ros-args', '-p', 'range_max:=0.2'),
     ['range_max = 0.2 m must be > range_min = 0.3 m']),
    (('follower', '--ros-args', '-p', 'source:=relative', '-p', 'mode:=uncompensated'),
     ["mode = 'uncompensated' with source = 'relative'"]),
    (('follower', '--ros-args', '-p', 'source:=relative', '-p', 'delay_max:=0.0'),
     ['delay_max = 0.0 s with source = relative']),
    (('follower', '--ros-args', '-p', 'source:=camera'),
     ["source = 'camera' is not one of leader, relative"]),
])
def test_bad_start_up_values_are_refused_in_one_line(argv, words):
    line = _refused(*argv)
    assert line.startswith('[merlin] refused to start'), line
    for w in words:
        assert w in line, line


def test_live_changes_of_a_relative_follower_are_checked_the_same_way(node_process, ros_node):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    node_process('follower', '--ros-args', '-r', '__ns:=/cam', '-p', 'source:=relative',
                 '-p', 'delay_max:=0.6')
    n = ros_node
    cli = n.create_client(SetParameters, '/cam/follower/set_parameters')
    spin_until(n, cli.service_is_ready)

    def set_param(name, value):
        v = (ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
             if isinstance(value, str) else
             ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        call = PatientCall(cli, SetParameters.Request(parameters=[Parameter(name=name, value=v)]))
        spin_until(n, call.done)
        return call.result().results[0]

    r = set_param('source', 'leader')
    assert not r.successful and 'source, target_speed and leader_reports are fixed at start' \
        in r.reason, r.reason
    r = set_param('mode', 'uncompensated')
    assert not r.successful and "with source = 'relative'" in r.reason, r.reason
    r = set_param('delay_max', 0.0)
    assert not r.successful and 'delay_max = 0.0 s with source = relative' in r.reason, r.reason
    assert set_param('speed_window', 2.0).successful
