"""
Convoy agents as separate processes over real DDS (issue "convoy", issue "exact lockstep").

In lockstep ``merlin scenario convoy_experiment`` and ``convoy_decentralized``
equal ``--offline`` exactly: the sim's counters first (no timeout, no late or
early answer), then every figure of the summary to 1e-9 (m, rad) with the
same sample and agent counts.  The neighbours' messages of step k come from
an earlier step (merlin_convoy.agent.message_step), so the ring never
deadlocks; one step of different neighbour data moves the radial error by
far more than 1e-9.

Without lockstep (faults, as on robots): an agent killed mid-run and an
agent frozen for a second; its neighbours keep clear, say so, and the ring
re-spreads.
"""
import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from rosutil import alive
from test_ros_lockstep import log_tails, Run, sim_counts

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.ros

EXACT = 1e-9
FIGURES = ('radial_rms', 'radial_max', 'spacing_max', 'min_distance', 'effort',
           'spacing_final', 'radial_final_max', 'duration')


def offline(tmp_path, scenario, *args):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', scenario, '--offline',
                          '--json', '--no-plot', '--out', str(tmp_path / 'offline'), *args],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def assert_equal_summaries(run, got, want):
    for k in FIGURES:
        assert got[k] is not None and abs(got[k] - want[k]) <= EXACT, run.explain(
            f'{k}: DDS {got[k]!r} != offline {want[k]!r}')
    assert got['samples'] == want['samples'], run.explain('sample counts differ')
    assert got['windows'] == want['windows']
    for r, a in want['agents'].items():
        g = got['agents'][r]
        assert g['counts'] == a['counts'], run.explain(f'{r}: counts {g["counts"]} != '
                                                       f'{a["counts"]}')
        for k in ('radial_rms', 'effort', 'beta_max_abs'):
            assert abs(g[k] - a[k]) <= EXACT, run.explain(f'{r}.{k}: {g[k]!r} != {a[k]!r}')


@pytest.mark.parametrize('scenario, args', [('convoy_experiment', ()),
                                            ('convoy_decentralized', ('--duration', '30'))])
def test_convoy_over_dds_in_lockstep_equals_offline_exactly(tmp_path, scenario, args):
    """``convoy_decentralized`` runs its first 30 s (phases 1-3a) to keep CI short."""
    with Run(tmp_path, scenario, *args, '--no-record') as run:
        code = run.wait(timeout=600)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    c = sim_counts(run.out)
    steps = int(round(float(args[1] if args else 40.0) / 0.01))
    assert c['lockstep_timeouts'] == 0 and c['dropped_robots'] == 0, run.explain(f'sim counts {c}')
    assert c['late_answers'] == 0 and c['early_answers'] == 0, run.explain(f'sim counts {c}')
    assert c['steps'] == steps, run.explain(f'sim counts {c}')
    got = json.loads(run.stdout.strip().splitlines()[-1])
    want = offline(tmp_path, scenario, *args)
    assert got['samples'] == steps + 1
    assert_equal_summaries(run, got, want)


def _kill(run, sig, who='merlin2'):
    pid = run.pid('convoy_agent', f'__ns:=/{who}')
    os.kill(pid, sig)
    return pid


def _series(out, robots):
    from merlin.sim.record import read_odometry
    odom = read_odometry(out / 'bag', robots + ['target'])
    n = min(len(a) for a in odom.values())
    t = odom['target'][:n, 0]
    xy = np.stack([odom[r][:n, 1:3] for r in robots], axis=1)       # (T, N, 2)
    c = odom['target'][:n, 1:3]
    return t, xy, c


def assert_clear_and_spread(run, robots, live):
    """Nobody closer than 0.5 m; from t = 9 s spread within 10 deg, ``live`` within 0.2 m."""
    t, xy, c = _series(run.out, robots)
    d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    d[:, range(3), range(3)] = np.inf
    assert d.min() > 0.5, run.explain(f'cars came {d.min():.3f} m close')
    end = t >= 9.0
    assert np.degrees(_spacing(xy[end], c[end])).max() < 10.0, run.explain('not re-spread')
    if live:
        radial = np.hypot(*(xy[end][:, live] - c[end][:, None]).transpose(2, 0, 1)) - 2.0
        assert np.abs(radial).max() < 0.2, run.explain(f'radial error {np.abs(radial).max():.3f}')


def _spacing(xy, c):
    ang = np.arctan2(xy[..., 1] - c[:, None, 1], xy[..., 0] - c[:, None, 0])
    order = np.sort(ang, axis=1)
    gaps = np.diff(np.concatenate([order, order[:, :1] + 2 * math.pi], axis=1), axis=1)
    return np.abs(gaps - 2 * math.pi / xy.shape[1]).max(axis=1)


