"""
Process faults and packet loss (issue 13): every number of docs/reliability.md.

Each run is a ``merlin scenario`` command (printed with its result), every
node in its own process; figures from the MCAP recording
(:mod:`merlin_formation.faults` defines them):

* ``follower``: the V-formation free-running at 1x, merlin2's follower
  killed (SIGKILL) at t = 10 s and restarted at 12 s: how far it fell back,
  its re-convergence time (from the restart until |rho - rho_d| < 5 cm and
  |alpha - alpha_d| < 0.05 rad to the end), the other followers' largest
  errors after settling;
* ``leader``: the leader node killed at 10 s, restarted at 18 s: the sim
  stops the leader's car (cmd_timeout); per follower, the first stop
  command, the time until it is at rest (|v| < 1 cm/s) and when it moves
  again after the restart;
* ``leader host``: the leader node and the delay buffers of both leader
  links killed at 10 s (nothing of the leader reaches its followers),
  restarted at 18 s: per follower the stop time after the kill (bound:
  leader_timeout + ts), the status it reported, the resume time;
* ``loss``: 10 %, 30 %, 50 % loss on the leader's links, lockstep (exact:
  compared with ``--offline``): per follower rho and alpha mean +- std
  after settling and the largest |rho - rho_d|, |alpha - alpha_d|, the
  messages lost, the steps the follower stopped (leader data older than
  leader_timeout, or none yet at the start).

* ``target``: ``convoy_experiment`` at 0.5x, the target process killed at
  t = 3 s, restarted at 6 s: each agent's stop after the newest target
  sample (bound target_timeout + ts) and its restart;
* ``agent``: merlin2's convoy agent killed at 3 s, restarted at 5 s: the
  ring's recovery (``bench/bench_convoy_faults.py``'s definition).

* ``link``: with ``--hosts`` (root), merlin5's host link down from
  t = 12 s to 15 s: how soon its car stops, its re-convergence after the
  link returns, the other followers' errors.

    .venv/bin/python bench/bench_faults.py [--only follower,leader,host,loss,target,agent,link]
"""
import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the work tree

from merlin.sim.faults import read_counts  # noqa: E402, I100
from merlin_formation import faults as FF  # noqa: E402
from merlin_formation import scenario as S  # noqa: E402
from merlin_formation.record import read_commands  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FOLLOWERS = ['merlin2', 'merlin3', 'merlin4', 'merlin5']


def scenario(args, out):
    """Run ``merlin scenario ARGS``; return (its summary, the command as typed, wall seconds)."""
    cmd = ['merlin', 'scenario'] + args
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, '-m', 'merlin', 'scenario'] + args
                       + ['--json', '--no-plot', '--quiet', '--out', str(out)],
                       capture_output=True, text=True, timeout=1800)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        raise SystemExit(f'{" ".join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}')
    return json.loads(p.stdout.strip().splitlines()[-1]), ' '.join(cmd), wall


def fired(summary, text):
    return next(e for e in summary['faults'] if e['fault'] == text)


def at_rest(bag, followers, t_from, t_until, eps=0.01):
    """
    ``{f: (rest, moving)}`` [s]: the time to rest after ``t_from`` and to move after ``t_until``.

    ``rest``: from ``t_from`` until the commands stay below ``eps`` m/s up
    to ``t_until``; ``moving``: from ``t_until`` to the first command with
    |v| >= ``eps``.
    """
    from merlin.sim.faults import first_moving, settled_since
    cmds = read_commands(bag, followers)
    out = {}
    for f in followers:
        c = cmds[f][cmds[f][:, 3] == 0.0]
        before = c[c[:, 0] < t_until]
        t = settled_since(before[:, 0], np.abs(before[:, 1]) < eps, t_from)
        m = first_moving(c[:, 0], np.where(np.abs(c[:, 1]) < eps, 0.0, c[:, 1]), t_until)
        out[f] = (None if t is None else t - t_from, None if m is None else m - t_until)
    return out


def fmt(x, unit='s'):
    return 'never' if x is None else f'{x:.2f} {unit}'


