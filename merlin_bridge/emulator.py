"""
A MERLIN robot in software: the model behind the ``robot_emulator`` node.

Pure (no ROS, no sockets).  The robot follows the car-like kinematics
(2.20) exactly between events (:func:`merlin.sim.model.step` is
closed-form for held inputs), applies every command on arrival, clamped to
the actuator limits (3.5), and behaves like MOS on the safety side:

* link loss: when no valid frame came from the station for
  ``link_timeout`` [s], the robot stops (the stop takes effect at the
  instant the timeout runs out) and forgets the last command, so it does
  not drive off again when the link comes back;
* emergency stop: an ESTOP frame with ``engage = 1`` stops it and makes it
  ignore commands until an ESTOP with ``engage = 0``.

The node samples :meth:`RobotModel.sample` at 10 Hz and sends each sample
as a STATE frame.
"""
from typing import NamedTuple

from merlin.sim.model import saturate, State, step, yaw_rate
from merlin_bridge.protocol import (CommandFrame, EstopFrame, HeartbeatFrame, LinkMonitor,
                                    StateFlags)


class Sample(NamedTuple):
    """One STATE sample: the pose at ``state.t``, the current inputs and the flags."""

    state: State          # t [s], x, y [m], theta [rad], v [m/s], omega [rad/s]
    beta: float           # steering angle [rad]
    flags: int            # StateFlags


class RobotModel:
    """
    Kinematics (2.20) with actuator limits (3.5), link-loss stop and e-stop.

    Parameters
    ----------
    limits : merlin.sim.model.Limits
    link_timeout : float
        [s] see the module docstring.
    t0 : float
        [s] clock time of the initial state.
    x, y, theta : float
        Initial pose [m, m, rad].

    """

    def __init__(self, limits, link_timeout, t0, x=0.0, y=0.0, theta=0.0):
        self.limits = limits
        self.link = LinkMonitor(link_timeout)
        self.state = State(t0, x, y, theta, 0.0, 0.0)
        self.v = 0.0             # speed being applied [m/s]
        self.beta = 0.0          # steering angle being applied [rad]
        self.estop = False
        self.saturated = False
        self._link_up = False
        self.counts = {'commands': 0, 'commands_clamped': 0, 'commands_ignored_estop': 0,
                       'link_losses': 0, 'estops': 0}

    def _drive(self, until):
        if until > self.state.t:
            self.state = step(self.state, self.v, self.beta, until - self.state.t,
                              self.limits.wheelbase)

    def advance(self, now):
        """Move the robot to clock time ``now`` (stopping it on link loss on the way)."""
        if self._link_up and self.link.state(now) != LinkMonitor.UP:
            lost_at = self.link.last + self.link.timeout
            self._drive(lost_at)
            self._link_up = False
            self.v = 0.0
            self.counts['link_losses'] += 1
        self._drive(now)

    def _frame_from_station(self, now):
        self.advance(now)
        self.link.seen(now)
        self._link_up = True

    def command(self, now, v, beta):
        """Take a COMMAND frame that arrived at ``now``: apply ``(v, beta)`` clamped to (3.5)."""
        self._frame_from_station(now)
        self.counts['commands'] += 1
        if self.estop:
            self.counts['commands_ignored_estop'] += 1
            return
        self.v, self.beta = saturate(v, beta, self.limits)
        self.saturated = (self.v, self.beta) != (v, beta)
        self.counts['commands_clamped'] += self.saturated

    def heartbeat(self, now):
        """Take a HEARTBEAT: the link is alive; the inputs do not change."""
        self._frame_from_station(now)

    def emergency_stop(self, now, engage):
        """Take an ESTOP frame: engage (stop and ignore commands) or release."""
        self._frame_from_station(now)
        if engage and not self.estop:
            self.counts['estops'] += 1
        self.estop = bool(engage)
        self.v = 0.0

    #: the frame types a robot takes from the station
    TAKES = (CommandFrame, HeartbeatFrame, EstopFrame)

    def on_frame(self, frame, now):
        """Apply an accepted frame from the station (type dispatch of the node)."""
        kind = type(frame)
        if kind is CommandFrame:
            self.command(now, frame.v, frame.beta)
        elif kind is HeartbeatFrame:
            self.heartbeat(now)
        elif kind is EstopFrame:
            self.emergency_stop(now, frame.engage)
        else:
            raise TypeError(f'a robot does not take {kind.__name__}')

    def sample(self, now):
        """Advance to ``now`` and return the :class:`Sample` a STATE frame carries."""
        self.advance(now)
        flags = 0
        if self.estop:
            flags |= StateFlags.ESTOP
        if self.link.state(now) != LinkMonitor.UP:
            flags |= StateFlags.LINK_LOSS
        if self.saturated:
            flags |= StateFlags.SATURATED
        omega = yaw_rate(self.v, self.beta, self.limits.wheelbase)
        return Sample(self.state._replace(v=self.v, omega=omega), self.beta, int(flags))
