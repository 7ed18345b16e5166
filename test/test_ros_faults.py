"""
Process faults and packet loss over DDS (issue 13, "fault injection"): ``merlin scenario --fault``.

Free-running (no lockstep: a killed node would stop the clock), ``one_follower``:

* the follower is killed (SIGKILL) and restarted: it rebuilds its history
  from fresh odometry, says it tracks again and re-converges;
* the leader's host dies (its ``leader`` and the link's ``delay_buffer``, the
  only way its data reaches the follower): the follower stops within
  ``leader_timeout`` + one period of the kill, says why (stale leader data),
  and resumes when both come back;
* ``v_formation``: the leader's host dies: merlin2 and merlin3 stop on stale
  data, merlin4 and merlin5 (merlin3's followers, whose leader data stays
  fresh) stop on merlin3's report, within the same bound, naming merlin3,
  and all resume after the restart (docs/reliability.md);
* a frozen delay buffer (SIGSTOP, then SIGCONT) stops and resumes the
  follower the same way; a process still frozen at the end is stopped;
* ``convoy_experiment``: the target process dies: every agent stops within
  ``target_timeout`` + one period of the last target sample, says why, and
  moves again when the target returns.

In lockstep (exact, whatever the load): 10 % and 30 % packet loss on the
leader's links of the V-formation; the run equals ``--offline``, the buffers
lose exactly the offline simulator's messages and the PD law keeps rho
within 5 cm of rho_d after settling.

The soak run (``@pytest.mark.soak``, ``MERLIN_SOAK_SECONDS``, default 300)
runs ``bench/bench_soak.py``: RSS flat, counts exact, nothing left running.
"""
import json
import os
from pathlib import Path
import signal
import subprocess
import sys

import numpy as np
import pytest

from test_ros_lockstep import log_tails, Run, sim_counts

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]


def _summary(run):
    return json.loads(run.stdout.strip().splitlines()[-1])


def _fired(summary, fault):
    return next(e for e in summary['faults'] if e['fault'] == fault)


def test_a_follower_killed_and_restarted_rebuilds_its_history_and_re_converges(tmp_path):
    """
    SIGKILL at t = 6 s, restart at t = 8 s; 35 s at 1x real time.

    The car stops (the sim's cmd_timeout) while its follower is dead; the
    new process starts with no history; its true errors end within 5 cm and
    0.05 rad and stay there.

    Its first step: when its first own odometry comes before leader data
    that old, it says it has no leader data or no own state at the leader's
    stamp yet, then ``tracking resumed``.  On a loaded machine the new
    process can start spinning with a backlog on both readers and take the
    leader's first: then leader data at least as new as its first own state
    is there, the newest own state serves (``max_extrapolation``) and it says
    ``tracking from the first step`` (stress, pass 4 on 87d1d8c: leader data
    stamped 9.0 s taken before own odometry stamped 8.9 s).

    The first process talks over shared memory; the restarted one maps none
    (``merlin.sim.runner.udp_profile``: with shared memory, Fast DDS 2.14
    can leave a restarted process with no data at all; stress, first pass on
    dc9db1f: 0 messages received in 26 s).
    """
    from rosutil import shm_ports
    from merlin_formation import faults as FF
    from merlin_formation import scenario as S
    maps = {}

    def shm_of_follower(when):
        def read(run):
            pid = run.pid('merlin follower', '__node:=follower')
            maps[when] = pid, shm_ports(pid)
        return read
    with Run(tmp_path, 'one_follower', '--free-run', '--rate', '1', '--duration', '35', '--fault',
             'kill:merlin2/follower@6', '--fault', 'restart:merlin2/follower@8',
             actions=[(3.0, shm_of_follower('first')),
                      (12.0, shm_of_follower('restarted'))]) as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    summary = _summary(run)
    kill = _fired(summary, 'kill:merlin2_follower@6')
    restart = _fired(summary, 'restart:merlin2_follower@8')
    assert kill['exit_code'] == -9 and restart['pid'] != kill['pid']
    assert [maps.get(k, (None,))[0] for k in ('first', 'restarted')] == \
        [kill['pid'], restart['pid']], run.explain(f'shared memory read from {maps}')
    assert any('fastrtps_port' in m for m in maps['first'][1]), maps
    assert maps['restarted'][1] == set(), run.explain(f'the restarted follower maps {maps}')
    assert 'exited' not in summary, run.explain('the restarted follower is running at the end')
    logs = run.out / 'logs'
    assert 'counts:' not in (logs / 'merlin2_follower.1.log').read_text()      # killed
    new = (logs / 'merlin2_follower.log').read_text()
    # before its history covers the (delayed) leader stamps it cannot compute (3.19): it
    # stops first, or (a start-up backlog, see above) tracks from its first step
    first = min(new.find(f'stopped: {why}') % (len(new) + 1)
                for why in ('no leader data yet', 'own state at the leader stamp not stored'))
    at_once = new.find('tracking from the first step') % (len(new) + 1)
    assert (first < new.find('tracking resumed')) != (at_once < first), log_tails(run.out)
    assert 'merlin2: command stale' in (logs / 'sim.log').read_text()
    scn = S.load('one_follower')
    errors = FF.formation_errors(run.out / 'bag', scn)['merlin2']
    t, e_rho, _ = errors
    assert abs(e_rho[(t > restart['t']) & (t < restart['t'] + 2.0)]).max() > FF.RHO_TOL, \
        run.explain('the kill left no formation error to recover from')
    rec = FF.reconvergence(errors, restart['t'])
    assert rec is not None, run.explain('not re-converged by the end')


