"""
Issue 10: the attacks on the bridge, against real nodes over UDP on 127.0.0.1.

Each test plays the attacker on the robots' network, knowing the protocol:
raw UDP from the test process, captured frames, forged source ports (on
127.0.0.1 the test simply sends from the peer's own socket), replays.
Items 1 (replay across a restart), 2 (reflected frames), 3 (one forged frame
wedging the link), 4 (a flood, counted), 6 (key file permissions), 7 (the
emulator's fixed peer port) and 8 (sequence wrap) are here; 5 (serial
reconnect) is in ``test_transport.py``, and the fuzzed receive path in
``test_fuzz.py``.  Every wait is for a condition, bounded by ``WAIT``.
"""
import os
import socket
import time

import pytest

rclpy = pytest.importorskip('rclpy')
pytestmark = [pytest.mark.ros, pytest.mark.slow]

from merlin.ros_util import odom_to_state  # noqa: E402,I100
from merlin_bridge.protocol import (CommandFrame, Sender, StateFrame, to_us,  # noqa: E402
                                    U32_MAX)
from nav_msgs.msg import Odometry  # noqa: E402
# the helpers and (imported for pytest) the fixtures peer_factory, procs, ros of the
# bridge's DDS tests
from test_bridge_ros import every, KEY, KEY_HEX, wait_matched  # noqa: E402
from test_bridge_ros import (fixture_peer_factory, fixture_procs,  # noqa: E402,F401
                             fixture_ros)

ROBOT = 4


def key_file(tmp_path, mode=0o600):
    path = tmp_path / 'robot.key'
    path.write_text(KEY_HEX + '\n')
    os.chmod(path, mode)
    return str(path)


def diag(ros, name):
    return ros.status(name) or {}


def endpoint(ros, ns, proc, not_this=None):
    """Return the emulator's ``(host, port)`` from its diagnostics (restarted: a new port)."""
    def new_endpoint():
        e = diag(ros, f'{ns}/robot_emulator').get('endpoint')
        return e if e and e != not_this else None
    host, port = ros.spin_until(new_endpoint, 'emulator diagnostics', [proc]).rsplit(':', 1)
    return host, int(port)


# -- items 1 and 7: a recorded session replayed into a restarted emulator ---------------------

def test_recording_replayed_into_a_restarted_emulator_is_refused(ros, procs, peer_factory,
                                                                 tmp_path):
    """
    Refuse a recorded session replayed into a restarted emulator (item 1).

    3 s of an authenticated COMMAND session at 1 m/s, recorded,
    replayed into a freshly restarted ``robot_emulator`` -- from the station's own address
    and port (a forged source) and from another port.  Nothing is accepted, the robot does
    not move, and its telemetry goes to the station's fixed port only (item 7).
    """
    key = key_file(tmp_path)
    station = peer_factory(ROBOT, KEY)
    attacker = peer_factory(ROBOT, KEY)
    # a lax clock bound (30 s, as with clocks hardly synchronised): the recording is then
    # younger than the bound, and what refuses it is the restart rule, not the bound
    params = {'bind_address': '127.0.0.1', 'bind_port': 0, 'peer_address': '127.0.0.1',
              'peer_port': station.port, 'robot_id': ROBOT, 'key_file': key, 'link_timeout': 0.5,
              'max_clock_offset': 30.0, 'diagnostics_period': 0.2}
    emu = procs('robot_emulator', '/victim', **params)
    target = endpoint(ros, '/victim', emu)
    # the session, recorded on the wire: the robot drives at 1 m/s
    recording = []

    def command():
        recording.append(station.tx.pack(CommandFrame, to_us(time.time()), 1.0, 0.0))
        station.send(recording[-1], target)
    start = time.monotonic()
    # 3 s and at least 25 commands (a loaded machine runs the 0.1 s timer late)
    ros.spin_until(lambda: time.monotonic() - start >= 3.0 and len(recording) >= 25 and
                   station.of(StateFrame, lambda f: f.v == 1.0),
                   'the robot driving at 1 m/s for 3 s', [emu], also=every(0.1, command))
    assert len(recording) >= 25
    emu.stop()
    station.poll()                           # drain what the old emulator sent
    station.frames.clear()
    # the emulator restarts; the attacker replays the recording twice over
    emu = procs('robot_emulator', '/victim', **params)
    target = endpoint(ros, '/victim', emu, not_this=f'{target[0]}:{target[1]}')
    for data in recording:
        station.send(data, target)           # forged source: the station's address and port
        attacker.send(data, target)          # another port of the station's host
    n = len(recording)

    def counted():
        d = diag(ros, '/victim/robot_emulator')
        return d.get('rejected_wrong_peer', 0) >= n and d.get('rejected_stale', 0) >= n and d
    d = ros.spin_until(counted, 'every replayed frame refused', [emu])
    assert d['frames_accepted'] == 0 and d['commands'] == 0
    # each copy refused once: from the other port before decoding, from the forged
    # source as stamped before the emulator started
    assert (d['rejected_wrong_peer'], d['rejected_stale'], d['frames_rejected']) == (n, n, 2 * n)
    assert d['link'] == 'never'
    assert (d['v'], d['x'], d['y']) == (0.0, 0.0, 0.0)
    # telemetry went to the station's port, never to the attacker's
    ros.spin_until(lambda: station.of(StateFrame), 'STATE at the station', [emu])
    assert all(f.v == 0.0 for f in station.of(StateFrame))
    assert attacker.poll() == []
    # the real station still drives it
    ros.spin_until(lambda: station.of(StateFrame, lambda f: f.v == 0.5), 'fresh commands',
                   [emu], also=every(0.1, lambda: station.send(
                       station.tx.pack(CommandFrame, to_us(time.time()), 0.5, 0.0), target)))
    emu.stop()
    assert 'Traceback' not in emu.output()


