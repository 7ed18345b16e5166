"""
Readiness in the loop (issue 9): the convoy's ``headings`` option and the kick comparison.

Short runs only (a few seconds of sim time, two kick directions); the
docs/readiness.md table comes from ``python -m merlin_convoy.readiness_loop``.
"""
import contextlib
import io
import json
import math

from merlin_convoy import offline as off
from merlin_convoy import readiness as rd
from merlin_convoy import readiness_loop as L
from merlin_convoy.model import on_circle, Phase, Schedule
import numpy as np
import pytest

ANGLES4 = tuple(2 * math.pi * np.arange(4) / 4)


def first_headings(**kw):
    cfg = off.ConvoyConfig(N=4, duration=0.01, angles=ANGLES4, **kw)
    return off.simulate(cfg).theta[0]


def test_default_headings_are_tangential_and_unchanged():
    assert off.ConvoyConfig().headings == 'tangential'
    th = on_circle(ANGLES4, 2.5)[2]
    assert np.array_equal(first_headings(), th)
    # the readiness path with zero deviation gives the default run bit for bit
    a = off.simulate(off.ConvoyConfig(N=4, duration=1.0, seed=3))
    b = off.simulate(off.ConvoyConfig(N=4, duration=1.0, seed=3, headings='readiness',
                                      heading_deviation=0.0))
    for name in ('x', 'y', 'theta', 'v', 'beta', 'radial_error'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_uniform_headings_are_zero():
    assert np.array_equal(first_headings(headings='uniform'), np.zeros(4))


def test_readiness_headings_are_the_library_optimum():
    prob = rd.Readiness(n_followers=4, radius=2.5, wheelbase=0.25)     # convoy N, r0, l
    res = rd.armijo_descent(prob, rd.tangential_headings(prob))
    dev = rd.deviation_from_tangential(prob, res.theta)
    assert off.readiness_deviation(4, 2.5, 0.25) == pytest.approx(tuple(dev), abs=1e-12)
    th = first_headings(headings='readiness')
    assert th - (np.asarray(ANGLES4) + math.pi / 2) == pytest.approx(dev, abs=1e-12)
    assert 0 < np.degrees(dev).min() < 5                       # a few degrees inward


def test_given_deviation_list_is_used():
    dev = (0.01, 0.02, -0.03, 0.04)
    th = first_headings(headings='readiness', heading_deviation=dev)
    assert th - (np.asarray(ANGLES4) + math.pi / 2) == pytest.approx(dev, abs=1e-15)


@pytest.mark.parametrize('kw, msg', [
    ({'headings': 'inward'}, "headings must be one of tangential|readiness|uniform, got 'inward'"),
    ({'headings': None}, 'headings must be one of .* got None'),
    ({'heading_deviation': 0.1},
     "only used with headings = readiness, got headings = 'tangential'"),
    ({'headings': 'readiness', 'heading_deviation': (0.1, 0.2)}, 'must hold N = 4 values'),
    ({'headings': 'readiness', 'heading_deviation': (0.1, 0.2, 2.0, 0.0)},
     r'heading_deviation\[2\] must be finite with \|dev\| < pi/2 rad, got 2.0'),
    ({'headings': 'readiness', 'heading_deviation': 'abc'}, 'must be a number or N = 4')])
def test_bad_headings_are_refused(kw, msg):
    with pytest.raises(ValueError, match=msg):
        off.ConvoyConfig(N=4, **kw)


def test_offline_cli_headings(capsys):
    assert off.main(['static', '--agents', '3', '--duration', '0.5', '--headings', 'uniform',
                     '--json']) == 0
    assert json.loads(capsys.readouterr().out)['headings'] == 'uniform'
    with pytest.raises(SystemExit) as exc:
        off.main(['static', '--headings', 'inward'])
    assert exc.value.code == 2
    assert "invalid choice: 'inward'" in capsys.readouterr().err
    assert off.main(['deploy', '--headings', 'readiness']) == 2
    err = capsys.readouterr().err
    assert "headings apply to the car cases, not to 'deploy'" in err and err.count('\n') == 1


def test_recovery_time_definition():
    t = np.arange(6) * 0.5
    assert L.recovery_time(t, [0.0, 0.2, 0.01, 0.2, 0.01, 0.0], 0.05) == 2.0
    assert L.recovery_time(t, [0.0] * 6, 0.05) == 0.0
    assert L.recovery_time(t, [0.0, 0.0, 0.0, 0.0, 0.0, 0.2], 0.05) is None


def test_kick_is_a_velocity_step_at_t0():
    sch = L.kick_schedule(2.5, 0.2, math.pi / 2, 2.0)
    assert sch.f_c(0.0) == pytest.approx([0.0, 0.2], abs=1e-15)
    assert sch.f_c(2.0) == pytest.approx([0.0, 0.0])
    assert sch.c(5.0) == pytest.approx([0.0, 0.4])
    assert L.kick_schedule(2.5, 0.1, 0.0, math.inf).f_c(100.0) == pytest.approx([0.1, 0.0])
    with pytest.raises(ValueError, match='kick speed must be >= 0 m/s, got -1'):
        L.Kick(-1.0)


@pytest.fixture(scope='module')
def small():
    """Run the comparison command on 2 directions, one 0.2 m kick, 5 s of sim time."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = L.main(['--json', '--directions', '2', '--duration', '5', '--kicks', '0.1:2'])
    assert rc == 0
    return json.loads(buf.getvalue())


def test_comparison_values_are_what_the_simulator_gives(small):
    assert [r['headings'] for r in small['rows']] == ['tangential', 'readiness', 'uniform']
    dev = off.readiness_deviation(4, 2.5, 0.25)
    assert small['deviation_deg'] == pytest.approx(np.degrees(dev).tolist())
    row = small['rows'][1]                                    # readiness, direction pi
    run = row['per_direction'][1]
    assert run['direction_deg'] == pytest.approx(180.0)
    # rebuilt by hand from the simulator: target kicked to 0.1 m/s along -x for 2 s
    sch = Schedule(r0=2.5, phases=(Phase(0.0, (-0.1, 0.1 * math.sin(math.pi))), Phase(2.0)))
    sim = off.simulate(off.ConvoyConfig(N=4, duration=5.0, schedule=sch, angles=ANGLES4,
                                        headings='readiness', heading_deviation=dev))
    e = np.abs(sim.radial_error).max(axis=1)
    last_above = max(k for k in range(e.size) if e[k] > 0.05)
    assert run['peak'] == pytest.approx(e.max(), rel=1e-12)
    assert run['recovery'] == pytest.approx(sim.t[last_above + 1], rel=1e-12)
    assert row['peak_max'] == pytest.approx(max(r['peak'] for r in row['per_direction']))
    table = L.markdown(small)
    assert f'{row["peak_mean"]:.3f} / {row["peak_max"]:.3f}' in table
    assert f'{row["recovery_mean"]:.2f} / {row["recovery_max"]:.2f}' in table


def test_documented_ordering(small):
    """Uniform stalls and never recovers; readiness and tangential differ by a few per cent."""
    rows = {r['headings']: r for r in small['rows']}
    tang, ready, unif = rows['tangential'], rows['readiness'], rows['uniform']
    assert tang['recovered'] == ready['recovered'] == 2 and unif['recovered'] == 0
    for k in range(2):
        assert unif['per_direction'][k]['peak'] > 1.5 * max(tang['per_direction'][k]['peak'],
                                                            ready['per_direction'][k]['peak'])
        assert unif['per_direction'][k]['v_final_min'] < 1e-3         # a car has stopped
    (pair,) = small['paired']
    assert pair['peak_rel_max_abs'] < 0.1
    assert pair['recovery_diff_max_abs'] < 0.3


def test_comparison_cli_bad_input(capsys):
    assert L.main(['--kicks', '0.1:0']) == 2
    err = capsys.readouterr().err
    assert 'kick duration must be > 0 s' in err and err.count('\n') == 1
    assert L.main(['--agents', '2']) == 2
    assert '--agents must be >= 3, got 2' in capsys.readouterr().err


def test_jittered_starts_run_every_direction_with_every_seed():
    out = L.compare(kicks=(L.Kick(0.1),), directions=2, duration=0.2, headings=('tangential',),
                    jitter=0.25, seeds=(0, 1))
    (row,) = out['rows']
    assert row['runs'] == 4
    assert [r['direction_deg'] for r in row['per_direction']] == pytest.approx([0, 0, 180, 180])
    with pytest.raises(ValueError, match='jitter must be in'):
        L.compare(jitter=1.5)