def test_the_leader_host_dying_stops_the_follower_in_time_and_it_resumes(tmp_path):
    """
    The leader node and the link's delay buffer killed at t = 8 s, restarted at t = 14 s.

    The newest leader message the follower holds is stamped at most
    ``t_kill - delay_min`` (the buffer delays every message by >= 0.5 s), so
    the leader data is stale (> leader_timeout = 1.5 s) by the first own
    step after ``t_kill + 1.5 - 0.5``: the stop is within leader_timeout + ts
    of the kill with 0.5 s to spare.  ``t_kill`` is the sim time at the kill:
    the runner fires at the newest ``/clock`` (from a reader of its own,
    not the recorder's view, which lags on a loaded machine) and signals every
    process of the host before it waits for any.
    """
    from merlin_formation import faults as FF
    from merlin_formation import scenario as S
    scn = S.load('one_follower')
    cfg = scn.followers['merlin2']
    with Run(tmp_path, 'one_follower', '--free-run', '--rate', '1', '--duration', '25',
             '--fault', 'kill:merlin1/leader@8', '--fault', 'kill:merlin2/delay_buffer@8',
             '--fault', 'restart:merlin1/leader@14', '--fault', 'restart:merlin2/delay_buffer@14'
             ) as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    summary = _summary(run)
    host = ('merlin1_leader', 'merlin2_delay_buffer')
    t_kill = max(_fired(summary, f'kill:{p}@8')['t'] for p in host)
    t_back = max(_fired(summary, f'restart:{p}@14')['t'] for p in host)
    got = FF.stops(run.out / 'bag', ['merlin2'], t_kill, t_back)['merlin2']
    assert got['stop_after'] is not None, run.explain('the follower never stopped')
    assert 0.0 < got['stop_after'] <= cfg.leader_timeout + scn.ts + 1e-6, run.explain(
        f'stopped {got["stop_after"]:.2f} s after the kill > leader_timeout '
        f'{cfg.leader_timeout} + ts {scn.ts} s')
    assert got['status'] == 'stale', run.explain(f'status at the stop: {got["status"]!r}')
    log = (run.out / 'logs' / 'merlin2_follower.log').read_text()
    assert f'> leader_timeout {cfg.leader_timeout} s: stopping the robot' in log, \
        log_tails(run.out)
    assert got['resume_after'] is not None, run.explain('the follower never resumed')
    assert log.rindex('tracking resumed') > log.index('> leader_timeout'), log_tails(run.out)


