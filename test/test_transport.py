"""
UDP, serial (pyserial loop://) and pty transports, and their parameter checks.

Also: kernel drops are counted (``SO_RXQ_OVFL``), and a serial port whose
device disappears is reopened when it comes back.
"""
import os
import queue
import random
import socket
import threading
import time

from merlin_bridge.protocol import CommandFrame, decode, Sender, StateFrame
from merlin_bridge.transport import (check_transport_params, open_transport, PtyTransport,
                                     SerialTransport, SO_RXQ_OVFL, TransportError, UdpTransport)

import pytest

WAIT = 10.0     # [s] upper bound for a delivery on a loaded machine; never a fixed sleep


class Collector:
    """``on_frame`` callback that queues what a reader thread delivers."""

    def __init__(self):
        self.q = queue.Queue()

    def __call__(self, data, source):
        self.q.put((data, source))

    def get(self, n=1):
        return [self.q.get(timeout=WAIT) for _ in range(n)]


@pytest.fixture
def closing():
    opened = []
    yield opened.append
    for transport in opened:
        transport.close()


def frames(n, robot=1):
    tx = Sender(robot)
    return [tx.pack(StateFrame, i, 0.1 * i, 0.0, 0.0, 0.5, 0.0, 0.0) if i % 2
            else tx.pack(CommandFrame, i, 0.5, 0.1) for i in range(n)]


# -- UDP -----------------------------------------------------------------------------

