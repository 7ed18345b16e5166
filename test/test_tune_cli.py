"""
``merlin tune`` as users call it (issue 3).

The three call forms, ``--json``, bad input, ``--plot``.

Most tests call :func:`merlin_formation.tune.main` in-process with a full
argv (what ``ros2 run`` and the ``merlin`` dispatcher pass); the subprocess
tests run ``python -m merlin tune ...`` for real.  Expected values come from
closed forms (Thm 3.4, 3.5, Lemma 3.2, Eqs. 3.15, 3.23, 3.41) and from
:func:`scipy.special.lambertw`, not from the library under test.
"""
import json
import math
import os
from pathlib import Path
import struct
import subprocess
import sys
import zlib

from merlin_formation import tune

import numpy as np
import pytest
from scipy.special import lambertw

ROOT = Path(__file__).resolve().parents[1]
E1 = math.exp(-1.0)
E2 = math.exp(-2.0)
TOL = 1e-8


def run(capsys, *args):
    """``merlin tune ARGS`` in-process: ``(exit code, stdout, stderr)``."""
    rc = tune.main(['tune', *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def _no_nan(name):
    raise AssertionError(f'{name} in JSON output')


def one_json(out):
    """Parse stdout, which must be exactly one JSON object (strict: no NaN/Infinity)."""
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    obj = json.loads(lines[0], parse_constant=_no_nan)
    assert isinstance(obj, dict)
    return obj


def run_json(capsys, *args, rc=0):
    code, out, err = run(capsys, '--json', *args)
    assert code == rc, err
    assert 'Traceback' not in err
    rep = one_json(out)
    check_conventions(rep)
    return rep


def check_conventions(obj):
    """Everywhere in a report: roots are ``[re, im]`` with ``im >= 0``; ``stable`` is a bool."""
    if isinstance(obj, dict):
        for key, val in obj.items():
            if key == 'rightmost_root' and val is not None:
                assert isinstance(val, list) and len(val) == 2 and val[1] >= 0.0, (key, val)
            if key == 'dominant_roots':
                assert all(len(z) == 2 and z[1] >= 0.0 for z in val), val
            if key == 'stable':
                assert isinstance(val, bool), (key, val)
            check_conventions(val)
    elif isinstance(obj, list):
        for val in obj:
            check_conventions(val)


def c(pair):
    return complex(*pair)


def up(z):
    z = complex(z)
    return complex(z.real, abs(z.imag))


def pd_bound(d):
    """``r sin r``, ``r = arccos d`` (3.23); ``pi/2`` for ``d = 0`` (3.15)."""
    if d == 0.0:
        return math.pi / 2
    r = math.acos(d)
    return r * math.sin(r)


def h_residual(s, k, d, T):
    """``|h(s)|`` of (3.21) relative to the size of its terms."""
    e = np.exp(-s * T)
    return abs(s + k * e - d * s * e) / (abs(s) + abs(k * e) + abs(d * s * e))


# --------------------------------------------------------------------------
# merlin tune --delay T: recommended gains (Thm 3.4, 3.5)
# --------------------------------------------------------------------------

@pytest.mark.parametrize('T', [0.25, 0.8, 3.0])
def test_recommend_closed_forms(capsys, T):
    rep = run_json(capsys, '--delay', T)
    assert rep['mode'] == 'recommend' and rep['delay'] == T
    assert rep['stable'] is True and rep['recommended'] == 'pd'

    p = rep['p']                                               # Thm 3.4
    assert p['theorem'] == '3.4' and p['equation'] == '3.15' and p['d'] == 0.0
    assert p['k'] == pytest.approx(E1 / T, rel=0, abs=TOL)
    assert p['lambda0'] == pytest.approx(-1.0 / T, rel=0, abs=TOL)
    assert c(p['rightmost_root']) == pytest.approx(complex(-1.0 / T, 0.0), rel=0, abs=TOL)
    assert p['multiplicity'] == 2 and p['supremum_attained'] is True
    assert p['kT'] == pytest.approx(E1, abs=1e-15)
    assert p['kT_bound'] == pytest.approx(math.pi / 2, abs=1e-15)
    assert p['margin'] == pytest.approx(1.0 - E1 / (math.pi / 2), abs=1e-12)
    assert p['time_constant'] == pytest.approx(T, abs=TOL)
    assert p['damping'] == pytest.approx(1.0, abs=1e-12) and p['oscillatory'] is False
    assert p['chain_abscissa'] is None                         # retarded: no neutral chain

    pd = rep['pd']                                             # Thm 3.5
    assert pd['theorem'] == '3.5' and pd['equation'] == '3.23'
    assert pd['k'] == pytest.approx(4.0 * E2 / T, rel=0, abs=TOL)
    assert pd['d'] == pytest.approx(-E2, rel=0, abs=TOL)
    assert pd['lambda0'] == pytest.approx(-2.0 / T, rel=0, abs=TOL)
    assert c(pd['rightmost_root']) == pytest.approx(complex(-2.0 / T, 0.0), rel=0, abs=TOL)
    assert pd['multiplicity'] == 3                             # g, g', g'' vanish at -2
    assert pd['kT_bound'] == pytest.approx(pd_bound(-E2), abs=1e-12)
    assert pd['chain_abscissa'] == pytest.approx(math.log(E2) / T, abs=1e-12)   # also -2/T
    assert pd['time_constant'] == pytest.approx(T / 2, abs=TOL)
    assert pd['oscillatory'] is False
    assert pd['k_max'] == pytest.approx(pd_bound(-E2) / T, rel=1e-12)
    assert pd['delay_max'] == pytest.approx(pd_bound(-E2) / pd['k'], rel=1e-12)
    for r in (p, pd):
        v = r['verification']
        assert v['ok'] is True and v['roots_right_of_supremum'] == 0 and v['residual'] < 1e-9
    assert rep['rightmost_root'] == pd['rightmost_root']


# --------------------------------------------------------------------------
# merlin tune --delay T --k K [--d D]: check of given gains
# --------------------------------------------------------------------------

@pytest.mark.parametrize('k,T', [(0.2, 0.8), (1.2, 0.8), (1.9, 0.8), (0.9, 2.5)])
def test_check_p_gains_are_lambert_w(capsys, k, T):
    """With d = 0 the roots are ``W_n(-kT)/T`` (3.14); the rightmost is ``W_0``."""
    rep = run_json(capsys, '--delay', T, '--k', k)
    kT = k * T
    branches = sorted({up(lambertw(-kT, n)) / T for n in range(-4, 5)},
                      key=lambda z: (-z.real, z.imag))
    z0 = up(lambertw(-kT, 0)) / T
    assert c(rep['rightmost_root']) == pytest.approx(z0, rel=0, abs=TOL)
    listed = [c(z) for z in rep['dominant_roots']]
    assert listed == pytest.approx(branches[:len(listed)], rel=0, abs=TOL)
    assert rep['stable'] is (kT < math.pi / 2)
    assert rep['oscillatory'] is (kT > E1)
    if rep['stable']:
        assert rep['time_constant'] == pytest.approx(-1.0 / z0.real, rel=1e-9)
        assert rep['damping'] == pytest.approx(-z0.real / abs(z0), rel=1e-9)
    else:
        assert z0.real > 0.0 and rep['time_constant'] is None
    assert rep['margin'] == pytest.approx(1.0 - kT / (math.pi / 2), abs=1e-12)
    assert rep['optimal_k_for_d'] == pytest.approx(E1 / T, abs=TOL)


def test_check_pd_gains_of_the_issue(capsys):
    """``--k 1.2 --d -0.135 --delay 0.8``: neutral equation, complex rightmost root."""
    k, d, T = 1.2, -0.135, 0.8
    rep = run_json(capsys, '--delay', T, '--k', k, '--d', d)
    assert rep['mode'] == 'check' and rep['equation'] == '3.23'
    s = c(rep['rightmost_root'])
    assert h_residual(s, k, d, T) < 1e-12
    assert s.real < 0.0 < s.imag and rep['oscillatory'] is True and rep['stable'] is True
    assert rep['chain_abscissa'] == pytest.approx(math.log(0.135) / T, abs=1e-12)
    assert s.real > rep['chain_abscissa'] and rep['supremum_attained'] is True
    assert rep['kT_bound'] == pytest.approx(pd_bound(d), abs=1e-12)
    assert rep['margin'] == pytest.approx(1.0 - k * T / pd_bound(d), abs=1e-12)
    assert rep['verification']['ok'] is True
    assert rep['verification']['roots_right_of_supremum'] == 0
    for z in rep['dominant_roots']:
        assert h_residual(c(z), k, d, T) < 1e-9
    # d > -e^-2: Lemma 3.2 with b = 0, a = W_0(d e) - 1 (3.34), k = Psi(a) / T (3.33)
    a = lambertw(d * math.e, 0).real - 1.0
    assert rep['optimal_lambda0_for_d'] == pytest.approx(a / T, abs=TOL)
    assert rep['optimal_k_for_d'] == pytest.approx((d * a - a * math.exp(a)) / T, abs=TOL)


@pytest.mark.parametrize('d', [-0.3, -0.5, -0.7, -0.9])
def test_check_lemma_3_2_points(capsys, d):
    """With d < -e^-2 the optimum is ``k = 2 d ln|d| / T``, rightmost real part ``ln|d| / T``."""
    T = 1.3
    L = math.log(abs(d))
    rep = run_json(capsys, '--delay', T, '--k', repr(2 * d * L / T), '--d', d)
    assert rep['optimal_k_for_d'] == pytest.approx(2 * d * L / T, abs=TOL)
    assert rep['optimal_lambda0_for_d'] == pytest.approx(L / T, abs=TOL)
    assert rep['rightmost_root'][0] == pytest.approx(L / T, abs=TOL)
    assert rep['chain_abscissa'] == pytest.approx(L / T, abs=1e-12)
    assert rep['stable'] is True


@pytest.mark.parametrize('d', [0.0, -0.135, -0.5, -0.9, 0.5, 0.9])
def test_check_boundary_pairs(capsys, d):
    """Just inside (3.15)/(3.23): stable, no root in Re s >= 0; outside: a root in Re s > 0."""
    T = 0.8
    k_edge = pd_bound(d) / T
    inside = run_json(capsys, '--delay', T, '--k', repr(k_edge * (1 - 1e-6)), '--d', d)
    outside = run_json(capsys, '--delay', T, '--k', repr(k_edge * (1 + 1e-6)), '--d', d)
    assert inside['stable'] is True and inside['rightmost_root'][0] < 0.0
    assert 0.0 < inside['margin'] < 2e-6
    assert outside['stable'] is False and outside['rightmost_root'][0] > 0.0
    assert -2e-6 < outside['margin'] < 0.0
    assert inside['k_max'] == outside['k_max'] == pytest.approx(k_edge, rel=1e-12)
    # the lower edge k = 0 (Thm 3.2)
    assert run_json(capsys, '--delay', T, '--k', 1e-6, '--d', d)['stable'] is True
    low = run_json(capsys, '--delay', T, '--k', -1e-6, '--d', d)
    assert low['stable'] is False and low['rightmost_root'][0] > 0.0


def test_fail_unstable_exit_code(capsys):
    assert run(capsys, '--delay', 0.8, '--k', 1.9, '--fail-unstable')[0] == 0
    rc, out, _ = run(capsys, '--delay', 0.8, '--k', 2.0, '--fail-unstable')
    assert rc == 1 and 'NOT stable' in out                     # kT = 1.6 > pi/2


def test_negative_values_in_scientific_notation(capsys):
    """``--d -1e-3`` is a value, not an option (argparse alone rejects it)."""
    rep = run_json(capsys, '--delay', 1.0, '--k', 1.0, '--d', '-1e-3')
    assert rep['d'] == -1e-3
    assert run_json(capsys, '--delay', 1.0, '--k', '-1e-1')['stable'] is False


# --------------------------------------------------------------------------
# merlin tune --internal ...: Thm 3.6
# --------------------------------------------------------------------------

def formation(v=0.5, beta=0.087, rho=1.5, alpha=0.52, ell=0.5):
    M = v / (rho * math.cos(alpha))                            # Eq. (3.41)
    N = v * math.tan(beta) / ell
    return M, N, ['--v-leader', repr(v), '--beta-leader', repr(beta), '--rho-d', repr(rho),
                  '--alpha-d', repr(alpha), '--wheelbase', repr(ell)]


FORMATION = formation()[2]          # the formation of the issue, wheelbase 0.5 m


def test_internal_two_equilibria(capsys):
    M, N, args = formation()
    T = 0.8
    rep = run_json(capsys, '--internal', *args, '--delay', T)
    assert rep['mode'] == 'internal' and rep['case'] == '|M|>|N|'
    assert rep['M'] == pytest.approx(M, rel=1e-14) and rep['N'] == pytest.approx(N, rel=1e-14)
    Mh = math.sqrt(M * M - N * N)
    assert rep['C'] == pytest.approx(T * Mh, rel=1e-12)       # Eq. (3.42), M > 0
    x1, x2 = rep['equilibria']
    assert (x1['name'], x2['name']) == ('x1', 'x2')
    assert x1['x'] == pytest.approx(math.asin(N / M), abs=1e-12)
    assert x2['x'] == pytest.approx(math.pi - math.asin(N / M), abs=1e-12)
    # 0 < C < pi/2: x2 stable, x1 unstable; linearizations y' = -/+ Mh y(t - T) (3.44)
    assert (x1['stability'], x2['stability']) == ('unstable', 'stable')
    assert c(x1['rightmost_root']) == pytest.approx(up(lambertw(Mh * T, 0)) / T, abs=TOL)
    assert c(x2['rightmost_root']) == pytest.approx(up(lambertw(-Mh * T, 0)) / T, abs=TOL)
    assert x2['heading_offset'] == pytest.approx(-math.asin(N / M), abs=1e-12)
    assert rep['steering_bound'] == pytest.approx(math.atan(0.5 / (1.5 * math.cos(0.52))),
                                                  abs=1e-15)
    assert rep['steering_ok'] is True
    assert rep['T_local'] == pytest.approx(math.pi / (2 * Mh), rel=1e-12)
    assert 0.8 * rep['T_local'] < rep['T_a'] <= rep['T_local']
    assert rep['stable'] is True and rep['globally_attracting'] is True
    assert rep['rightmost_root'] == x2['rightmost_root']


def test_internal_reversing_leader_swaps_stability(capsys):
    M, N, args = formation(v=-0.5)
    rep = run_json(capsys, '--internal', *args, '--delay', 0.8)
    assert rep['M'] < 0.0 and rep['C'] < 0.0
    assert [e['stability'] for e in rep['equilibria']] == ['stable', 'unstable']


def test_internal_delay_beyond_local_bound(capsys):
    _, _, args = formation()
    T_local = run_json(capsys, '--internal', *args, '--delay', 0.8)['T_local']
    rep = run_json(capsys, '--internal', *args, '--delay', 1.05 * T_local)
    assert [e['stability'] for e in rep['equilibria']] == ['unstable', 'unstable']
    assert all(e['rightmost_root'][0] > 0.0 for e in rep['equilibria'])
    assert rep['stable'] is False and rep['globally_attracting'] is False


def test_internal_no_equilibrium(capsys):
    _, _, args = formation(beta=0.5)                           # above the steering bound 0.367
    rep = run_json(capsys, '--internal', *args, '--delay', 0.8)
    assert rep['case'] == '|M|<|N|' and rep['equilibria'] == []
    assert rep['steering_ok'] is False and rep['stable'] is False
    assert rep['rightmost_root'] is None and rep['T_a'] is None and rep['C'] is None


def test_internal_merged_equilibrium(capsys):
    """``|M| = |N|``: the leader steers at the bound; one semi-stable equilibrium at pi/2."""
    beta = math.atan(0.5 / (1.5 * math.cos(0.52)))
    _, _, args = formation(beta=beta)
    rep = run_json(capsys, '--internal', *args, '--delay', 0.8)
    assert rep['case'] == '|M|=|N|'
    (e,) = rep['equilibria']
    assert e['stability'] == 'semi-stable' and e['x'] == pytest.approx(math.pi / 2, abs=1e-12)
    assert e['rightmost_root'] == [0.0, 0.0] and rep['stable'] is False


# --------------------------------------------------------------------------
# text output of the three call forms (the lines docs/tune.md shows)
# --------------------------------------------------------------------------

TEXT = [
    (['--delay', 0.8], [
        'P-type (Thm 3.4): k = e^-1/T, lambda0 = -1/T = -1.25 1/s',
        '  k = 0.459849 1/s, d = 0:  kT = 0.367879, bound pi/2 = 1.5708 (Eq. 3.15)',   # e^-1/0.8
        '  rightmost root -1.25+0j 1/s (multiplicity 2)',
        '  k = 0.676676 1/s, d = -0.135335:  kT = 0.541341, bound r sin(r) = 1.69085 (Eq. 3.23)',
        '  rightmost root -2.5+0j 1/s (multiplicity 3)',
        '  time constant 0.4 s, damping 1, not oscillatory']),
    (['--delay', 0.8, '--k', 1.2, '--d', -0.135], [
        '  k = 1.2 1/s, d = -0.135:  kT = 0.96, bound r sin(r) = 1.69059 (Eq. 3.23)',
        '  stable, margin 43.2% (k < 2.11324 1/s at this delay; delay < 1.40883 s at this k)',
        '  rightmost root -0.648696+1.79992j 1/s',
        '  time constant 1.542 s, damping 0.3391, oscillatory']),
    (['--delay', 0.8, '--k', -3], ['  NOT stable: k <= 0 (Thm 3.2 needs k > 0)']),
    (['--internal', *FORMATION, '--delay', 0.8], [
        '  M = 0.384105 1/s, N = 0.0872202 1/s: |M|>|N|',
        '  at T = 0.8 s: stable, globally attracting']),
]


@pytest.mark.parametrize('args,lines', TEXT, ids=['recommend', 'check', 'check k<0', 'internal'])
def test_text_output(capsys, args, lines):
    rc, out, err = run(capsys, *args)
    assert rc == 0 and err == ''
    for line in lines:
        assert line in out.splitlines(), line


# --------------------------------------------------------------------------
# bad input: non-zero exit, one clear line naming the value and the bound
# --------------------------------------------------------------------------

BAD = [
    (['--delay', 0.8, '--k', 1, '--d', 1], ['--d', '-1 < d < 1', '1.0']),
    (['--delay', 0.8, '--k', 1, '--d', -1.5], ['--d', '-1 < d < 1', '-1.5']),
    (['--delay', 0.8, '--k', 1, '--d', '-1'], ['--d', '-1 < d < 1', '-1.0']),
    (['--delay', -0.5], ['--delay', '>= 0', '-0.5']),
    (['--delay', -0.5, '--k', 1], ['--delay', '>= 0', '-0.5']),
    (['--delay', 0], ['--delay', '> 0']),
    (['--delay', 'nan'], ['--delay', 'finite', 'nan']),
    (['--delay', 'inf', '--k', 1], ['--delay', 'finite', 'inf']),
    (['--delay', '-inf'], ['--delay', 'finite', '-inf']),
    (['--delay', 0.8, '--k', 'nan'], ['--k', 'finite', 'nan']),
    (['--delay', 0.8, '--k', 'inf'], ['--k', 'finite', 'inf']),
    (['--delay', 0.8, '--k', 1, '--d', 'nan'], ['--d', 'finite', 'nan']),
    (['--delay', 0.8, '--k', 1e13], ['|k*T|', '8e+12', '1e+12']),
    ([], ['required', '--delay']),
    (['--k', 1], ['required', '--delay']),
    (['--delay'], ['--delay', 'expected one argument']),
    (['--delay', 'abc'], ['--delay', "invalid float value: 'abc'"]),
    (['--delay', 0.8, '--k', '1,2'], ['--k', "invalid float value: '1,2'"]),
    (['--delay', 0.8, '--bogus'], ['unrecognized arguments: --bogus']),
    (['nonsense', '--delay', 0.8], ['unrecognized arguments: nonsense']),
    (['--delay', 0.8, '--d', -0.1], ['--d needs --k']),
    (['--delay', 0.8, '--internal'], ['--v-leader is required']),
    (['--delay', 0.8, '--rho-d', 1.5], ['--rho-d needs --internal']),
    (['--delay', 0.8, '--internal', '--k', 1, *FORMATION], ['--k/--d', '--internal']),
    (['--delay', 0.8, '--internal', '--v-leader', '0', *FORMATION[2:]],
     ['--v-leader', '!= 0']),
    (['--delay', 0.8, '--internal', *FORMATION, '--beta-leader', 1.6],
     ['--beta-leader', 'pi/2', '1.6']),
    (['--delay', 0.8, '--internal', *FORMATION, '--rho-d', -1], ['--rho-d', '> 0', '-1.0']),
    (['--delay', 0.8, '--internal', *FORMATION, '--alpha-d', 2], ['--alpha-d', 'pi/2', '2.0']),
    (['--delay', 0.8, '--internal', *FORMATION, '--wheelbase', 0], ['--wheelbase', '> 0', '0.0']),
    (['--delay', 0.8, '--internal', *FORMATION, '--wheelbase', 'nan'],
     ['--wheelbase', 'finite', 'nan']),
]


@pytest.mark.parametrize('args,words', BAD, ids=[' '.join(map(str, a)) or 'empty' for a, _ in BAD])
def test_bad_input(capsys, args, words):
    rc, out, err = run(capsys, *args)
    assert rc == 2
    assert out == ''
    assert 'Traceback' not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('merlin tune: error: '), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    rc, out, err = run(capsys, '--json', *args)            # --json: the same message as JSON
    assert rc == 2 and 'Traceback' not in err
    assert one_json(out) == {'error': lines[0][len('merlin tune: error: '):]}


def test_help(capsys):
    rc, out, _ = run(capsys, '--help')
    assert rc == 0 and '--delay T' in out and '--internal' in out and '--plot DIR' in out


# --------------------------------------------------------------------------
# ros2 run passes --ros-args
# --------------------------------------------------------------------------

@pytest.mark.parametrize('extra', [
    ['--ros-args'],
    ['--ros-args', '-r', '__node:=tune', '--params-file', '/nonexistent.yaml'],
    ['--ros-args', '--log-level', 'debug', '--'],
])
def test_ros_args_are_stripped(capsys, extra):
    base = ['--delay', 0.8, '--k', 1.2, '--d', -0.135]
    assert run_json(capsys, *base, *extra) == run_json(capsys, *base)


def test_ros_args_block_ends_at_double_dash(capsys):
    plain = run_json(capsys, '--delay', 0.8, '--k', 1.2)
    assert run_json(capsys, '--delay', 0.8, '--ros-args', '-r', '__node:=tune', '--',
                    '--k', 1.2) == plain
    # without the '--' everything after --ros-args belongs to ROS: --k is not seen
    assert run_json(capsys, '--delay', 0.8, '--ros-args', '--k', 1.2)['mode'] == 'recommend'


# --------------------------------------------------------------------------
# --plot DIR
# --------------------------------------------------------------------------

def check_png(path):
    """
    Check a complete PNG: signature, IHDR first, CRC-valid chunks, IDAT size, IEND last.

    Returns the decoded image (``matplotlib.pyplot.imread``).
    """
    data = Path(path).read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', path
    pos, chunks, idat = 8, [], b''
    while pos < len(data):
        (n,) = struct.unpack('>I', data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack('>I', data[pos + 8 + n:pos + 12 + n])
        assert zlib.crc32(kind + body) == crc, (path, kind)
        chunks.append(kind)
        if kind == b'IDAT':
            idat += body
        pos += 12 + n
    assert pos == len(data) and chunks[0] == b'IHDR' and chunks[-1] == b'IEND', chunks
    w, h, depth, colour = struct.unpack('>IIBB', data[16:26])
    assert w >= 300 and h >= 200 and depth == 8 and colour in (2, 6)
    channels = 3 if colour == 2 else 4
    assert len(zlib.decompress(idat)) == h * (1 + w * channels)
    import matplotlib.pyplot as plt
    img = plt.imread(path)
    assert img.shape[:2] == (h, w)
    return img


def red_star_pixels(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 0.9) & (g < 0.1) & (b < 0.1)))


def test_plot_gain_figures(capsys, tmp_path):
    out_dir = tmp_path / 'figs'
    rep = run_json(capsys, '--delay', 0.8, '--k', 1.2, '--d', -0.135, '--plot', out_dir)
    names = ['fig3_7_p_chart.png', 'fig3_8_pd_chart.png', 'fig3_9_k_a_plane.png',
             'fig3_10_rightmost_root.png']
    assert rep['plots'] == [str(out_dir / n) for n in names]
    assert sorted(os.listdir(out_dir)) == sorted(names)
    for n in names:
        img = check_png(out_dir / n)
        assert img[..., :3].std() > 0.05                       # not a blank canvas
        assert red_star_pixels(img) > 20, n                    # the chosen point is marked


def test_plot_internal_figure(capsys, tmp_path):
    rc, out, err = run(capsys, '--internal', *FORMATION, '--delay', 0.8, '--plot', tmp_path)
    assert rc == 0 and 'Traceback' not in err
    path = tmp_path / 'fig3_11_attraction.png'
    assert f'wrote {path}' in out.splitlines()
    assert os.listdir(tmp_path) == ['fig3_11_attraction.png']
    assert red_star_pixels(check_png(path)) > 20


def test_plot_into_a_file_is_a_clear_error(capsys, tmp_path):
    f = tmp_path / 'file'
    f.write_text('')
    rc, _, err = run(capsys, '--delay', 0.8, '--plot', f / 'sub')
    assert rc == 2 and 'Traceback' not in err and str(f) in err


# --------------------------------------------------------------------------
# real processes: python -m merlin tune (the venv's `merlin tune`)
# --------------------------------------------------------------------------

def merlin(*args):
    env = dict(os.environ, HOME=os.environ.get('HOME', '/root'), PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, '-m', 'merlin', 'tune', *map(str, args)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)


def test_subprocess_check_with_ros_args(capsys):
    p = merlin('--delay', 0.8, '--k', 1.2, '--d', -0.135, '--json',
               '--ros-args', '-r', '__node:=tune')
    assert p.returncode == 0, p.stderr
    assert p.stderr == ''
    assert one_json(p.stdout) == run_json(capsys, '--delay', 0.8, '--k', 1.2, '--d', -0.135)


def test_subprocess_bad_input_has_no_traceback():
    for args, words in [(['--delay', 'nan'], ['--delay', 'nan']),
                        (['--delay', 0.8, '--k', 1, '--d', 1], ['--d', '-1 < d < 1']),
                        (['--delay', 0.8, '--k', 1, '--d', -1.0], ['--d', '-1 < d < 1'])]:
        p = merlin(*args)
        assert p.returncode == 2 and p.stdout == ''
        assert 'Traceback' not in p.stderr
        assert all(w in p.stderr for w in words), p.stderr


def test_subprocess_recommend_plots(tmp_path):
    p = merlin('--delay', 0.8, '--plot', tmp_path)
    assert p.returncode == 0, p.stderr
    assert 'Traceback' not in p.stderr
    wrote = [line.split(' ', 1)[1] for line in p.stdout.splitlines() if line.startswith('wrote ')]
    assert [Path(w).name for w in wrote] == ['fig3_7_p_chart.png', 'fig3_8_pd_chart.png',
                                             'fig3_9_k_a_plane.png', 'fig3_10_rightmost_root.png']
    for w in wrote:
        assert red_star_pixels(check_png(w)) > 20


# --------------------------------------------------------------------------
# --closed-loop / --optimize closed-loop (issue 12): the measured decay
# --------------------------------------------------------------------------

T8 = 0.8
K35, D35 = 4.0 * E2 / T8, -E2                       # Thm 3.5 for T = 0.8 s
CLOSED_LOOP_KEYS = {'decay_linear', 'decay_closed_loop', 'ratio', 'settles',
                    'oscillation_amplitude', 'saturated_steps', 'rightmost_root', 'stable'}
S_CONSTRUCTED = -0.5                                  # real root of (3.21) by construction
K_CONSTRUCTED = -0.3 * S_CONSTRUCTED - S_CONSTRUCTED * math.exp(S_CONSTRUCTED * 1.0)


@pytest.mark.parametrize('k,d,T,expected', [
    (0.3, 0.0, 0.8, complex(lambertw(-0.3 * 0.8, 0)) / 0.8),         # real (kT < e^-1)
    (1.2, 0.0, 0.8, complex(lambertw(-1.2 * 0.8, 0)) / 0.8),         # oscillatory (kT > e^-1)
    (K_CONSTRUCTED, -0.3, 1.0, complex(S_CONSTRUCTED, 0.0)),         # k = d s - s e^{sT}
], ids=['P real', 'P oscillatory', 'PD real'])
def test_closed_loop_linear_model_recovers_the_rightmost_root(capsys, k, d, T, expected):
    rep = run_json(capsys, '--delay', T, '--k', k, '--d', d, '--closed-loop', '--model', 'linear')
    assert rep['mode'] == 'closed_loop' and rep['model'] == 'linear'
    assert CLOSED_LOOP_KEYS <= set(rep)
    assert c(rep['rightmost_root']) == pytest.approx(up(expected), abs=1e-9)
    assert rep['decay_linear'] == pytest.approx(expected.real, abs=1e-9)
    assert rep['settles'] is True and rep['saturated_steps'] == 0
    assert rep['decay_closed_loop'] == pytest.approx(expected.real, rel=0.02)
    assert rep['fit']['method'] == ('peaks' if abs(expected.imag) > 1e-9 else 'samples')


def test_closed_loop_default_is_thm_3_5_on_the_circle(capsys):
    rep = run_json(capsys, '--delay', T8, '--closed-loop')
    assert rep['gains_from'] == 'thm_3_5' and rep['model'] == 'nonlinear'
    assert (rep['k'], rep['d']) == pytest.approx((K35, D35), abs=1e-12)
    assert rep['rho_d'] == 2.0 and rep['alpha_d'] == pytest.approx(math.pi / 4)
    assert rep['ts'] == 0.1 and rep['initial_error'] == 0.2
    assert rep['delay_profile']['kind'] == 'constant'
    assert rep['delay_profile']['effective_max'] == pytest.approx(T8)
    assert rep['fit']['window'] == [3.0, 40.0]
    assert rep['decay_linear'] == pytest.approx(-2.0 / T8, abs=1e-9)      # Thm 3.5
    assert rep['settles'] is True and rep['stable'] is True
    assert rep['ratio'] == pytest.approx(rep['decay_closed_loop'] / rep['decay_linear'])
    assert -2.0 / T8 / 5.0 < rep['decay_closed_loop'] < 0.0      # far slower than (3.20)


def test_closed_loop_straight_path_is_close_to_the_theory(capsys):
    circle = run_json(capsys, '--delay', T8, '--closed-loop')
    straight = run_json(capsys, '--delay', T8, '--closed-loop', '--path', 'straight')
    assert straight['alpha_d'] == 0.0 and straight['settles']
    assert straight['ratio'] > 0.6 > 0.2 > circle['ratio']


def test_closed_loop_not_settling_is_null(capsys):
    args = ['--delay', T8, '--k', 1.2, '--d', -0.135, '--closed-loop']
    rep = run_json(capsys, *args)
    assert rep['decay_linear'] < 0.0                     # (3.20) says it decays
    assert rep['settles'] is False and rep['stable'] is False
    assert rep['decay_closed_loop'] is None and rep['ratio'] is None
    assert rep['oscillation_amplitude'] > 0.2 and rep['saturated_steps'] > 0
    rc, _, _ = run(capsys, *args, '--fail-unstable')
    assert rc == 1


def test_closed_loop_path_file_and_delay_profile(capsys):
    rep = run_json(capsys, '--delay', T8, '--closed-loop',
                   '--path', ROOT / 'config' / 'p_type.yaml', '--delay-min', 0.4,
                   '--hold-time', 1.0, '--loss', 0.1, '--seed', 3, '--ts', 0.05, '--alpha-d', 0.3)
    assert 'p_type' in rep['path'] and rep['ts'] == 0.05 and rep['alpha_d'] == 0.3
    assert rep['delay_profile'] == {'kind': 'piecewise_constant', 'delay_min': 0.4,
                                    'delay_max': T8, 'effective_max': pytest.approx(T8),
                                    'hold_time': 1.0, 'loss': 0.1, 'seed': 3}
    assert isinstance(rep['settles'], bool)


def test_optimize_closed_loop_beats_thm_3_5_inside_the_region(capsys):
    rep = run_json(capsys, '--delay', T8, '--optimize', 'closed-loop', '--grid', 3)
    opt, thm = rep['optimum'], rep['thm_3_5']
    assert rep['mode'] == 'optimize' and rep['stable'] is True
    assert (thm['k'], thm['d']) == pytest.approx((K35, D35), abs=1e-12)
    assert opt['kT'] < pd_bound(opt['d']) * (1 - rep['margin']) + 1e-12  # (3.23) at T, so below T
    assert opt['decay_closed_loop'] <= thm['decay_closed_loop'] < 0.0
    assert rep['speedup_over_thm_3_5'] >= 1.0
    assert [s['delay'] for s in rep['optimum_at_smaller_delays']] == pytest.approx([0.2, 0.4, 0.6])


CL_TEXT = [
    (['--delay', T8, '--closed-loop', '--model', 'linear', '--k', 1.2, '--d', -0.135],
     ['  linear (3.20): rightmost root -0.648696+1.79992j 1/s -> decay -0.648696 1/s']),
    (['--delay', T8, '--closed-loop', '--k', 1.2, '--d', -0.135],
     ['  formation: circle (v_formation merlin1>merlin2), rho_d 2 m, alpha_d 0.785398 rad, '
      'Ts 0.1 s, delay constant 0.8 s, initial error 0.2 m in rho']),
]


@pytest.mark.parametrize('args,lines', CL_TEXT, ids=['linear', 'nonlinear'])
def test_closed_loop_text(capsys, args, lines):
    rc, out, err = run(capsys, *args)
    assert rc == 0 and err == ''
    for line in lines:
        assert line in out.splitlines(), out
    assert 'settles: ' in out


CL_BAD = [
    (['--delay', T8, '--closed-loop', '--ts', 0.0005], ['--ts', '0.001 <= Ts <= 1', '0.0005']),
    (['--delay', T8, '--closed-loop', '--ts', 1.5], ['--ts', '0.001 <= Ts <= 1', '1.5']),
    (['--delay', T8, '--closed-loop', '--loss', 1], ['--loss', '0 <= P < 1', '1.0']),
    (['--delay', T8, '--closed-loop', '--delay-min', 0.9], ['--delay-min', '0 <= S <= --delay',
                                                            '0.9']),
    (['--delay', T8, '--closed-loop', '--k', 0], ['--k', '0 < k <= 100', '0.0']),
    (['--delay', T8, '--closed-loop', '--k', 101], ['--k', '0 < k <= 100', '101.0']),
    (['--delay', T8, '--closed-loop', '--k', 1, '--d', 1], ['--d', '-1 < d < 1']),
    (['--delay', 0, '--closed-loop'], ['--delay 0 needs --k']),
    (['--delay', 11, '--closed-loop'], ['--delay', '<= 10 s', '11.0']),
    (['--delay', T8, '--closed-loop', '--initial-error', 0], ['--initial-error', '0 < |E|']),
    (['--delay', T8, '--closed-loop', '--fit-end', 3.5], ['--fit-end', '4 s <= T1', '3.5']),
    (['--delay', T8, '--closed-loop', '--rho-d', 0.3], ['rho_min = 0.3 m', 'rho_d = 0.3']),
    (['--delay', T8, '--closed-loop', '--alpha-d', 1.6], ['--alpha-d', 'pi/2', '1.6']),
    (['--delay', T8, '--closed-loop', '--path', 'nowhere.yaml'],
     ['nowhere.yaml', 'does not exist']),
    (['--delay', T8, '--closed-loop', '--model', 'linear', '--path', 'straight'],
     ['--path', '--model linear']),
    (['--delay', T8, '--closed-loop', '--model', 'cubic'], ['--model', "invalid choice: 'cubic'"]),
    (['--delay', T8, '--closed-loop', '--optimize', 'closed-loop'], ['exclusive']),
    (['--delay', T8, '--optimize', 'closed-loop', '--k', 1], ['--k/--d', '--optimize']),
    (['--delay', T8, '--optimize', 'closed-loop', '--grid', 1], ['--grid', '2 <= N <= 41', '1']),
    (['--delay', T8, '--closed-loop', '--grid', 5], ['--grid needs --optimize']),
    (['--delay', T8, '--closed-loop', '--internal'], ['--internal', 'not used']),
    (['--delay', T8, '--ts', 0.01], ['--ts needs --closed-loop']),
    (['--delay', T8, '--k', 1, '--path', 'straight'], ['--path needs --closed-loop']),
]


@pytest.mark.parametrize('args,words', CL_BAD, ids=[' '.join(map(str, a[2:])) for a, _ in CL_BAD])
def test_closed_loop_bad_input(capsys, args, words):
    rc, out, err = run(capsys, *args)
    assert rc == 2 and out == '' and 'Traceback' not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('merlin tune: error: '), err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_subprocess_closed_loop_json():
    p = merlin('--delay', T8, '--closed-loop', '--model', 'linear', '--k', 0.3, '--json')
    assert p.returncode == 0 and p.stderr == '', p.stderr
    rep = one_json(p.stdout)
    assert rep['decay_closed_loop'] == pytest.approx(rep['decay_linear'], rel=0.02)
