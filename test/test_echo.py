"""``merlin echo``: the venv's stand-in for ``ros2 topic echo``."""
from merlin import echo
import pytest
from rosutil import spin_until
import yaml

rclpy = pytest.importorskip('rclpy')


def _odom():
    from nav_msgs.msg import Odometry
    m = Odometry()
    m.header.frame_id = 'odom'
    m.header.stamp.sec = 12
    m.pose.pose.position.x = 1.5
    m.twist.twist.linear.x = 0.5
    return m


def test_to_plain_keeps_field_order_and_values():
    plain = echo.to_plain(_odom())
    assert list(plain) == ['header', 'child_frame_id', 'pose', 'twist']
    assert plain['header'] == {'stamp': {'sec': 12, 'nanosec': 0}, 'frame_id': 'odom'}
    assert plain['pose']['pose']['position'] == {'x': 1.5, 'y': 0.0, 'z': 0.0}
    assert plain['pose']['covariance'] == [0.0] * 36
    assert all(type(x) is float for x in plain['pose']['covariance'])
    assert echo.to_plain(_odom(), no_arr=True)['pose']['covariance'] == \
        '<sequence type: 36 elements>'
    text = echo.format_message(plain)
    assert text.endswith('---\n')
    assert yaml.safe_load(text[:-4]) == plain


@pytest.mark.parametrize('path, want', [('twist.twist.linear.x', 0.5),
                                        ('pose.covariance[35]', 0.0),
                                        ('header.frame_id', 'odom')])
def test_select_field(path, want):
    assert echo.select(echo.to_plain(_odom()), path) == want


@pytest.mark.parametrize('path, message', [('twist.nope', "no field 'nope'"),
                                           ('pose.covariance[36]', 'index [36] out of range'),
                                           ('pose..x', "no field ''")])
def test_select_bad_field_is_named(path, message):
    with pytest.raises(KeyError, match=message.replace('[', r'\[').replace(']', r'\]')):
        echo.select(echo.to_plain(_odom()), path)


@pytest.mark.parametrize('name, message', [('nav_msgs/msg/Nope', 'unknown message type'),
                                           ('Odometry', 'must look like pkg/msg/Name')])
def test_bad_type_is_named(name, message):
    with pytest.raises(ValueError, match=message):
        echo.message_class(name)


def test_message_class_short_form():
    from nav_msgs.msg import Odometry
    assert echo.message_class('nav_msgs/Odometry') is Odometry


@pytest.mark.ros
def test_echo_prints_a_formation_message_over_dds(node_process, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray

    from merlin.ros_util import diag_status
    proc = node_process('echo', '/merlin9/formation', '--count', '2', '--field',
                        'status[0].values')
    pub = ros_node.create_publisher(DiagnosticArray, '/merlin9/formation', 10)
    msg = DiagnosticArray(status=[diag_status('merlin9 formation', 0, 'ok',
                                              {'rho': 2.0, 'mode': 'pd'})])
    spin_until(ros_node, lambda: pub.get_subscription_count() >= 1, timeout=30)
    spin_until(ros_node, lambda: pub.publish(msg) or proc.proc.poll() is not None, timeout=30)
    out = proc.stop()
    assert proc.proc.returncode == 0, out
    docs = [d for d in out.split('---\n') if d.strip()]
    assert len(docs) == 2
    assert yaml.safe_load(docs[0]) == [{'key': 'rho', 'value': '2.0'},
                                       {'key': 'mode', 'value': 'pd'}]


def test_echo_gives_up_cleanly_on_an_absent_topic(node_process):
    proc = node_process('echo', '/nobody/here', '--timeout', '0.5')
    proc.proc.wait(30)
    out = proc.stop()
    assert proc.proc.returncode == 2
    assert 'no publisher of /nobody/here within --timeout 0.5 s' in out
    assert 'Traceback' not in out


def _diag():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    return DiagnosticArray(status=[DiagnosticStatus(
        level=b'\x02', name='merlin9 formation',
        values=[KeyValue(key='rho', value='2.0'), KeyValue(key='mode', value='pd')])])


def test_level_byte_is_a_number():
    plain = echo.to_plain(_diag())
    assert plain['status'][0]['level'] == 2
    assert 'level: 2\n' in echo.format_message(plain)
    assert echo.view(_diag(), 'status[0].level') == 2


def test_field_is_selected_before_arrays_are_elided():
    # issue 11: --field status[0].values --no-arr failed with "index [0] out of range"
    assert echo.view(_diag(), 'status[0].values', no_arr=True) == [
        {'key': 'rho', 'value': '2.0'}, {'key': 'mode', 'value': 'pd'}]
    assert echo.view(_diag(), 'status[0]', no_arr=True)['values'] == \
        '<sequence type: 2 elements>'
    assert echo.view(_diag(), 'status', no_arr=True)[0]['values'] == \
        '<sequence type: 2 elements>'
    assert echo.view(_diag(), None, no_arr=True)['status'] == '<sequence type: 1 elements>'
