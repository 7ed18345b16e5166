"""
The ``bridge`` and ``robot_emulator`` nodes as real processes over DDS, UDP and a pty.

Each test starts its node processes with ``python -m merlin <executable>``
and always kills them.  The processes and the test's own ROS context use
domain 40 + the xdist worker index (MERLIN_TEST_DOMAIN_BASE + 5 + the index
when that is set), on localhost.  Nothing waits a fixed
time: every wait is for a condition (matched endpoints, a frame, a
message), with a generous upper bound for a loaded CI machine.
"""
import json
import math
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest

rclpy = pytest.importorskip('rclpy')
pytestmark = [pytest.mark.ros, pytest.mark.slow]

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402,I100
from geometry_msgs.msg import TwistStamped  # noqa: E402
from merlin.param import PatientCall  # noqa: E402
from merlin.ros_util import diag_values, fill_cmd, odom_to_state, stamp_to_sec  # noqa: E402
from merlin_bridge.protocol import (AuthKey, CommandFlags, CommandFrame, decode,  # noqa: E402
                                    HeartbeatFrame, Sender, StateFlags, StateFrame, to_us)
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

WAIT = 30.0              # [s] upper bound of any one wait (discovery takes ~3 s)
_WORKER = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
_BASE = os.environ.get('MERLIN_TEST_DOMAIN_BASE')
DOMAIN = (int(_BASE) + 5 if _BASE else 40) + (int(_WORKER[2:]) if _WORKER[2:].isdigit() else 0)
KEY_HEX = bytes(range(200, 232)).hex()
KEY = AuthKey(bytes.fromhex(KEY_HEX))


# -- processes and the test's own ROS node ----------------------------------------------------

def _env(tmp):
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=os.path.join(tmp, 'ros-log'), PYTHONUNBUFFERED='1')
    env.setdefault('HOME', tempfile.gettempdir())
    return env


