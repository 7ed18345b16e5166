"""
The lockstep over real DDS equals the offline simulator exactly (docs/lockstep.md).

Every test runs ``merlin scenario`` with real node processes and checks, in
this order:

1. the sim's counters: no lockstep timeout, no dropped robot, no late or
   early answer (a watchdog stop is counted and never an answer);
2. every summary figure (mean and std of rho and alpha after settling, per
   follower) equals ``--offline`` to 1e-9 m and rad, with the same sample
   counts and the same follower counters;
3. from the MCAP recording: at every step, the stamp of the leader data the
   follower used and the delay it measured equal the offline simulator's.

The tolerance 1e-9 is far below one step of different data (a leader
message one step late moves rho by ~1e-3 m or more); identical data give
agreement to ~1e-15.  On failure the message ends with the tails of the
logs of the run's nodes.
"""
import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from rosutil import alive, children, spin_until

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros

EXACT = 1e-9                        # [m], [rad]
SHIPPED = ['v_formation', 'no_delay', 'uncompensated', 'p_type', 'merlin_experiment']


def log_tails(out, n=8):
    logs = sorted((Path(out) / 'logs').glob('*.log'))
    return '\n'.join(f'--- {p.name} ---\n' + '\n'.join(
        p.read_text(errors='replace').splitlines()[-n:]) for p in logs)


class Run:
    """One ``merlin scenario`` run; ``actions`` are ``(t_sim, fn(children))`` fired once."""

    def __init__(self, tmp_path, scenario, *args, actions=()):
        self.out = tmp_path / 'run'
        self.cmd = [sys.executable, '-m', 'merlin', 'scenario', scenario, '--json', '--no-plot',
                    '--out', str(self.out), *args]
        self.actions = list(actions)
        self.fired = []
        self.stderr = []

    def __enter__(self):
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.kids = {}
        self.out_chunks = []
        self.watcher = threading.Thread(target=self._watch, daemon=True)
        self.watcher.start()
        # stdout in a thread of its own: communicate() would also read stderr, which is
        # the watcher's
        self.reader = threading.Thread(target=lambda: self.out_chunks.append(
            self.proc.stdout.read()), daemon=True)
        self.reader.start()
        return self

    def _watch(self):
        for line in self.proc.stderr:
            self.stderr.append(line)
            m = re.search(r't =\s*([\d.]+) /', line)
            if not m:
                continue
            self.kids.update(children(self.proc.pid))
            t = float(m.group(1))
            for i, (t_fire, fn) in enumerate(self.actions):
                if i not in self.fired and t >= t_fire:
                    self.fired.append(i)
                    fn(self)

    def wait(self, timeout=400):
        try:
            self.proc.wait(timeout=timeout)
        finally:
            self.proc.kill()
            self.proc.wait()
            self.watcher.join(10)
            self.reader.join(10)
        self.stdout = ''.join(self.out_chunks)
        return self.proc.returncode

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pid in self.kids:            # a stopped node must not outlive the test
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass

    def pid(self, *needles):
        return next(p for p, c in children(self.proc.pid).items()
                    if all(n in c for n in needles))

    def explain(self, text):
        return f'{text}\n{"".join(self.stderr)[-1500:]}\n{log_tails(self.out)}'


def sim_counts(out):
    for p in sorted((Path(out) / 'logs').glob('*.log')):
        for line in p.read_text(errors='replace').splitlines():
            if '[sim]: counts:' in line:
                return {k: int(v) for k, v in re.findall(r'(\w+)=(\d+)', line.split('counts:')[1])}
    raise AssertionError('the sim logged no counts')


