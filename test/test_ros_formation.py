"""
Formation nodes over real DDS: runner cleanup, stale leader, bad parameters.

The exactness of whole scenario runs against the offline simulator is
test_ros_lockstep.py's.
"""
import math
import os
import signal
import subprocess
import sys
import time

from merlin.param import PatientCall
import pytest

from rosutil import children, spin_until

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros

RHO_TOL = 0.001                    # [m]
ALPHA_TOL = math.radians(0.05)     # [rad]


def test_nodes_stop_when_the_runner_is_killed(tmp_path):
    """A runner killed by SIGKILL (a CI timeout, say) leaves no nodes on the domain."""
    # no_delay: 7 node processes, a lighter load for the tests running beside this one
    runner = subprocess.Popen([sys.executable, '-m', 'merlin', 'scenario', 'no_delay',
                               '--no-plot', '--no-record', '--quiet',
                               '--out', str(tmp_path / 'r')],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 60
        kids = {}
        while time.monotonic() < end and len(kids) < 7:     # sim, leader, 4 followers, monitor
            time.sleep(0.2)
            kids = children(runner.pid)
        assert len(kids) >= 7, kids
    finally:
        runner.kill()
        runner.wait()
    end = time.monotonic() + 20
    while time.monotonic() < end and any(os.path.exists(f'/proc/{p}') and
                                         _state(p) != 'Z' for p in kids):
        time.sleep(0.2)
    alive = [c for p, c in kids.items() if os.path.exists(f'/proc/{p}') and _state(p) != 'Z']
    for p in kids:                                       # do not leave them for other tests
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
    assert not alive, alive


def _state(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0]
    except OSError:
        return 'Z'


def _odom(t, x, y, theta, v):
    from nav_msgs.msg import Odometry

    from merlin.ros_util import state_to_odom
    from merlin_formation.model import State
    return state_to_odom(State(t, x, y, theta, v, 0.0), Odometry())


def test_stale_leader_stops_the_follower_and_it_resumes(node_process, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import diag_values
    node_process('follower', '--ros-args', '-r', '__ns:=/stale', '-p', 'rho_d:=2.0',
                 '-p', 'leader_timeout:=1.0', '-p', 'delay_max:=0.8', '-p', 'own_timeout:=5.0')
    n = ros_node
    cmds, views = [], []
    n.create_subscription(TwistStamped, '/stale/cmd_vel', cmds.append, 50)
    n.create_subscription(DiagnosticArray, '/stale/formation',
                          lambda m: views.append(diag_values(m.status[0])), 50)
    own = n.create_publisher(Odometry, '/stale/odom', 50)
    lead = n.create_publisher(Odometry, '/stale/leader/odom', 50)
    spin_until(n, lambda: own.get_subscription_count() and lead.get_subscription_count()
               and n.count_publishers('/stale/cmd_vel') and n.count_publishers('/stale/formation'))
    t0 = time.time()

    def drive_until(cond, with_leader, timeout=20.0):
        """Send odometry every 0.1 s until ``cond()`` (a loaded machine may answer late)."""
        end = time.monotonic() + timeout
        while not (views and cmds and cond()):
            assert time.monotonic() < end, f'not within {timeout} s: {views[-1:]}'
            t = time.time() - t0
            if with_leader:
                lead.publish(_odom(t, 0.5 * t, 0.0, 0.0, 0.5))
            own.publish(_odom(t, 0.5 * t - 2.0, -0.5, 0.0, 0.5))
            n.executor_.spin_once(timeout_sec=0.1)

    def moving():
        return cmds[-1].twist.linear.x != 0.0

    drive_until(lambda: views[-1]['status'] == 'ok' and moving(), True)
    drive_until(lambda: views[-1]['status'] == 'stale' and not moving(), False)   # silent
    assert views[-1]['delay'] > 1.0                     # > leader_timeout
    assert cmds[-1].twist.angular.z == 0.0
    drive_until(lambda: views[-1]['status'] == 'ok' and moving(), True)           # fresh again


@pytest.mark.parametrize('args,needle', [
    (['-p', 'k_rho:=5.0'], 'k_rho = 5.0 with delay_max = 0.8 s gives k_rho*T = 4'),
    (['-p', 'mode:=pd', '-p', 'd_alpha:=-1.0'], 'd_alpha = -1.0 is outside the stability region'),
    (['-p', 'mode:=pid'], "mode = 'pid' is not one of"),
    (['-p', 'leader_timeout:=0.5'], 'leader_timeout = 0.5 s must be > delay_max = 0.8 s'),
])
def test_bad_parameters_are_refused_at_start_with_a_message(args, needle):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'follower', '--ros-args', *args],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert needle in out.stderr and 'Traceback' not in out.stderr


def test_unstable_gains_set_live_are_refused(node_process, ros_node):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    node_process('follower', '--ros-args', '-r', '__ns:=/live')
    n = ros_node
    cli = n.create_client(SetParameters, '/live/follower/set_parameters')
    spin_until(n, cli.service_is_ready)

    def set_k(value):
        req = SetParameters.Request(parameters=[Parameter(name='k_rho', value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
        call = PatientCall(cli, req)
        spin_until(n, call.done)
        return call.result().results[0]

    bad = set_k(3.0)
    assert not bad.successful and 'k_rho = 3.0' in bad.reason and '1.69' in bad.reason
    ok = set_k(1.0)
    assert ok.successful