def _arg(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    return str(value)


class Proc:
    """A merlin node process; its output goes to a log file shown when a test fails."""

    def __init__(self, tmp, executable, label, ros_args):
        self.log_path = os.path.join(tmp, f'{label}-{executable}.log')
        self.log = open(self.log_path, 'w')
        self.proc = subprocess.Popen([sys.executable, '-m', 'merlin', executable, *ros_args],
                                     stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=_env(tmp))

    def output(self):
        if not self.log.closed:
            self.log.flush()
        with open(self.log_path) as f:
            return f.read()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture(name='procs')
def fixture_procs(tmp_path):
    """
    Start node processes; all are stopped at the end.

    ``procs(executable, namespace, **params)`` starts a node.

    ``procs.args(executable, label, ros_args)`` starts one with ready-made arguments.
    """
    started = []

    def args(executable, label, ros_args):
        p = Proc(str(tmp_path), executable, label, ros_args)
        started.append(p)
        return p

    def start(executable, namespace, **params):
        ros_args = ['--ros-args', '-r', f'__ns:={namespace}']
        for name, value in params.items():
            ros_args += ['-p', f'{name}:={_arg(value)}']
        return args(executable, namespace.strip('/'), ros_args)
    start.args = args
    yield start
    for p in reversed(started):
        p.stop()


class Harness:
    """The test's ROS node, in its own context on the test domain."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN)
        self.node = rclpy.create_node('merlin_bridge_test', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.diag = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

    def _on_diag(self, msg):
        for status in msg.status:
            self.diag[status.name] = (status, diag_values(status))

    def status(self, name_prefix):
        """Return the newest diagnostics values of the status whose name starts with the prefix."""
        for name, (_, values) in self.diag.items():
            if name.startswith(name_prefix):
                return values
        return None

    def spin_until(self, cond, what, procs=(), timeout=WAIT, also=None):
        """Spin until ``cond()`` is true (and return it); ``also()`` runs on every turn."""
        end = time.monotonic() + timeout
        while True:
            if also is not None:
                also()
            got = cond()
            if got:
                return got
            for p in procs:
                if p.proc.poll() is not None:
                    raise AssertionError(f'{what}: process exited:\n{p.output()[-3000:]}')
            if time.monotonic() > end:
                logs = '\n'.join(p.output()[-2000:] for p in procs)
                diag = {name: values for name, (_, values) in self.diag.items()}
                raise AssertionError(f'timed out after {timeout} s waiting for {what}\n{logs}'
                                     f'\ndiagnostics: {diag}')
            self.executor.spin_once(timeout_sec=0.01)

    def now(self):
        return self.node.get_clock().now().nanoseconds * 1e-9

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture(name='ros')
def fixture_ros():
    h = Harness()
    yield h
    h.close()


class FakePeer:
    """A UDP socket standing in for the robot (or the station) in front of a node."""

    def __init__(self, robot_id, key=None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.tx = Sender(robot_id, key)
        self.key = key
        self.remote = None
        self.frames = []

    def poll(self):
        while True:
            try:
                data, source = self.sock.recvfrom(4096)
            except BlockingIOError:
                return self.frames
            self.remote = source
            self.frames.append(decode(data, self.key))

    def of(self, cls, where=lambda f: True):
        return [f for f in self.poll() if type(f) is cls and where(f)]

    def send(self, data, to=None):
        self.sock.sendto(data, to or self.remote)

    def close(self):
        self.sock.close()


@pytest.fixture(name='peer_factory')
def fixture_peer_factory():
    made = []

    def make(robot_id, key=None):
        p = FakePeer(robot_id, key)
        made.append(p)
        return p
    yield make
    for p in made:
        p.close()


def every(period, action):
    """
    ``also`` callback for :meth:`Harness.spin_until`: run ``action()`` every ``period`` s.

    DDS may report a match a moment before the first sample can get through,
    so a test repeats what it sends until the effect shows.
    """
    last = [-math.inf]

    def tick():
        if time.monotonic() - last[0] >= period:
            last[0] = time.monotonic()
            action()
    return tick


def cmd_msg(t, v, omega):
    return fill_cmd(TwistStamped(), t, v, omega)


def wait_matched(ros, procs, *endpoints):
    ros.spin_until(lambda: all((e.get_subscription_count() if hasattr(e, 'publish')
                                else e.get_publisher_count()) > 0 for e in endpoints),
                   'DDS discovery', procs)


# -- bridge alone, in front of a fake robot ------------------------------------------------------

def test_bridge_contract_with_a_fake_robot(ros, procs, peer_factory, tmp_path):
    """STATE -> odom, cmd_vel -> COMMAND (atan, clamp, stale stamps), refusals, watchdog."""
    key_file = tmp_path / 'robot7.key'
    key_file.write_text(KEY_HEX + '\n')
    os.chmod(key_file, 0o600)
    robot = peer_factory(7, KEY)
    bridge = procs('bridge', '/rig', bind_address='127.0.0.1', bind_port=0,
                   peer_address='127.0.0.1', peer_port=robot.port, robot_id=7,
                   key_file=str(key_file), wheelbase=0.25, v_max=1.0, beta_max=0.5,
                   cmd_timeout=0.5, diagnostics_period=0.2)
    odoms = []
    n = ros.node
    odom_sub = n.create_subscription(Odometry, '/rig/odom', odoms.append, 100)
    cmd_pub = n.create_publisher(TwistStamped, '/rig/cmd_vel', 10)
    # the bridge holds the robot stopped from the start: its stops tell us its address
    ros.spin_until(lambda: robot.of(CommandFrame), 'the first stop', [bridge])
    first = robot.of(CommandFrame)[0]
    assert first.v == 0.0 and first.flags == CommandFlags.WATCHDOG
    wait_matched(ros, [bridge], cmd_pub, odom_sub)

    # STATE -> odom (stamped now: the bridge refuses stamps beyond max_clock_offset)
    omega = 0.4 * math.tan(0.1) / 0.25
    stamps = []

    def send_state():
        stamps.append(to_us(time.time()))
        robot.send(robot.tx.pack(StateFrame, stamps[-1], 1.5, -2.0, 0.75, 0.4, 0.1, omega, 0))
    ros.spin_until(lambda: odoms, 'odom', [bridge], also=every(0.2, send_state))
    state = odom_to_state(odoms[0])
    assert min(abs(state.t - s * 1e-6) for s in stamps) < 1e-6
    assert (state.x, state.y, state.theta, state.v) == pytest.approx((1.5, -2.0, 0.75, 0.4))
    assert state.omega == pytest.approx(omega)
    assert odoms[0].header.frame_id == 'odom' and odoms[0].child_frame_id == 'base_link'

    # cmd_vel -> COMMAND: beta = atan(l omega / v), then the limits (3.5)
    def driving(f):
        return not f.flags & CommandFlags.WATCHDOG
    robot.frames.clear()
    ros.spin_until(lambda: robot.of(CommandFrame, driving), 'a COMMAND', [bridge],
                   also=every(0.2, lambda: cmd_pub.publish(
                       cmd_msg(ros.now(), 0.5, 0.5 * math.tan(0.3) / 0.25))))
    cmd = robot.of(CommandFrame, driving)[0]
    assert cmd.robot_id == 7
    assert (cmd.v, cmd.beta, cmd.flags) == (0.5, pytest.approx(0.3), 0)
    robot.frames.clear()
    cmd_pub.publish(cmd_msg(ros.now(), 3.0, 0.0))            # matched and flowing by now
    ros.spin_until(lambda: robot.of(CommandFrame, driving), 'a clamped COMMAND', [bridge])
    cmd = robot.of(CommandFrame, driving)[0]
    assert (cmd.v, cmd.beta, cmd.flags) == (1.0, 0.0, CommandFlags.CLAMPED)
    # a stale stamp is refused: no COMMAND, and counted
    ros.spin_until(lambda: (ros.status('/rig/bridge') or {}).get('cmd_stale', 0) >= 1,
                   'cmd_stale in diagnostics', [bridge],
                   also=every(0.5, lambda: cmd_pub.publish(cmd_msg(ros.now() - 5.0, 0.7, 0.0))))
    assert not robot.of(CommandFrame, lambda f: f.v == 0.7)

    # watchdog: cmd_vel went silent, stops follow
    ros.spin_until(lambda: robot.of(CommandFrame, lambda f: f.flags & CommandFlags.WATCHDOG
                                    and f.seq > cmd.seq), 'a watchdog stop', [bridge])
    stop = robot.of(CommandFrame, lambda f: f.flags & CommandFlags.WATCHDOG)[-1]
    assert stop.v == 0.0 and stop.beta == 0.0
    ros.spin_until(lambda: (ros.status('/rig/bridge') or {}).get('watchdog_stops', 0) >= 1,
                   'watchdog_stops in diagnostics', [bridge])

    # refusals: wrong robot id, wrong peer, replay, wrong tag, no tag -- none reach odom
    before = len(odoms)
    replay = robot.tx.pack(StateFrame, to_us(time.time()), 9.0, 9.0, 0.0, 0.0, 0.0, 0.0, 0)
    robot.send(replay)
    ros.spin_until(lambda: len(odoms) > before, 'odom of the frame to replay', [bridge])
    assert odom_to_state(odoms[-1]).x == 9.0
    before = len(odoms)
    target = robot.remote
    robot.send(Sender(8, KEY, seq=10**6).pack(StateFrame, to_us(time.time()), *[0.0] * 6))
    stranger = peer_factory(7, KEY)
    stranger.send(Sender(7, KEY, seq=10**6).pack(StateFrame, to_us(time.time()), *[0.0] * 6),
                  target)
    robot.send(replay)
    robot.send(Sender(7, AuthKey(bytes(32)), seq=10**6).pack(StateFrame, to_us(time.time()),
                                                             *[0.0] * 6))
    robot.send(Sender(7, None, seq=10**6).pack(StateFrame, to_us(time.time()), *[0.0] * 6))
    robot.send(replay[:-1])                                           # truncated
    robot.send(robot.tx.pack(StateFrame, to_us(time.time()), 4.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0))
    ros.spin_until(lambda: len(odoms) > before, 'odom of the marker frame', [bridge])

    def all_counted():
        d = ros.status('/rig/bridge') or {}
        return (d.get('rejected_wrong_robot', 0) >= 1 and d.get('rejected_wrong_peer', 0) >= 1
                and d.get('rejected_replayed', 0) >= 1 and d.get('rejected_bad_auth', 0) >= 2
                and d.get('rejected_bad_length', 0) >= 1) and d
    d = ros.spin_until(all_counted, 'every refusal counted', [bridge])
    assert [odom_to_state(m).x for m in odoms[before:]] == [4.0]
    assert d['link'] == 'up' and d['authentication'] == 'on' and d['handler_errors'] == 0
    assert d['frames_rejected'] == sum(v for k, v in d.items() if k.startswith('rejected_'))
    assert 0.0 <= d['last_frame_age'] < 5.0
    bridge.stop()
    assert 'Traceback' not in bridge.output()


@pytest.mark.parametrize('params,message', [
    ({'wheelbase': -0.1}, 'wheelbase'),
    ({'heartbeat_rate': 1.0}, 'heartbeat_rate = 1.0 Hz'),
    ({'peer_address': 'no-such-host.invalid'}, 'no-such-host.invalid'),
    ({'key_file': '/nonexistent/robot.key'}, "key_file '/nonexistent/robot.key'"),
    ({'transport': 'tcp'}, "transport = 'tcp'"),
])
def test_bridge_refuses_bad_parameters_at_start(procs, params, message):
    p = procs('bridge', '/bad', bind_port=0, **params)
    assert p.proc.wait(4 * WAIT) == 2
    out = p.output()
    assert 'refused to start' in out and message in out and 'Traceback' not in out


def test_bridge_refuses_bad_live_changes(ros, procs, peer_factory):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    robot = peer_factory(1)
    bridge = procs('bridge', '/live', bind_address='127.0.0.1', bind_port=0,
                   peer_port=robot.port, robot_id=1, v_max=2.0)
    client = ros.node.create_client(SetParameters, '/live/bridge/set_parameters')
    ros.spin_until(client.service_is_ready, 'the parameter service', [bridge])

    def set_double(name, value):
        req = SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=value))])
        call = PatientCall(client, req)
        ros.spin_until(call.done, f'set {name}', [bridge])
        return call.result().results[0]
    bad = set_double('cmd_timeout', 0.05)              # shorter than the watchdog period
    assert not bad.successful and 'heartbeat_rate' in bad.reason and 'cmd_timeout' in bad.reason
    bad = set_double('beta_max', 1.6)                  # outside the declared range
    assert not bad.successful and 'beta_max' in bad.reason
    assert set_double('v_max', 0.5).successful
    cmd_pub = ros.node.create_publisher(TwistStamped, '/live/cmd_vel', 10)
    wait_matched(ros, [bridge], cmd_pub)
    robot.frames.clear()
    ros.spin_until(lambda: robot.of(CommandFrame, lambda f: f.v > 0), 'a COMMAND', [bridge],
                   also=every(0.2, lambda: cmd_pub.publish(cmd_msg(ros.now(), 2.0, 0.0))))
    assert robot.of(CommandFrame, lambda f: f.v > 0)[0].v == 0.5     # the new limit


# -- emulator alone, in front of a fake station -------------------------------------------------

def emulator_endpoint(ros, namespace, procs):
    values = ros.spin_until(lambda: ros.status(f'{namespace}/robot_emulator'),
                            'emulator diagnostics', procs)
    return values['endpoint']


def test_emulator_drives_and_stops_on_link_loss(ros, procs, peer_factory):
    station = peer_factory(3)
    emu = procs('robot_emulator', '/emu', bind_address='127.0.0.1', bind_port=0, robot_id=3,
                peer_port=station.port, link_timeout=0.3, diagnostics_period=0.2)
    host, port = emulator_endpoint(ros, '/emu', [emu]).rsplit(':', 1)
    station.send(station.tx.pack(CommandFrame, to_us(time.time()), 0.5, 0.0), (host, int(port)))

    def moving():
        return [f for f in station.of(StateFrame) if f.v == 0.5 and f.flags == 0]
    ros.spin_until(moving, 'STATE frames of a moving robot', [emu])
    # (the emulator answers the fixed station port from its start: LINK_LOSS before the
    # first command too)
    first = moving()[0].seq

    def lost_after_moving():
        return station.of(StateFrame, lambda f: f.flags & StateFlags.LINK_LOSS
                          and f.seq > first)
    # the station goes silent: the robot stops by itself and says why
    ros.spin_until(lost_after_moving, 'a LINK_LOSS STATE', [emu])
    states = [f for f in station.of(StateFrame) if f.seq >= first]
    lost = lost_after_moving()
    assert all(f.v == 0.0 for f in lost)
    assert len({f.x for f in lost}) == 1                     # it does not move any more
    assert max(f.x for f in states) == lost[0].x > 0.0
    assert [f.seq for f in states] == sorted(f.seq for f in states)
    # a heartbeat brings the link back, but not the old command
    station.send(station.tx.pack(HeartbeatFrame, to_us(time.time())))
    ros.spin_until(lambda: station.of(StateFrame, lambda f: f.seq > lost[-1].seq
                                      and not f.flags & StateFlags.LINK_LOSS),
                   'the link back', [emu])
    assert all(f.v == 0.0 for f in station.of(StateFrame) if f.seq > lost[-1].seq)


# -- the chain: cmd_vel -> bridge -> UDP or pty -> emulator -> bridge -> odom -------------------

def start_chain(ros, procs, namespace, transport, link_timeout=0.5):
    learn = {} if transport == 'serial' else {'peer_port': 0, 'learn_peer': True}
    emu = procs('robot_emulator', namespace, transport='pty' if transport == 'serial' else 'udp',
                bind_address='127.0.0.1', bind_port=0, robot_id=5, link_timeout=link_timeout,
                diagnostics_period=0.2, **learn)
    endpoint = emulator_endpoint(ros, namespace, [emu])
    if transport == 'serial':
        link = {'transport': 'serial', 'serial_device': endpoint, 'baud': 115200}
    else:
        link = {'bind_address': '127.0.0.1', 'bind_port': 0, 'peer_address': '127.0.0.1',
                'peer_port': int(endpoint.rsplit(':', 1)[1])}
    bridge = procs('bridge', namespace, robot_id=5, cmd_timeout=0.4, diagnostics_period=0.2,
                   link_timeout=link_timeout, **link)
    return emu, bridge


@pytest.mark.parametrize('transport', ['udp', 'serial'])
def test_watchdog_stops_the_emulated_robot(ros, procs, transport):
    ns = f'/chain_{transport}'
    # the link timeouts well above the watchdog's 0.4 s: on a loaded machine a telemetry
    # gap of 0.5 s would report the link down, and this test is about the watchdog
    emu, bridge = start_chain(ros, procs, ns, transport, link_timeout=3.0)
    odoms = []
    n = ros.node
    n.create_subscription(Odometry, f'{ns}/odom', odoms.append, 100)
    cmd_pub = n.create_publisher(TwistStamped, f'{ns}/cmd_vel', 10)
    ros.spin_until(lambda: odoms, 'odom through the chain', [emu, bridge])
    wait_matched(ros, [emu, bridge], cmd_pub)
    omega = 0.6 * math.tan(0.2) / 0.25
    ros.spin_until(lambda: odom_to_state(odoms[-1]).v == 0.6, 'the robot driving', [emu, bridge],
                   also=every(0.05, lambda: cmd_pub.publish(cmd_msg(ros.now(), 0.6, omega))))
    moving = odom_to_state(odoms[-1])
    assert moving.omega == pytest.approx(omega)
    # cmd_vel stops: the bridge's watchdog stops the robot
    mark = len(odoms)
    ros.spin_until(lambda: len(odoms) > mark and odom_to_state(odoms[-1]).v == 0.0,
                   'the robot stopped', [emu, bridge])
    stopped = odom_to_state(odoms[-1])
    assert stopped.x != moving.x or stopped.y != moving.y
    d = ros.spin_until(lambda: (ros.status(f'{ns}/bridge') or {}).get('watchdog_stops', 0) >= 1
                       and ros.status(f'{ns}/bridge'), 'watchdog_stops', [emu, bridge])
    assert d['link'] == 'up'
    assert d['robot_link_loss'] == 'False'          # stopped by the watchdog, not link loss
    refused = {k: v for k, v in d.items() if k.startswith('rejected_') and v}
    assert d['rejected_bad_crc'] == 0 and d['frames_rejected'] == 0 and \
        d['handler_errors'] == 0, (refused, d['handler_errors'])
    emu_d = ros.status(f'{ns}/robot_emulator')
    assert emu_d['link'] == 'up' and emu_d['link_losses'] == 0
    assert emu_d['commands'] >= 1 and emu_d['frames_rejected'] == 0
    # the estop topic engages and releases the robot's emergency stop
    from std_msgs.msg import Bool
    estop = n.create_publisher(Bool, f'{ns}/estop', 10)
    wait_matched(ros, [emu, bridge], estop)

    def robot_flag(value):
        return lambda: (ros.status(f'{ns}/bridge') or {}).get('robot_estop') == value
    ros.spin_until(robot_flag('True'), 'the ESTOP flag', [emu, bridge],
                   also=every(0.3, lambda: estop.publish(Bool(data=True))))
    assert odom_to_state(odoms[-1]).v == 0.0
    ros.spin_until(robot_flag('False'), 'the ESTOP released', [emu, bridge],
                   also=every(0.3, lambda: estop.publish(Bool(data=False))))
    assert ros.status(f'{ns}/robot_emulator')['estops'] == 1
    # stamps are the robot's measurement times, one per sample, increasing
    stamps = [stamp_to_sec(m.header.stamp) for m in odoms]
    assert all(a < b for a, b in zip(stamps, stamps[1:]))
    for p in (bridge, emu):
        p.stop()
        assert 'Traceback' not in p.output()


# -- a follower scenario through bridge and emulator, against the offline simulator -------------

HIL_DURATION = 30.0      # [s] of sim time, at real-time pace
HIL_SETTLE = 20.0        # [s] statistics start here, as in the shipped scenarios
HIL_STD_MAX = 0.02       # [m] rho_std after settling


def hil_scenario(tmp_path):
    """
    ``config/v_formation.yaml`` cut down to the leader and one follower, merlin2.

    PD (3.19) with the Thm 3.5 gains under piecewise-constant 0.4-0.8 s
    delays (the offline simulator draws the same delays): the follower
    compensates with its own state at the leader's stamp, so the robot's
    timestamps must survive the round trip through the protocol.  Law (3.9)
    would be a sharper test of the kinematics, but its result depends on
    whether the delayed leader message or the own odometry reaches the
    follower first, in any DDS run (bridge or not).
    """
    import yaml
    src = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'v_formation.yaml'
    doc = yaml.safe_load(src.read_text())
    doc['merlin_scenario']['ros__parameters'].update(
        links=['merlin1>merlin2'], duration=HIL_DURATION, settle_time=HIL_SETTLE)
    sim = doc['/**/sim']['ros__parameters']
    sim['robots'] = ['merlin1', 'merlin2']
    for robot in ('merlin3', 'merlin4', 'merlin5'):
        sim.pop(robot)
        doc.pop(f'/{robot}/follower', None)
        doc.pop(f'/{robot}/delay_buffer', None)
    path = tmp_path / 'hil.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize('transport', ['udp', 'serial', 'udp-hosts'])
def test_follower_through_bridge_and_emulator_matches_the_offline_simulator(
        tmp_path, transport):
    """
    Follower -> bridge -> UDP or pty -> emulator -> bridge -> odom, against the offline result.

    Runs the documented command (docs/bridge.md), ``merlin hil``:
    ``sim`` simulates the leader only and drives ``/clock`` at real-time
    pace, the emulator stands in for merlin2 behind a bridge, every node in
    its own process.  Tolerance (``merlin_bridge.hil.TOLERANCE``, stated in
    docs/bridge.md): after settling, rho_mean within 2 cm, alpha_mean within
    1 deg and rho_std within 2 cm of the offline simulator, at least 80 % of
    its samples.  ``udp-hosts``: the same with ``--hosts``, merlin2's follower,
    delay buffer, bridge and emulator in merlin2's network namespace, the
    sim, leader and monitor in the station's (as root; skipped otherwise).
    """
    from merlin.sim.hosts import missing_privileges
    from merlin_bridge import hil
    hosts = transport.endswith('-hosts')
    if hosts and missing_privileges():
        pytest.skip(missing_privileges())
    transport = transport.split('-')[0]
    path = hil_scenario(tmp_path)
    out = tmp_path / 'run'
    cmd = [sys.executable, '-m', 'merlin', 'hil', str(path), '--robot', 'merlin2',
           '--transport', transport, '--json', '--quiet', '--out', str(out), '--timeout', '240'
           ] + (['--hosts'] if hosts else [])
    proc = subprocess.run(cmd, env=_env(str(tmp_path)), stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=300)
    logs = '\n'.join(f'--- {f.name}\n' + f.read_text(errors='replace')[-1500:]
                     for f in sorted((out / 'logs').glob('*.log')))
    assert proc.returncode in (0, 3), f'{proc.stderr}\n{logs}'
    result = json.loads(proc.stdout)
    got, want = result['followers']['merlin2'], result['offline']['merlin2']
    chain = result['chain']['merlin2']
    bridge, emu = chain['bridge'], chain['robot_emulator']
    detail = f'HIL {got}\noffline {want}\nchain {chain}\n{proc.stderr}'
    assert result['tolerance'] == hil.TOLERANCE
    assert result['within_tolerance'] and proc.returncode == 0, detail
    assert abs(got['rho_mean'] - want['rho_mean']) < 0.02, detail
    assert abs(got['alpha_mean'] - want['alpha_mean']) < math.radians(1.0), detail
    assert got['rho_std'] < HIL_STD_MAX, detail
    assert got['counts']['own_dropped_old'] == 0, detail       # one odometry per sample
    # the bridge is the only source of merlin2's odometry: the sim drives the leader only
    assert chain['odom_publishers'] == 1
    assert bridge['transport'].startswith('udp' if transport == 'udp' else 'serial /dev/')
    # the chain itself refused nothing and never fell back on its safety stops mid-run
    # a command is stale at the bridge when it is older than cmd_timeout on arrival: on a
    # loaded machine (the soak and other DDS tests beside this one) a few of the ~290 are
    assert bridge['frames_rejected'] == 0 and bridge['cmd_stale'] <= 0.02 * HIL_DURATION / 0.1, \
        detail
    assert bridge['odom_published'] >= 0.8 * HIL_DURATION / 0.1, detail
    assert emu['frames_rejected'] == 0 and emu['link_losses'] <= 1, detail
    assert emu['commands'] >= 0.8 * HIL_DURATION / 0.1, detail
    if transport == 'serial':
        assert bridge['framer_bad_crc'] == 0 and bridge['framer_garbage_bytes'] == 0, detail
    if hosts:
        nodes = result['hosts']['merlin2']['nodes']
        assert sorted(nodes) == ['merlin2_bridge', 'merlin2_delay_buffer', 'merlin2_follower',
                                 'merlin2_robot_emulator'], result['hosts']
        assert sorted(result['hosts']['station']['nodes']) == [
            'merlin1_leader', 'monitor', 'sim'], result['hosts']
