"""sim and leader over DDS: kinematics and limits, stale-command stop, paths and teleop."""
import math
import time

import pytest

from rosutil import spin_until

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros


def test_sim_saturates_and_stops_a_robot_whose_commands_go_stale(node_process, ros_node):
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import fill_cmd, odom_to_state
    node_process('sim', '--ros-args', '-p', 'robots:=[s1]', '-p', 'lockstep:=false',
                 '-p', 'rate:=1.0', '-p', 'cmd_timeout:=0.3', '-p', 'v_max:=1.0',
                 '-p', 'wheelbase:=0.5', '-p', 'beta_max:=0.3', '-p', 'publish_clock:=false')
    n = ros_node
    states = []
    n.create_subscription(Odometry, '/s1/odom', lambda m: states.append(odom_to_state(m)), 50)
    pub = n.create_publisher(TwistStamped, '/s1/cmd_vel', 10)
    spin_until(n, lambda: pub.get_subscription_count() and len(states) > 2)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:          # asks for 3 m/s and a sharp turn
        pub.publish(fill_cmd(TwistStamped(), states[-1].t, 3.0, 3.0 * math.tan(1.0) / 0.5))
        n.executor_.spin_once(timeout_sec=0.05)
    moving = states[-1]
    assert moving.v == pytest.approx(1.0)                               # |v| <= v_max
    assert moving.omega == pytest.approx(1.0 * math.tan(0.3) / 0.5)    # |beta| <= beta_max
    spin_until(n, lambda: states[-1].t > moving.t + 1.0)               # commands stop
    assert states[-1].v == 0.0 and states[-1].omega == 0.0
    a, b = states[-3], states[-1]
    assert (a.x, a.y) == pytest.approx((b.x, b.y))                      # and it stands still


def test_a_watchdog_stop_halts_the_car_at_once_but_is_no_fresh_command(node_process, ros_node):
    """
    Free run: a watchdog stop zeroes the car's speeds at once but is no fresh command.

    A follower's watchdog stop (``frame_id: watchdog``) does not refresh the
    command's age: a robot whose follower lost its odometry is stopped once,
    as stale, however many watchdog stops follow.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import fill_cmd, odom_to_state
    from merlin.sim.lockstep import WATCHDOG
    node_process('sim', '--ros-args', '-p', 'robots:=[s1]', '-p', 'lockstep:=false',
                 '-p', 'rate:=1.0', '-p', 'cmd_timeout:=0.3', '-p', 'v_max:=1.0',
                 '-p', 'publish_clock:=false')
    n = ros_node
    states, counts = [], []
    n.create_subscription(Odometry, '/s1/odom', lambda m: states.append(odom_to_state(m)), 50)
    n.create_subscription(DiagnosticArray, '/diagnostics', lambda m: counts.append(
        {v.key: v.value for v in m.status[0].values}), 10)
    pub = n.create_publisher(TwistStamped, '/s1/cmd_vel', 10)
    spin_until(n, lambda: pub.get_subscription_count() and len(states) > 2)

    def send(v, frame_id=''):
        pub.publish(fill_cmd(TwistStamped(), states[-1].t, v, 0.0, frame_id=frame_id))
        n.executor_.spin_once(timeout_sec=0.05)

    end = time.monotonic() + 20.0              # a loaded machine may apply it late
    while time.monotonic() < end and states[-1].v != pytest.approx(1.0):
        send(1.0)
    assert states[-1].v == pytest.approx(1.0)
    stop_from = states[-1].t
    # watchdog stops, stamped fresh, until the sim reports 1 s (> cmd_timeout) later
    end = time.monotonic() + 20.0
    while time.monotonic() < end and not (counts and float(counts[-1]['t']) >= stop_from + 1):
        send(0.0, WATCHDOG)
    c = counts[-1]
    assert float(c['t']) >= stop_from + 1, c
    assert int(c['watchdog_commands']) >= 5, c
    assert int(c['stale_stops']) == 1, c       # stale, although the stops keep coming
    assert int(c['commands_old']) == 0, c
    # halted by the first stop that arrived, and stopped from then on
    after = [s for s in states if stop_from < s.t <= float(c['t'])]
    first = next(i for i, s in enumerate(after) if s.v == 0.0)
    assert all(s.v == 0.0 for s in after[first:]), after


def test_leader_drives_its_path_and_relays_teleop(node_process, ros_node):
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry

    from merlin.ros_util import fill_cmd, state_to_odom
    from merlin_formation.model import State
    node_process('leader', '--ros-args', '-r', '__ns:=/l1', '-p', 'path:=circle',
                 '-p', 'v:=0.5', '-p', 'beta:=0.1', '-p', 'wheelbase:=0.5')
    node_process('leader', '--ros-args', '-r', '__ns:=/l2', '-p', 'path:=teleop',
                 '-p', 'v_max:=1.0', '-p', 'teleop_timeout:=0.3', '-p', 'wheelbase:=0.5')
    n = ros_node
    cmds = {'l1': [], 'l2': []}
    odom = {}
    tele = n.create_publisher(TwistStamped, '/l2/teleop/cmd_vel', 10)
    for r in cmds:
        n.create_subscription(TwistStamped, f'/{r}/cmd_vel', cmds[r].append, 50)
        odom[r] = n.create_publisher(Odometry, f'/{r}/odom', 10)
    spin_until(n, lambda: all(p.get_subscription_count() for p in odom.values())
               and tele.get_subscription_count()
               and all(n.count_publishers(f'/{r}/cmd_vel') for r in cmds))

    def tick(teleop=None):
        for r in cmds:
            odom[r].publish(state_to_odom(State(time.time(), 0, 0, 0), Odometry()))
        if teleop is not None:
            tele.publish(fill_cmd(TwistStamped(), time.time(), *teleop))
        n.executor_.spin_once(timeout_sec=0.05)

    end = time.monotonic() + 30.0                         # a loaded machine may be slow
    for _ in range(20):
        tick(teleop=(2.0, 0.4))
    while time.monotonic() < end and not (len(cmds['l1']) >= 5 and len(cmds['l2']) >= 5
                                          and cmds['l2'][-1].twist.linear.x > 0.0):
        tick(teleop=(2.0, 0.4))
    c1, c2 = cmds['l1'][-1].twist, cmds['l2'][-1].twist
    assert (c1.linear.x, c1.angular.z) == pytest.approx((0.5, 0.5 * math.tan(0.1) / 0.5))
    assert c2.linear.x == pytest.approx(1.0)              # teleop clamped to v_max
    assert c2.angular.z == pytest.approx(1.0 * math.tan(math.atan(0.5 * 0.4 / 2.0)) / 0.5)
    # teleop goes silent: the relay stops (after teleop_timeout on its clock; a loaded
    # machine may deliver queued commands late, so wait for the stop with a deadline)
    # and stays stopped while the path leader drives on
    end = time.monotonic() + 30.0
    while time.monotonic() < end and cmds['l2'][-1].twist.linear.x != 0.0:
        tick()
    assert cmds['l2'][-1].twist.linear.x == 0.0, 'the teleop relay did not stop'
    mark = len(cmds['l2'])
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        tick()
    assert len(cmds['l2']) > mark and all(c.twist.linear.x == 0.0 for c in cmds['l2'][mark:])
    assert cmds['l1'][-1].twist.linear.x == 0.5
