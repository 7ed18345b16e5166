"""MERLIN bridge: codec throughput and the bridge node's latencies.

Targets (issue "MERLIN bridge"):

* decode throughput >= 200,000 frames/s, encode throughput >= 200,000 frames/s
  (STATE frames, the bulk of the traffic; COMMAND and tagged frames printed too);
* ``cmd_vel`` received -> UDP frame sent, p99 <= 2 ms;
* STATE frame received -> ``odom`` published, p99 <= 2 ms.

``cmd_vel`` and STATE frames go out at ``--rate`` each (default 100 Hz, ten
times MERLIN's 10 Hz), interleaved half a period apart as in a control loop.

The latencies run the real ``bridge`` node in its own process against this
process, which plays both the ROS side (a node publishing ``cmd_vel`` and
subscribing ``odom``) and the robot (a UDP socket).  What is measured is
end to end from this process and back -- DDS delivery between the two
processes, the bridge, and the UDP hop -- so it is an upper bound on the
bridge's own share.

    .venv/bin/python bench/bench_bridge.py [--samples 2000] [--rate 100] [--codec-only]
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

from merlin_bridge.protocol import (AuthKey, CommandFlags, CommandFrame, Sender, StateFrame,
                                    StreamFramer, decode, to_us)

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


def stamp_us(stamp):
    """The microsecond timestamp a ``builtin_interfaces/Time`` was made from."""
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
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('HOME', tempfile.gettempdir())
    env.setdefault('ROS_LOG_DIR', os.path.join(tempfile.gettempdir(), 'merlin-bench-log'))
    bridge = subprocess.Popen(
        [sys.executable, '-m', 'merlin', 'bridge', '--ros-args', '-r', '__ns:=/bench',
         '-p', 'bind_address:=127.0.0.1', '-p', 'bind_port:=0', '-p', 'peer_address:=127.0.0.1',
         '-p', f'peer_port:={robot.getsockname()[1]}', '-p', 'robot_id:=1',
         '-p', 'max_cmd_age:=5.0', '-p', 'cmd_timeout:=5.0'],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
        tx = Sender(1)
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
        bridge.terminate()
        try:
            bridge.wait(10)
        except subprocess.TimeoutExpired:
            bridge.kill()
        robot.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--frames', type=int, default=200_000, help='codec frames per run')
    ap.add_argument('--samples', type=int, default=2000, help='latency samples')
    ap.add_argument('--rate', type=float, default=100.0,
                    help='cmd_vel and STATE frames per second, each')
    ap.add_argument('--codec-only', action='store_true')
    args = ap.parse_args()
    # latencies depend on what else the machine runs: say how busy it was
    load = os.getloadavg()[0]
    bench_codec(args.frames)
    if not args.codec_only:
        bench_latency(args.samples, args.rate)
    print(f'{os.cpu_count()} CPUs; 1-minute load average {load:.2f} at the start, '
          f'{os.getloadavg()[0]:.2f} at the end')


if __name__ == '__main__':
    main()