def bench_follower(tmp):
    scn = S.load('v_formation')
    s, cmd, wall = scenario(['v_formation', '--free-run', '--rate', '1', '--duration', '45',
                             '--fault', 'kill:merlin2/follower@10',
                             '--fault', 'restart:merlin2/follower@12'], tmp / 'follower')
    kill, back = fired(s, 'kill:merlin2_follower@10'), fired(s, 'restart:merlin2_follower@12')
    errors = FF.formation_errors(tmp / 'follower' / 'bag', scn)
    t, e_rho, e_alpha = errors['merlin2']
    sel = t >= kill['t']
    print(f'\n## follower killed and restarted  ({wall:.0f} s wall, real-time factor '
          f'{s["real_time_factor"]:.2f})\n$ {cmd}')
    print(f'  kill fired at t = {kill["t"]:.2f} s (exit code {kill["exit_code"]}), restart at '
          f't = {back["t"]:.2f} s (wall {back["wall"] - kill["wall"]:.2f} s later)')
    print(f'  merlin2 after the kill: max |rho - rho_d| {np.abs(e_rho[sel]).max():.3f} m, '
          f'max |alpha - alpha_d| {np.abs(e_alpha[sel]).max():.3f} rad')
    from merlin_formation.record import read_status
    status = [(t, x) for t, x in read_status(tmp / 'follower' / 'bag', ['merlin2'])['merlin2']
              if t >= back['t']]
    first = status[0][0] if status else None
    ok = next((t for t, x in status if x == 'ok'), None)
    since = None if first is None else first - back['t']
    print(f'  the restarted follower reported first {fmt(since)}'
          f' after the restart ({status[0][1] if status else "-"}), tracking (status ok) '
          f'{fmt(None if ok is None else ok - back["t"])} after it')
    rec = FF.reconvergence(errors['merlin2'], back['t'])
    print(f'  merlin2 re-converged (|e_rho| < {FF.RHO_TOL} m, |e_alpha| < {FF.ALPHA_TOL} rad to '
          f'the end) {fmt(rec)} after the restart')
    for f in FOLLOWERS[1:]:
        r, a = FF.after_settling(errors[f], scn.settle_time)
        print(f'  {f} (not killed) after settling: max |rho - rho_d| {r:.4f} m, '
              f'max |alpha - alpha_d| {a:.4f} rad')


def _stops(name, faults, tmp):
    scn = S.load('v_formation')
    args = ['v_formation', '--free-run', '--rate', '1', '--duration', '35']
    for p in faults:
        args += ['--fault', f'kill:{p}@10', '--fault', f'restart:{p}@18']
    s, cmd, wall = scenario(args, tmp / name)
    t_kill = max(fired(s, f'kill:{p}@10')['t'] for p in faults)
    t_back = max(fired(s, f'restart:{p}@18')['t'] for p in faults)
    bag = tmp / name / 'bag'
    got = FF.stops(bag, FOLLOWERS, t_kill, t_back)
    rest = at_rest(bag, FOLLOWERS, t_kill, t_back)
    print(f'\n## {name}  ({wall:.0f} s wall, real-time factor {s["real_time_factor"]:.2f})\n'
          f'$ {cmd}')
    print(f'  killed at t = {t_kill:.2f} s, restarted at t = {t_back:.2f} s; bound for a stop '
          f'on stale data: leader_timeout {scn.followers["merlin2"].leader_timeout} + ts '
          f'{scn.ts} = {scn.followers["merlin2"].leader_timeout + scn.ts:.2f} s')
    for f in FOLLOWERS:
        g = got[f]
        print(f'  {f} (leader {scn.link_of(f).leader}): first stop command {fmt(g["stop_after"])} '
              f'after the kill (status {g["status"] or "-"}), at rest (|v| < 1 cm/s until the '
              f'restart) {fmt(rest[f][0])} after it, moving (|v| >= 1 cm/s) '
              f'{fmt(rest[f][1])} after the restart')
    logs = tmp / name / 'logs'
    for f in FOLLOWERS:
        said = [ln.split(']: ', 1)[1] for ln in (logs / f'{f}_follower.log').read_text(
            errors='replace').splitlines() if 'WARN' in ln and ']: ' in ln][1:]
        if said:
            print(f'  {f} said: ' + ' | '.join(dict.fromkeys(said)))


def bench_leader(tmp):
    _stops('leader node killed', ['merlin1_leader'], tmp)