def test_the_leader_host_dying_stops_the_whole_cascade_in_time_and_it_resumes(tmp_path):
    """
    ``v_formation``: merlin1's host (its leader and both of its links' buffers) dies at 10 s.

    merlin2 and merlin3 stop on their stale leader data within
    leader_timeout + ts of the kill (as in ``one_follower``).  merlin4 and
    merlin5 still get fresh odometry of merlin3: they stop because merlin3's
    ``formation`` report (one per step) says ``stale``, on their first own
    step after that report arrived: one period ts after merlin3's first
    stale step at most, plus one period for the report's transport on a
    loaded machine; from the kill that is still within leader_timeout + ts
    (merlin3's data is stale delay_min earlier than the kill + leader_timeout).
    They say why, naming merlin3, stay stopped until merlin3 tracks again
    after the restart at 18 s, and then move.

    Their own links can go stale at the kill too (seen once under ``tools/stress.sh``: both
    of their buffers released nothing for over a second from the kill on), and then
    merlin5 stops as ``stale`` at merlin3's next step, one period after it.
    Either reason is a right stop; the cascade must still reach them: each reports
    ``upstream_stopped`` while merlin3 is stopped.
    """
    from merlin_formation import faults as FF
    from merlin_formation import scenario as S
    from merlin_formation.record import read_commands, read_status
    scn = S.load('v_formation')
    host = ('merlin1_leader', 'merlin2_delay_buffer', 'merlin3_delay_buffer')
    faults = [a for p in host for a in ('--fault', f'kill:{p}@10', '--fault', f'restart:{p}@18')]
    with Run(tmp_path, 'v_formation', '--free-run', '--rate', '1', '--duration', '30',
             *faults) as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    summary = _summary(run)
    t_kill = max(_fired(summary, f'kill:{p}@10')['t'] for p in host)
    t_back = max(_fired(summary, f'restart:{p}@18')['t'] for p in host)
    robots = ['merlin2', 'merlin3', 'merlin4', 'merlin5']
    got = FF.stops(run.out / 'bag', robots, t_kill, t_back)
    status = read_status(run.out / 'bag', robots)
    cmds = read_commands(run.out / 'bag', robots)
    for r in robots:
        g = got[r]
        assert g['stop_after'] is not None, run.explain(f'{r} never stopped: {got}')
        bound = scn.followers[r].leader_timeout + scn.ts
        assert 0.0 < g['stop_after'] <= bound + 1e-6, run.explain(
            f'{r} stopped {g["stop_after"]:.2f} s after the kill > leader_timeout + ts = '
            f'{bound} s: {got}')
        assert g['status'] in (('stale',) if r in ('merlin2', 'merlin3')
                               else ('upstream_stopped', 'stale')), run.explain(f'{r}: {got}')
        assert g['resume_after'] is not None, run.explain(f'{r} never moved again: {got}')
    t_stale3 = t_kill + got['merlin3']['stop_after']
    t_ok3 = next((t for t, s in status['merlin3'] if t > t_back and s == 'ok'), None)
    assert t_ok3 is not None, run.explain('merlin3 never tracked again')
    for r in ('merlin4', 'merlin5'):
        t_stop = t_kill + got[r]['stop_after']
        assert 0.0 <= t_stop - t_stale3 <= 2 * scn.ts + 1e-6, run.explain(
            f'{r} stopped {t_stop - t_stale3:.2f} s after merlin3 reported stale > 2 ts')
        t_up = next((t for t, s in status[r] if t >= t_stop - 1e-6 and s == 'upstream_stopped'),
                    None)
        assert t_up is not None and t_up < t_ok3, run.explain(
            f'{r} never reported upstream_stopped while merlin3 was stopped: {got}')
        c = cmds[r]
        held = c[(c[:, 0] >= t_stop - 1e-6) & (c[:, 0] < t_ok3 - 1e-6)]
        assert len(held) and (held[:, 1] == 0.0).all(), run.explain(
            f'{r} moved while merlin3 was stopped for stale data')
        t_move = t_back + got[r]['resume_after']
        assert t_move >= t_ok3 - 1e-6, run.explain(f'{r} moved at {t_move} before merlin3 '
                                                   f'tracked again at {t_ok3}')
        log = (run.out / 'logs' / f'{r}_follower.log').read_text()
        said = 'leader merlin3 stopped (its leader data is stale): stopping the robot'
        assert said in log, log_tails(run.out)
        assert 'leader merlin3 no longer stopped for lost data (it reports ok): resuming' in \
            log[log.index(said):], log_tails(run.out)
        counts = node_counts(run.out / 'logs')[f'{r}_follower']
        assert counts['upstream_stops'] >= 1 and counts['upstream_received'] > 0, counts