def wait_for(cond, what, timeout=WAIT):
    """Wait for ``cond()`` (polling); fail naming ``what`` after ``timeout`` s."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.01)


def test_udp_both_ways_with_a_learned_peer(closing):
    robot = UdpTransport('127.0.0.1', 0, '127.0.0.1', 0, learn_peer=True)   # learns its station
    closing(robot)
    station = UdpTransport('127.0.0.1', 0, '127.0.0.1', robot.local_address[1])
    closing(station)
    at_robot, at_station = Collector(), Collector()
    robot.start(at_robot)
    station.start(at_station)
    assert robot.send(b'nobody yet') is False
    assert robot.stats()['tx_no_peer'] == 1
    sent = frames(3)
    for data in sent:
        assert station.send(data)
    got = at_robot.get(3)
    assert [d for d, _ in got] == sent
    source = got[0][1]
    assert source == station.local_address
    assert robot.peer.matches(source)
    robot.peer.learned(source)
    assert robot.send(sent[0])
    data, source = at_station.get()[0]
    assert data == sent[0] and station.peer.matches(source)
    assert station.stats()['tx_frames'] == 3 and robot.stats()['rx_frames'] == 3
    assert 'udp 127.0.0.1:' in station.describe()


def test_udp_peer_check_refuses_other_ports_and_hosts(closing):
    station = UdpTransport('127.0.0.1', 0, '127.0.0.1', 40000)
    closing(station)
    assert station.peer.matches(('127.0.0.1', 40000))
    assert not station.peer.matches(('127.0.0.1', 40001))
    assert not station.peer.matches(('127.0.0.2', 40000))
    station.peer.learned(('127.0.0.1', 40001))               # a fixed peer learns nothing
    assert station.peer.reply_to == ('127.0.0.1', 40000)
    learner = UdpTransport('127.0.0.1', 0, '127.0.0.1', 0, learn_peer=True)
    closing(learner)
    assert learner.peer.matches(('127.0.0.1', 12345))
    assert not learner.peer.matches(('127.0.0.2', 12345))


@pytest.mark.parametrize('port,learn', [(0, False), (5600, True)])
def test_udp_learning_is_opt_in_and_needs_port_0(port, learn):
    with pytest.raises(TransportError, match='learn_peer'):
        UdpTransport('127.0.0.1', 0, '127.0.0.1', port, learn_peer=learn)


@pytest.mark.skipif(SO_RXQ_OVFL is None, reason='SO_RXQ_OVFL is Linux only')
def test_udp_counts_datagrams_the_kernel_dropped(closing):
    """A full receive buffer: every datagram is either delivered or counted as dropped."""
    t = UdpTransport('127.0.0.1', 0, '127.0.0.1', 1, rx_buffer=4096)     # a few datagrams
    closing(t)
    assert t.stats()['rx_buffer_bytes'] > 0
    n = 300                                 # below the loopback backlog (1000): no other drops
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for data in frames(n):
            s.sendto(data, t.local_address)  # nobody reads yet: the buffer overflows
    got = Collector()
    t.start(got)
    wait_for(lambda: t.stats()['rx_frames'] > 0, 'the queued datagrams')
    # the drop count rides on the next datagram queued after the drops
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b'marker', t.local_address)
    wait_for(lambda: any(d == b'marker' for d, _ in list(got.q.queue)), 'the marker')
    stats = t.stats()
    assert stats['rx_kernel_drops'] > 0
    assert stats['rx_frames'] - 1 + stats['rx_kernel_drops'] == n


def test_udp_delivers_any_datagram_for_the_codec_to_judge(closing):
    robot = UdpTransport('127.0.0.1', 0, '127.0.0.1', 0, learn_peer=True)
    closing(robot)
    got = Collector()
    robot.start(got)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b'x' * 3000, robot.local_address)
        s.sendto(b'', robot.local_address)
    assert [len(d) for d, _ in got.get(2)] == [3000, 0]


def test_udp_bind_conflict_and_unknown_peer_are_named(closing):
    first = UdpTransport('127.0.0.1', 0, '127.0.0.1', 1)
    closing(first)
    port = first.local_address[1]
    with pytest.raises(TransportError, match=f'127.0.0.1:{port}'):
        UdpTransport('127.0.0.1', port, '127.0.0.1', 1)
    with pytest.raises(TransportError, match='no-such-host.invalid'):
        UdpTransport('127.0.0.1', 0, 'no-such-host.invalid', 1)


def test_close_stops_the_reader(closing):
    t = UdpTransport('127.0.0.1', 0, '127.0.0.1', 1)
    t.start(Collector())
    assert t._thread.is_alive()
    t.close()
    assert not t._thread.is_alive()
    assert t.send(b'x') is False and t.stats()['tx_errors'] == 1


# -- serial --------------------------------------------------------------------------

def test_serial_loop_url_cuts_the_stream_into_frames(closing):
    port = SerialTransport('loop://', 115200)
    closing(port)
    got = Collector()
    port.start(got)
    sent = frames(5)
    port.send(b'\x00garbage\xa5')
    for data in sent:
        port.send(data[:7])            # split writes: the framer reassembles
        port.send(data[7:])
    assert [d for d, _ in got.get(5)] == sent
    stats = port.stats()
    assert stats['framer_frames'] == 5 and stats['framer_garbage_bytes'] == 9
    assert 'serial loop://' in port.describe()


def test_serial_open_failure_is_named():
    with pytest.raises(TransportError, match='/dev/no-such-tty'):
        SerialTransport('/dev/no-such-tty', 115200)


def test_pty_both_ways_through_pyserial_with_corruption(closing):
    master = PtyTransport()
    closing(master)
    slave = SerialTransport(master.device, 115200)
    closing(slave)
    at_master, at_slave = Collector(), Collector()
    master.start(at_master)
    slave.start(at_slave)
    rng = random.Random(5)
    sent = frames(40)
    for data in sent:
        damaged = bytearray(data)
        damaged[rng.randrange(2, len(data))] ^= 0x10      # after the sync: a refused candidate
        master.send(rng.randbytes(rng.randrange(0, 20)) + bytes(damaged) + data)
    assert [d for d, _ in at_slave.get(40)] == sent
    stats = slave.stats()
    assert sum(v for k, v in stats.items() if k.startswith('framer_bad_')) >= 40
    back = frames(3, robot=9)
    for data in back:
        slave.send(data)
    assert [decode(d).robot_id for d, _ in at_master.get(3)] == [9, 9, 9]
    assert master.device.startswith('/dev/pts/')


def test_pty_never_blocks_when_nobody_reads(closing):
    master = PtyTransport()
    closing(master)
    data = frames(1)[0]
    results = [master.send(data) for _ in range(20_000)]      # ~1.5 MB, more than a pty holds
    assert not all(results)
    stats = master.stats()
    assert stats['tx_errors'] == results.count(False) > 0
    assert stats['tx_frames'] == results.count(True) > 0


def test_open_transport_dispatch(closing):
    t = open_transport('udp', '127.0.0.1', 0, '127.0.0.1', 9)
    closing(t)
    assert isinstance(t, UdpTransport)
    t = open_transport('pty')
    closing(t)
    assert isinstance(t, PtyTransport)
    with pytest.raises(TransportError, match="'tcp'"):
        open_transport('tcp')


# -- parameter checks -------------------------------------------------------------------

GOOD = {'transport': 'udp', 'bind_address': '0.0.0.0', 'bind_port': 5600,
        'peer_address': '127.0.0.1', 'peer_port': 5601, 'serial_device': '/dev/ttyUSB0',
        'baud': 115200}


@pytest.mark.parametrize('change,error', [
    ({}, None),
    ({'bind_port': 65535}, None), ({'bind_port': 65536}, 'bind_port = 65536'),
    ({'bind_port': 0}, None), ({'bind_port': -1}, 'bind_port = -1'),
    ({'peer_port': 0}, None),
    ({'transport': 'tcp'}, "transport = 'tcp'"),
    ({'bind_address': ' '}, 'bind_address is empty'),
    ({'peer_address': '::1'}, 'different IP versions'),
    ({'peer_address': 'robot1.local'}, None),
    ({'transport': 'serial', 'serial_device': ''}, 'serial_device is empty'),
    ({'transport': 'serial', 'baud': 50}, None),
    ({'transport': 'serial', 'baud': 49}, 'baud = 49'),
    ({'transport': 'serial', 'baud': 4_000_001}, 'baud = 4000001'),
    ({'transport': 'serial', 'bind_port': -5}, None),           # not used by serial
])
def test_check_transport_params(change, error):
    got = check_transport_params({**GOOD, **change})
    if error is None:
        assert got is None
    else:
        assert error in got


def test_peer_port_lower_bound_is_the_callers():
    assert check_transport_params({**GOOD, 'peer_port': 0}, peer_port_min=1) \
        == 'peer_port = 0 outside [1, 65535]'
    assert check_transport_params({**GOOD, 'transport': 'pty'}, kinds=('udp', 'serial')) \
        == "transport = 'pty' is not one of: udp, serial"


@pytest.mark.skipif(SO_RXQ_OVFL is None, reason='SO_RXQ_OVFL is Linux only')
def test_udp_flood_cannot_push_out_the_peers_frames(closing):
    """The peer has a queue of its own: others overflow theirs, the peer's frames all arrive."""
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(('127.0.0.1', 0))
    try:
        t = UdpTransport('127.0.0.1', 0, '127.0.0.1', peer.getsockname()[1], rx_buffer=4096)
        closing(t)
        assert t.stats()['rx_peer_queue'] is True
        mine = frames(5, robot=7)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flood:
            for i, data in enumerate(frames(300)):
                flood.sendto(data, t.local_address)
                if i % 60 == 59:
                    peer.sendto(mine[i // 60], t.local_address)   # amid the flood
            got = Collector()
            t.start(got)
            wait_for(lambda: t.stats()['rx_frames'] >= 5, 'the first datagrams')
            flood.sendto(b'marker', t.local_address)               # carries the drop count
            wait_for(lambda: any(d == b'marker' for d, _ in list(got.q.queue)), 'the marker')
        delivered = [d for d, _ in list(got.q.queue)]
        assert delivered[:5] == mine                 # all of them, and first
        stats = t.stats()
        assert stats['rx_kernel_drops'] > 0 and stats['rx_kernel_drops_peer'] == 0
        assert stats['rx_frames'] + stats['rx_kernel_drops'] == 300 + 5 + 1
        assert t.send(b'reply') and peer.recv(100) == b'reply'    # sent from the same port
    finally:
        peer.close()


def test_udp_port_stays_exclusive(closing):
    """The peer's queue shares our port, but no other socket can bind it."""
    t = UdpTransport('127.0.0.1', 0, '127.0.0.1', 9)
    closing(t)
    port = t.local_address[1]
    for reuse in (0, 1):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, reuse)
            with pytest.raises(OSError):
                s.bind(('127.0.0.1', port))


# -- serial reconnect ----------------------------------------------------------------------

def test_serial_port_reopens_when_its_pty_disappears_and_comes_back(closing, tmp_path):
    """
    The device path is a symlink (as /dev/serial/by-id/...) to a pty that goes away.

    While it is gone the transport counts failed reopen attempts; when a new
    pty appears at the same path, it reconnects and frames flow again, both
    ways.
    """
    link = tmp_path / 'ttyMERLIN'
    first = PtyTransport()
    os.symlink(first.device, link)
    port = SerialTransport(str(link), 115200)
    closing(port)
    got = Collector()
    port.start(got)
    sent = frames(6)
    first.send(sent[0])
    assert got.get()[0][0] == sent[0]
    # the device disappears: the reader fails, closes and retries with backoff
    first.close()
    os.unlink(link)
    wait_for(lambda: port.stats()['reopen_failures'] >= 2, 'failed reopen attempts')
    stats = port.stats()
    assert stats['connected'] is False and stats['rx_errors'] >= 1
    assert stats['reconnects'] == 0 and 'ttyMERLIN' in port.last_reopen_error
    assert port.send(sent[1]) is False                       # nowhere to write: counted
    # it comes back at the same path
    second = PtyTransport()
    closing(second)
    os.symlink(second.device, link)
    wait_for(lambda: port.stats()['reconnects'] == 1, 'the reconnect')
    assert port.stats()['connected'] is True
    back = Collector()
    second.start(back)
    for data in sent[2:]:
        second.send(data)
    assert [d for d, _ in got.get(4)] == sent[2:]
    assert port.send(sent[1])
    assert back.get()[0][0] == sent[1]
    assert port.stats()['reopen_attempts'] == port.stats()['reopen_failures'] + 1


def test_serial_reopen_stops_when_closed(tmp_path):
    """close() during the backoff ends the reader promptly (no thread left retrying)."""
    link = tmp_path / 'ttyGONE'
    pty = PtyTransport()
    os.symlink(pty.device, link)
    port = SerialTransport(str(link), 115200)
    port.start(Collector())
    pty.close()
    os.unlink(link)
    wait_for(lambda: port.stats()['reopen_failures'] >= 1, 'a failed reopen')
    port.close()
    assert not port._thread.is_alive()
    assert threading.active_count() >= 1
