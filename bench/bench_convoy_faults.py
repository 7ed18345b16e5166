"""
Convoy faults over DDS (issue "convoy", Faults): recovery times, printed.

Runs ``merlin scenario convoy_experiment`` free-running (no lockstep, as on
robots, ``--rate 0.5``), with the agents as separate processes, and injects:

* ``kill``: merlin2's ``convoy_agent`` gets SIGKILL at t = 3 s (``--keep-going``);
* ``freeze``: merlin2's ``convoy_agent`` is stopped (SIGSTOP) from t = 3 s to
  t = 4 s of sim time, then continued.

From the MCAP recording it prints, per fault: the smallest distance between
two cars over the run; the recovery time: from the fault until the spacing
error (max |gap - 2 pi / N| over the three cars, the stopped one included)
stays below 10 deg and every live car stays within 0.2 m of the circle (0
when the ring never leaves those bounds); and the largest spacing error and
radial error of the live cars after the fault.

    .venv/bin/python bench/bench_convoy_faults.py [--duration 12]
"""
import argparse
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the work tree

from merlin.sim.record import read_odometry  # noqa: E402, I100

ROBOTS = ['merlin1', 'merlin2', 'merlin3']


def children(pid):
    out = {}
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                stat = (d / 'stat').read_text()
                if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
                    out[int(d.name)] = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
            except (OSError, ValueError, IndexError):
                pass
    return out


def run(fault, duration, out):
    cmd = [sys.executable, '-m', 'merlin', 'scenario', 'convoy_experiment', '--free-run',
           '--rate', '0.5', '--duration', str(duration), '--no-plot', '--json', '--out',
           str(out)] + (['--keep-going'] if fault == 'kill' else
                        ['--udp', 'merlin2/convoy_agent'])     # paused: no shared memory
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    agent = None
    t_fault = None
    for line in p.stderr:
        m = re.search(r't =\s*([\d.]+) /', line)
        if not m:
            continue
        t = float(m.group(1))
        if agent is None and t >= 3.0:
            agent = next(pid for pid, c in children(p.pid).items()
                         if 'convoy_agent' in c and '__ns:=/merlin2' in c)
            os.kill(agent, signal.SIGKILL if fault == 'kill' else signal.SIGSTOP)
            t_fault = t
        elif fault == 'freeze' and agent is not None and t >= 4.0 and t_fault is not None:
            os.kill(agent, signal.SIGCONT)
            t_fault = -t_fault          # continued
    p.wait()
    return abs(t_fault) if t_fault is not None else None


def analyse(out, t_fault):
    odom = read_odometry(out / 'bag', ROBOTS + ['target'])
    n = min(len(a) for a in odom.values())
    t = odom['target'][:n, 0]
    xy = np.stack([odom[r][:n, 1:3] for r in ROBOTS], axis=1)
    c = odom['target'][:n, 1:3]
    d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    d[:, range(3), range(3)] = np.inf
    ang = np.sort(np.arctan2(xy[..., 1] - c[:, None, 1], xy[..., 0] - c[:, None, 0]), axis=1)
    gaps = np.diff(np.concatenate([ang, ang[:, :1] + 2 * math.pi], axis=1), axis=1)
    spacing = np.degrees(np.abs(gaps - 2 * math.pi / 3).max(axis=1))
    radial = np.abs(np.hypot(xy[..., 0] - c[:, None, 0], xy[..., 1] - c[:, None, 1]) - 2.0)
    live = [0, 2]
    ok = (spacing < 10.0) & (radial[:, live].max(axis=1) < 0.2)
    bad = np.nonzero(~ok & (t >= t_fault))[0]
    if not bad.size:
        recovered = t_fault
    else:
        recovered = t[bad[-1] + 1] if bad[-1] + 1 < n else None
    after = t >= t_fault
    return (float(d.min()), (None if recovered is None else float(recovered - t_fault)),
            float(spacing[after].max()), float(radial[after][:, live].max()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=12.0)
    a = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    print(f'{"fault":<8}{"at t [s]":>10}{"min distance [m]":>18}{"recovery [s]":>14}'
          f'{"spacing max after [deg]":>25}{"radial max after [m]":>22}')
    for fault in ('kill', 'freeze'):
        with tempfile.TemporaryDirectory(prefix='merlin-faults-') as tmp:
            t0 = time.monotonic()
            t_fault = run(fault, a.duration, Path(tmp) / 'run')
            if t_fault is None:
                print(f'{fault:<8}  the fault never fired ({time.monotonic() - t0:.0f} s)')
                continue
            dmin, rec, sp, rad = analyse(Path(tmp) / 'run', t_fault)
            print(f'{fault:<8}{t_fault:>10.2f}{dmin:>18.3f}'
                  f'{"not recovered" if rec is None else f"{rec:.2f}":>14}{sp:>25.2f}{rad:>22.3f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