def test_a_frozen_link_stops_the_follower_and_a_process_frozen_at_the_end_is_stopped(tmp_path):
    """
    The delay buffer frozen (SIGSTOP) from t = 5 s to 8 s, the follower frozen from 13 s on.

    While the buffer hangs the follower's leader data ages past
    leader_timeout: it stops (within leader_timeout + ts of the freeze, as
    for a kill) and resumes after the thaw.  The follower is still frozen
    when the run ends: the runner thaws it, stops it, and no process of the
    run is left.

    Both frozen processes talk UDP from their start, the sim shared memory
    (``merlin.sim.runner.udp_profile``: with shared memory, Fast DDS 2.14
    can leave a paused process with no data after SIGCONT; stress, pass 9
    on 87ba943: the buffer received 50 messages, all before the freeze),
    and the buffer receives data after the thaw.
    """
    from rosutil import alive, shm_ports
    from merlin_formation import faults as FF
    from merlin_formation import scenario as S
    scn = S.load('one_follower')
    cfg = scn.followers['merlin2']
    maps = {}

    def read_maps(run):
        for who, needles in (('buffer', ('delay_buffer', '__ns:=/merlin2')),
                             ('follower', ('merlin follower', '__ns:=/merlin2')),
                             ('sim', (' sim ', '__node:=sim'))):
            maps[who] = shm_ports(run.pid(*needles))
    with Run(tmp_path, 'one_follower', '--free-run', '--rate', '1', '--duration', '16',
             '--fault', 'freeze:merlin2/delay_buffer@5', '--fault', 'thaw:merlin2/delay_buffer@8',
             '--fault', 'freeze:merlin2/follower@13', actions=[(2.0, read_maps)]) as run:
        code = run.wait(timeout=300)
        left = [p for p in run.kids if alive(p)]       # before the test's own clean-up
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    assert set(maps) == {'buffer', 'follower', 'sim'}, run.explain(f'maps read: {maps}')
    assert maps['buffer'] == maps['follower'] == set(), run.explain(f'frozen ones map {maps}')
    assert any('fastrtps_port' in m for m in maps['sim']), maps
    summary = _summary(run)
    t_freeze = _fired(summary, 'freeze:merlin2_delay_buffer@5')['t']
    t_thaw = _fired(summary, 'thaw:merlin2_delay_buffer@8')['t']
    received = node_counts(run.out / 'logs')['merlin2_delay_buffer']['received']
    assert received > round(t_thaw / scn.ts) + 1, \
        run.explain(f'the buffer received {received} messages: none after the thaw')
    got = FF.stops(run.out / 'bag', ['merlin2'], t_freeze, t_thaw)['merlin2']
    assert got['stop_after'] is not None and \
        0.0 < got['stop_after'] <= cfg.leader_timeout + scn.ts + 1e-6, run.explain(f'{got}')
    assert got['status'] == 'stale' and got['resume_after'] is not None, run.explain(f'{got}')
    assert 'exited' not in summary
    log = (run.out / 'logs' / 'merlin2_follower.log').read_text()
    assert 'counts:' in log, log_tails(run.out)         # thawed and stopped cleanly at the end
    assert run.kids and not left, run.explain(f'left running: {left} of {run.kids}')


def test_the_convoy_target_dying_stops_every_agent_in_time_and_they_resume(tmp_path):
    """
    ``convoy_experiment`` at 0.5x: the target process killed at t = 3 s, restarted at 6 s.

    No agent moves on target data older than target_timeout: every command
    stamped later than target_timeout after the newest target sample it could
    hold (the last one recorded before the kill) is a stop, and there is
    one.  The bound is on stamps, not on the first stop: a loaded machine
    makes an agent skip steps (its own odometry queue keeps the newest; it
    counts them in ``own_missed``), so its first step past the bound may come
    a few periods after it.  Every
    agent says why, and moves again after the restart.
    """
    from merlin.sim.faults import first_moving, first_stop
    from merlin_convoy.params import AGENT
    from merlin_formation.record import read_commands, read_odometry
    timeout = next(p.default for p in AGENT if p.name == 'target_timeout')
    robots = ['merlin1', 'merlin2', 'merlin3']
    with Run(tmp_path, 'convoy_experiment', '--free-run', '--rate', '0.5', '--duration', '10',
             '--fault', 'kill:target/target@3', '--fault', 'restart:target/target@6') as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    summary = _summary(run)
    t_kill = _fired(summary, 'kill:target_target@3')['t']
    t_back = _fired(summary, 'restart:target_target@6')['t']
    stamps = read_odometry(run.out / 'bag', ['target'])['target'][:, 0]
    last = stamps[stamps < t_back].max()          # the newest sample before the restart
    assert last >= t_kill - 0.5, run.explain(f'target samples end at {last} s')
    cmds = read_commands(run.out / 'bag', robots)
    for r in robots:
        c = cmds[r][cmds[r][:, 3] == 0.0]
        t_stop = first_stop(c[:, 0], c[:, 1], last)
        assert t_stop is not None and t_stop > last, run.explain(f'{r} never stopped')
        past = c[(c[:, 0] > last + timeout + 1e-9) & (c[:, 0] < t_back)]
        assert len(past) and t_stop <= past[0, 0], run.explain(f'{r}: no step past the bound')
        moving = past[np.abs(past[:, 1]) > 1e-9]
        assert not len(moving), run.explain(
            f'{r} moved at t = {moving[0, 0]:.3f} s on target data {moving[0, 0] - last:.3f} s '
            f'old > target_timeout {timeout} s')
        assert first_moving(c[:, 0], c[:, 1], max(t_back, t_stop)) is not None, \
            run.explain(f'{r} never moved again')
        log = (run.out / 'logs' / f'{r}_convoy_agent.log').read_text()
        assert f'stopped: target data older than target_timeout {timeout} s' in log, \
            log_tails(run.out)