def assert_exact(run, scenario, duration=None, recorded=True):
    from merlin_formation import scenario as S
    from merlin_formation.offline import simulate
    from merlin_formation.record import read_formation

    assert run.proc.returncode == 0, run.explain(f'exit code {run.proc.returncode}')
    try:
        counts = sim_counts(run.out)
        for key in ('lockstep_timeouts', 'dropped_robots', 'late_answers', 'early_answers'):
            assert counts[key] == 0, (key, counts)
        # a follower whose odometry pauses for over own_timeout (wall: a frozen or
        # starved sim) sends a watchdog stop; the sim counts it and never takes it as an
        # answer, and the figures below show that it changed nothing
        scn = S.load(scenario)
        res = simulate(scn, duration)
        steps = len(res.t)
        assert counts['steps'] == steps - 1, counts
        # every source handled the last step's input before the nodes were stopped
        assert not [line for line in run.stderr if 'no ack of t' in line], 'a source did not ack'
        # every step was answered by every robot (the last step's answers may come
        # after the sim stopped: nothing waits for them)
        assert (steps - 1) * len(scn.robots) <= counts['answers'] <= steps * len(scn.robots)
        got = json.loads(run.stdout)
        want = res.summary(scn)['followers']
        for f, w in want.items():
            g = got['followers'][f]
            assert g['samples'] == w['samples'], (f, g['samples'], w['samples'])
            for key in ('rho_mean', 'rho_std', 'alpha_mean', 'alpha_std'):
                assert abs(g[key] - w[key]) <= EXACT, (f, key, g[key], w[key])
            for key, v in g['counts'].items():
                if key in res.counts[f]:
                    assert v == res.counts[f][key], (f, key, v, res.counts[f][key])
        if recorded:
            rows = read_formation(run.out / 'bag', list(want))
            for f in want:
                r = rows[f]
                assert r.shape[0] == steps, (f, r.shape, steps)
                assert np.array_equal(np.isnan(r[:, 1]), np.isnan(res.leader_t[f])), f
                ok = ~np.isnan(r[:, 1])
                assert np.max(np.abs(r[:, 0] - res.t)) <= EXACT, f
                assert np.max(np.abs(r[ok, 1] - res.leader_t[f][ok]), initial=0.0) <= EXACT, f
                assert np.max(np.abs(r[ok, 2] - res.delay[f][ok]), initial=0.0) <= EXACT, f
    except AssertionError as exc:
        raise AssertionError(run.explain(f'not exact: {exc}')) from None
    return got


@pytest.mark.parametrize('name', SHIPPED)
def test_every_shipped_scenario_equals_offline_at_every_step(tmp_path, name):
    with Run(tmp_path, name) as run:
        run.wait()
    assert_exact(run, name)


@pytest.mark.parametrize('mode', [['--group-buffers', '2'], ['--compose'], ['--compose', '2'],
                                  ['--compose', '2', '--executor', 'single']],
                         ids=['group-buffers', 'compose', 'compose-2', 'compose-2-single'])
def test_grouped_and_composed_runs_equal_offline(tmp_path, mode):
    with Run(tmp_path, 'v_formation', '--duration', '30', *mode) as run:
        run.wait()
    assert_exact(run, 'v_formation', 30.0)


def test_equal_offline_beside_two_cpu_burning_processes(tmp_path):
    burners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
               for _ in range(2)]
    try:
        with Run(tmp_path, 'p_type', '--duration', '40') as run:
            run.wait()
    finally:
        for b in burners:
            b.kill()
            b.wait()
    assert_exact(run, 'p_type', 40.0)


def _freeze(*needles):
    def fn(run):
        pid = run.pid(*needles)
        os.kill(pid, signal.SIGSTOP)
        time.sleep(1.0)                    # [s] wall: everybody else must wait for it
        os.kill(pid, signal.SIGCONT)
    return fn


def test_equal_offline_with_a_buffer_a_follower_and_the_sim_frozen_in_turn(tmp_path):
    actions = [(5.0, _freeze('delay_buffer', '__ns:=/merlin4')),
               (15.0, _freeze('follower', '__ns:=/merlin3')),
               (25.0, _freeze(' sim ', '__node:=sim'))]
    # the paused ones on UDP: Fast DDS 2.14 shared memory can leave a paused process with
    # no data after SIGCONT (merlin.sim.runner.udp_profile)
    with Run(tmp_path, 'v_formation', '--duration', '40', '--udp', 'merlin4/delay_buffer',
             '--udp', 'merlin3/follower', '--udp', 'sim', actions=actions) as run:
        run.wait()
    assert run.fired == [0, 1, 2], run.explain('not every node was frozen')
    assert_exact(run, 'v_formation', 40.0)