def test_an_agent_killed_mid_run_its_neighbours_keep_clear_and_the_ring_re_spreads(tmp_path):
    """
    Free-running clock (no lockstep, as on robots): merlin2's agent dies at t = 3 s.

    Its car stops (the sim's cmd_timeout); its neighbours see its gamma go
    stale, take it as a stopped car and say so; nobody comes closer than
    0.5 m; the three cars, the stopped one included, end evenly spread
    (within 10 deg) and the live ones on the circle (within 0.2 m).
    """
    robots = ['merlin1', 'merlin2', 'merlin3']
    fired = []
    with Run(tmp_path, 'convoy_experiment', '--free-run', '--rate', '0.5', '--duration', '10',
             '--keep-going', actions=[(3.0, lambda r: fired.append(_kill(r, signal.SIGKILL)))]
             ) as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    assert fired and not alive(fired[0]), run.explain('the kill never fired')
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary['exited'] == {'merlin2_convoy_agent': -9}
    for r in ('merlin1', 'merlin3'):
        log = (run.out / 'logs' / f'{r}_convoy_agent.log').read_text()
        assert 'merlin2 silent: taken as a stopped car' in log, log_tails(run.out)
    assert_clear_and_spread(run, robots, live=[0, 2])


def test_an_agent_killed_and_restarted_rejoins_and_the_ring_stays_clear(tmp_path):
    """
    ``--fault``: merlin2's agent SIGKILLed at t = 3 s and restarted at 5 s (free-running 0.5x).

    Its neighbours take its car as stopped while it is gone and say so, and
    say when it is back; the restarted agent convoys again; nobody comes
    closer than 0.5 m, and from t = 9 s the ring is spread within 10 deg with
    every car, the restarted one included, within 0.2 m of the circle.
    """
    robots = ['merlin1', 'merlin2', 'merlin3']
    with Run(tmp_path, 'convoy_experiment', '--free-run', '--rate', '0.5', '--duration', '10',
             '--fault', 'kill:merlin2/convoy_agent@3',
             '--fault', 'restart:merlin2/convoy_agent@5') as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert [f['kind'] for f in summary['faults']] == ['kill', 'restart'], summary['faults']
    assert summary['faults'][0]['exit_code'] == -9
    for r in ('merlin1', 'merlin3'):
        log = (run.out / 'logs' / f'{r}_convoy_agent.log').read_text()
        assert 'merlin2 silent: taken as a stopped car' in log, log_tails(run.out)
        assert 'both neighbours fresh again' in log, log_tails(run.out)
    assert (run.out / 'logs' / 'merlin2_convoy_agent.1.log').is_file()   # the killed one's
    assert_clear_and_spread(run, robots, live=[0, 1, 2])


def test_a_neighbours_gamma_going_stale_is_handled_and_recovered(tmp_path):
    """
    merlin2's agent frozen (SIGSTOP) for 2 s of wall time (1 s of sim time > stale_after).

    Its neighbours say it is silent and take it as a stopped car; when it
    resumes they say both neighbours are fresh again, and so does merlin2
    (it talks UDP, ``--udp``: no shared-memory port to lose while paused);
    nobody comes closer than 0.5 m and the ring ends evenly spread.
    """
    from rosutil import shm_ports
    robots = ['merlin1', 'merlin2', 'merlin3']
    frozen = []
    maps = []

    def freeze(r):
        maps.append(shm_ports(run.pid('convoy_agent', '__ns:=/merlin2')))
        frozen.append(_kill(r, signal.SIGSTOP))

    def thaw(r):
        os.kill(frozen[0], signal.SIGCONT)
    # the paused agent on UDP: Fast DDS 2.14 shared memory can leave a paused process with no
    # data after SIGCONT (CI on 0b44092: merlin2 got nothing after the thaw; udp_profile)
    with Run(tmp_path, 'convoy_experiment', '--free-run', '--rate', '0.5', '--duration', '10',
             '--udp', 'merlin2/convoy_agent', actions=[(3.0, freeze), (4.0, thaw)]) as run:
        code = run.wait(timeout=300)
    assert code == 0, run.explain(f'merlin scenario exited with {code}')
    assert maps == [set()], run.explain(f'the paused agent maps {maps}')
    for r in ('merlin1', 'merlin3'):
        log = (run.out / 'logs' / f'{r}_convoy_agent.log').read_text()
        assert 'merlin2 silent: taken as a stopped car' in log, log_tails(run.out)
        assert log.rindex('both neighbours fresh again') > log.index('merlin2 silent'), \
            log_tails(run.out)
    # and merlin2 hears them again after its thaw (its neighbours' data had aged meanwhile)
    log = (run.out / 'logs' / 'merlin2_convoy_agent.log').read_text()
    assert log.rindex('both neighbours fresh again') > log.index(' silent: taken as'), \
        log_tails(run.out)
    assert_clear_and_spread(run, robots, live=[])
    # the plot of a recording (what merlin scenario writes without --no-plot)
    from merlin.sim import scenario as S
    scn = S.load('convoy_experiment')
    png = scn.controller.plot_bag(scn, run.out / 'bag', tmp_path)
    assert png.is_file() and png.stat().st_size > 10000


def test_spacing_helper_knows_balanced_rings():
    c = np.zeros((1, 2))
    a = np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3])
    xy = np.stack([np.cos(a), np.sin(a)], axis=-1)[None]
    assert _spacing(xy, c)[0] == pytest.approx(0.0, abs=1e-12)