# -- items 2 and 8: reflected frames; sequence numbers across the wrap ----------------------------

def test_bridge_refuses_its_own_frames_and_takes_the_wrap(ros, procs, peer_factory, tmp_path):
    """
    Refuse the bridge's own frames (item 2) and take the sequence wrap (item 8).

    Item 2: the bridge's own (authenticated) COMMAND frames sent back to it from the robot's
    address (the robot is not running): all refused, nothing changes, the link stays down.
    Item 8: STATE frames across the 2**32 wrap, one reordered across it, all stamped alike:
    every one accepted.
    """
    robot = peer_factory(ROBOT, KEY)
    bridge = procs('bridge', '/mirror', bind_address='127.0.0.1', bind_port=0,
                   peer_address='127.0.0.1', peer_port=robot.port, robot_id=ROBOT,
                   key_file=key_file(tmp_path), diagnostics_period=0.2)
    ros.spin_until(lambda: len(robot.poll()) >= 5, "the bridge's stops", [bridge])
    reflected = 0
    raw = []
    end = time.monotonic() + 1.0
    while time.monotonic() < end or reflected < 10:
        try:
            data, source = robot.sock.recvfrom(4096)
        except BlockingIOError:
            ros.executor.spin_once(timeout_sec=0.02)
            continue
        raw.append(data)
        robot.send(data, source)                  # back where it came from, as the robot
        reflected += 1
    d = ros.spin_until(lambda: diag(ros, '/mirror/bridge').get('rejected_wrong_direction', 0)
                       >= reflected and diag(ros, '/mirror/bridge'), 'reflections refused',
                       [bridge])
    assert d['frames_accepted'] == 0 and d['replay_window_restarts'] == 0
    assert d['link'] == 'never' and d['state_rx'] == 0
    # item 8: the robot's counter wraps; one frame is reordered across the wrap
    odoms = []
    sub = ros.node.create_subscription(Odometry, '/mirror/odom', odoms.append, 100)
    wait_matched(ros, [bridge], sub)
    warm = Sender(ROBOT, KEY, seq=U32_MAX - 1000, from_robot=True)
    ros.spin_until(lambda: odoms, 'odom', [bridge], also=every(0.2, lambda: robot.send(
        warm.pack(StateFrame, to_us(time.time()), -1.0, 0.0, 0.0, 0.0, 0.0, 0.0))))
    stamp = to_us(time.time())
    order = [U32_MAX - 2, U32_MAX - 1, 0, 1, U32_MAX, 2]           # U32_MAX arrives late
    for i, seq in enumerate(order):
        robot.send(StateFrame(ROBOT, seq, stamp, 100.0 + seq % 1000, 0.0, 0.0, 0.0, 0.0,
                              0.0).serialize(KEY))
    want = {100.0 + seq % 1000 for seq in order}
    ros.spin_until(lambda: want <= {odom_to_state(m).x for m in odoms}, 'odom of every frame',
                   [bridge])
    d = ros.spin_until(lambda: diag(ros, '/mirror/bridge').get('state_rx', 0) >= 7 and
                       diag(ros, '/mirror/bridge'), 'the counters', [bridge])
    assert d['rejected_stale'] == 0 and d['rejected_replayed'] == 0
    assert d['replay_window_restarts'] == 0 and d['link'] == 'up'
    bridge.stop()
    assert 'Traceback' not in bridge.output()


# -- items 3 and 4: one forged far-future frame; a flood from a wrong peer ------------------------

