"""
Soak run (issue 13): the V-formation with packet loss for minutes; RSS, counts, leftovers.

Runs ``merlin scenario leader_link_loss`` (the V-formation, ``--loss`` on
the leader's two links, default 0.3) in lockstep paced at ``--rate``
(default 1x real time), every node in its own process, for ``--minutes``
(default 5) of sim time, and checks:

* RSS: every ``--every`` s (default 5) each follower's VmRSS
  (``/proc/PID/status``); the growth from the baseline (the first sample
  1 minute after the start, or a third of the run if shorter) to the last
  sample must stay below 5 MB;
* counts: each link's buffer received exactly one message per step
  (``steps + 1``) and accounts for every one (``received = released + lost
  + overflow + pending``); it lost exactly the messages the offline
  simulator's seeded draw drops (``link_lost``); each follower received
  exactly the messages the offline simulator gives it: nothing is lost but
  what was injected, and the count of what was lost is exact;
* nothing is left running: no process the run started is alive after it.

    .venv/bin/python bench/bench_soak.py --minutes 5        # CI length
    .venv/bin/python bench/bench_soak.py --minutes 60 --loss 0.5
    .venv/bin/python bench/bench_soak.py --seconds 60 --json
"""
import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the work tree

from merlin.sim.faults import read_counts  # noqa: E402, I100
from merlin_formation.faults import with_loss  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FOLLOWERS = ('merlin2', 'merlin3', 'merlin4', 'merlin5')
LIMIT_MB = 5.0


def descendants(pid):
    """``{pid: cmdline}`` of every process below ``pid`` (Linux ``/proc``)."""
    parent = {}
    cmd = {}
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat') as f:
                    parent[int(d)] = int(f.read().rsplit(')', 1)[1].split()[1])
                with open(f'/proc/{d}/cmdline', 'rb') as f:
                    cmd[int(d)] = f.read().replace(b'\0', b' ').decode()
            except (OSError, IndexError, ValueError):
                continue
    out, todo = {}, [pid]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = cmd.get(c, '')
                todo.append(c)
    return out