def test_a_silent_controller_fails_the_run_naming_it_and_the_step(tmp_path):
    timeout = 2.0
    frozen = {}

    def stop_forever(run):
        frozen['wall'] = time.time()
        os.kill(run.pid('follower', '__ns:=/merlin4'), signal.SIGSTOP)

    with Run(tmp_path, 'v_formation', '--lockstep-timeout', str(timeout),
             actions=[(5.0, stop_forever)]) as run:
        code = run.wait(timeout=120)
        kids = dict(run.kids)
    err = ''.join(run.stderr)
    assert frozen, run.explain('the follower was never stopped')
    assert code != 0, run.explain('the run did not fail')
    # (under heavy load another robot may be late too: it would be named beside merlin4)
    m = re.search(r'lockstep step (\d+) \(t = ([\d.]+) s\): no answer within 2.0 s from '
                  r'[^\n]*merlin4 \(published by /merlin4/follower\)', err)
    assert m, run.explain('the failure does not name the node and the step')
    assert 5.0 <= float(m.group(2)) <= 60.0
    # the sim gave up lockstep_timeout (+ at most 1 s) after the step went out, and it
    # went out after the follower's last answer
    waited = float(re.search(r'waited ([\d.]+) s since the step went out', err).group(1))
    assert timeout <= waited <= timeout + 1.0, waited
    assert '--- log of merlin4_follower' in err              # its log tail is shown
    end = time.monotonic() + 10
    while time.monotonic() < end and any(alive(p) for p in kids):
        time.sleep(0.1)
    assert not [c for p, c in kids.items() if alive(p)]     # nothing left running


def test_visual_tracking_with_cameras_equals_offline_at_every_step(tmp_path):
    """Two camera nodes (lockstep sources) and two source: relative followers (Sec. 3.7.3)."""
    from merlin_formation import scenario as S
    from merlin_formation.offline import simulate
    with Run(tmp_path, 'visual_tracking') as run:
        run.wait()
    got = assert_exact(run, 'visual_tracking')
    scn = S.load('visual_tracking')
    res = simulate(scn)
    want = res.summary(scn)['followers']
    try:
        assert set(got['followers']) == {'merlin_p', 'merlin_pd'}
        for f in ('merlin_p', 'merlin_pd'):
            g, w = got['followers'][f]['camera'], want[f]['camera']
            assert g['samples'] == w['samples'] > 300, (f, g['samples'], w['samples'])
            for key in ('rho_mean', 'rho_std', 'alpha_mean', 'alpha_std'):
                assert abs(g[key] - w[key]) <= EXACT, (f, key, g[key], w[key])
            c = got['followers'][f]['counts']
            assert c['frames_received'] == res.counts[f]['frames_received'] > 600, (f, c)
            assert c['frames_dropped_old'] == res.counts[f]['frames_dropped_old'] > 0, (f, c)
            log = (run.out / 'logs' / f'{f}_camera.log').read_text()
            cam = {k: int(v) for k, v in re.findall(r'(\w+)=(\d+)', log.split('counts:')[1])}
            # (not 'released': on the last input the node also releases what is due one
            # step after the end, which the offline run never reaches)
            for key in ('captured', 'detected', 'dropped', 'out_of_fov', 'out_of_range'):
                assert cam[key] == res.counts[f][f'camera_{key}'], (f, key, cam)
    except AssertionError as exc:
        raise AssertionError(run.explain(f'camera run not exact: {exc}')) from None


def test_target_speed_from_a_topic_equals_offline_at_every_step(tmp_path):
    """target_speed: topic: the camera's target/twist is a second acked input."""
    import yaml
    from merlin_formation import scenario as S
    from merlin_formation.offline import simulate
    doc = yaml.safe_load(S.resolve('visual_tracking').read_text())
    doc['merlin_scenario']['ros__parameters']['duration'] = 30.0
    doc['/**/follower']['ros__parameters']['target_speed'] = 'topic'
    doc['/**/camera']['ros__parameters']['publish_twist'] = True
    path = tmp_path / 'twist.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    res = simulate(S.load(path))
    with Run(tmp_path, str(path)) as run:
        run.wait()
    got = assert_exact(run, str(path))
    for f in ('merlin_p', 'merlin_pd'):
        c = got['followers'][f]['counts']
        assert c['twists_received'] == res.counts[f]['twists_received'] == \
            res.counts[f]['frames_received'] - res.counts[f]['frames_no_target'] > 200, (f, c)
        assert res.counts[f]['twist_missing'] == 0