def test_forged_frame_cannot_wedge_and_a_flood_is_counted(ros, procs, peer_factory):
    """
    Refuse a forged frame without wedging (item 3), count a flood (item 4).

    Item 3, the attack as found: one unauthenticated frame with sequence 0xFFFFFFFF and a
    far-future stamp, from the robot's address: refused, no impossible odom stamp, real frames
    keep coming through.  Item 4: a burst of datagrams from a wrong peer is refused and every
    datagram is counted (refused, or dropped in the kernel), refusals are logged at most once
    a second, and real frames still get through.
    """
    robot = peer_factory(ROBOT)
    bridge = procs('bridge', '/wedge', bind_address='127.0.0.1', bind_port=0,
                   peer_address='127.0.0.1', peer_port=robot.port, robot_id=ROBOT,
                   diagnostics_period=0.2)
    ros.spin_until(lambda: robot.poll(), "the bridge's first stop", [bridge])
    odoms = []
    sub = ros.node.create_subscription(Odometry, '/wedge/odom', odoms.append, 1000)
    wait_matched(ros, [bridge], sub)
    tx = Sender(ROBOT, seq=100, from_robot=True)

    sent_real = [0]                      # real frames sent (since the flood began, later)

    def real(x):
        def send():
            robot.send(tx.pack(StateFrame, to_us(time.time()), x, 0.0, 0.0, 0.0, 0.0, 0.0))
            sent_real[0] += 1
        return send
    ros.spin_until(lambda: odoms, 'odom', [bridge], also=every(0.1, real(1.0)))
    forged = StateFrame(ROBOT, U32_MAX, 2 ** 63, 50.0, 50.0, 0.0, 3.5, 0.0, 0.0).serialize()
    robot.send(forged)
    ros.spin_until(lambda: diag(ros, '/wedge/bridge').get('rejected_bad_stamp', 0) >= 1,
                   'the forged frame refused', [bridge])
    mark = len(odoms)
    ros.spin_until(lambda: sum(odom_to_state(m).x == 2.0 for m in odoms[mark:]) >= 5,
                   'real frames after the forged one', [bridge], also=every(0.05, real(2.0)))
    assert all(odom_to_state(m).x != 50.0 for m in odoms)
    now = time.time()
    assert all(abs(odom_to_state(m).t - now) < 60.0 for m in odoms)      # no impossible stamp
    d = diag(ros, '/wedge/bridge')
    assert d['rejected_stale'] == 0 and d['replay_window_restarts'] == 0
    # item 4: 20,000 datagrams from a wrong peer (valid frames otherwise)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.bind(('127.0.0.1', 0))
    target = robot.remote

    def counted_so_far(d, expected):
        return sum(d.get(k, 0) for k in ('frames_accepted', 'frames_rejected',
                                         'rx_kernel_drops')) == expected
    # the counters once everything sent so far (real frames and the forged one) is in
    before = ros.spin_until(lambda: counted_so_far(diag(ros, '/wedge/bridge'), sent_real[0] + 1)
                            and diag(ros, '/wedge/bridge'), 'the counters caught up', [bridge])
    sent_real[0] = 0
    t0 = time.monotonic()
    n = 20_000
    fake = Sender(ROBOT, seq=10**6, from_robot=True)
    data = fake.pack(StateFrame, to_us(time.time()), 9.0, 9.0, 0.0, 0.0, 0.0, 0.0)
    sent_wrong = [0]

    def wrong():
        flood.sendto(data, target)
        sent_wrong[0] += 1
    try:
        for _ in range(n):
            wrong()
        # the kernel reports the drops of a socket with the next datagram it queues there:
        # the wrong peer goes on slowly, and so do real frames (the peer has its own queue);
        # until every datagram is accepted, refused or counted as a kernel drop
        total = sum(before[k] for k in ('frames_accepted', 'frames_rejected', 'rx_kernel_drops'))
        mark = len(odoms)

        def both():
            wrong()
            real(3.0)()
        d = ros.spin_until(lambda: counted_so_far(diag(ros, '/wedge/bridge'),
                                                  total + sent_wrong[0] + sent_real[0])
                           and diag(ros, '/wedge/bridge'), 'every datagram counted', [bridge],
                           also=every(0.1, both))
    finally:
        flood.close()
    assert d['rejected_wrong_peer'] - before['rejected_wrong_peer'] > 0
    assert d['rx_buffer_bytes'] > 0 and d['handler_errors'] == 0
    assert d['rx_peer_queue'] == 'True' and d['rx_kernel_drops_peer'] == 0   # none of the robot's
    ros.spin_until(lambda: any(odom_to_state(m).x == 3.0 for m in odoms[mark:]),
                   'real frames after the flood', [bridge], also=every(0.05, real(3.0)))
    assert all(odom_to_state(m).x != 9.0 for m in odoms)
    # refusals are logged once a second at most, with their counts
    ros.spin_until(lambda: 'wrong_peer=' in bridge.output(), 'the refusal log line', [bridge])
    elapsed = time.monotonic() - t0
    bridge.stop()
    out = bridge.output()
    assert 'Traceback' not in out
    logged = [line for line in out.splitlines() if 'frames refused' in line]
    # rate-limited: at most one line per second since the flood began (and one for the
    # forged frame before it, one at shutdown), not one per frame
    assert 1 <= len(logged) <= elapsed + 3


# -- item 6: key file permissions ---------------------------------------------------------------

def test_node_refuses_a_key_file_others_can_read(procs, tmp_path):
    mode = 0o644
    path = key_file(tmp_path, mode)
    p = procs('bridge', '/perm', bind_port=0, key_file=path)
    assert p.proc.wait(120) == 2
    out = p.output()
    assert 'refused to start' in out and f'mode {mode:04o}' in out
    assert f"chmod 600 '{path}'" in out and 'Traceback' not in out
