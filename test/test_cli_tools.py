"""
``merlin param`` and ``merlin topic``: the venv's stand-ins for ``ros2 param`` / ``ros2 topic``.

The DDS tests run the tool as a process against a node of the test itself
(spun while the tool runs), so each costs one short process start.
"""
import subprocess

import pytest

rclpy = pytest.importorskip('rclpy')

from merlin import param as P  # noqa: E402,I100
from merlin import ros_util  # noqa: E402
from merlin import topic as TP  # noqa: E402
from rosutil import merlin_cmd, spin_until  # noqa: E402

LIMIT = 50.0      # the test node's own validator refuses k above this


def _tool(node, *argv, timeout=60):
    """Run ``merlin <argv>`` while spinning ``node``; return the finished process."""
    proc = subprocess.Popen(merlin_cmd(*argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, stdin=subprocess.DEVNULL)
    try:
        spin_until(node, lambda: proc.poll() is not None, timeout=timeout)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err


@pytest.fixture
def param_node(ros_node):
    """Make the test node with ``k`` in [0, 100] (descriptor) refused above LIMIT (validator)."""
    ros_util.declare(ros_node, 'k', 1.0, 'a gain', unit='1/s', low=0.0, high=100.0)

    def check(changes):
        bad = [c for c in changes if c.name == 'k' and c.value > LIMIT]
        return ros_util.set_result(f'k = {bad[0].value} is above {LIMIT}' if bad else None)
    ros_node.add_on_set_parameters_callback(check)
    return ros_node


@pytest.mark.ros
def test_param_list_get_describe(param_node):
    name = param_node.get_fully_qualified_name()
    code, out, err = _tool(param_node, 'param', 'list', name)
    assert code == 0, err
    assert '  k\n' in out and '  use_sim_time\n' in out
    code, out, err = _tool(param_node, 'param', 'get', name, 'k')
    assert (code, out) == (0, 'Double value is: 1.0\n'), err
    code, out, err = _tool(param_node, 'param', 'describe', name, 'k')
    assert code == 0, err
    assert out.splitlines() == ['Parameter name: k', '  Type: double',
                                '  Description: a gain [1/s]', '  Constraints:',
                                '    Min value: 0.0', '    Max value: 100.0']


@pytest.mark.ros
@pytest.mark.parametrize('value, ok, reason', [
    (str(LIMIT), True, ''),                                  # just inside the validator
    ('50.5', False, f'k = 50.5 is above {LIMIT}'),           # just outside: its reason
    ('5', False, "Wrong parameter type, expected 'Type.DOUBLE' got 'Type.INTEGER'"),
])
def test_param_set_reports_the_node_reason(param_node, value, ok, reason):
    code, out, err = _tool(param_node, 'param', 'set', param_node.get_fully_qualified_name(),
                           'k', value)
    if ok:
        assert (code, out, err) == (0, 'Set parameter successful\n', '')
        assert param_node.get_parameter('k').value == float(value)
    else:
        assert code == 1 and out == ''
        assert err.startswith('Setting parameter failed') and reason in err, err
        assert param_node.get_parameter('k').value == 1.0


@pytest.mark.ros
def test_param_on_an_absent_node_says_node_not_found():
    out = subprocess.run(merlin_cmd('param', '--timeout', '0.5', 'get', '/nobody', 'k'),
                         capture_output=True, text=True, timeout=60)
    assert (out.returncode, out.stderr) == (1, 'Node not found\n')


def test_param_labels_follow_ros2_param_get():
    from rcl_interfaces.msg import ParameterValue
    assert P.value_text(ParameterValue(type=3, double_value=0.5)) == ('Double value is:', 0.5)
    assert P.value_text(ParameterValue(type=2, integer_value=7)) == ('Integer value is:', 7)
    assert P.value_text(ParameterValue(type=0)) == ('Parameter not set.', None)
    assert P.absolute_name('merlin2/follower') == '/merlin2/follower'


class _Future:
    def __init__(self):
        self.value = None

    def done(self):
        return self.value is not None

    def result(self):
        return self.value


class _LossyClient:
    """A client whose first ``lost`` responses never arrive (ros2/ros2#1253)."""

    def __init__(self, lost):
        self.lost = lost
        self.futures = []

    def call_async(self, request):
        self.futures.append(_Future())
        return self.futures[-1]

    def answer(self):
        """Answer every request so far; the first ``lost`` answers are dropped."""
        for i, f in enumerate(self.futures):
            if i >= self.lost and f.value is None:
                f.value = f'response {i + 1}'


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_patient_call_sends_again_after_resend_seconds_until_answered():
    client, clock = _LossyClient(lost=2), _Clock()
    call = P.PatientCall(client, 'req', resend=1.0, clock=clock)
    client.answer()
    assert not call.done() and call.sends == 1
    clock.t = 0.999                        # just inside: no second send yet
    assert not call.done() and call.sends == 1
    clock.t = 1.0                          # at resend: sent again
    client.answer()
    assert not call.done() and call.sends == 2
    clock.t = 2.0
    assert not call.done() and call.sends == 3
    client.answer()                        # the third send is the first one answered
    assert call.done() and call.result() == 'response 3'
    clock.t = 10.0
    assert call.done() and call.sends == 3  # answered: never sent again


def test_patient_call_answered_at_once_sends_once():
    client, clock = _LossyClient(lost=0), _Clock()
    call = P.PatientCall(client, 'req', clock=clock)
    client.answer()
    clock.t = 5.0
    assert call.done() and call.result() == 'response 1' and call.sends == 1


@pytest.mark.parametrize('resend', [0.0, -1.0, float('nan')])
def test_patient_call_refuses_a_resend_period_that_is_not_positive(resend):
    with pytest.raises(ValueError, match=r'resend = .* s must be > 0'):
        P.PatientCall(_LossyClient(0), 'req', resend=resend)


@pytest.mark.ros
def test_topic_pub_once_reaches_a_subscriber(ros_node):
    from geometry_msgs.msg import TwistStamped
    got = []
    ros_node.create_subscription(TwistStamped, '/merlin_t/cmd_vel', got.append, 10)
    code, out, err = _tool(ros_node, 'topic', 'pub', '/merlin_t/cmd_vel',
                           'geometry_msgs/msg/TwistStamped',
                           '{header: {stamp: now, frame_id: base_link}, '
                           'twist: {linear: {x: 0.3}}}',
                           '--once')
    assert code == 0, err
    spin_until(ros_node, lambda: got, timeout=10)
    msg = got[0]
    assert msg.twist.linear.x == 0.3 and msg.header.frame_id == 'base_link'
    assert msg.header.stamp.sec > 0                          # 'now'
    assert out.startswith('publishing #1: ')


@pytest.mark.ros
def test_topic_list_shows_types(ros_node):
    from nav_msgs.msg import Odometry
    ros_node.create_publisher(Odometry, '/merlin_t/odom', 10)
    code, out, err = _tool(ros_node, 'topic', 'list', '-t', '--spin-time', '3.0')
    assert code == 0, err
    assert '/merlin_t/odom [nav_msgs/msg/Odometry]\n' in out


@pytest.mark.parametrize('values, message', [
    ('{linear: {q: 1.0}}', "no field 'linear.q' in geometry_msgs/msg/Vector3"),
    ('{linear: {x: fast}}', 'linear.x is double'),
    ('{linear: [1, 2]}', 'linear must be a mapping of fields'),
    ('{linear: {x: [1}', 'not valid YAML'),
])
def test_topic_pub_refuses_a_bad_message_in_one_line(values, message):
    out = subprocess.run(merlin_cmd('topic', 'pub', '/x', 'geometry_msgs/msg/Twist', values),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count('\n') == 1 and message in out.stderr, out.stderr
    assert 'Traceback' not in out.stderr


def test_fill_sets_nested_fields_and_sequences_of_messages():
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    msg = TP.fill(DiagnosticArray(), {'header': {'stamp': 'now'},
                                      'status': [{'name': 'a', 'level': 1,
                                                  'values': [{'key': 'rho', 'value': '2.0'}]}]},
                  now=Time(sec=5, nanosec=7))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 7)
    assert msg.status[0].name == 'a' and msg.status[0].values[0].key == 'rho'
    assert msg.status[0].level == b'\x01'


@pytest.mark.parametrize('kind, value, ok', [('uint8', 255, True), ('uint8', 256, False),
                                             ('int8', -128, True), ('int8', -129, False),
                                             ('double', 1, True), ('double', True, False),
                                             ('string', 'a', True), ('string', 1, False)])
def test_scalar_fields_are_checked_against_their_type(kind, value, ok):
    if ok:
        assert TP._scalar(kind, value, 'f') == value
    else:
        with pytest.raises(ValueError, match=f'f is {kind}'):
            TP._scalar(kind, value, 'f')