def lost_target_file(tmp_path):
    """One camera follower behind a target on a tight circle, with a 40 deg field of view."""
    import yaml
    from merlin_formation import scenario as S
    doc = yaml.safe_load(S.resolve('visual_tracking').read_text())
    doc['merlin_scenario']['ros__parameters'].update(
        links=['merlin1>merlin_pd'], cameras=['merlin_pd'], duration=40.0)
    sim = doc['/**/sim']['ros__parameters']
    sim['robots'] = ['merlin1', 'merlin_pd']
    del sim['merlin_p'], doc['/merlin_p/follower'], doc['/merlin_p/camera']
    doc['/**/leader']['ros__parameters'] = {
        'path': 'circle', 'v': 0.3, 'beta': 0.5, 't_start': 2.0}
    doc['/**/camera']['ros__parameters'].update(fov=0.6981317008, dropout=0.0)   # 40 deg
    path = tmp_path / 'lost_target.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_target_leaving_the_field_of_view_stops_the_follower_and_it_resumes(tmp_path):
    from merlin_formation import scenario as S
    from merlin_formation.offline import simulate
    path = lost_target_file(tmp_path)
    res = simulate(S.load(path))
    status = res.status['merlin_pd']
    lost = [k for k, s in enumerate(status) if s == 'target_lost']
    assert lost and 'ok' in status[lost[0]:], status        # lost, then resumed
    with Run(tmp_path, str(path)) as run:
        run.wait()
    got = assert_exact(run, str(path))
    log = (run.out / 'logs' / 'merlin_pd_follower.log').read_text()
    try:
        assert got['followers']['merlin_pd']['counts']['target_lost_steps'] == \
            res.counts['merlin_pd']['target_lost_steps'] == len(lost), got['followers']
        assert 'stopped: target lost: target out of the field of view' in log
        assert 'tracking resumed' in log.split('target lost')[1]
        assert 'no target at t = ' in (run.out / 'logs' / 'merlin_pd_camera.log').read_text()
    except AssertionError as exc:
        raise AssertionError(run.explain(f'target loss not reported: {exc}')) from None


def test_drop_after_lets_a_run_go_on_without_a_silent_robot_and_logs_it(tmp_path):
    import yaml
    from merlin_formation import scenario as S
    doc = yaml.safe_load(S.resolve('v_formation').read_text())
    doc['/**/sim']['ros__parameters'].update(lockstep_timeout=3.0, lockstep_drop_after=1)
    mine = tmp_path / 'drop.yaml'
    mine.write_text(yaml.safe_dump(doc, sort_keys=False))

    def freeze_8s(run):
        pid = run.pid('follower', '__ns:=/merlin5')
        os.kill(pid, signal.SIGSTOP)
        time.sleep(8.0)                    # [s] wall: well over one lockstep timeout
        os.kill(pid, signal.SIGCONT)

    with Run(tmp_path, str(mine), '--duration', '30', '--no-record', '--udp', 'merlin5/follower',
             actions=[(5.0, freeze_8s)]) as run:
        code = run.wait(timeout=200)
    assert run.fired == [0], run.explain('merlin5 was never frozen')
    assert code == 0, run.explain('the run failed')
    counts = sim_counts(run.out)
    assert counts['dropped_robots'] >= 1 and counts['lockstep_timeouts'] >= 1, counts
    sim_log = (run.out / 'logs' / 'sim.log').read_text()
    assert 'dropping merlin5 from the lockstep after 1 timeouts' in sim_log, sim_log[-2000:]
    got = json.loads(run.stdout)
    assert set(got['followers']) == {'merlin2', 'merlin3', 'merlin4', 'merlin5'}


