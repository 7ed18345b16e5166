"""
Robots as separate hosts (``merlin scenario --hosts``): network namespaces, DDS across a bridge.

Each robot's nodes run in a network namespace of their own, the sim,
leader or target and monitor in a station namespace; DDS discovers over UDP
multicast (or a discovery server) across the run's bridge.  Checked here:

* in lockstep, the V formation and the convoy across namespaces equal
  ``--offline`` exactly (the rule of ``test_ros_lockstep``), with multicast
  discovery and with a discovery server and its backup;
* in real time (``--free-run``) the formation holds within the stated
  tolerance;
* the data really crossed the bridge, and the JSON names every host;
* everything is torn down after a normal end, Ctrl-C and SIGKILL of the
  runner; two runs at once never share a name;
* without the privileges, ``--hosts`` exits 2 with a clear message (and these
  tests skip with that message).
"""
import json
import os
import re
import signal
import subprocess
import sys
import time

from merlin.sim import hosts as H
import numpy as np
import pytest

from rosutil import alive
from test_ros_convoy import assert_clear_and_spread, assert_equal_summaries, offline
from test_ros_lockstep import assert_exact, Run, sim_counts

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros

WHY = H.missing_privileges()
needs_root = pytest.mark.skipif(WHY is not None, reason=WHY or '')


def assert_hosts(run, got, robots, station):
    hosts = got['hosts']
    assert set(hosts) >= {'station', *robots}, run.explain(f'hosts {sorted(hosts)}')
    assert sorted(hosts['station']['nodes']) == sorted(station), hosts['station']
    for r in robots:
        assert hosts[r]['nodes'] and all(n.startswith(r + '_') for n in hosts[r]['nodes']), \
            (r, hosts[r])
    addresses = [h['address'] for h in hosts.values()]
    assert len(set(addresses)) == len(addresses)
    assert all(a.startswith(H.SUBNET + '.') for a in addresses)
    # the data went through the bridge: far more frames than discovery alone sends
    d = got['discovery']
    assert d['frames_total'] > d['frames'] > 0 and d['bytes_total'] > d['bytes'], d


def no_namespaces_of(pid):
    return not H.run_namespaces(pid)


def test_placement_puts_the_station_and_each_robots_nodes_together():
    from merlin.sim.scenario import load
    scn = load('v_formation')
    specs = scn.controller.node_specs(scn, lockstep=True)
    where = {(s.executable, s.namespace): H.placement(s, scn.controller.STATION) for s in specs}
    assert where[('sim', '')] == where[('monitor', '')] == 'station'
    assert where[('leader', '/merlin1')] == 'station'
    for r in ('merlin2', 'merlin3', 'merlin4', 'merlin5'):
        assert where[('follower', f'/{r}')] == r
        assert where[('delay_buffer', f'/{r}')] == r


def test_names_are_unique_per_runner():
    a, b = H.Network(['station', 'r1'], pid=101), H.Network(['station', 'r1'], pid=102)
    names_a = {a.switch, *(h.netns for h in a.hosts.values())}
    names_b = {b.switch, *(h.netns for h in b.hosts.values())}
    assert not names_a & names_b
    assert all(len(n) <= 15 for n in names_a | names_b)   # short enough for any tool


@pytest.mark.parametrize('drop, missing', [
    ('-sys_admin,-net_admin', ['CAP_SYS_ADMIN', 'CAP_NET_ADMIN']),
    ('-net_admin', ['CAP_NET_ADMIN']),
], ids=['no-caps', 'no-net-admin'])
def test_without_privileges_hosts_exits_2_and_says_why(tmp_path, drop, missing):
    """
    Without the capabilities the run refuses in one line, before creating anything.

    As root, the capabilities are dropped from the bounding set (``setpriv``); the uid
    stays 0, so the run still reads the clone, whatever its directory's mode (a
    ``mktemp -d`` clone is 0700, which user nobody cannot read).
    """
    cmd = [sys.executable, '-m', 'merlin', 'scenario', 'v_formation', '--hosts',
           '--out', str(tmp_path / 'x')]
    if os.geteuid() != 0:
        missing = ['CAP_SYS_ADMIN', 'CAP_NET_ADMIN']     # an ordinary user has neither
    else:
        setpriv = '/usr/bin/setpriv'
        if not os.access(setpriv, os.X_OK):
            pytest.skip('setpriv (util-linux) is needed to drop capabilities for this test')
        cmd = [setpriv, '--inh-caps=-all', f'--bounding-set={drop}', *cmd]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:            # setpriv execs: the runner's pid
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2, stderr
    assert 'needs root' in stderr, stderr
    assert f"({' and '.join(missing)} missing)" in stderr, stderr
    assert stderr.count('\n') == 1, stderr               # one clear line, no traceback
    assert not (tmp_path / 'x').exists()                 # nothing was created
    if H.ip_command():
        # no namespace of this run (``mln<pid>-...``); another test's run on the other
        # xdist worker may make and remove its own meanwhile (stress, 2026-12-24)
        ours = f'{H.PREFIX}{proc.pid}-'
        assert not [n for n in H.namespaces() if n.startswith(ours)], H.namespaces()


