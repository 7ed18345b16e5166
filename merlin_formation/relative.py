"""
Follower input ``source: relative``: the target's pose in the follower's own frame (3.7.3).

Without communication the follower sees its target (leader) only through a
camera: frames stamped with their capture time ``t_c`` holding the target's
pose ``(x, y, psi)`` in the follower's base frame, 0.4-0.6 s late.  The
delay-compensating law needs the outputs at ``t_c``, Eq. (3.10); a relative
pose gives them directly (there is no data inconsistency, Sec. 3.7.3):
``rho = hypot(x, y)``, ``alpha = atan2(y, x)``, ``phi = wrap(alpha - psi + pi)``.

:class:`RelativeTracker` turns each frame into a leader state in the
follower's odometry frame, with the follower's own pose at the capture time
``q_F(t_c)`` from its history (interpolated as for (3.10)):

    x_L = x_F + x cos(theta_F) - y sin(theta_F),
    y_L = y_F + x sin(theta_F) + y cos(theta_F),
    theta_L = wrap(theta_F + psi),

and feeds it to the same :class:`~merlin_formation.control.Follower` as
leader odometry.  The follower then compares it with ``q_F(t_c)``, the very
pose used to place it, so the law sees exactly the camera's
``(rho, alpha, phi)``; any mode works unchanged.

Rules 1-4 of 3.7 on the capture stamps: the camera rounds its delays up to
``N * Ts`` (rule 1); a frame whose capture stamp is not newer than the
newest frame's (detection or not) is dropped and counted (rule 2); the
newest is kept (rule 3); the delay is ``t - t_c`` from the stamps (rule 4).

**Target speed estimator** (the law (3.12) needs ``v_L``, the PD term and
the predictor also ``omega_L``): the constant-input arc
(:func:`~merlin_formation.control.estimate_twist`) between the newest
target pose in the odometry frame and the oldest one kept within
``speed_window`` seconds before it.  It is exact for a target on a line or
an arc and noiseless frames; a longer window averages the camera noise (the
noise of ``v`` falls like ``1 / speed_window``) and lags the target's
manoeuvres by about half the window.  With a single frame the speed is 0.

**Target speed from a topic** (``target_speed: topic``): the follower reads
``target/twist`` (``geometry_msgs/TwistStamped`` stamped with the capture
time of the frame it belongs to: ``linear.x = v_L``, ``angular.z = omega_L``),
e.g. a camera system's own estimate; the ``camera`` sim node publishes the
target's odometry twist there with ``publish_twist: true``.  A frame uses the
twist of its own capture stamp, else the newest older one (counted in
``twist_missing``), else 0.

**Losing the target**: a frame that says *no target* (out of the field of
view or of range) and is the newest frame stops the robot at once with
status ``target_lost`` and the reason; the next detection resumes
tracking.  Frames that never come (dropouts) leave the newest detection in
use until it is older than ``leader_timeout``: status ``stale``.
"""
from collections import deque
from dataclasses import dataclass
import math

from merlin_formation.control import Command, estimate_twist, future_stamp, receiver_time
from merlin_formation.model import check_finite, nonfinite_fields, State, wrap

#: ``Command.status`` when the newest frame holds no target.
TARGET_LOST = 'target_lost'
#: Plain words for the reasons a frame holds no target.
REASON_TEXT = {'out_of_fov': 'target out of the field of view',
               'out_of_range': 'target out of the camera range'}


#: Where the target speed comes from.
SPEED_SOURCES = ('estimate', 'topic')


@dataclass(frozen=True)
class RelativeConfig:
    """``speed_window`` [s]: estimator baseline, ``> 0``; ``target_speed``: its source."""

    speed_window: float = 1.0
    target_speed: str = 'estimate'

    def __post_init__(self):
        check_finite('speed_window', self.speed_window)
        if not 0.0 < self.speed_window <= 10.0:
            raise ValueError(f'speed_window = {self.speed_window} s must lie in (0, 10]')
        if self.target_speed not in SPEED_SOURCES:
            raise ValueError(f"target_speed = '{self.target_speed}' is not one of "
                             + ', '.join(SPEED_SOURCES))


def target_in_odom(own, x, y, yaw, t):
    """Target pose ``(x, y, yaw)`` in the base frame of ``own`` -> a State in its odom frame."""
    c, s = math.cos(own.theta), math.sin(own.theta)
    return State(t, own.x + x * c - y * s, own.y + x * s + y * c, wrap(own.theta + yaw))


def relative_outputs(x, y, yaw):
    """``(rho, alpha, phi)`` of Eq. (3.1) from a relative pose [m, m, rad]."""
    alpha = math.atan2(y, x)
    return math.hypot(x, y), alpha, wrap(alpha - yaw + math.pi)