@pytest.mark.parametrize('loss', [0.1, 0.3])
def test_pd_keeps_rho_within_5_cm_under_packet_loss_on_the_leader_links(tmp_path, loss):
    """
    Lockstep: the lost messages are never announced, so the run equals --offline exactly.

    Every buffer loses exactly the offline simulator's messages (seeded),
    every follower receives exactly its messages, and after settling the
    true |rho - rho_d| stays below 5 cm on every link.
    """
    from merlin_formation import faults as FF
    from merlin_formation import scenario as S
    src = (ROOT / 'config' / 'leader_link_loss.yaml').read_text()
    path = tmp_path / f'loss{int(loss * 100)}.yaml'
    path.write_text(FF.with_loss(src, loss))
    with Run(tmp_path, str(path)) as run:
        code = run.wait(timeout=600)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    c = sim_counts(run.out)
    assert c['lockstep_timeouts'] == 0 and c['late_answers'] == 0, run.explain(f'sim {c}')
    got = _summary(run)
    off = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', str(path), '--offline',
                          '--json', '--no-plot', '--out', str(tmp_path / 'offline')],
                         capture_output=True, text=True, timeout=300)
    assert off.returncode == 0, off.stderr
    want = json.loads(off.stdout)
    counts = node_counts(run.out / 'logs')
    for f, w in want['followers'].items():
        for k in ('rho_mean', 'rho_std', 'alpha_mean', 'alpha_std'):
            assert abs(got['followers'][f][k] - w[k]) <= 1e-9, run.explain(f'{f}.{k}')
        oc = want['counts'][f]
        buf, fol = counts[f'{f}_delay_buffer'], counts[f'{f}_follower']
        assert buf['lost'] == oc['link_lost'], run.explain(f'{f}: lost {buf} != offline {oc}')
        assert buf['received'] == buf['released'] + buf['lost'] + buf['overflow'] + \
            buf['pending'] == c['steps'] + 1, run.explain(f'{f}: {buf}')
        assert fol['leader_received'] == oc['leader_received'], run.explain(f'{f}: {fol}')
    assert sum(counts[f'merlin{i}_delay_buffer']['lost'] for i in (2, 3)) > 0.5 * loss * 2 * \
        c['steps'], run.explain('fewer losses than the level injected')
    scn = S.load(str(path))
    for f, e in FF.formation_errors(run.out / 'bag', scn).items():
        rho_max, _ = FF.after_settling(e, scn.settle_time)
        assert rho_max < 0.05, run.explain(f'{f}: max |rho - rho_d| = {rho_max:.4f} m')


def node_counts(logs):
    """``{label: {counter: int}}`` from each node's last ``counts:`` line."""
    from merlin.sim.faults import read_counts
    texts = {p.stem: p.read_text(errors='replace') for p in sorted(Path(logs).glob('*.log'))}
    return {k: read_counts(v) for k, v in texts.items() if 'counts:' in v}


@pytest.mark.soak
def test_soak_rss_stays_flat_counts_are_exact_and_nothing_is_left(tmp_path):
    """Run ``bench/bench_soak.py`` for ``MERLIN_SOAK_SECONDS`` (default 300) s; its checks pass."""
    seconds = float(os.environ.get('MERLIN_SOAK_SECONDS', '300'))
    # in a session of its own: a timeout kills the bench and the run it started
    proc = subprocess.Popen([sys.executable, str(ROOT / 'bench' / 'bench_soak.py'), '--seconds',
                             str(seconds), '--json', '--out', str(tmp_path / 'soak')],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=seconds * 3 + 300)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        pytest.fail(f'bench_soak.py did not end in {seconds * 3 + 300:g} s:\n{stderr[-3000:]}')
    out = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    assert out.stdout.strip(), out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['run_exit_code'] == 0, out.stderr[-3000:]
    for f, g in result['rss_growth_mb'].items():
        assert g < 5.0, f'{f}: RSS grew {g:.2f} MB from the baseline to the end\n{result}'
    assert result['counts_exact'], result['counts_problems']
    assert result['left_running'] == [], result['left_running']
    assert out.returncode == 0, out.stderr[-3000:]
