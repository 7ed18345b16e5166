"""
Monitoring outputs (issue 11, items 5, 9, 10, 11): numbers, /diagnostics, frames, markers.

The pure parts (:mod:`merlin_formation.monitoring`) are checked against
Eq. (3.1); the follower node is driven in-process with its publishers
replaced by lists (no DDS), the sim-time check with a real ``/clock``
publisher.
"""
import json
import math
from pathlib import Path

from merlin_formation import params as P
from merlin_formation.control import Command
from merlin_formation.model import formation_outputs, State
from merlin_formation.monitoring import (desired_position, Every, frame_prefix, VALUE_FIELDS,
                                         VALUE_NAMES, values_vector)
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize('rho_d,alpha_d,theta_f', [
    (2.0, math.pi / 4, 0.0), (3.5, -math.pi / 6, 1.0), (1.5, 0.0, -2.5)])
def test_desired_position_has_the_desired_outputs_of_eq_3_1(rho_d, alpha_d, theta_f):
    leader = State(0.0, 1.0, -2.0, 0.3)
    x, y = desired_position(leader, theta_f, rho_d, alpha_d)
    rho, alpha, _ = formation_outputs(leader, State(0.0, x, y, theta_f))
    assert rho == pytest.approx(rho_d, abs=1e-12)
    assert alpha == pytest.approx(alpha_d, abs=1e-12)


def test_values_vector_follows_the_documented_order():
    cmd = Command(t=3.0, v=1.0, beta=0.1, omega=0.2, status='ok', rho=2.5, alpha=0.5, phi=0.1,
                  delay=0.6, saturated=True)
    data = dict(zip(VALUE_NAMES, values_vector(cmd, 2.0, 0.25)))
    assert len(VALUE_FIELDS) == len(data) == len(values_vector(cmd, 2.0, 0.25))
    assert data == {'t': 3.0, 'rho': 2.5, 'alpha': 0.5, 'phi': 0.1, 'rho_d': 2.0,
                    'alpha_d': 0.25, 'e_rho': 0.5, 'e_alpha': 0.25, 'delay': 0.6, 'v': 1.0,
                    'beta': 0.1, 'omega': 0.2, 'ok': 1.0, 'saturated': 1.0}
    stopped = dict(zip(VALUE_NAMES, values_vector(cmd._replace(status='stale'), 2.0, 0.25)))
    assert stopped['ok'] == 0.0


@pytest.mark.parametrize('param,namespace,prefix', [
    ('', '/merlin2', 'merlin2/'), ('', '/', ''), ('/', '/merlin2', ''),
    ('robot_a', '/merlin2', 'robot_a/'), ('/fleet/a/', '/x', 'fleet/a/')])
def test_frame_prefix_defaults_to_the_namespace(param, namespace, prefix):
    assert frame_prefix(param, namespace) == prefix


@pytest.mark.parametrize('period', [0.5, 2.0])
def test_every_allows_one_output_per_period(period):
    e = Every(period)
    assert e.due(10.0)
    assert not e.due(10.0 + period * (1 - 1e-9))          # just inside the period
    assert e.due(10.0 + period)                            # just at its end
    zero = Every(0.0)
    assert all(zero.due(10.0) for _ in range(3))


def test_monitoring_periods_are_rate_limited_by_default():
    table = {p.name: p for p in P.FOLLOWER}
    for name in ('values_period', 'diagnostics_period', 'markers_period', 'tf_period'):
        assert table[name].default > 0.0 and table[name].unit == 's'


# -- the node, without DDS ---------------------------------------------------------------------

@pytest.fixture
def rcl():
    rclpy = pytest.importorskip('rclpy')
    rclpy.init(args=[])
    made = []
    yield made
    for n in made:
        n.destroy_node()
    rclpy.try_shutdown()


def _follower(rcl, *params):
    from merlin_formation.follower_node import FollowerNode
    args = ['--ros-args', '--params-file', str(ROOT / 'config' / 'one_follower.yaml')]
    for p in params:
        args += ['-p', p]
    node = FollowerNode(namespace='/merlin2', cli_args=args, use_global_arguments=False)
    rcl.append(node)
    out = {}
    for name in ('pub_values', 'pub_diag', 'pub_markers', 'pub_cmd'):
        out[name] = []
        getattr(node, name).publish = out[name].append
    return node, out


def _steps(node, n):
    from nav_msgs.msg import Odometry
    from merlin.ros_util import state_to_odom
    node.on_leader(state_to_odom(State(0.0, 2.0, 0.0, 0.0, 1.0, 0.0), Odometry()))
    for k in range(n):
        node.on_own(state_to_odom(State(0.1 * k, 0.1 * k, 0.0, 0.0, 1.0, 0.0), Odometry()))