def bench_host(tmp):
    _stops('leader host killed (leader + its link buffers)',
           ['merlin1_leader', 'merlin2_delay_buffer', 'merlin3_delay_buffer'], tmp)


def bench_loss(tmp):
    src = (ROOT / 'config' / 'leader_link_loss.yaml').read_text()
    print('\n## packet loss on the leader links merlin1>merlin2, merlin1>merlin3 (lockstep, PD)')
    print(f'  {"loss":>5} {"follower":>8} {"rho mean +- std [m]":>22} '
          f'{"alpha mean +- std [rad]":>24} {"max|e_rho|":>10} {"max|e_alpha|":>12} '
          f'{"lost":>5} {"stopped":>7} {"vs offline":>10}')
    for loss in (0.1, 0.3, 0.5):
        path = tmp / f'loss{int(loss * 100)}.yaml'
        path.write_text(FF.with_loss(src, loss))
        s, cmd, wall = scenario([str(path)], tmp / path.stem)
        off, _, _ = scenario([str(path), '--offline'], tmp / (path.stem + '_off'))
        scn = S.load(str(path))
        errors = FF.formation_errors(tmp / path.stem / 'bag', scn)
        logs = tmp / path.stem / 'logs'
        for f in FOLLOWERS:
            v = s['followers'][f]
            diff = max(abs(v[k] - off['followers'][f][k])
                       for k in ('rho_mean', 'rho_std', 'alpha_mean', 'alpha_std'))
            buf = read_counts((logs / f'{f}_delay_buffer.log').read_text())
            fol = read_counts((logs / f'{f}_follower.log').read_text())
            r, a = FF.after_settling(errors[f], scn.settle_time)
            print(f'  {loss:>5.0%} {f:>8} {v["rho_mean"]:>9.5f} +- {v["rho_std"]:.5f} '
                  f'{v["alpha_mean"]:>10.5f} +- {v["alpha_std"]:.5f} {r:>10.5f} {a:>12.5f} '
                  f'{buf["lost"]:>5} {fol["stopped_steps"]:>7} {diff:>10.1e}')
        print(f'  $ {cmd.replace(str(path), f"<leader_link_loss.yaml with loss {loss}>")}'
              f'   ({wall:.0f} s wall)')


def bench_convoy_target(tmp):
    from merlin.sim.faults import first_moving, first_stop
    from merlin_formation.record import read_odometry
    robots = ['merlin1', 'merlin2', 'merlin3']
    s, cmd, wall = scenario(['convoy_experiment', '--free-run', '--rate', '0.5', '--duration',
                             '12', '--fault', 'kill:target/target@3',
                             '--fault', 'restart:target/target@6'], tmp / 'target')
    t_kill = fired(s, 'kill:target_target@3')['t']
    t_back = fired(s, 'restart:target_target@6')['t']
    bag = tmp / 'target' / 'bag'
    stamps = read_odometry(bag, ['target'])['target'][:, 0]
    last = stamps[stamps < t_back].max()
    first_back = stamps[stamps >= t_back].min() if (stamps >= t_back).any() else None
    print(f'\n## convoy target process killed  ({wall:.0f} s wall, real-time factor '
          f'{s["real_time_factor"]:.2f})\n$ {cmd}')
    print(f'  killed at t = {t_kill:.2f} s (newest target sample {last:.2f} s), restarted at '
          f't = {t_back:.2f} s (first new sample {fmt(first_back)}); bound: target_timeout 1.0 '
          '+ ts 0.01 s')
    cmds = read_commands(bag, robots)
    for r in robots:
        c = cmds[r][cmds[r][:, 3] == 0.0]
        t_stop = first_stop(c[:, 0], c[:, 1], last)
        t_move = first_moving(c[:, 0], c[:, 1], max(t_back, t_stop or t_back))
        print(f'  {r}: first stop command {fmt(None if t_stop is None else t_stop - last)} after '
              f'the newest target sample ({fmt(None if t_stop is None else t_stop - t_kill)} '
              f'after the kill), moving again {fmt(None if t_move is None else t_move - t_back)}'
              ' after the restart')
    said = {ln.split(']: ', 1)[1] for r in robots for ln in (
        tmp / 'target' / 'logs' / f'{r}_convoy_agent.log').read_text().splitlines()
        if 'target_timeout' in ln}
    print('  the agents said: ' + ' | '.join(sorted(said)))


