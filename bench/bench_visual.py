"""
Camera tracking of Sec. 3.7.3 (Figs. 3.21/3.22, Table 3.2): P against PD, offline.

Runs ``config/visual_tracking.yaml`` in the offline simulator (the very
result ``merlin scenario visual_tracking`` reproduces over DDS) and prints:

1. the table in the form of Table 3.2 for both followers: ground truth
   ``rho``, ``alpha`` (mean +- std after the settle time of 10 s) and the
   camera's own estimates beside them;
2. P's and PD's rho std for ``--seeds`` pairs of camera seeds (the file's
   pair is 1, 2), with the ratio;
3. the same run without noise and dropouts, and with camera delays of
   0.8-1.0 s (``delay_max`` of the followers 1.0 s), to show where P's
   oscillation is and is not visible; with the target speed from the
   camera's noise-free ``target/twist``; and with ``merlin_pd`` in mode
   ``predictor`` (its PD columns are then the predictor's).  Nothing else
   is changed.

    .venv/bin/python bench/bench_visual.py [--seeds N]
"""
import argparse
import math
import os
from pathlib import Path
import sys
import tempfile

from merlin_formation import offline
from merlin_formation import scenario as S
from merlin_formation.visual import format_camera_table
import yaml


def run(base, cam=None, fol=None):
    doc = yaml.safe_load(yaml.safe_dump(base))
    for key, extra in (('/**/camera', cam), ('/**/follower', fol)):
        doc[key]['ros__parameters'].update(extra or {})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'visual_tracking.yaml'
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        scn = S.load(path)
    return scn, offline.simulate(scn).summary(scn)['followers']


def row(name, s):
    p, d = s['merlin_p'], s['merlin_pd']

    def cell(f):
        return (f'{f["rho_mean"]:.4f} +- {f["rho_std"]:.4f} | '
                f'{math.degrees(f["alpha_mean"]):.2f} +- {math.degrees(f["alpha_std"]):.2f}')
    return f'| {name} | {cell(p)} | {cell(d)} | {p["rho_std"] / d["rho_std"]:.2f} |'


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=5, help='camera seed pairs (default 5)')
    a = ap.parse_args()
    base = yaml.safe_load(S.resolve('visual_tracking').read_text())
    cam = base['/**/camera']['ros__parameters']
    print(f'{os.cpu_count()} cores, load average '
          + ', '.join(f'{x:.2f}' for x in os.getloadavg()))
    print(f'camera noise (std): rho {cam["noise_rho"]} m, alpha '
          f'{math.degrees(cam["noise_alpha"]):.2f} deg, heading '
          f'{math.degrees(cam["noise_yaw"]):.2f} deg; dropout {cam["dropout"]}; delay '
          f'{cam["delay_min"]}-{cam["delay_max"]} s; fov {math.degrees(cam["fov"]):.0f} deg')
    scn, s = run(base)
    print(f'\nTable 3.2 form, t >= {scn.settle_time:g} s (truth from the sim, camera = the '
          'frames the law used)')
    print(format_camera_table(s))
    print('\n| run | P rho [m] | P alpha [deg] | PD rho [m] | PD alpha [deg] | P/PD rho std |')
    print('|---|---|---|---|---|---|')
    for i in range(a.seeds):
        seeds = (2 * i + 1, 2 * i + 2)
        doc = yaml.safe_load(yaml.safe_dump(base))
        for f, seed in zip(('merlin_p', 'merlin_pd'), seeds):
            doc[f'/{f}/camera']['ros__parameters']['seed'] = seed
        print(row(f'stated noise, seeds {seeds[0]}/{seeds[1]}', run(doc)[1]))
    clean = {'noise_rho': 0.0, 'noise_alpha': 0.0, 'noise_yaw': 0.0, 'dropout': 0.0}
    print(row('no noise, no dropouts', run(base, clean)[1]))
    print(row('stated noise, delay 0.8-1.0 s', run(
        base, {'delay_min': 0.8, 'delay_max': 1.0}, {'delay_max': 1.0, 'leader_timeout': 2.0})[1]))
    print(row('stated noise, target speed from target/twist (noise-free)', run(
        base, {'publish_twist': True}, {'target_speed': 'topic'})[1]))
    d = yaml.safe_load(yaml.safe_dump(base))
    d['/merlin_pd/follower']['ros__parameters']['mode'] = 'predictor'
    print(row('stated noise, merlin_pd in mode predictor (k = 1.5)', run(d)[1]))
    return 0


if __name__ == '__main__':
    sys.exit(main())
