"""
Discovery across hosts: multicast (simple) discovery against the Fast DDS discovery server.

For 5, 11 and 21 robots' worth of processes (1 leader + 4, 10, 20
followers, each follower with its delay buffer: 11, 23 and 43 node
processes, one more with the server), each robot in a network namespace of its own
(``merlin scenario --hosts``), it runs the scenario briefly in lockstep with
multicast discovery and with a discovery server (``--discovery-server``),
and prints side by side:

* discovery time: from the first node's start until the sim's first step
  (the sim steps once every subscriber of every odometry topic matched);
  the process start-up is in it, so the same run on localhost with shared
  memory (no ``--hosts``) is given for reference;
* discovery traffic: the frames and bytes that the hosts sent into the run's
  bridge until then;
* that each run is still exact (equal to ``--offline``).

    .venv/bin/python bench/bench_discovery.py              # about 5 min, needs root
    .venv/bin/python bench/bench_discovery.py --sizes 4 10 --runs 1
"""
import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile

from bench_scenario import deviation, tree     # bench/ is sys.path[0] when run as a script
from merlin.sim.hosts import missing_privileges
from merlin_formation import scenario as S
from merlin_formation.offline import simulate

MODES = {'localhost (shared memory, reference)': (),
         'hosts, multicast discovery': ('--hosts',),
         'hosts, discovery server': ('--hosts', '--discovery-server')}
DURATION = 2.0      # [s] of sim time: the run is about discovery


def run(scenario, out, *extra):
    cmd = [sys.executable, '-m', 'merlin', 'scenario', str(scenario), '--json', '--quiet',
           '--no-plot', '--no-record', '--duration', str(DURATION), '--out', str(out), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    if p.returncode != 0:
        raise SystemExit(f'{" ".join(cmd)} failed:\n{p.stderr[-3000:]}')
    return json.loads(p.stdout)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--sizes', type=int, nargs='+', default=[4, 10, 20],
                    help='followers per scenario (default 4 10 20)')
    ap.add_argument('--runs', type=int, default=3, help='runs per cell (median; default 3)')
    a = ap.parse_args(argv)
    why = missing_privileges()
    if why:
        print(f'bench_discovery: {why}')
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in a.sizes:
            path = tree(tmp / f'tree{n}.yaml', n)
            scn = S.load(str(path))
            want = simulate(scn, DURATION).summary(scn)['followers']
            for label, extra in MODES.items():
                got = [run(path, tmp / f'out{n}-{len(rows)}-{i}', *extra) for i in range(a.runs)]
                exact = all(deviation(g, want) <= 1e-9 for g in got)
                d = [g.get('discovery') or {} for g in got]
                wall = [g['wall_time'] for g in got]
                t = [x['time_s'] for x in d if x.get('time_s') is not None]
                net = [x for x in d if 'frames' in x]
                rows.append((n + 1, len(got[0]['peak_rss_mb']), label, statistics.median(t),
                             statistics.median(x['frames'] for x in net) if net else None,
                             statistics.median(x['bytes'] for x in net) if net else None,
                             statistics.median(wall), exact))
                r = rows[-1]
                print(f'{r[0]:>2} robots, {r[1]:>2} processes, {label}: discovery {r[3]:.1f} s'
                      + (f', {r[4]:.0f} frames, {r[5] / 1e6:.2f} MB on the bridge'
                         if r[4] is not None else '')
                      + f'; {DURATION:g} s sim in {r[6]:.1f} s wall; '
                      + ('exact' if exact else 'NOT EXACT'), flush=True)
    print(f'\nload average at the end: {os.getloadavg()[0]:.1f}')
    print('\n| robots | processes | mode | discovery time [s] | frames | MB | exact |')
    print('|---|---|---|---|---|---|---|')
    for r in rows:
        print(f'| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | '
              + (f'{r[4]:.0f} | {r[5] / 1e6:.2f}' if r[4] is not None else '- | -')
              + f' | {"yes" if r[7] else "NO"} |')
    return 0 if all(r[7] for r in rows) else 1


if __name__ == '__main__':
    raise SystemExit(main())
