"""
Parameter tables and pure validators for the formation nodes.

Each node declares exactly the parameters listed here (with description,
unit and range), and turns their values into a validated library object
with the converter below.  The scenario runner uses the same converters on
the YAML file, so a bad value is refused with the same message before any
process starts, and the defaults live in one place.
"""
import math

from merlin.sim.params import (  # noqa: F401 - the shared tables, re-exported
    build, check_ranges, defaults, LIMITS, limits_from, LOCKSTEP, merged, Param, SIM)
from merlin_formation.camera import CameraConfig
from merlin_formation.control import FollowerConfig, Gains, MODES
from merlin_formation.delay import DelayConfig
from merlin_formation.paths import LeaderPath, PATHS
from merlin_formation.relative import RelativeConfig, SPEED_SOURCES


#: The follower's monitoring outputs (issue 11, items 9-11): each is published at most once
#: per period of wall time [s] (0 = every control step), so that none costs a measurable share
#: of a lockstep run; TF only where tf2_msgs is importable (not on PyPI).
MONITORING = (
    Param('frame_prefix', '', 'prefix of the frame ids <prefix>/odom and <prefix>/base_link; '
          'empty = the namespace (merlin2/odom), "/" = none (odom)'),
    Param('values_period', 0.1, 'wall period of the numeric formation/values topic '
          '(Float64MultiArray, plottable); 0 = every step', 's', 0.0, 3600.0),
    Param('diagnostics_period', 1.0, 'wall period of the status on /diagnostics '
          '(named by the fully qualified node name); 0 = every step', 's', 0.0, 3600.0),
    Param('markers_period', 0.5, 'wall period of the formation markers on /formation_markers '
          '(visualization_msgs/MarkerArray: desired slot, link); 0 = every step', 's',
          0.0, 3600.0),
    Param('markers_frame', 'odom', "frame of the markers: the one frame of the leader's and "
          "the own odometry, which the law compares (the sim's: odom)"),
    Param('tf_period', 0.1, 'wall period of the TF <prefix>/odom -> <prefix>/base_link '
          '(only where tf2_msgs is importable); 0 = every step', 's', 0.0, 3600.0),
)

SOURCES = ('leader', 'relative')
_R = RelativeConfig()
_F = FollowerConfig(rho_d=2.0, alpha_d=0.0, gains=Gains(0.6767, 0.6767, -0.1353, -0.1353))
FOLLOWER = LIMITS + (
    Param('rho_d', _F.rho_d, 'desired separation rho_d', 'm', 0.0, 100.0),
    Param('alpha_d', _F.alpha_d, 'desired bearing alpha_d of the leader', 'rad',
          -math.pi / 2, math.pi / 2),
    Param('mode', _F.mode, 'control law: uncompensated (3.9), p (3.11), pd (3.19) or '
          'predictor (leader predicted over the delay, then (3.3)-(3.4))', choices=MODES),
    Param('k_rho', _F.gains.k_rho, 'proportional gain k_rho', '1/s', 0.0, 100.0),
    Param('k_alpha', _F.gains.k_alpha, 'proportional gain k_alpha', '1/s', 0.0, 100.0),
    Param('d_rho', _F.gains.d_rho, 'derivative gain d_rho (pd mode)', None, -1.0, 1.0),
    Param('d_alpha', _F.gains.d_alpha, 'derivative gain d_alpha (pd mode)', None, -1.0, 1.0),
    Param('delay_max', _F.delay_max, 'delay bound T the gains must be stable for', 's',
          0.0, 10.0),
    Param('leader_timeout', _F.leader_timeout, 'leader data older than this stops the robot',
          's', 0.0, 60.0),
    Param('rho_min', _F.rho_min, 'closer than this to the leader stops the robot', 'm',
          0.0, 100.0),
    Param('own_timeout', 0.5, 'own odometry older than this (node clock) stops the robot',
          's', 0.0, 60.0),
    Param('future_tolerance', _F.future_tolerance, "a stamp later than the receiver's time "
          '(newest own odometry stamp or node clock) by more than this is rejected and counted; '
          'must cover one odometry period ts plus the clock offset between hosts', 's',
          0.0, 10.0),
    Param('stamp_offset', 0.0, 'fault injection (free run only): act as if this host clock '
          'were offset by this much (own odometry stamps and node clock shifted); 0 on robots',
          's', -5.0, 5.0),
    Param('leader_reports', False, "subscribe leader/formation, the leader's own formation "
          'report (when the leader is itself a follower), and stop while it says that the '
          'leader lost its data (status upstream_stopped); free run only: in lockstep the '
          'reports are counted and ignored'),
) + LOCKSTEP + (
    Param('leader_acked', False, 'lockstep: the leader data comes from a source that acks each '
          'step (a delay buffer, a camera); false = the leader odometry itself, stamped like '
          'the step'),
) + MONITORING + (
    Param('source', 'leader', "leader input: 'leader' = the leader's odometry on leader/odom; "
          "'relative' = the target's pose in the own base frame on target/pose "
          '(PoseWithCovarianceStamped, stamped at capture time, e.g. a camera; Sec. 3.7.3)',
          choices=SOURCES),
    Param('speed_window', _R.speed_window, 'source relative: baseline of the target speed '
          'estimator (arc through the newest and the oldest target pose within it)', 's',
          0.0, 10.0),
    Param('target_speed', _R.target_speed, "source relative: 'estimate' = from successive "
          "target poses and the own odometry (speed_window); 'topic' = from target/twist "
          '(TwistStamped stamped at capture time)', choices=SPEED_SOURCES),
)