@needs_root
@pytest.mark.parametrize('extra', [(), ('--discovery-server', '--discovery-backup')],
                         ids=['multicast', 'discovery-server'])
def test_v_formation_across_namespaces_equals_offline(tmp_path, extra):
    with Run(tmp_path, 'v_formation', '--duration', '30', '--hosts', *extra) as run:
        run.wait()
    got = assert_exact(run, 'v_formation', 30.0)
    assert_hosts(run, got, ['merlin2', 'merlin3', 'merlin4', 'merlin5'],
                 ['sim', 'merlin1_leader', 'monitor'])
    assert got['discovery']['mode'] == ('server' if extra else 'multicast')
    if extra:
        assert {'discovery', 'discovery_backup'} <= set(got['hosts'])
    assert no_namespaces_of(run.proc.pid), H.namespaces()


@needs_root
def test_convoy_across_namespaces_equals_offline(tmp_path):
    args = ('--duration', '20')
    with Run(tmp_path, 'convoy_experiment', *args, '--hosts') as run:
        code = run.wait(timeout=600)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    c = sim_counts(run.out)
    assert c['lockstep_timeouts'] == 0 and c['dropped_robots'] == 0, run.explain(f'{c}')
    assert c['late_answers'] == 0 and c['early_answers'] == 0, run.explain(f'{c}')
    got = json.loads(run.stdout.strip().splitlines()[-1])
    want = offline(tmp_path, 'convoy_experiment', *args)
    assert_equal_summaries(run, got, want)
    robots = [h for h in got['hosts'] if h != 'station']
    assert len(robots) == len(want['agents']), got['hosts']
    assert_hosts(run, got, robots, ['sim', 'target_target', 'convoy_monitor'])
    assert no_namespaces_of(run.proc.pid), H.namespaces()


#: Real time across namespaces: every follower's mean rho and alpha after settling
#: within this of the offline run's (scheduling jitter moves samples by a step or so).
RHO_TOL, ALPHA_TOL = 0.05, 0.05           # [m], [rad]


@needs_root
def test_v_formation_across_namespaces_in_real_time_holds_the_formation(tmp_path):
    from merlin_formation import scenario as S
    from merlin_formation.offline import simulate
    duration = 30.0
    with Run(tmp_path, 'v_formation', '--duration', str(duration), '--hosts', '--free-run',
             '--rate', '1', '--no-record') as run:
        run.wait()
    assert run.proc.returncode == 0, run.explain('the run failed')
    got = json.loads(run.stdout)
    scn = S.load('v_formation')
    want = simulate(scn, duration).summary(scn)['followers']
    for f, w in want.items():
        g = got['followers'][f]
        assert abs(g['rho_mean'] - w['rho_mean']) <= RHO_TOL, run.explain(f'{f} {g} {w}')
        assert abs(g['alpha_mean'] - w['alpha_mean']) <= ALPHA_TOL, run.explain(f'{f} {g} {w}')
        assert g['samples'] >= 0.9 * w['samples'], run.explain(f'{f}: {g["samples"]} samples')


@needs_root
def test_convoy_across_namespaces_in_real_time_keeps_the_ring(tmp_path):
    """Free-running 0.5x, as the convoy fault tests: clear by 0.5 m, spread within 10 deg."""
    with Run(tmp_path, 'convoy_experiment', '--hosts', '--free-run', '--rate', '0.5',
             '--duration', '10') as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    assert_clear_and_spread(run, ['merlin1', 'merlin2', 'merlin3'], live=[0, 1, 2])