def test_the_runners_recorder_sees_every_sources_acks_including_those_sent_before_it(ros_node):
    """The end-of-run wait (invariant 7): ``unacked`` lists a source until it acked the step."""
    from geometry_msgs.msg import PointStamped
    from merlin.ros_util import lockstep_qos
    from merlin.sim.lockstep import ACK_SUFFIX, step_ns
    from merlin.sim.recorder import Recorder
    ts = 0.1
    early, late = f'/cam{os.getpid()}/target/pose{ACK_SUFFIX}', f'/buf{os.getpid()}/o{ACK_SUFFIX}'
    pubs = {t: ros_node.create_publisher(PointStamped, t, lockstep_qos()) for t in (early, late)}
    msg = PointStamped()

    def ack(topic, k):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step_ns(k, ts), 1_000_000_000)
        pubs[topic].publish(msg)
    for k in range(4):                   # before the recorder exists: transient local
        ack(early, k)
    rec = Recorder([], set(), ts, acks=[early, late])
    ros_node.executor_.add_node(rec)
    try:
        # no ack reader while the run goes on (a delivery per source and step): made at the end
        assert {s.topic_name for s in rec.subscriptions} == {'/clock'}
        rec.watch_acks()
        assert {s.topic_name for s in rec.subscriptions} == {'/clock', early, late}
        assert rec.unacked(step_ns(0, ts)) == [early, late]      # nothing heard yet
        spin_until(ros_node, lambda: rec.unacked(step_ns(3, ts)) == [late])
        assert rec.unacked(step_ns(4, ts)) == [early, late]      # step 4: just past
        spin_until(ros_node, lambda: rec.count_publishers(late) == 1)
        spin_until(ros_node, lambda: pubs[late].get_subscription_count() == 1)
        ack(late, 4)
        spin_until(ros_node, lambda: rec.unacked(step_ns(4, ts)) == [early])
        ack(early, 4)
        spin_until(ros_node, lambda: rec.unacked(step_ns(4, ts)) == [])
        assert rec.unacked(step_ns(5, ts)) == [early, late]
    finally:
        ros_node.executor_.remove_node(rec)
        rec.destroy_node()


def test_the_recorders_progress_skips_a_watchdog_stop_stamped_by_the_wall_clock(
        ros_node, tmp_path):
    """
    A follower's watchdog stop in lockstep carries a wall-clock stamp (about 1.8e9 s).

    It is recorded, but it is no step: the progress the recorder reports to
    the sim stays at the steps it has.  Taken as a step, it made every other
    stream look stopped and the recorder report 1.8e9 s; the sim then ran
    with no observer window and the recorder lost about 60 messages per
    topic (stress, 2026-12-24).
    """
    from geometry_msgs.msg import TwistStamped
    from merlin.sim.lockstep import OBSERVED_TOPIC, stamp_ns, step_ns, step_stamp, WATCHDOG
    from merlin.sim.recorder import Recorder
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Header
    ts = 0.1
    ns = f'/rec{os.getpid()}'
    cmd_topic = f'{ns}/merlin2/cmd_vel'
    observed = []
    ros_node.create_subscription(Header, OBSERVED_TOPIC,
                                 lambda m: observed.append(stamp_ns(m.stamp)), 50)
    clock_pub = ros_node.create_publisher(Clock, '/clock', 50)
    cmd_pub = ros_node.create_publisher(TwistStamped, cmd_topic, 50)
    rec = Recorder([('/clock', 'rosgraph_msgs/msg/Clock', True),
                    (cmd_topic, 'geometry_msgs/msg/TwistStamped', True)], set(), ts,
                   tmp_path / 'bag')
    ros_node.executor_.add_node(rec)
    try:
        spin_until(ros_node, lambda: clock_pub.get_subscription_count() >= 1
                   and cmd_pub.get_subscription_count() >= 1
                   and rec.count_publishers(OBSERVED_TOPIC) >= 1
                   and ros_node.count_subscribers(OBSERVED_TOPIC) >= 1)
        clock, cmd = Clock(), TwistStamped()

        def step(k):
            clock.clock.sec, clock.clock.nanosec = divmod(step_ns(k, ts), 1_000_000_000)
            cmd.header.stamp = clock.clock
            cmd.header.frame_id = 'base_link'
            clock_pub.publish(clock)
            cmd_pub.publish(cmd)
        for k in range(11):
            step(k)
        spin_until(ros_node, lambda: observed and observed[-1] == step_ns(10, ts))
        stop = TwistStamped()
        stop.header.stamp.sec, stop.header.stamp.nanosec = 1798078242, 230192700
        stop.header.frame_id = WATCHDOG
        assert step_stamp(serialize_message(stop)) is None      # the real CDR layout
        assert step_stamp(serialize_message(cmd)) == step_ns(10, ts)
        cmd_pub.publish(stop)
        for k in range(11, 21):
            step(k)
        spin_until(ros_node, lambda: rec.counts().get(cmd_topic) == 22
                   and observed[-1] == step_ns(20, ts))
        assert max(observed) == step_ns(20, ts), observed
    finally:
        ros_node.executor_.remove_node(rec)
        rec.close()
        rec.destroy_node()


