"""
Real-time factor, CPU and memory of whole scenarios over DDS, in every process mode.

Targets (issue "exact lockstep"): >= 8x real time with 1 leader + 4 followers
and >= 3x with 1 leader + 20 followers (no recording), median of 3 runs, each
run exact; <= 100 MB peak RSS per node process.

    .venv/bin/python bench/bench_scenario.py            # everything (about 6 min)
    .venv/bin/python bench/bench_scenario.py --only 4
    .venv/bin/python bench/bench_scenario.py --only 20 --runs 1

"Exact" means what test_ros_lockstep.py asserts: every summary figure
(mean and std of rho and alpha per follower) equals the offline simulator to
1e-9 m and rad, with the same sample counts.  The 1 + 4 run is the main job
as users start it (with MCAP recording); the 1 + 20 run is a generated
scenario (a two-level tree on a straight leader path) without recording, in
each process mode: one process per node (the default, as on robots), delay
buffers five to a process (``--group-buffers 5``), and ``--compose`` (sim,
leader and monitor in one process, the followers and buffers in one or two
more) with rclpy's EventsExecutor (the default of ``--compose``) and, for
comparison, with the SingleThreadedExecutor (``--executor single``).  For
each mode it prints the median real-time factor, CPU seconds per kind of
process, peak RSS, and where the time goes: deliveries per step (from the
node graph) and CPU per delivery.  The free-running runs drop the
lockstep and let /clock run at a fixed rate, to show where that stops being
correct.
"""
import argparse
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile

from merlin_formation import scenario as S
from merlin_formation.offline import simulate

import yaml


def tree_20(path):
    """Write a 1 + 20 scenario: 4 followers of the leader, 4 sub-followers each."""
    return tree(path, 20)


def tree(path, followers):
    """
    Write a 1 + ``followers`` scenario (at most 20): a two-level tree on a straight path.

    Up to 4 followers of the leader, each with up to 4 sub-followers, filled
    in that order (20 gives 4 followers of the leader with 4 each).
    """
    if not 1 <= followers <= 20:
        raise ValueError(f'followers = {followers} must lie in [1, 20]')
    first = [(2.0, math.pi / 4), (2.0, -math.pi / 4), (4.0, math.pi / 8), (4.0, -math.pi / 8)]
    second = [(2.5, math.pi / 5), (2.5, -math.pi / 5), (5.0, math.pi / 10), (5.0, -math.pi / 10)]
    poses = {'r00': (0.0, 0.0)}
    links, per = [], {}
    n = 0
    n_first = min(4, followers)
    for i, (rho, alpha) in enumerate(first[:n_first]):
        n += 1
        f = f'r{n:02d}'
        poses[f] = (-rho * math.cos(alpha), -rho * math.sin(alpha))
        links.append(f'r00>{f}')
        per[f] = (rho, alpha)
        base = poses[f]
        for rho2, alpha2 in second[:max(0, min(4, followers - n_first - 4 * i))]:
            n += 1
            g = f'r{n:02d}'
            poses[g] = (base[0] - rho2 * math.cos(alpha2), base[1] - rho2 * math.sin(alpha2))
            links.append(f'{f}>{g}')
            per[g] = (rho2, alpha2)
    doc = {
        'merlin_scenario': {'ros__parameters': {
            'description': f'1 leader + {followers} followers (bench)', 'duration': 30.0,
            'settle_time': 15.0, 'leader': 'r00', 'links': links, 'delay_buffers': True}},
        '/**': {'ros__parameters': {'wheelbase': 0.5, 'v_max': 2.0, 'beta_max': 0.5,
                                    'ts': 0.1}},
        '/**/sim': {'ros__parameters': dict(
            {'robots': list(poses), 'lockstep': True},
            **{r: {'initial_pose': [x - 0.3, y + 0.2, 0.0]} for r, (x, y) in poses.items()})},
        '/**/leader': {'ros__parameters': {'path': 'straight', 'v': 1.0}},
        '/**/follower': {'ros__parameters': {
            'mode': 'pd', 'k_rho': 4 * math.exp(-2) / 0.8, 'k_alpha': 4 * math.exp(-2) / 0.8,
            'd_rho': -math.exp(-2), 'd_alpha': -math.exp(-2), 'delay_max': 0.8,
            'leader_timeout': 1.5}},
        '/**/delay_buffer': {'ros__parameters': {'delay_min': 0.4, 'delay_max': 0.8,
                                                 'hold_time': 2.0}},
    }
    for f, (rho, alpha) in per.items():
        doc[f'/{f}/follower'] = {'ros__parameters': {'rho_d': rho, 'alpha_d': alpha}}
        doc[f'/{f}/delay_buffer'] = {'ros__parameters': {'seed': int(f[1:])}}
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def run(scenario, out, *extra, env=None, cwd=None):
    """Run ``merlin scenario`` (with ``env`` and in ``cwd`` if given); return its JSON."""
    cmd = [sys.executable, '-m', 'merlin', 'scenario', str(scenario), '--json', '--quiet',
           '--no-plot', '--out', str(out), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, env=env, cwd=cwd)
    if p.returncode != 0:
        raise SystemExit(f'scenario failed:\n{p.stderr[-3000:]}')
    return json.loads(p.stdout)