_D = DelayConfig()
DELAY_BUFFER = (
    Param('delay_min', _D.delay_min, 'smallest drawn delay', 's', 0.0, 60.0),
    Param('delay_max', _D.delay_max, 'largest drawn delay (rounded up to N*ts, rule 1)', 's',
          0.0, 60.0),
    Param('hold_time', _D.hold_time, 'how long one drawn delay is held', 's', 0.0, 3600.0),
    Param('ts', _D.ts, 'sampling period Ts of rule 1', 's', 0.0, 10.0),
    Param('loss', _D.loss, 'probability of dropping a message', None, 0.0, 1.0),
    Param('seed', _D.seed, 'random seed of the delay and loss draws', None, 0, 2 ** 31 - 1),
    Param('max_pending', _D.max_pending, 'messages held at most; more are dropped and counted',
          None, 1, 10 ** 7),
) + LOCKSTEP

_C = CameraConfig()
CAMERA = (
    Param('delay_min', _C.delay_min, 'smallest processing delay, capture to result (drawn per '
          'frame)', 's', 0.0, 60.0),
    Param('delay_max', _C.delay_max, 'largest processing delay (rounded up to N*ts, rule 1)',
          's', 0.0, 60.0),
    Param('ts', _C.ts, 'sampling period Ts of rule 1 (the frame period)', 's', 0.0, 10.0),
    Param('noise_rho', _C.noise_rho, 'std of the range noise', 'm', 0.0, 10.0),
    Param('noise_alpha', _C.noise_alpha, 'std of the bearing noise', 'rad', 0.0, 3.2),
    Param('noise_yaw', _C.noise_yaw, 'std of the relative heading noise', 'rad', 0.0, 3.2),
    Param('fov', _C.fov, 'whole horizontal field of view, centred on the heading', 'rad',
          0.0, 2 * math.pi),
    Param('range_min', _C.range_min, 'nearest range at which the target is seen', 'm',
          0.0, 1000.0),
    Param('range_max', _C.range_max, 'farthest range at which the target is seen', 'm',
          0.0, 1000.0),
    Param('dropout', _C.dropout, 'probability that a frame is lost (no message)', None,
          0.0, 1.0),
    Param('seed', _C.seed, 'seed of the one stream of dropouts, delays and noise', None,
          0, 2 ** 31 - 1),
    Param('frame_prefix', '', 'prefix of the base frame id <prefix>base_link of the poses; '
          'empty = the namespace, "/" = none'),
    Param('publish_twist', False, "also publish the target's odometry twist at the capture "
          'time on target/twist (TwistStamped), with each detection'),
) + LOCKSTEP

