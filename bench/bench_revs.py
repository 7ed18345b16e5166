"""
Is one commit's lockstep slower than another's?  They run in turn, in one sitting.

This machine is a shared VM whose speed drifts by a factor of two over hours,
so a figure measured on another day cannot tell whether a change made the
lockstep slower.  This bench runs the 1 + 20 scenario of
``bench_scenario.py`` (one process per node, no recording, the default mode)
for each commit in turn (two or more), ``--rounds`` times, and prints each commit's
real-time factors and total CPU seconds of the node processes, with their
medians.  The CPU total is the steadier measure: it does not count the time
a process waits for the CPU.

    .venv/bin/python bench/bench_revs.py 05e4d55 abc1347 HEAD --rounds 3
    .venv/bin/python bench/bench_revs.py 05e4d55 abc1347 HEAD --rounds 3 -- --compose

Each commit is checked out with ``git worktree`` in a temporary directory
and run from there (its packages first on ``PYTHONPATH``) with this
checkout's virtual environment, so it needs no install of its own.
Arguments after ``--`` go to ``merlin scenario`` (a process mode).
"""
import argparse
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile

from bench_scenario import deviation, run, tree_20
from merlin_formation import scenario as S
from merlin_formation.offline import simulate

REPO = Path(__file__).resolve().parent.parent


def worktree(rev, where):
    """Check ``rev`` out at ``where`` (detached); return its full commit id."""
    subprocess.run(['git', '-C', str(REPO), 'worktree', 'add', '-q', '--detach', str(where),
                    rev], check=True)
    return subprocess.run(['git', '-C', str(where), 'rev-parse', 'HEAD'], check=True,
                          capture_output=True, text=True).stdout.strip()


def main():
    ap = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0],
        usage='%(prog)s REV REV [REV ...] [--rounds N] [-- SCENARIO_ARGS ...]')
    ap.add_argument('revs', nargs='+', metavar='REV', help='two or more commits (git revisions)')
    ap.add_argument('--rounds', type=int, default=5, help='runs per commit, alternating')
    # after --: arguments of merlin scenario (argparse would take them for its own)
    argv = sys.argv[1:]
    cut = argv.index('--') if '--' in argv else len(argv)
    a = ap.parse_args(argv[:cut])
    a.extra = argv[cut + 1:]
    if len(a.revs) < 2:
        ap.error(f'{len(a.revs)} commit given: compare two or more')
    if a.rounds < 1:
        ap.error(f'--rounds = {a.rounds} must be >= 1')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    tmp = Path(tempfile.mkdtemp(prefix='merlin-revs-'))
    y = tree_20(tmp / 'tree20.yaml')
    scn = S.load(y)
    want = simulate(scn).summary(scn)['followers']
    trees, got = [], {rev: [] for rev in a.revs}
    try:
        for i, rev in enumerate(a.revs):
            trees.append(tmp / f'rev{i}')
            print(f'{rev} = {worktree(rev, trees[-1])[:12]}')
        mode = ' '.join(a.extra) or 'one process per node'
        print(f'{os.cpu_count()} CPUs; 1-minute load average {os.getloadavg()[0]:.2f} at the '
              f'start; 1 + 20 followers, no recording, {mode}')
        for k in range(a.rounds):
            for rev, tree in zip(a.revs, trees):
                env = dict(os.environ, PYTHONPATH=os.pathsep.join(
                    [str(tree)] + [p for p in [os.environ.get('PYTHONPATH')] if p]))
                g = run(y, tmp / f'out-{k}-{tree.name}', '--no-record', *a.extra,
                        env=env, cwd=tree)
                cpu = sum(g['cpu_seconds'].values())
                dev = deviation(g, want)
                got[rev].append((g['real_time_factor'], cpu))
                print(f'  round {k + 1}, {rev}: real-time factor {g["real_time_factor"]:.2f}x, '
                      f'CPU {cpu:.1f} s, vs offline {dev:.1e}', flush=True)
        for rev in a.revs:
            rtf, cpu = zip(*got[rev])
            print(f'{rev}: real-time factor median {statistics.median(rtf):.2f}x (range '
                  f'{min(rtf):.2f}-{max(rtf):.2f}), CPU seconds median '
                  f'{statistics.median(cpu):.1f} (range {min(cpu):.1f}-{max(cpu):.1f})')
        print(f'1-minute load average {os.getloadavg()[0]:.2f} at the end')
    finally:
        for tree in trees:
            subprocess.run(['git', '-C', str(REPO), 'worktree', 'remove', '--force', str(tree)],
                           check=False)


if __name__ == '__main__':
    main()
