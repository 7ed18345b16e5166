"""
MERLIN bridge: codec throughput, the refusal path, the bridge node's latencies and a flood.

Targets (issue "MERLIN bridge", issue 10 for the last two):

* decode throughput >= 200,000 frames/s, encode throughput >= 200,000 frames/s
  (STATE frames, the bulk of the traffic; COMMAND and tagged frames printed too);
* ``cmd_vel`` received -> UDP frame sent, p99 <= 2 ms;
* STATE frame received -> ``odom`` published, p99 <= 2 ms;
* refused frames handled at >= 50,000 frames/s (the receive path of
  ``merlin_bridge.link`` in this process, per kind of refusal; and the real
  node under a flood, from its counters);
* real odometry keeps >= 90 % of its rate while a wrong peer floods the
  bridge with 25,000 datagrams/s (the real node in its own process).

``cmd_vel`` and STATE frames go out at ``--rate`` each (default 100 Hz, ten
times MERLIN's 10 Hz), interleaved half a period apart as in a control loop.

The latencies run the real ``bridge`` node in its own process against this
process, which plays both the ROS side (a node publishing ``cmd_vel`` and
subscribing ``odom``) and the robot (a UDP socket).  What is measured is
end to end from this process and back -- DDS delivery between the two
processes, the bridge, and the UDP hop -- so it is an upper bound on the
bridge's own share.

    .venv/bin/python bench/bench_bridge.py [--samples 2000] [--rate 100] [--codec-only]
    .venv/bin/python bench/bench_bridge.py --flood-only [--flood-rate 25000] [--odom-rate 50]
"""
import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from merlin_bridge.link import make_path, PeerFilter
from merlin_bridge.protocol import (AuthKey, CommandFlags, CommandFrame, decode, HeartbeatFrame,
                                    Sender, StateFrame, StreamFramer, to_us)

DOMAIN = int(os.environ.get('MERLIN_BENCH_DOMAIN', '59'))


def rate(fn, items, repeat=5):
    """Best of ``repeat`` runs of ``fn`` over ``items``, in items per second."""
    best = float('inf')
    for _ in range(repeat):
        t0 = time.perf_counter()
        for item in items:
            fn(item)
        best = min(best, time.perf_counter() - t0)
    return len(items) / best


def bench_codec(n):
    key = AuthKey(bytes(range(32)))
    tagged = Sender(1, key)
    states = [StateFrame(1, i, 1_700_000_000_000_000 + 100_000 * i, 0.01 * i, -0.02 * i,
                         0.001 * i, 0.5, 0.1, 0.2, 0) for i in range(n)]
    state_bytes = [s.serialize() for s in states]
    state_tagged = [tagged.pack(StateFrame, s.stamp_us, s.x, s.y, s.theta, s.v, s.beta,
                                s.omega) for s in states]
    cmds = [CommandFrame(1, i, 1_700_000_000_000_000 + i, 0.5, 0.1, 0) for i in range(n)]
    cmd_bytes = [c.serialize() for c in cmds]
    print(f'codec, {n} distinct frames per run, best of 5 (target >= 200,000 frames/s):')
    rows = [
        ('decode STATE', rate(decode, state_bytes)),
        ('encode STATE', rate(StateFrame.serialize, states)),
        ('decode COMMAND', rate(decode, cmd_bytes)),
        ('encode COMMAND', rate(CommandFrame.serialize, cmds)),
        ('decode STATE + HMAC tag', rate(lambda b: decode(b, key), state_tagged)),
        ('encode STATE + HMAC tag', rate(lambda s: s.serialize(key), states)),
    ]
    stream = b''.join(state_bytes)
    chunks = [stream[i:i + 4096] for i in range(0, len(stream), 4096)]
    t0 = time.perf_counter()
    framer = StreamFramer()
    for c in chunks:
        framer.feed(c)
    rows.append(('serial framer (4 KiB reads)', n / (time.perf_counter() - t0)))
    for name, r in rows:
        print(f'  {name:30s} {r:12,.0f} frames/s')