@needs_root
def test_a_robots_link_down_for_3_s_stops_only_that_robot_and_it_recovers(tmp_path):
    """
    merlin5's host link goes down (veth down) for 3 s in a real-time V formation.

    Its car stops (the sim at the station gets no command: ``cmd_timeout``);
    the other robots carry on, their reports arriving throughout, all ``ok``;
    after the link returns merlin5 re-converges (within 5 cm and 0.05 rad to
    the end of the run).

    merlin5's follower runs on ``/clock`` from the station, which the outage
    cuts too: its clock stands still and it cannot time out in the outage.
    When the link returns, the clock and the held odometry come back
    together; the follower says ``own odometry silent`` (and that watchdog
    stop reaches the sim) only if its clock's jump comes first, which varies
    from run to run.  Either way the car makes one stop and recovers.
    """
    from merlin_formation import scenario as FS
    from merlin_formation.faults import after_settling, formation_errors, reconvergence
    from merlin_formation.record import read_odometry, read_status
    others = ['merlin2', 'merlin3', 'merlin4']
    with Run(tmp_path, 'v_formation', '--hosts', '--free-run', '--rate', '1', '--duration',
             '32', '--fault', 'link_down:merlin5@12', '--fault', 'link_up:merlin5@15') as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    got = json.loads(run.stdout)
    assert [f['kind'] for f in got['faults']] == ['link_down', 'link_up'], got['faults']
    t_down, t_up = got['faults'][0]['t'], got['faults'][1]['t']
    sim_log = (run.out / 'logs' / 'sim.log').read_text()
    # one stop, in the outage; a watchdog stop of the follower (if its clock's jump came
    # before the held odometry) reaches the sim once the link is back: it zeroes the
    # speeds but is no fresh command (no second stop)
    stale = re.findall(r'\[sim\]: (\w+): command stale .* at t = ([\d.]+) s', sim_log)
    assert [r for r, _ in stale] == ['merlin5'], run.explain(f'stale commands of {stale}')
    assert t_down < float(stale[0][1]) < t_up, (stale, t_down, t_up)
    sim_counts = dict(re.findall(r'(\w+)=(\d+)', sim_log.split('counts: ')[-1]))
    silent = (run.out / 'logs' / 'merlin5_follower.log').read_text().count(
        'own odometry silent')
    assert silent <= 1 and int(sim_counts['watchdog_commands']) == silent, (silent, sim_counts)
    for f in others:
        assert 'silent' not in (run.out / 'logs' / f'{f}_follower.log').read_text(), f
    bag = run.out / 'bag'
    # merlin5's car stood still from the sim's stop (cmd_timeout after its last command,
    # in sim time) to the link's return; t_down is the runner's newest /clock when it
    # took the link down, which a loaded station receives a few steps late
    odom = read_odometry(bag, ['merlin5'])['merlin5']
    still = odom[(odom[:, 0] > float(stale[0][1]) + 0.15) & (odom[:, 0] < t_up)]
    assert len(still) >= 15 and np.ptp(still[:, 1]) == 0.0 and np.ptp(still[:, 2]) == 0.0, \
        run.explain('merlin5 kept moving')
    # the others' reports kept arriving through the outage, every one ok
    status = read_status(bag, others)
    for f in others:
        during = [(t, st) for t, st in status[f] if t_down - 1.0 <= t <= t_up + 1.0]
        stamps = np.array([t for t, _ in during])
        assert len(during) >= 40 and np.diff(stamps).max() < 0.5, (f, stamps)
        assert {st for _, st in during} == {'ok'}, (f, during)
    scn = FS.load('v_formation')
    errors = formation_errors(bag, scn)
    for f in others:
        assert max(after_settling(errors[f], scn.settle_time)) < 0.05, f
    back = reconvergence(errors['merlin5'], t_up)
    assert back is not None, run.explain('merlin5 did not re-converge')


def _start_and_wait_for_steps(tmp_path):
    run = Run(tmp_path, 'v_formation', '--hosts', '--duration', '600', '--no-record')
    run.__enter__()
    end = time.monotonic() + 120
    while time.monotonic() < end and run.proc.poll() is None and not any(
            re.search(r't =\s*[1-9][\d.]* /', line) for line in list(run.stderr)):
        time.sleep(0.2)
    names = H.run_namespaces(run.proc.pid)
    pids = [p for n in names for p in H.pids_in(n)]
    assert run.proc.poll() is None and len(names) == 6 and len(pids) >= 10, \
        run.explain(f'not running: {names} {pids}')
    return run, pids


@needs_root
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGKILL], ids=['ctrl-c', 'sigkill'])
def test_nothing_is_left_after_ctrl_c_or_a_killed_runner(tmp_path, sig):
    run, pids = _start_and_wait_for_steps(tmp_path)
    try:
        os.kill(run.proc.pid, sig)
        run.proc.wait(60)
        # the janitor (SIGKILL) or the runner itself (Ctrl-C) removes everything
        end = time.monotonic() + 30
        while time.monotonic() < end and (H.run_namespaces(run.proc.pid)
                                          or any(alive(p) for p in pids)):
            time.sleep(0.1)
        assert not H.run_namespaces(run.proc.pid), H.namespaces()
        assert not [p for p in pids if alive(p)]
    finally:
        run.__exit__(None, None, None)
        H.remove(H.run_namespaces(run.proc.pid))
    if sig == signal.SIGINT:
        assert run.proc.returncode == 130, run.explain(f'exit {run.proc.returncode}')