def deviation(got, want):
    """Largest difference of any summary figure [m or rad]; ``inf`` if sample counts differ."""
    worst = 0.0
    for f, w in want.items():
        g = got['followers'][f]
        if g['samples'] != w['samples']:
            return math.inf
        worst = max([worst] + [abs(g[k] - w[k]) for k in ('rho_mean', 'rho_std', 'alpha_mean',
                                                          'alpha_std')])
    return worst


def deliveries_per_step(scn, record):
    """Messages delivered per step by the node graph (callbacks that run every step)."""
    specs = S.node_specs(scn, extra_subscribers=1 if record else 0)
    sim = dict(specs[0].parameters)
    n = sum(sim['expect_subscribers'])                 # odometry to every subscriber
    buffered = sum(1 for lk in scn.links if lk.delay is not None)
    n += 2 * buffered                                  # ~1 data message + 1 ack per buffer
    n += len(scn.robots)                               # answers to the sim
    n += len(scn.links)                                # formation reports to the monitor
    n += 2 + (2 if record else 1)                      # /clock: leader, monitor, recorder
    if record:
        n += len(scn.robots) + len(scn.links) + buffered   # cmd_vel, formation, buffer data
    return n + 0.4                                     # observer progress every 5 steps


def report(label, runs, scenario, record):
    scn = S.load(scenario)
    want = simulate(scn).summary(scn)['followers']
    devs = [deviation(g, want) for g in runs]
    rtfs = sorted(g['real_time_factor'] for g in runs)
    got = sorted(runs, key=lambda g: g['real_time_factor'])[len(runs) // 2]   # the median run
    exact = all(d <= 1e-9 for d in devs)
    rss = got['peak_rss_mb']
    worst = max(rss, key=rss.get)
    cpu_total = sum(got['cpu_seconds'].values())
    steps = int(round(scn.duration / scn.ts)) + 1
    per_step = deliveries_per_step(scn, record)
    print(f'{label}: real-time factor median {statistics.median(rtfs):.1f}x (runs: '
          + ', '.join(f'{r:.1f}x' for r in rtfs) + f'; {scn.duration:g} s sim in '
          f'{got["wall_time"]:.1f} s wall, {len(rss)} processes); vs offline: max deviation '
          f'{max(devs):.1e} -> {"exact" if exact else "NOT EXACT"}; peak RSS max '
          f'{rss[worst]:.1f} MB ({worst}), median {sorted(rss.values())[len(rss) // 2]:.1f} MB')
    cpu = {}
    for name, sec in got['cpu_seconds'].items():
        kind = 'delay_buffer' if 'delay_buffer' in name else name.rsplit('_', 1)[-1]
        kind = 'compose' if kind.startswith('compose') and kind != 'compose0' else kind
        cpu.setdefault(kind, []).append(sec)
    print('    CPU seconds per process: ' + ', '.join(
        f'{k} {sum(v) / len(v):.1f}' + (f' (x{len(v)})' if len(v) > 1 else '')
        for k, v in sorted(cpu.items()))
          + f'; total {cpu_total:.1f} s = {1e3 * cpu_total / steps:.1f} ms per step; '
          f'~{per_step:.0f} deliveries per step -> {1e6 * cpu_total / steps / per_step:.0f} '
          'us CPU per delivery (publish, transport and callback)')
    return exact, statistics.median(rtfs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--only', choices=['4', '20', 'free'])
    ap.add_argument('--runs', type=int, default=3, help='runs per mode (the median is reported)')
    a = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    tmp = Path(tempfile.mkdtemp(prefix='merlin-bench-'))
    print(f'{os.cpu_count()} CPUs; 1-minute load average {os.getloadavg()[0]:.2f} at the start')

    def runs(label, scenario, record, *extra):
        tag = f'r{len(list(tmp.iterdir()))}'
        got = [run(scenario, tmp / f'{tag}-{i}', *extra, *(() if record else ('--no-record',)))
               for i in range(a.runs)]
        return report(label, got, scenario, record)

    if a.only in (None, '4'):
        runs('1 leader + 4 followers (v_formation, one process per node, recording)',
             'v_formation', True)
        runs('1 leader + 4 followers (v_formation, --compose, recording)', 'v_formation',
             True, '--compose')
        runs('1 leader + 4 followers (v_formation, --compose --executor single, recording)',
             'v_formation', True, '--compose', '--executor', 'single')
    if a.only in (None, 'free'):
        for rate in (2.0, 5.0, 10.0):
            scn = S.load('v_formation')
            got = run('v_formation', tmp / f'free{rate:g}', '--free-run', '--rate', str(rate),
                      '--no-record')
            dev = deviation(got, simulate(scn).summary(scn)['followers'])
            print(f'1 leader + 4 followers, free-running clock at {rate:g}x: real-time factor '
                  f'{got["real_time_factor"]:.1f}x; vs offline: max deviation {dev:.1e} m/rad')
    if a.only in (None, '20'):
        y = tree_20(tmp / 'tree20.yaml')
        runs('1 leader + 20 followers (one process per node, no recording)', y, False)
        runs('1 leader + 20 followers (--group-buffers 5, no recording)', y, False,
             '--group-buffers', '5')
        runs('1 leader + 20 followers (--compose, no recording)', y, False, '--compose')
        runs('1 leader + 20 followers (--compose 2, no recording)', y, False, '--compose', '2')
        runs('1 leader + 20 followers (--compose 2 --executor single, no recording)', y, False,
             '--compose', '2', '--executor', 'single')
    print(f'1-minute load average {os.getloadavg()[0]:.2f} at the end')


if __name__ == '__main__':
    main()
