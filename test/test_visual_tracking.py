"""
The ``visual_tracking`` scenario offline (Sec. 3.7.3, Figs. 3.21/3.22, Table 3.2).

* the file states the camera noise that docs/visual_tracking.md states;
* ``--offline --json`` has ``merlin_p`` and ``merlin_pd`` under
  ``followers`` with the Table 3.2 keys and the camera's estimates beside;
* PD's rho std is below 5 cm with that noise;
* P's oscillation: with the stated noise P's rho std is **not** 3 times
  PD's (the noise dominates both; docs/modes.md); without noise it is;
* a target leaving the field of view stops the follower (zero speed) with
  the reason, and it resumes when the target comes back;
* bad camera links are refused before any process starts.
"""
import json
import math
import subprocess
import sys

from merlin_formation import offline
from merlin_formation import scenario as S
import pytest
import yaml

STATED = {'noise_rho': 0.02, 'noise_alpha': math.radians(1.0), 'noise_yaw': math.radians(2.0),
          'dropout': 0.05, 'delay_min': 0.4, 'delay_max': 0.6, 'fov': math.radians(70.0)}


def doc():
    return yaml.safe_load(S.resolve('visual_tracking').read_text())


def write(tmp_path, d, name='vt.yaml'):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def summary(path_or_name):
    scn = S.load(path_or_name)
    return scn, offline.simulate(scn).summary(scn)['followers']


@pytest.fixture(scope='module')
def shipped():
    return summary('visual_tracking')


def test_the_file_states_the_documented_noise_and_the_figure_parameters():
    d = doc()
    cam = d['/**/camera']['ros__parameters']
    for k, v in STATED.items():
        assert abs(cam[k] - v) < 1e-9, (k, cam[k], v)
    scn = S.load('visual_tracking')
    assert set(scn.cameras) == {'merlin_p', 'merlin_pd'} and not any(
        lk.delay for lk in scn.links)
    p, pd = scn.followers['merlin_p'], scn.followers['merlin_pd']
    assert (p.mode, pd.mode) == ('p', 'pd')
    for c in (p, pd):
        assert (c.rho_d, c.alpha_d, c.gains.k_rho, c.gains.k_alpha) == (1.5, 0.0, 1.5, 1.5)
    assert (pd.gains.d_rho, pd.gains.d_alpha) == (-0.135, -0.135)
    assert (scn.leader_path.v, round(math.degrees(scn.leader_path.beta), 6)) == (0.3, 5.0)
    assert scn.cameras['merlin_p'].effective_max == pytest.approx(0.6)


def test_offline_json_has_both_followers_with_table_3_2_keys_and_camera_estimates(tmp_path):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', 'visual_tracking',
                          '--offline', '--json', '--no-plot', '--out', str(tmp_path / 'o')],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)['followers']
    assert set(got) == {'merlin_p', 'merlin_pd'}
    for f, s in got.items():
        for key in ('rho_mean', 'rho_std', 'rho_d', 'alpha_mean', 'alpha_std', 'alpha_d'):
            assert math.isfinite(s[key]), (f, key)
        assert (s['rho_d'], s['alpha_d']) == (1.5, 0.0)
        cam = s['camera']
        assert cam['samples'] > 300
        # the camera sees the truth plus its noise: same mean, larger spread
        assert abs(cam['rho_mean'] - s['rho_mean']) < 0.01
        assert cam['rho_std'] > s['rho_std']


def test_pd_rho_std_is_below_5_cm_with_the_stated_noise(shipped):
    _, s = shipped
    pd = s['merlin_pd']
    assert pd['rho_std'] < 0.05, pd
    assert abs(pd['rho_mean'] - 1.5) < 0.01 and abs(math.degrees(pd['alpha_mean'])) < 0.5


def test_p_is_not_three_times_pd_with_the_stated_noise_but_is_without_noise(shipped, tmp_path):
    """What the simulation shows (docs/modes.md): kT = 0.9 is inside (3.15), noise dominates."""
    _, s = shipped
    ratio = s['merlin_p']['rho_std'] / s['merlin_pd']['rho_std']
    assert 1.0 < ratio < 3.0, ratio                      # measured 1.17 (bench_visual.py)
    d = doc()
    d['/**/camera']['ros__parameters'].update(noise_rho=0.0, noise_alpha=0.0, noise_yaw=0.0,
                                              dropout=0.0)
    _, clean = summary(write(tmp_path, d))
    ratio = clean['merlin_p']['rho_std'] / clean['merlin_pd']['rho_std']
    assert ratio >= 3.0, ratio                            # measured 3.19
    assert clean['merlin_p']['rho_std'] < 0.005           # but at the millimetre scale