def bench_convoy_agent(tmp):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_convoy_faults import analyse
    s, cmd, wall = scenario(['convoy_experiment', '--free-run', '--rate', '0.5', '--duration',
                             '14', '--fault', 'kill:merlin2/convoy_agent@3',
                             '--fault', 'restart:merlin2/convoy_agent@5'], tmp / 'agent')
    t_kill = fired(s, 'kill:merlin2_convoy_agent@3')['t']
    t_back = fired(s, 'restart:merlin2_convoy_agent@5')['t']
    print(f'\n## convoy agent merlin2 killed and restarted  ({wall:.0f} s wall, real-time factor '
          f'{s["real_time_factor"]:.2f})\n$ {cmd}')
    for name, t0 in (('kill', t_kill), ('restart', t_back)):
        dmin, rec, sp, rad = analyse(tmp / 'agent', t0)
        print(f'  from the {name} (t = {t0:.2f} s): min distance {dmin:.3f} m, recovery (spacing '
              f'< 10 deg, live cars within 0.2 m of the circle, to the end) {fmt(rec)}, '
              f'largest spacing error {sp:.2f} deg, radial {rad:.3f} m')
    said = [ln.split(']: ', 1)[1] for r in ('merlin1', 'merlin3') for ln in (
        tmp / 'agent' / 'logs' / f'{r}_convoy_agent.log').read_text().splitlines()
        if 'merlin2 silent' in ln or 'fresh again' in ln]
    print('  its neighbours said: ' + ' | '.join(dict.fromkeys(said)))


def bench_link(tmp):
    """``--hosts``: merlin5's host link down from t = 12 s to 15 s (needs root)."""
    from merlin.sim.hosts import missing_privileges
    why = missing_privileges()
    if why:
        print(f'\n## link down: skipped: {why}')
        return
    scn = S.load('v_formation')
    s, cmd, wall = scenario(['v_formation', '--hosts', '--free-run', '--rate', '1',
                             '--duration', '40', '--fault', 'link_down:merlin5@12',
                             '--fault', 'link_up:merlin5@15'], tmp / 'link')
    down, up = fired(s, 'link_down:merlin5@12'), fired(s, 'link_up:merlin5@15')
    bag = tmp / 'link' / 'bag'
    print(f'\n## a robot host link down for 3 s  ({wall:.0f} s wall, real-time factor '
          f'{s["real_time_factor"]:.2f})\n$ {cmd}')
    print(f'  link down at t = {down["t"]:.2f} s, up at t = {up["t"]:.2f} s')
    from merlin.sim.record import read_odometry
    odom = read_odometry(bag, ['merlin5'])['merlin5']
    moving = odom[(odom[:, 0] > down['t']) & (np.abs(odom[:, 4]) > 1e-9)]
    still = moving[moving[:, 0] < up['t']]
    last = still[-1, 0] - down['t'] if len(still) else 0.0
    print(f'  merlin5 car: last moving odometry {fmt(last)} after the link went down (the '
          'sim stops it after cmd_timeout)')
    errors = FF.formation_errors(bag, scn)
    print(f'  merlin5 re-converged (|e_rho| < {FF.RHO_TOL} m, |e_alpha| < {FF.ALPHA_TOL} rad '
          f'to the end) {fmt(FF.reconvergence(errors["merlin5"], up["t"]))} after the link '
          'returned')
    for f in FOLLOWERS[:3]:
        r, a = FF.after_settling(errors[f], scn.settle_time)
        print(f'  {f} (its link up) after settling: max |rho - rho_d| {r:.4f} m, '
              f'max |alpha - alpha_d| {a:.4f} rad')


BENCHES = {'follower': bench_follower, 'leader': bench_leader, 'host': bench_host,
           'loss': bench_loss, 'target': bench_convoy_target, 'agent': bench_convoy_agent,
           'link': bench_link}


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--only', default=','.join(BENCHES),
                    help='comma-separated: ' + ', '.join(BENCHES))
    a = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    for name in a.only.split(','):
        with tempfile.TemporaryDirectory(prefix='merlin-faults-') as tmp:
            BENCHES[name](Path(tmp))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