def rss_mb(pid):
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def alive(pid, cmdline):
    """``pid`` runs ``cmdline`` and is not a zombie (a reused pid is not ours)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            if f.read().rsplit(')', 1)[1].split()[0] == 'Z':
                return False
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode() == cmdline
    except OSError:
        return False


def follower_of(cmdline):
    for f in FOLLOWERS:
        if ' follower ' in cmdline and f'__ns:=/{f}' in cmdline:
            return f
    return None


def sample(proc, every, series, seen, stop):
    t0 = time.monotonic()
    while not stop.is_set():
        for pid, cmd in descendants(proc.pid).items():
            seen.setdefault(pid, cmd)
            f = follower_of(cmd)
            if f is not None:
                mb = rss_mb(pid)
                if mb is not None:
                    series.setdefault(f, []).append((time.monotonic() - t0, mb, pid))
        stop.wait(every)


def growth(series, baseline_s):
    """``{follower: MB}`` from the first sample at or after ``baseline_s`` to the last one."""
    out = {}
    for f, rows in series.items():
        base = next((r for r in rows if r[0] >= baseline_s), None)
        if base is not None and rows[-1][2] == base[2]:          # the same process
            out[f] = rows[-1][1] - base[1]
    return out


def check_counts(logs, offline, steps):
    """Problems (empty = exact): every message accounted, losses exactly the injected ones."""
    problems = []
    for f in FOLLOWERS:
        buf = read_counts((logs / f'{f}_delay_buffer.log').read_text(errors='replace'))
        fol = read_counts((logs / f'{f}_follower.log').read_text(errors='replace'))
        want = offline['counts'][f]
        if not buf or not fol:
            problems.append(f'{f}: no counts logged (buffer {buf}, follower {fol})')
            continue
        if buf['received'] != steps + 1:
            problems.append(f'{f}: buffer received {buf["received"]} != steps + 1 = {steps + 1}')
        if buf['received'] != buf['released'] + buf['lost'] + buf['overflow'] + buf['pending']:
            problems.append(f'{f}: buffer counts do not add up: {buf}')
        if buf['lost'] != want['link_lost']:
            problems.append(f'{f}: buffer lost {buf["lost"]} != injected (offline) '
                            f'{want["link_lost"]}')
        if fol['leader_received'] != want['leader_received']:
            problems.append(f'{f}: follower received {fol["leader_received"]} != offline '
                            f'{want["leader_received"]}')
    return problems


def soak(seconds, loss, rate, every, out):
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / 'soak_loss.yaml'
    scenario.write_text(with_loss((ROOT / 'config' / 'leader_link_loss.yaml').read_text(), loss))
    cmd = [sys.executable, '-m', 'merlin', 'scenario', str(scenario), '--rate', str(rate),
           '--duration', str(seconds), '--json', '--no-plot', '--no-record', '--quiet',
           '--timeout', str(seconds / rate * 2 + 300), '--out', str(out / 'run')]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    series, seen, stop = {}, {}, threading.Event()
    th = threading.Thread(target=sample, args=(proc, every, series, seen, stop), daemon=True)
    th.start()
    stdout, stderr = proc.communicate()
    stop.set()
    th.join(every + 5)
    time.sleep(1.0)      # the runner has waited for its nodes; give the kernel a moment to reap
    left = [f'{pid} {c}' for pid, c in seen.items() if alive(pid, c)]
    result = {'seconds': seconds, 'loss': loss, 'rate': rate, 'run_exit_code': proc.returncode,
              'left_running': left, 'rss_mb': {f: [round(r[1], 2) for r in rows]
                                               for f, rows in series.items()}}
    baseline = min(60.0, seconds / rate / 3.0)
    result['baseline_s'] = baseline
    result['rss_growth_mb'] = growth(series, baseline)
    if proc.returncode != 0:
        result['error'] = stderr[-3000:]
        result['counts_exact'], result['counts_problems'] = False, ['the run failed']
        return result
    off = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', str(scenario), '--offline',
                          '--json', '--no-plot', '--duration', str(seconds), '--out',
                          str(out / 'offline')], capture_output=True, text=True, timeout=3600)
    offline = json.loads(off.stdout)
    steps = int(round(seconds / 0.1))
    problems = check_counts(out / 'run' / 'logs', offline, steps)
    result['counts_exact'], result['counts_problems'] = not problems, problems
    result['lost'] = {f: offline['counts'][f]['link_lost'] for f in FOLLOWERS}
    result['followers'] = json.loads(stdout.strip().splitlines()[-1])['followers']
    return result


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=5.0, help='sim minutes (default 5)')
    ap.add_argument('--seconds', type=float, help='sim seconds (overrides --minutes)')
    ap.add_argument('--loss', type=float, default=0.3, help="loss on the leader's links (0.3)")
    ap.add_argument('--rate', type=float, default=1.0, help='sim s per wall s (default 1)')
    ap.add_argument('--every', type=float, default=5.0, help='RSS sample period [s wall]')
    ap.add_argument('--out', help='output folder (default: a temporary one, removed)')
    ap.add_argument('--json', action='store_true', help='print the result as one JSON line')
    a = ap.parse_args()
    seconds = a.seconds if a.seconds is not None else a.minutes * 60.0
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if a.out:
        r = soak(seconds, a.loss, a.rate, a.every, Path(a.out))
    else:
        with tempfile.TemporaryDirectory(prefix='merlin-soak-') as tmp:
            r = soak(seconds, a.loss, a.rate, a.every, Path(tmp))
    ok = (r['run_exit_code'] == 0 and r['counts_exact'] and not r['left_running']
          and all(g < LIMIT_MB for g in r['rss_growth_mb'].values())
          and len(r['rss_growth_mb']) == len(FOLLOWERS))
    if a.json:
        print(json.dumps(r))
    else:
        print(f'soak: {seconds:g} s of sim time at {a.rate:g}x, loss {a.loss:g} on the leader '
              f'links; run exit code {r["run_exit_code"]}')
        for f in FOLLOWERS:
            rows = r['rss_mb'].get(f, [])
            g = r['rss_growth_mb'].get(f)
            print(f'  {f}: RSS {rows[0] if rows else "-"} -> {rows[-1] if rows else "-"} MB, '
                  f'growth after {r["baseline_s"]:g} s: '
                  f'{"-" if g is None else f"{g:+.2f} MB"} (limit {LIMIT_MB} MB)'
                  + (f', lost {r["lost"][f]}' if 'lost' in r else ''))
        print('  counts exact' if r['counts_exact'] else '  counts: ' + '; '.join(
            r['counts_problems']))
        print('  nothing left running' if not r['left_running'] else '  LEFT RUNNING: '
              + '; '.join(r['left_running']))
        print('PASS' if ok else 'FAIL')
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
