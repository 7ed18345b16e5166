"""Real-time factor and memory of whole scenarios, every node in its own process.

Targets: >= 5x real time with 1 leader + 4 followers (results still correct),
>= 1x with 1 leader + 20 followers, <= 100 MB peak RSS per node process.

    .venv/bin/python bench/bench_scenario.py            # both runs
    .venv/bin/python bench/bench_scenario.py --only 4

"Correct" means the DDS run agrees with the offline simulator within the
tolerance of test_ros_formation.py (mean rho 1 mm, mean alpha 0.05 deg).  The
1 + 4 run is the main job exactly as users start it (with MCAP recording);
the 1 + 20 run is a generated scenario (a two-level tree on a straight leader
path), run without and with recording, every node in its own process, and
once more with the 20 delay buffers (links, not robots) five to a process
(``merlin scenario --group-buffers 5``).  The free-running runs drop the
lockstep and let /clock run at a fixed rate, to show where that stops being
correct.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from merlin_formation import scenario as S
from merlin_formation.offline import simulate


def tree_20(path):
    """Write a 1 + 20 scenario: 4 followers of the leader, 4 sub-followers each."""
    first = [(2.0, math.pi / 4), (2.0, -math.pi / 4), (4.0, math.pi / 8), (4.0, -math.pi / 8)]
    second = [(2.5, math.pi / 5), (2.5, -math.pi / 5), (5.0, math.pi / 10), (5.0, -math.pi / 10)]
    poses = {'r00': (0.0, 0.0)}
    links, per = [], {}
    n = 0
    for i, (rho, alpha) in enumerate(first):
        n += 1
        f = f'r{n:02d}'
        poses[f] = (-rho * math.cos(alpha), -rho * math.sin(alpha))
        links.append(f'r00>{f}')
        per[f] = (rho, alpha)
        base = poses[f]
        for rho2, alpha2 in second:
            n += 1
            g = f'r{n:02d}'
            poses[g] = (base[0] - rho2 * math.cos(alpha2), base[1] - rho2 * math.sin(alpha2))
            links.append(f'{f}>{g}')
            per[g] = (rho2, alpha2)
    doc = {
        'merlin_scenario': {'ros__parameters': {
            'description': '1 leader + 20 followers (bench)', 'duration': 30.0,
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


def run(scenario, out, *extra):
    cmd = [sys.executable, '-m', 'merlin', 'scenario', str(scenario), '--json', '--quiet',
           '--no-plot', '--out', str(out), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if p.returncode != 0:
        raise SystemExit(f'scenario failed:\n{p.stderr[-3000:]}')
    return json.loads(p.stdout)


def report(label, got, scenario):
    scn = S.load(scenario)
    want = simulate(scn).summary(scn)['followers']
    d_rho = max(abs(got['followers'][f]['rho_mean'] - w['rho_mean']) for f, w in want.items())
    d_alpha = max(abs(got['followers'][f]['alpha_mean'] - w['alpha_mean'])
                  for f, w in want.items())
    ok = d_rho < 0.001 and d_alpha < math.radians(0.05)
    rss = got['peak_rss_mb']
    worst = max(rss, key=rss.get)
    print(f'{label}: real-time factor {got["real_time_factor"]:.1f}x '
          f'({scn.duration:g} s sim in {got["wall_time"]:.1f} s wall, {len(rss)} processes); '
          f'vs offline: max |d rho_mean| {d_rho:.1e} m, max |d alpha_mean| '
          f'{math.degrees(d_alpha):.1e} deg -> {"correct" if ok else "NOT within tolerance"}; '
          f'peak RSS per process: max {rss[worst]:.1f} MB ({worst}), '
          f'median {sorted(rss.values())[len(rss) // 2]:.1f} MB')
    cpu = {}
    for label, sec in got['cpu_seconds'].items():
        kind = label.rsplit('_', 1)[-1] if '_' in label else label
        kind = 'delay_buffer' if 'delay_buffer' in label else kind
        cpu.setdefault(kind, []).append(sec)
    print('    CPU seconds per process: ' + ', '.join(
        f'{k} {sum(v) / len(v):.1f}' + (f' (x{len(v)})' if len(v) > 1 else '')
        for k, v in sorted(cpu.items())))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--only', choices=['4', '20', 'free'])
    a = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    tmp = Path(tempfile.mkdtemp(prefix='merlin-bench-'))
    print(f'{os.cpu_count()} CPUs; 1-minute load average {os.getloadavg()[0]:.2f} at the start')
    if a.only in (None, '4'):
        report('1 leader + 4 followers (v_formation, recording)',
               run('v_formation', tmp / 'v4'), 'v_formation')
    if a.only in (None, 'free'):
        for rate in (2.0, 5.0, 10.0):
            report(f'1 leader + 4 followers, free-running clock at {rate:g}x',
                   run('v_formation', tmp / f'free{rate:g}', '--free-run', '--rate', str(rate)),
                   'v_formation')
    if a.only in (None, '20'):
        y = tree_20(tmp / 'tree20.yaml')
        report('1 leader + 20 followers (no recording)', run(y, tmp / 't20n', '--no-record'), y)
        report('1 leader + 20 followers (recording)', run(y, tmp / 't20r'), y)
        report('1 leader + 20 followers (recording, delay buffers 5 to a process)',
               run(y, tmp / 't20g', '--group-buffers', '5'), y)
    print(f'1-minute load average {os.getloadavg()[0]:.2f} at the end')


if __name__ == '__main__':
    main()