def test_every_step_with_zero_periods(rcl):
    node, out = _follower(rcl, 'values_period:=0.0', 'diagnostics_period:=0.0',
                          'markers_period:=0.0')
    _steps(node, 3)
    assert len(out['pub_values']) == len(out['pub_diag']) == len(out['pub_markers']) == 3
    values = out['pub_values'][-1]
    assert values.layout.dim[0].label.split(',') == list(VALUE_NAMES)
    data = dict(zip(VALUE_NAMES, values.data))
    assert data['t'] == pytest.approx(0.2) and data['delay'] == pytest.approx(0.2)
    assert data['ok'] == 1.0
    diag = out['pub_diag'][-1]
    assert diag.status[0].name == '/merlin2/follower'        # the fully qualified name
    slot, link = out['pub_markers'][-1].markers
    assert slot.ns == link.ns == '/merlin2/follower' and (slot.id, link.id) == (0, 1)
    assert slot.header.frame_id == 'odom'
    x, y = desired_position(State(0.0, 2.0, 0.0, 0.0), 0.0, 2.0, math.pi / 4)
    assert (slot.pose.position.x, slot.pose.position.y) == pytest.approx((x, y))
    assert [c for p in link.points for c in (p.x, p.y)] == pytest.approx([2.0, 0.0, 0.2, 0.0])
    assert out['pub_cmd'][-1].header.frame_id == 'merlin2/base_link'


def test_lockstep_follower_answers_the_resent_odometry_of_an_answered_step_again(rcl):
    from nav_msgs.msg import Odometry
    from merlin.ros_util import state_to_odom
    node, out = _follower(rcl, 'lockstep:=true')
    reports = []
    node.pub_form.publish = reports.append
    lead = state_to_odom(State(0.0, 2.0, 0.0, 0.0, 1.0, 0.0), Odometry())
    own = state_to_odom(State(0.0, 0.0, 0.0, 0.0, 1.0, 0.0), Odometry())
    node.on_own_step(own)
    assert out['pub_cmd'] == []                        # parked: no leader data of t = 0 yet
    node.on_leader_step(lead)
    node.on_own_step(own)                              # the sim's resend: answer lost?
    first, again = out['pub_cmd']
    assert again is first and first.header.frame_id == 'merlin2/base_link'
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (0, 0)
    assert len(reports) == 1                           # computed once, reported once
    assert node.gate.own_duplicates == 1 and node.repeated_answers == 1
    node.last_own_wall -= 10.0                         # own odometry silent: watchdog stop
    node.watchdog()
    assert out['pub_cmd'][-1].header.frame_id == 'watchdog' and first.twist.linear.x != 0.0


def test_long_periods_publish_once(rcl):
    node, out = _follower(rcl, 'values_period:=3600.0', 'diagnostics_period:=3600.0',
                          'markers_period:=3600.0')
    _steps(node, 5)
    assert len(out['pub_cmd']) == 5
    assert len(out['pub_values']) == len(out['pub_diag']) == len(out['pub_markers']) == 1


@pytest.mark.parametrize('prefix,base', [('/', 'base_link'), ('robot7', 'robot7/base_link')])
def test_frame_prefix_parameter(rcl, prefix, base):
    node, out = _follower(rcl, f'frame_prefix:={prefix}')
    _steps(node, 1)
    assert out['pub_cmd'][-1].header.frame_id == base
    assert node.odom_frame == base.replace('base_link', 'odom')


def test_tf_only_where_tf2_msgs_is_importable(rcl):
    import importlib.util
    node, _ = _follower(rcl)
    has_tf2 = importlib.util.find_spec('tf2_msgs') is not None
    assert (node.pub_tf is not None) is has_tf2
    if has_tf2:
        tr = node.tf.transforms[0]
        assert (tr.header.frame_id, tr.child_frame_id) == ('merlin2/odom', 'merlin2/base_link')


# -- item 5: a /clock publisher while use_sim_time is false ------------------------------------

@pytest.mark.parametrize('use_sim_time', [False, True])
def test_leader_warns_about_clock_without_sim_time(rcl, use_sim_time):
    import time
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from merlin_formation.leader_node import LeaderNode
    clock = Node('fake_sim')
    rcl.append(clock)
    clock.create_publisher(Clock, '/clock', 10)
    leader = LeaderNode(namespace='/merlin1', cli_args=[
        '--ros-args', '-p', f'use_sim_time:={str(use_sim_time).lower()}'],
        use_global_arguments=False)
    rcl.append(leader)
    check = leader.sim_time_check
    if use_sim_time:
        assert check.timer is None                       # nothing to check
        return
    ex = SingleThreadedExecutor()
    ex.add_node(leader)
    end = time.monotonic() + 20.0
    while check.warned is None and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    ex.remove_node(leader)
    assert check.warned == ['/fake_sim']


def test_foxglove_layout_plots_the_documented_fields():
    layout = json.loads((ROOT / 'config' / 'foxglove_layout.json').read_text())
    panels = layout['configById']
    plots = [p for k, p in panels.items() if k.startswith('Plot!')]
    assert plots
    for plot in plots:
        for path in plot['paths']:
            topic, _, index = path['value'].partition('.data[')
            robot = topic.split('/')[1]
            assert topic == f'/{robot}/formation/values'
            assert path['label'] == f'{robot} {VALUE_NAMES[int(index.rstrip("]"))]}'
    assert '/formation_markers' in panels['3D!formation']['topics']
    assert panels['DiagnosticSummary!status']['topicToRender'] == '/diagnostics'