def test_a_target_out_of_view_stops_the_follower_and_it_resumes(tmp_path):
    d = doc()
    d['merlin_scenario']['ros__parameters'].update(links=['merlin1>merlin_pd'],
                                                   cameras=['merlin_pd'], duration=40.0)
    sim = d['/**/sim']['ros__parameters']
    sim['robots'] = ['merlin1', 'merlin_pd']
    del sim['merlin_p'], d['/merlin_p/follower'], d['/merlin_p/camera']
    d['/**/leader']['ros__parameters'] = {
        'path': 'circle', 'v': 0.3, 'beta': 0.5, 't_start': 2.0}
    d['/**/camera']['ros__parameters'].update(fov=math.radians(40.0), dropout=0.0)
    scn = S.load(write(tmp_path, d))
    res = offline.simulate(scn)
    st = res.status['merlin_pd']
    lost = [k for k, s in enumerate(st) if s == 'target_lost']
    assert lost, st
    first = lost[0]
    assert 'ok' in st[first:], 'tracking never resumed'
    back = st.index('ok', first)
    assert 'target_lost' in st[back:]                     # and it is lost again on the circle
    # the robot stands still from the step after the stop until tracking resumes
    v = res.states['merlin_pd'][:, 3]
    assert all(v[k] == 0.0 for k in range(first + 1, back + 1)), v[first:back + 1]
    assert res.counts['merlin_pd']['frames_no_target'] > 0
    assert res.counts['merlin_pd']['camera_out_of_fov'] > 0


@pytest.mark.parametrize('change, words', [
    (lambda d: d['/merlin_pd/follower']['ros__parameters'].update(delay_max=0.5),
     ["merlin_pd: the camera's worst delay 0.6 s", 'delay_max = 0.5 s']),
    (lambda d: d['/merlin_p/follower']['ros__parameters'].update(mode='uncompensated'),
     ["merlin_p: mode = 'uncompensated' with source = 'relative'"]),
    (lambda d: d['/**/follower']['ros__parameters'].update(source='leader'),
     ['merlin_p: is in merlin_scenario.cameras, so its follower needs source: relative']),
    (lambda d: d['merlin_scenario']['ros__parameters'].update(cameras=['merlin_p']),
     ['merlin_pd: has source: relative but no camera']),
    (lambda d: d['merlin_scenario']['ros__parameters'].update(
        cameras=['merlin_p', 'merlin_pd', 'merlin1']), ["cameras: 'merlin1' is not a follower"]),
    (lambda d: d['/**/camera']['ros__parameters'].update(fov_deg=70),
     ["unknown parameter 'fov_deg' (did you mean 'fov'?)"]),
    (lambda d: d['/merlin_p/camera']['ros__parameters'].update(ts=0.2),
     ['merlin_p: camera ts = 0.2 s must equal the sim ts = 0.1 s']),
    (lambda d: d['/**/camera']['ros__parameters'].update(dropout=1.0),
     ['dropout = 1.0 must lie in [0, 1)']),
    (lambda d: d['/**/follower']['ros__parameters'].update(target_speed='topic'),
     ['merlin_p: target_speed = topic needs its camera to publish target/twist']),
])
def test_bad_camera_links_are_refused_before_anything_starts(tmp_path, change, words):
    d = doc()
    change(d)
    path = write(tmp_path, d)
    with pytest.raises(S.ScenarioError) as exc:
        S.load(path)
    for w in words:
        assert w in str(exc.value), str(exc.value)
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', str(path), '--offline'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and words[0] in out.stderr, out.stderr


def test_node_specs_start_a_camera_per_camera_link():
    scn = S.load('visual_tracking')
    specs = S.node_specs(scn)
    cams = [s for s in specs if s.executable == 'camera']
    assert [(c.namespace, dict(c.remappings)) for c in cams] == [
        ('/merlin_p', {'target/odom': '/merlin1/odom'}),
        ('/merlin_pd', {'target/odom': '/merlin1/odom'})]
    assert not [s for s in specs if s.executable == 'delay_buffer']
    fol = [s for s in specs if s.executable == 'follower']
    assert all(dict(f.parameters).get('leader_acked') for f in fol)
    sim = dict(specs[0].parameters)
    # merlin1: monitor, leader node, two cameras; each follower: monitor, follower, camera
    assert sim['expect_subscribers'] == [4, 3, 3]
    composed = S.node_specs(scn, compose=1)
    assert any(s.executable == 'camera' for c in composed for s in c.arguments)