class RelativeTracker:
    """
    A :class:`~merlin_formation.control.Follower` fed with camera frames.

    :meth:`on_frame` takes :class:`~merlin_formation.camera.Frame`-like
    objects (``t``, ``reason``, ``x``, ``y``, ``yaw``); :meth:`on_own` and
    :meth:`command` are the follower's.  Frame counters are added to the
    follower's ``counts``.
    """

    def __init__(self, follower, cfg=None):
        self.follower = follower
        self.cfg = cfg or RelativeConfig()
        self.newest_t = None            # capture stamp of the newest frame [s]
        self.lost = ''                  # reason of the newest frame, '' = it had the target
        self.poses = deque()            # recent target poses in the odom frame
        self.twists = deque()           # target/twist: (t, v, omega), increasing stamps
        follower.counts.update({'frames_received': 0, 'frames_dropped_old': 0,
                                'frames_no_target': 0, 'frames_no_history': 0,
                                'frames_nonfinite': 0, 'frames_future': 0,
                                'target_lost_steps': 0})
        if self.cfg.target_speed == 'topic':
            follower.counts.update({'twists_received': 0, 'twist_missing': 0,
                                    'twists_nonfinite': 0, 'twists_dropped_old': 0})

    @property
    def counts(self):
        return self.follower.counts

    @property
    def history(self):
        return self.follower.history

    @property
    def leader(self):
        return self.follower.leader

    def on_frame(self, frame, now=None, clock=None):
        """
        Apply rules 2-3 on the capture stamp; feed a detection to the law. ``True`` if used.

        Rejected and counted first: a non-finite stamp or detected pose
        (``frames_nonfinite``), a capture stamp beyond the receiver's time
        plus ``future_tolerance`` (``frames_future``; ``now``, ``clock``:
        the receiver's time, see :meth:`Follower.reject
        <merlin_formation.control.Follower.reject>`).
        """
        c = self.follower.counts
        c['frames_received'] += 1
        if nonfinite_fields(frame, ('t',) if frame.reason else ('t', 'x', 'y', 'yaw')):
            c['frames_nonfinite'] += 1
            return False
        own = self.follower.history.newest
        if future_stamp(frame.t, receiver_time(own.t if own is not None else None, now, clock),
                        self.follower.cfg.future_tolerance):
            c['frames_future'] += 1
            return False
        if self.newest_t is not None and frame.t <= self.newest_t:
            c['frames_dropped_old'] += 1                     # rule 2
            return False
        if frame.reason:
            c['frames_no_target'] += 1
            self.newest_t, self.lost = frame.t, frame.reason
            return False
        own = self.follower.history.at(frame.t)              # q_F(t_c), as for (3.10)
        if own is None:
            c['frames_no_history'] += 1
            return False
        self.newest_t, self.lost = frame.t, ''
        pose = target_in_odom(own, frame.x, frame.y, frame.yaw, frame.t)
        poses = self.poses
        poses.append(pose)
        while poses[0].t < pose.t - self.cfg.speed_window - 1e-9:
            poses.popleft()
        if self.cfg.target_speed == 'topic':
            v, omega = self._twist_at(frame.t)
        else:
            v, omega = estimate_twist(poses[0], pose) if len(poses) > 1 else (0.0, 0.0)
        return self.follower.on_leader(pose._replace(v=v, omega=omega))

    def on_twist(self, t, v, omega):
        """
        Store the target speed ``v`` [m/s], ``omega`` [rad/s] of capture stamp ``t`` [s].

        A non-finite value (``twists_nonfinite``) or a stamp not newer than
        the newest (``twists_dropped_old``) is dropped and counted.
        """
        c = self.follower.counts
        c['twists_received'] = c.get('twists_received', 0) + 1
        tw = self.twists
        if not all(math.isfinite(x) for x in (t, v, omega)):
            c['twists_nonfinite'] = c.get('twists_nonfinite', 0) + 1
            return
        if tw and t <= tw[-1][0]:
            c['twists_dropped_old'] = c.get('twists_dropped_old', 0) + 1
            return
        tw.append((t, v, omega))
        while tw[0][0] < t - self.follower.cfg.leader_timeout - 1.0:
            tw.popleft()

    def _twist_at(self, t):
        best = None
        for tw in self.twists:
            if tw[0] > t + 1e-9:
                break
            best = tw
        if best is None or abs(best[0] - t) > 1e-9:
            self.follower.counts['twist_missing'] += 1
        return (0.0, 0.0) if best is None else best[1:]

    def on_own(self, state, now=None, clock=None):
        """Feed the own odometry to the follower (see its :meth:`on_own`)."""
        return self.follower.on_own(state, now, clock)

    def command(self, now=None):
        """Return the follower's command, or a stop with status ``target_lost``."""
        if self.lost:
            f = self.follower
            f.counts['steps'] += 1
            f.counts['stopped_steps'] += 1
            f.counts['target_lost_steps'] += 1
            own = f.history.newest
            t = now if now is not None else (own.t if own is not None else math.nan)
            return Command(t, 0.0, 0.0, 0.0, TARGET_LOST, delay=t - self.newest_t)
        return self.follower.command(now)
