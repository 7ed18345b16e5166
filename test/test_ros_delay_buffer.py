"""delay_buffer over DDS: holds each message for its delay, keeps stamps, counts losses."""
import time

import pytest

from rosutil import spin_until

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros


def test_two_buffers_in_one_process_delay_and_keep_stamps(node_process, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry

    from merlin.ros_util import diag_values, sec_to_stamp, stamp_to_sec
    node_process('delay_buffer', '--link', '/b1:/src/odom:/b1/leader/odom',
                 '--link', '/b2:/src/odom:/b2/leader/odom', '--ros-args',
                 '-p', 'delay_min:=0.3', '-p', 'delay_max:=0.3', '-p', 'ts:=0.1')
    node_process('delay_buffer', '--ros-args', '-r', '__ns:=/lossy', '-r', 'input:=/src/odom',
                 '-r', 'output:=/lossy/out', '-p', 'delay_min:=0.0', '-p', 'delay_max:=0.0',
                 '-p', 'loss:=0.5', '-p', 'seed:=3')
    n = ros_node
    got = {'/b1/leader/odom': [], '/b2/leader/odom': [], '/lossy/out': []}
    # arrival is DDS's reception time, not when this process gets to the callback:
    # one spin_once runs one callback, so on a loaded machine a backlog here would
    # add to every later hold (a stress run: 0.51 s growing to 1.02 s for 0.3 s)
    for topic, box in got.items():
        n.create_subscription(Odometry, topic,
                              lambda m, info, box=box: box.append((
                                  info['received_timestamp'] * 1e-9,      # [s] wall, epoch
                                  stamp_to_sec(m.header.stamp))), 50)
    diags = {}
    n.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.update(
        {s.name: diag_values(s) for s in m.status}), 50)
    pub = n.create_publisher(Odometry, '/src/odom', 50)
    spin_until(n, lambda: pub.get_subscription_count() >= 3
               and all(n.count_publishers(t) for t in got))
    sent = []
    for _ in range(30):
        msg = Odometry()
        t = time.time()
        sec_to_stamp(t, msg.header.stamp)
        pub.publish(msg)
        sent.append(t)
        n.executor_.spin_once(timeout_sec=0.05)
    spin_until(n, lambda: len(got['/b1/leader/odom']) == 30 and len(got['/b2/leader/odom']) == 30
               and '/lossy/delay_buffer' in diags
               and diags['/lossy/delay_buffer']['received'] == 30)
    for topic in ('/b1/leader/odom', '/b2/leader/odom'):
        stamps = [s for _, s in got[topic]]
        assert stamps == pytest.approx(sent, abs=1e-6)          # rule 4: stamps unchanged
        held = [arrive - s for arrive, s in got[topic]]
        assert min(held) >= 0.3 - 0.02 and max(held) < 1.0     # held for the delay
    lossy = diags['/lossy/delay_buffer']
    assert lossy['lost'] + lossy['released'] + lossy['pending'] == 30
    assert 5 <= lossy['lost'] <= 25
    spin_until(n, lambda: len(got['/lossy/out']) == lossy['released'])


def test_bad_link_option_is_refused():
    import subprocess
    import sys
    out = subprocess.run([sys.executable, '-m', 'merlin', 'delay_buffer', '--link', 'x:y'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--link 'x:y' must be NAMESPACE:INPUT:OUTPUT" in out.stderr
