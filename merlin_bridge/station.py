"""
Control-station side of a MERLIN link, as pure functions and small state machines.

The ``bridge`` node is a thin adapter around :class:`Station`: ``cmd_vel``
samples go in, COMMAND / stop / HEARTBEAT decisions come out.  No ROS, no
sockets: everything here runs in a unit test with plain numbers (times in
seconds on the node's clock).
"""
import math
from typing import NamedTuple

from merlin.sim.model import saturate, steering_from_yaw_rate
from merlin_bridge.protocol import CommandFlags


class Command(NamedTuple):
    """What goes into a COMMAND frame: ``v`` [m/s], ``beta`` [rad], ``flags``."""

    v: float
    beta: float
    flags: int


STOP, HEARTBEAT, ESTOP = 'stop', 'heartbeat', 'estop'


class Station:
    """
    cmd_vel -> COMMAND conversion, stamp-age check, watchdog and heartbeat timing.

    Parameters
    ----------
    limits : merlin.sim.model.Limits
        Wheelbase ``l`` and the actuator limits (3.5).
    cmd_timeout : float
        [s] after the last accepted ``cmd_vel``, the watchdog sends stops.
    max_cmd_age : float
        [s] a ``cmd_vel`` whose stamp is further than this from the clock
        (in either direction) is refused.
    heartbeat_period : float
        [s] a HEARTBEAT goes out when nothing else was sent for this long.
    v_eps : float
        [m/s] below this speed the steering angle is not observable from
        the yaw rate and the last one is kept.

    """

    def __init__(self, limits, cmd_timeout, max_cmd_age, heartbeat_period, v_eps=1e-3):
        self.limits = limits
        self.cmd_timeout = cmd_timeout
        self.max_cmd_age = max_cmd_age
        self.heartbeat_period = heartbeat_period
        self.v_eps = v_eps
        self.beta_last = 0.0
        self.last_cmd = None         # clock time of the last accepted cmd_vel
        self.last_tx = None          # clock time of the last frame sent
        self.watchdog_active = True  # no fresh command: the robot is held stopped
        self.estop = False           # the operator's emergency stop is engaged
        self.counts = {'cmd_received': 0, 'cmd_stale': 0, 'cmd_non_finite': 0,
                       'cmd_clamped': 0, 'cmd_during_estop': 0, 'watchdog_stops': 0}
        #: what the last call wants logged (a refusal, a watchdog trip), else None
        self.notice = None

    def on_cmd(self, now, stamp, v, omega):
        """
        Take a ``cmd_vel`` sample: return the :class:`Command` to send, or ``None`` if refused.

        ``beta = atan(l omega / v)`` (Eq. (2.20) inverted), the last ``beta``
        kept at ``|v| < v_eps``; then both clamped to (3.5).  A non-finite
        ``v`` or ``omega`` gives a stop rather than silence; none goes out
        while the emergency stop is engaged.  Refusals are
        counted and described in :attr:`notice`.
        """
        self.counts['cmd_received'] += 1
        self.notice = None
        age = now - stamp
        if not abs(age) <= self.max_cmd_age:
            self.counts['cmd_stale'] += 1
            self.notice = (f'cmd_vel refused: stamp {stamp:.6f} s is {age:+.6f} s from '
                           f'the clock ({now:.6f} s), beyond max_cmd_age = '
                           f'{self.max_cmd_age} s')
            return None
        self.last_cmd = now
        self.watchdog_active = False
        if self.estop:
            self.counts['cmd_during_estop'] += 1
            self.notice = 'cmd_vel refused: the emergency stop is engaged'
            return None
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.counts['cmd_non_finite'] += 1
            self.notice = (f'cmd_vel linear.x = {v!r}, angular.z = {omega!r} is not '
                           f'finite: sending a stop')
            return Command(0.0, self.beta_last, 0)
        beta = steering_from_yaw_rate(v, omega, self.limits.wheelbase, self.beta_last,
                                      self.v_eps)
        v_sat, beta_sat = saturate(v, beta, self.limits)
        flags = 0
        if v_sat != v or beta_sat != beta:
            flags = int(CommandFlags.CLAMPED)
            self.counts['cmd_clamped'] += 1
        self.beta_last = beta_sat
        return Command(v_sat, beta_sat, flags)

    def tick(self, now):
        """
        Periodic check: :data:`ESTOP`, :data:`STOP`, :data:`HEARTBEAT` or ``None``.

        While the emergency stop is engaged, it is repeated on every tick.
        While no fresh ``cmd_vel`` is there (none yet, or the newest older
        than ``cmd_timeout``) a stop goes out on every tick, so that one lost
        datagram cannot leave the robot driving.  Otherwise a heartbeat goes
        out when nothing was sent for ``heartbeat_period``; ``None`` means
        nothing to send.
        """
        self.notice = None
        if self.last_cmd is not None and now - self.last_cmd > self.cmd_timeout:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.counts['watchdog_stops'] += 1
                self.notice = (f'watchdog: no cmd_vel for {now - self.last_cmd:.3f} s '
                               f'> cmd_timeout = {self.cmd_timeout} s: stopping the robot')
        if self.estop:
            return ESTOP
        if self.watchdog_active:
            return STOP
        if self.last_tx is None or now - self.last_tx >= self.heartbeat_period:
            return HEARTBEAT
        return None

    def stop_command(self):
        """Return the watchdog's stop: ``v = 0``, steering held."""
        return Command(0.0, self.beta_last, int(CommandFlags.WATCHDOG))

    def sent(self, now):
        """Record that a frame went out at ``now``."""
        self.last_tx = now