_P = LeaderPath()
LEADER = LIMITS + (
    Param('path', _P.kind, 'predefined path', choices=PATHS + ('teleop',)),
    Param('v', _P.v, 'leader speed v_L', 'm/s', -50.0, 50.0),
    Param('beta', _P.beta, 'leader steering beta_L while turning', 'rad',
          -math.pi / 2, math.pi / 2),
    Param('t_start', _P.t_start, 'stand still until this time', 's', 0.0, 1e6),
    Param('t_straight', _P.t_straight, 'first straight of straight_turn_straight', 's',
          0.0, 1e6),
    Param('turn_angle', _P.turn_angle, 'heading change of the turn', 'rad', -100.0, 100.0),
    Param('teleop_timeout', 0.5, 'teleop commands older than this are replaced by a stop',
          's', 0.0, 60.0),
)


MONITOR = (
    Param('robots', ['merlin1'], 'robot names whose odom topics are watched'),
    Param('links', [''], 'formation links as "leader>follower"'),
    Param('settle_time', 20.0, 'statistics start after this time', 's', 0.0, 1e7),
    Param('summary_file', '', 'write the JSON summary here at exit (empty = no file)'),
    Param('duration', 0.0, "also write the summary as soon as every robot's odometry reached "
          'this sim time (0 = only at exit)', 's', 0.0, 1e7),
    Param('period', 1.0, 'table print period (wall clock)', 's', 0.0, 3600.0),
    Param('ts', 0.1, 'sampling period Ts of the watched robots', 's', 0.001, 10.0),
) + LOCKSTEP


def follower_config(values):
    """Return the validated :class:`FollowerConfig` of parameter values (or ``ValueError``)."""
    def make(m):
        return FollowerConfig(
            rho_d=float(m['rho_d']), alpha_d=float(m['alpha_d']),
            gains=Gains(float(m['k_rho']), float(m['k_alpha']),
                        float(m['d_rho']), float(m['d_alpha'])),
            mode=m['mode'], limits=limits_from(m), delay_max=float(m['delay_max']),
            leader_timeout=float(m['leader_timeout']), rho_min=float(m['rho_min']),
            future_tolerance=float(m['future_tolerance']))
    return build(FOLLOWER, values, make)


def delay_config(values):
    """Return the validated :class:`DelayConfig` of parameter values (or ``ValueError``)."""
    return build(DELAY_BUFFER, values, lambda m: DelayConfig(
        float(m['delay_min']), float(m['delay_max']), float(m['hold_time']), float(m['ts']),
        float(m['loss']), int(m['seed']), int(m['max_pending'])))


def camera_config(values):
    """Return the validated :class:`CameraConfig` of parameter values (or ``ValueError``)."""
    return build(CAMERA, values, lambda m: CameraConfig(
        float(m['delay_min']), float(m['delay_max']), float(m['ts']), float(m['noise_rho']),
        float(m['noise_alpha']), float(m['noise_yaw']), float(m['fov']),
        float(m['range_min']), float(m['range_max']), float(m['dropout']), int(m['seed'])))


def relative_config(values):
    """Return the :class:`RelativeConfig` of a ``source: relative`` follower, else ``None``."""
    m = merged(FOLLOWER, values)
    errors = check_ranges(FOLLOWER, {k: m[k] for k in ('source', 'speed_window',
                                                       'target_speed')})
    if errors:
        raise ValueError('; '.join(errors))
    if m['source'] != 'relative':
        return None
    return RelativeConfig(float(m['speed_window']), m['target_speed'])