def test_the_recorder_reads_the_stations_durable_topics_from_their_history(tmp_path, ros_node):
    """
    The station starts after the recorder, whose readers can match it after the first steps.

    In lockstep the recorder reads the station's transient-local topics (the plug-in's
    ``durable_topics``) so: here every message of one went out before the recorder
    existed, and it still records all of them and reports their progress.  A paced station
    topic that is volatile (``/clock``) does not set its pace: this recorder never gets
    one, and would otherwise never report (stress, 2026-12-24: a ``--hosts`` convoy run's
    recorder had no target data, and the sim waited 30 s at step 26 and failed).
    """
    from geometry_msgs.msg import Vector3Stamped

    from merlin.ros_util import lockstep_qos
    from merlin.sim.lockstep import OBSERVED_TOPIC, stamp_ns, step_ns
    from merlin.sim.recorder import Recorder
    from std_msgs.msg import Header
    ts = 0.1
    topic = f'/rec{os.getpid()}/target/radius'
    observed = []
    ros_node.create_subscription(Header, OBSERVED_TOPIC,
                                 lambda m: observed.append(stamp_ns(m.stamp)), 50)
    pub = ros_node.create_publisher(Vector3Stamped, topic, lockstep_qos())
    msg = Vector3Stamped()
    for k in range(11):                           # steps 0..10, before any reader
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step_ns(k, ts), 1_000_000_000)
        pub.publish(msg)
    clock = f'/rec{os.getpid()}/clock'
    rec = Recorder([(clock, 'rosgraph_msgs/msg/Clock', True),
                    (topic, 'geometry_msgs/msg/Vector3Stamped', True)], {clock, topic}, ts,
                   tmp_path / 'bag', durable={topic})
    ros_node.executor_.add_node(rec)
    try:
        spin_until(ros_node, lambda: rec.counts().get(topic) == 11
                   and observed and observed[-1] == step_ns(10, ts))
        assert rec.counts().get(clock, 0) == 0
    finally:
        ros_node.executor_.remove_node(rec)
        rec.close()
        rec.destroy_node()


def test_the_runners_clock_watch_gives_the_newest_clock_without_spinning(ros_node):
    """
    Faults fire at the newest ``/clock``, not at the recorder's view of it.

    Nothing is spun here (a recorder behind on its backlog): the watch
    takes the newest ``/clock`` from its own reader.
    """
    from merlin.sim.lockstep import step_ns
    from merlin.sim.recorder import ClockWatch
    from rosgraph_msgs.msg import Clock
    pub = ros_node.create_publisher(Clock, '/clock', 10)
    watch = ClockWatch()
    try:
        spin_until(ros_node, lambda: pub.get_subscription_count() >= 1)
        assert watch.t == 0.0
        msg = Clock()
        for k in range(1, 31):
            msg.clock.sec, msg.clock.nanosec = divmod(step_ns(k, 0.1), 1_000_000_000)
            pub.publish(msg)
            time.sleep(0.01)                # paces the sends; nothing is spun
        end = time.monotonic() + 20.0
        while watch.now() < 3.0 and time.monotonic() < end:
            time.sleep(0.02)
        assert watch.now() == 3.0
    finally:
        watch.node.destroy_node()