def bench_refusals(n):
    """Time the station's receive path (peer, codec, direction, robot, stamp, window): refusals."""
    key = AuthKey(bytes(range(32)))
    now = [1_700_000_000.0]
    peer = ('127.0.0.1', 5601)
    path = make_path(1, key, 64, True, (StateFrame, HeartbeatFrame), 1.0, lambda: now[0],
                     peer=PeerFilter(*peer))
    robot = Sender(1, key, from_robot=True)
    stamp = to_us(now[0])
    good = [robot.pack(StateFrame, stamp + i, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0) for i in range(n)]
    for data in good[:10]:
        path.accept(data, peer)
    other = ('127.0.0.1', 40000)
    bad_crc = [d[:-1] + bytes([d[-1] ^ 1]) for d in good]
    bad_tag = [Sender(1, AuthKey(bytes(32)), from_robot=True).pack(
        StateFrame, stamp + i, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0) for i in range(n)]
    reflected = [Sender(1, key).pack(CommandFrame, stamp + i, 0.5, 0.0) for i in range(n)]
    far = [robot.pack(StateFrame, stamp + 10**9 + i, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0)
           for i in range(n)]
    print(f'refusal path (merlin_bridge.link.ReceivePath, keyed), {n} frames per run, best of 5 '
          f'(target >= 50,000 frames/s):')
    rows = [
        ('wrong peer', rate(lambda d: path.accept(d, other), good)),
        ('bad CRC', rate(lambda d: path.accept(d, peer), bad_crc)),
        ('bad tag', rate(lambda d: path.accept(d, peer), bad_tag)),
        ('reflected COMMAND', rate(lambda d: path.accept(d, peer), reflected)),
        ('stamp 1000 s ahead', rate(lambda d: path.accept(d, peer), far)),
        ('replayed', rate(lambda d: path.accept(d, peer), good[:10] * (n // 10))),
    ]
    for name, r in rows:
        print(f'  {name:30s} {r:12,.0f} frames/s')
    assert path.rx.accepted == 10


def start_bridge(robot_port, *extra):
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('HOME', tempfile.gettempdir())
    env.setdefault('ROS_LOG_DIR', os.path.join(tempfile.gettempdir(), 'merlin-bench-log'))
    return subprocess.Popen(
        [sys.executable, '-m', 'merlin', 'bridge', '--ros-args', '-r', '__ns:=/bench',
         '-p', 'bind_address:=127.0.0.1', '-p', 'bind_port:=0', '-p', 'peer_address:=127.0.0.1',
         '-p', f'peer_port:={robot_port}', '-p', 'robot_id:=1', *extra],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def spin(executor):
    """Spin until the executor is shut down (quietly)."""
    from rclpy.executors import ExternalShutdownException
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def stop_bridge(bridge):
    bridge.terminate()
    try:
        bridge.wait(10)
    except subprocess.TimeoutExpired:
        bridge.kill()


def bench_flood(seconds, flood_rate, odom_rate):
    """Odometry rate without and with a flood from a wrong peer; the node's refusal rate."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor

    from merlin.ros_util import diag_values

    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(('127.0.0.1', 0))
    robot.settimeout(30.0)
    bridge = start_bridge(robot.getsockname()[1], '-p', 'diagnostics_period:=0.25')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = rclpy.create_node('bench_flood', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    odom_x = []
    diag = []
    try:
        _, bridge_addr = robot.recvfrom(4096)             # its first stop: its address
        node.create_subscription(Odometry, '/bench/odom', lambda m: odom_x.append(
            m.pose.pose.position.x), 10_000)
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diag.extend(
            (time.monotonic(), diag_values(s)) for s in m.status
            if s.name.startswith('/bench/bridge')), 100)
        end = time.monotonic() + 60
        while not (node.count_publishers('/bench/odom') and diag):
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > end:
                raise SystemExit('bridge did not show up on DDS within 60 s')
        spinner = threading.Thread(target=spin, args=(executor,), daemon=True)
        spinner.start()
        tx = Sender(1, from_robot=True)

        def odometry(marker, stop):
            period = 1.0 / odom_rate
            sent = 0
            t0 = time.perf_counter()
            while not stop.is_set():
                robot.sendto(tx.pack(StateFrame, to_us(time.time()), marker, 0.0, 0.0, 0.5,
                                     0.0, 0.0), bridge_addr)
                sent += 1
                time.sleep(max(0.0, t0 + sent * period - time.perf_counter()))
            return sent

        def flood(stop, out):
            wrong = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            wrong.bind(('127.0.0.1', 0))
            data = Sender(1, seq=10**6, from_robot=True).pack(
                StateFrame, to_us(time.time()), 9.0, 9.0, 0.0, 0.0, 0.0, 0.0)
            sent = 0
            t0 = time.perf_counter()
            while not stop.is_set():
                due = int((time.perf_counter() - t0) * flood_rate)
                while sent < due:
                    wrong.sendto(data, bridge_addr)
                    sent += 1
                time.sleep(0.0005)
            out.append((sent, time.perf_counter() - t0))
            wrong.close()

        def phase(marker, with_flood):
            stop = threading.Event()
            flooded = []
            threads = [threading.Thread(target=flood, args=(stop, flooded))] if with_flood \
                else []
            for t in threads:
                t.start()
            sender = []
            s = threading.Thread(target=lambda: sender.append(odometry(marker, stop)))
            s.start()
            time.sleep(seconds)
            stop.set()
            s.join()
            for t in threads:
                t.join()
            time.sleep(0.5)                              # the last odom messages
            got = sum(1 for x in odom_x if x == marker)
            return sender[0], got, (flooded[0] if flooded else (0, seconds))

        def counters():
            end = time.monotonic() + 2.0                 # a status sent after the phase
            mark = len(diag)
            while len(diag) == mark and time.monotonic() < end:
                time.sleep(0.05)
            return diag[-1][1]

        phase(0.5, False)                                # warm-up
        before = counters()
        sent0, got0, _ = phase(1.0, False)
        mid = counters()
        sent1, got1, (flooded, flood_s) = phase(2.0, True)
        after = counters()
        refused = after['rejected_wrong_peer'] - mid['rejected_wrong_peer']
        dropped = after['rx_kernel_drops'] - mid['rx_kernel_drops']
        accepted = after['frames_accepted'] - mid['frames_accepted']
        print(f'flood, real bridge node: odometry at {odom_rate:g} Hz from the peer for '
              f'{seconds:g} s, then again while a wrong peer sends {flood_rate:,.0f} '
              f'datagrams/s:')
        print(f'  without flood: {got0} of {sent0} odom received ({got0 / seconds:.1f}/s); '
              f'refused {mid["rejected_wrong_peer"] - before["rejected_wrong_peer"]:.0f}')
        print(f'  with flood:    {got1} of {sent1} odom received ({got1 / seconds:.1f}/s) = '
              f'{100.0 * got1 / max(got0, 1):.1f} % of the rate without (target >= 90 %)')
        print(f'  flood: {flooded} datagrams in {flood_s:.2f} s ({flooded / flood_s:,.0f}/s); '
              f'the bridge refused {refused:.0f} (wrong_peer; {refused / flood_s:,.0f}/s, '
              f'target >= 50,000/s when offered); the kernel dropped {dropped:.0f} datagrams, '
              f'flood and odometry alike (rx_kernel_drops; of them '
              f'{after["rx_kernel_drops_peer"] - mid["rx_kernel_drops_peer"]:.0f} from the '
              f'peer; rx_buffer {after["rx_buffer_bytes"]:.0f} B; a queue of its own for the '
              f'peer: {after["rx_peer_queue"]}); of the {flooded + sent1} datagrams of the '
              f'phase {accepted:.0f} were accepted, uncounted: '
              f'{flooded + sent1 - refused - dropped - accepted:.0f}')
        print(f'  bridge odom_published {after["odom_published"]:.0f}, frames_accepted '
              f'{after["frames_accepted"]:.0f}, handler_errors {after["handler_errors"]:.0f}')
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop_bridge(bridge)
        robot.close()


def bench_flood_capacity(seconds):
    """How fast the real node refuses: a wrong peer sends as fast as this process can."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from merlin.ros_util import diag_values
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(('127.0.0.1', 0))
    robot.settimeout(30.0)
    bridge = start_bridge(robot.getsockname()[1], '-p', 'diagnostics_period:=0.25')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = rclpy.create_node('bench_capacity', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    diag = []
    try:
        _, bridge_addr = robot.recvfrom(4096)
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diag.extend(
            (time.monotonic(), diag_values(s)) for s in m.status
            if s.name.startswith('/bench/bridge')), 100)
        end = time.monotonic() + 60
        while not diag:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > end:
                raise SystemExit('no bridge diagnostics within 60 s')
        spinner = threading.Thread(target=spin, args=(executor,), daemon=True)
        spinner.start()
        wrong = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data = Sender(1, from_robot=True).pack(StateFrame, 1, 9.0, 9.0, 0.0, 0.0, 0.0, 0.0)
        t0 = time.monotonic()
        sent = 0
        while time.monotonic() - t0 < seconds:
            for _ in range(1000):
                wrong.sendto(data, bridge_addr)
            sent += 1000
        elapsed = time.monotonic() - t0
        time.sleep(1.0)
        wrong.sendto(data, bridge_addr)              # carries the kernel's final drop count
        time.sleep(1.0)
        sent += 1
        # the node's refusal rate: the slope of rejected_wrong_peer over the statuses
        # sent while the flood ran
        during = [(t, d['rejected_wrong_peer']) for t, d in diag if t0 + 0.5 <= t <= t0 + elapsed]
        last = diag[-1][1]
        slope = ((during[-1][1] - during[0][1]) / (during[-1][0] - during[0][0])
                 if len(during) >= 2 else float('nan'))
        print(f'flood capacity, real bridge node: a wrong peer sent {sent:,} datagrams in '
              f'{elapsed:.2f} s ({sent / elapsed:,.0f}/s):')
        print(f'  refused by the node at {slope:,.0f} frames/s while it ran (target >= 50,000/s); '
              f'in total refused {last["rejected_wrong_peer"]:,.0f}, kernel drops '
              f'{last["rx_kernel_drops"]:,.0f}, uncounted '
              f'{sent - last["rejected_wrong_peer"] - last["rx_kernel_drops"]:,.0f}')
        wrong.close()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop_bridge(bridge)
        robot.close()


def stamp_us(stamp):
    """Return the microsecond timestamp a ``builtin_interfaces/Time`` was made from."""
    return stamp.sec * 1_000_000 + round(stamp.nanosec / 1000)


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def report(name, ms):
    print(f'  {name:34s} p50 {statistics.median(ms):6.3f} ms   p99 {percentile(ms, 0.99):6.3f} ms'
          f'   max {max(ms):6.3f} ms   n = {len(ms)}   (target p99 <= 2 ms)')


def bench_latency(samples, rate_hz):
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor

    from merlin.ros_util import fill_cmd

    # this process runs three threads (publisher, executor, UDP listener); a
    # short GIL switch interval keeps its own scheduling out of the numbers
    sys.setswitchinterval(0.0002)
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(('127.0.0.1', 0))
    robot.settimeout(10.0)
    bridge = start_bridge(robot.getsockname()[1], '-p', 'max_cmd_age:=5.0',
                          '-p', 'cmd_timeout:=5.0')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = rclpy.create_node('bench_bridge', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        _, bridge_addr = robot.recvfrom(4096)             # its first stop: its address
        sent_cmd, got_frame = {}, {}
        odom_rx, state_tx = {}, {}
        cmd_pub = node.create_publisher(TwistStamped, '/bench/cmd_vel', 10)
        node.create_subscription(Odometry, '/bench/odom', lambda m: odom_rx.setdefault(
            stamp_us(m.header.stamp), time.perf_counter()), 1000)
        end = time.monotonic() + 60
        while not (cmd_pub.get_subscription_count() and node.count_publishers('/bench/odom')):
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > end:
                raise SystemExit('bridge did not show up on DDS within 60 s')
        stop = threading.Event()

        def listen():
            while not stop.is_set():
                try:
                    data = robot.recv(4096)
                except socket.timeout:
                    continue
                t = time.perf_counter()
                frame = decode(data)
                if type(frame) is CommandFrame and not frame.flags & CommandFlags.WATCHDOG:
                    got_frame.setdefault(frame.stamp_us, t)
        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        warmup = 50
        tx = Sender(1, from_robot=True)
        period = 1.0 / rate_hz
        for i in range(samples + warmup):
            # one cmd_vel, then half a period later one STATE: interleaved like a
            # control loop (odom in, cmd_vel out), not colliding on purpose
            t = time.time()
            msg = fill_cmd(TwistStamped(), t, 0.5, 0.0)
            sent_cmd[to_us(t)] = time.perf_counter()
            cmd_pub.publish(msg)
            time.sleep(period / 2)
            stamp = to_us(time.time())
            data = tx.pack(StateFrame, stamp, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0)
            state_tx[stamp] = time.perf_counter()
            robot.sendto(data, bridge_addr)
            time.sleep(period / 2)
        time.sleep(0.5)
        stop.set()
        executor.shutdown()
        keys = sorted(sent_cmd)[warmup:]
        cmd_ms = [(got_frame[k] - sent_cmd[k]) * 1e3 for k in keys if k in got_frame]
        keys = sorted(state_tx)[warmup:]
        odom_ms = [(odom_rx[k] - state_tx[k]) * 1e3 for k in keys if k in odom_rx]
        print(f'bridge node latency, {samples} samples at {rate_hz:g} Hz each way, interleaved '
              f'(end to end through DDS and UDP):')
        report('cmd_vel published -> UDP frame', cmd_ms)
        report('STATE frame sent -> odom received', odom_ms)
        lost = (samples - len(cmd_ms), samples - len(odom_ms))
        print(f'  not received: {lost[0]} COMMAND frames, {lost[1]} odom messages')
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop_bridge(bridge)
        robot.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--frames', type=int, default=200_000, help='codec frames per run')
    ap.add_argument('--samples', type=int, default=2000, help='latency samples')
    ap.add_argument('--rate', type=float, default=100.0,
                    help='cmd_vel and STATE frames per second, each')
    ap.add_argument('--codec-only', action='store_true', help='codec and refusal path only')
    ap.add_argument('--flood-only', action='store_true', help='refusal path and flood only')
    ap.add_argument('--no-flood', action='store_true', help='skip the flood runs')
    ap.add_argument('--flood-seconds', type=float, default=5.0,
                    help='length of each odometry phase of the flood run')
    ap.add_argument('--flood-rate', type=float, default=25_000.0,
                    help='datagrams per second from the wrong peer')
    ap.add_argument('--odom-rate', type=float, default=50.0,
                    help='STATE frames per second from the peer during the flood run')
    args = ap.parse_args()
    # latencies depend on what else the machine runs: say how busy it was
    load = os.getloadavg()[0]
    if not args.flood_only:
        bench_codec(args.frames)
    bench_refusals(min(args.frames, 100_000))
    if not (args.codec_only or args.flood_only):
        bench_latency(args.samples, args.rate)
    if not (args.codec_only or args.no_flood):
        bench_flood(args.flood_seconds, args.flood_rate, args.odom_rate)
        bench_flood_capacity(3.0)
    print(f'{os.cpu_count()} CPUs; 1-minute load average {load:.2f} at the start, '
          f'{os.getloadavg()[0]:.2f} at the end')


if __name__ == '__main__':
    main()