def source_errors(cfg, relative, camera_delay=None):
    """
    Start-up checks of ``source: relative`` beyond :func:`gain_errors` (docs/modes.md).

    ``relative`` is the follower's :class:`RelativeConfig` (``None``: source
    leader, nothing to check); ``camera_delay`` the largest delay [s] of its
    camera after rule 1's rounding, when known (``merlin scenario``).  A
    relative pose gives the compensated outputs (3.10) directly, so ``p``
    and ``pd`` are certified by (3.15)/(3.23) for ``delay_max``, which must
    bound the worst capture-to-command delay; refused: ``delay_max = 0``
    (a frame is at least one period old, rule 1), a camera whose worst delay
    exceeds ``delay_max``, and mode ``uncompensated``, whose loop (3.9)
    would compare the target placed at the capture time with the current own
    pose, the inconsistency a relative pose does not have, and which no
    region certifies.
    """
    if relative is None:
        return []
    errors = []
    if cfg.mode == 'uncompensated':
        errors.append("mode = 'uncompensated' with source = 'relative': a relative pose gives "
                      'the compensated outputs (3.10) directly; use p, pd or predictor')
    if not cfg.delay_max > 0.0:
        errors.append(f'delay_max = {cfg.delay_max} s with source = relative: a camera frame '
                      'is at least one period old (rule 1); set the worst capture-to-command '
                      'delay')
    if camera_delay is not None and camera_delay > cfg.delay_max + 1e-9:
        errors.append(f"the camera's worst delay {camera_delay:g} s (delay_max rounded up to "
                      f'N*ts, rule 1) exceeds the follower delay_max = {cfg.delay_max} s that '
                      'its gains are certified for')
    return errors


def leader_path(values):
    """Return the validated :class:`LeaderPath` (``None`` for teleop) of parameter values."""
    def make(m):
        if m['path'] == 'teleop':
            limits_from(m)
            return None
        return LeaderPath(m['path'], float(m['v']), float(m['beta']), float(m['t_start']),
                          float(m['t_straight']), float(m['turn_angle']), float(m['wheelbase']))
    return build(LEADER, values, make)


#: Appended to every gain check of mode ``uncompensated`` (issue 11, item 19).
UNCOMPENSATED_NOTE = ('; mode uncompensated: its loop (3.9) has no delay, so this (3.15) '
                      'check for delay_max is conservative')


def certified_text(cfg):
    """
    Return what the follower's start log says its gains were checked for.

    See :func:`gain_errors`.
    """
    if cfg.mode == 'predictor':
        return 'certified for any delay (the predictor loop has no delay: (3.3))'
    if cfg.mode == 'uncompensated':
        return (f'checked against (3.15) for delays up to {cfg.delay_max} s (conservative: '
                'the loop (3.9) has no delay)')
    return f'certified for delays up to {cfg.delay_max} s'


def gain_errors(cfg):
    """
    Thm 3.1/3.2 checks of a follower's gains for its ``delay_max``.

    Returns ``(errors, warnings, checks)``: errors name the value and the
    bound of Eq. (3.15)/(3.23); warnings flag stable but oscillatory gains.
    Mode ``predictor`` closes the loop on the current own state and the
    predicted leader, so its feedback path has no delay: the check is (3.3)
    without delay (``k > 0``, root ``-k``) for any ``delay_max``; the delay
    only enters as the prediction error (zero for constant leader inputs).
    Mode ``uncompensated`` is checked against (3.15) for ``delay_max`` too,
    though its loop (3.9) closes on the current own state and has no delay
    either; every message says so: the check is conservative there.
    """
    from dataclasses import replace

    from merlin_formation.gains import check_gain
    g = cfg.gains
    pd = cfg.mode == 'pd'
    T = 0.0 if cfg.mode == 'predictor' else cfg.delay_max
    checks = [check_gain('rho', g.k_rho, g.d_rho if pd else 0.0, T),
              check_gain('alpha', g.k_alpha, g.d_alpha if pd else 0.0, T)]
    if cfg.mode == 'uncompensated':
        checks = [replace(c, message=c.message + UNCOMPENSATED_NOTE) for c in checks]
    errors = [c.message for c in checks if not c.stable]
    warnings = [c.message for c in checks if c.stable and c.oscillatory]
    return errors, warnings, checks
