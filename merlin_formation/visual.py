"""
Camera links of a scenario (Sec. 3.7.3): checks, node specs, and the camera's own statistics.

A scenario lists in ``merlin_scenario.cameras`` the followers that see
their leader (the *target*) only through a camera, with no communication.
Such a link has no delay buffer: a ``camera`` node in the follower's
namespace turns the sim's odometry of target and follower into late, noisy
relative poses (:mod:`merlin_formation.camera`), and the follower runs with
``source: relative`` (:mod:`merlin_formation.relative`).  Pure Python (no
rclpy): :mod:`merlin_formation.scenario`, the offline simulator and the
runner use it.
"""
import math

from merlin_formation import params as P
from merlin_formation.summary import summarize

import numpy as np


def camera_link(doc, follower, listed, cfg, node_params, ts=None):
    """
    Return the ``(CameraConfig, RelativeConfig)`` of a camera link, or ``ValueError``.

    ``listed``: the follower is in ``merlin_scenario.cameras``; ``cfg`` its
    validated :class:`~merlin_formation.control.FollowerConfig`.  Refuses a
    listed follower without ``source: relative`` and the reverse, and every
    check of :func:`merlin_formation.params.source_errors` with the camera's
    worst delay (rule 1's rounding included).
    """
    fparams = node_params(doc, f'/{follower}/follower')
    relative = P.relative_config(fparams)
    if listed and relative is None:
        raise ValueError('is in merlin_scenario.cameras, so its follower needs source: relative '
                         '(it has no leader odometry to read)')
    if not listed:
        raise ValueError('has source: relative but no camera: add it to '
                         'merlin_scenario.cameras')
    camera = P.camera_config(node_params(doc, f'/{follower}/camera'))
    if ts is not None and abs(camera.ts - ts) > 1e-12:
        raise ValueError(f'camera ts = {camera.ts} s must equal the sim ts = {ts} s '
                         '(one frame per step)')
    errors = P.source_errors(cfg, relative, camera.effective_max)
    twist = bool(node_params(doc, f'/{follower}/camera').get('publish_twist', False))
    if relative.target_speed == 'topic' and not twist:
        errors.append('target_speed = topic needs its camera to publish target/twist '
                      '(publish_twist: true)')
    if errors:
        raise ValueError('; '.join(errors))
    return camera, relative


def camera_specs(node_spec, follower, leader, step, lockstep):
    """Return the ``camera`` and ``follower`` node specs of one camera link."""
    return [node_spec('camera', 'camera', f'/{follower}',
                      remappings=(('target/odom', f'/{leader}/odom'),),
                      parameters=step, sim_time=not lockstep),
            node_spec('follower', 'follower', f'/{follower}',
                      parameters=step + ((('leader_acked', True),) if lockstep else ()),
                      sim_time=not lockstep)]


def camera_estimates(leader_t, rho, alpha, settle_time, rho_d, alpha_d):
    """
    Statistics of the camera's own estimates, beside the ground truth of the summary.

    Per step: the capture stamp of the frame the law used (``leader_stamp``)
    and the ``(rho, alpha)`` it used (for ``p``/``pd``, the camera's
    measurement of that frame).  Each frame counts once, at its capture time;
    frames captured before ``settle_time`` are left out.  Returns the keys
    of :func:`~merlin_formation.summary.summarize` (``samples`` = frames).
    """
    leader_t, rho, alpha = (np.asarray(a, dtype=float) for a in (leader_t, rho, alpha))
    ok = np.isfinite(leader_t) & np.isfinite(rho) & np.isfinite(alpha)
    stamps, first = np.unique(leader_t[ok], return_index=True)
    return summarize(stamps, rho[ok][first], alpha[ok][first], settle_time, rho_d, alpha_d)


def add_camera_estimates(summary, scn, bag):
    """Add ``camera`` statistics from a recording's ``formation`` reports to a run summary."""
    if not scn.cameras:
        return summary
    from merlin_formation.record import read_formation
    rows = read_formation(bag, list(scn.cameras), keys=('leader_stamp', 'rho', 'alpha'))
    for f, r in rows.items():
        if f in summary['followers']:
            c = scn.followers[f]
            summary['followers'][f]['camera'] = camera_estimates(
                r[:, 1], r[:, 2], r[:, 3], scn.settle_time, c.rho_d, c.alpha_d)
    return summary


def format_camera_table(followers):
    """Table 3.2's form for the followers that have camera estimates (rho m, alpha deg)."""
    lines = [f'{"follower":<12} {"truth rho [m]":>20} {"truth alpha [deg]":>20} '
             f'{"camera rho [m]":>20} {"camera alpha [deg]":>20}']
    for name, s in followers.items():
        c = s.get('camera')
        if c is None:
            continue
        cells = [f'{s["rho_mean"]:.4f} +- {s["rho_std"]:.4f}',
                 f'{math.degrees(s["alpha_mean"]):.2f} +- {math.degrees(s["alpha_std"]):.2f}',
                 f'{c["rho_mean"]:.4f} +- {c["rho_std"]:.4f}',
                 f'{math.degrees(c["alpha_mean"]):.2f} +- {math.degrees(c["alpha_std"]):.2f}']
        lines.append(f'{name:<12} ' + ' '.join(f'{x:>20}' for x in cells))
    return '\n'.join(lines)
