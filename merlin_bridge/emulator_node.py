"""
``robot_emulator``: a MERLIN robot in software, speaking protocol v2.

Over UDP, a serial device, or a new pty (``transport: pty``; its path is
logged and published in the diagnostics as ``device``).  It samples the
robot model (:class:`merlin_bridge.emulator.RobotModel`: Eq. (2.20) with
the limits (3.5), stop on link loss as MOS does, emergency stop) at
``rate`` (10 Hz) and sends each sample as a STATE frame; it applies COMMAND,
HEARTBEAT and ESTOP frames from the station on arrival.  With the
``bridge`` node this is the hardware-in-the-loop path: follower -> bridge
-> UDP -> robot_emulator -> UDP -> bridge -> odom.

Diagnostics (``/diagnostics``) carry the local address or device, the
link state and the counters.  See ``docs/bridge.md``.
"""
from merlin.ros_util import now_sec, run
from merlin_bridge import params
from merlin_bridge.emulator import RobotModel
from merlin_bridge.protocol import LinkMonitor, StateFrame, to_us
from merlin_bridge.ros_link import Endpoint

from rclpy.node import Node


class EmulatorNode(Node):
    """ROS adapter of :class:`~merlin_bridge.emulator.RobotModel` and the v1 codec."""

    def __init__(self):
        super().__init__('robot_emulator')
        self.end = Endpoint(self, params.EMULATOR, params.EMULATOR_CHOICES,
                            params.EMULATOR_RUNTIME, params.check_emulator, self._apply,
                            from_robot=False, types=RobotModel.TAKES)
        p = self.params = self.end.params
        self.rx, self.tx, self.transport = self.end.rx, self.end.tx, self.end.transport
        self.model = RobotModel(params.limits_from(p.values), p['link_timeout'], now_sec(self),
                                p['x0'], p['y0'], p['theta0'])
        self.counts = {'states_sent': 0, 'states_not_sent': 0}
        self._losses_logged = 0
        self.create_timer(1.0 / p['rate'], self._on_sample)
        self.end.start(self._on_frame, self._publish_diagnostics)
        self.get_logger().info(f'emulated {self.end.describe()}')

    def _apply(self, values):
        self.model.link.timeout = values['link_timeout']
        self.end.link.timeout = values['link_timeout']

    def _endpoint(self):
        device = getattr(self.transport, 'device', None)
        if device is not None:
            return device
        host, port = self.transport.local_address
        return f'{host}:{port}'

    def _on_frame(self, frame, now):
        self.model.on_frame(frame, now)     # only the types of RobotModel.TAKES get here

    def _on_sample(self):
        now = now_sec(self)
        sample = self.model.sample(now)
        losses = self.model.counts['link_losses']
        if losses > self._losses_logged:
            self._losses_logged = losses
            self.get_logger().warning(
                f'link lost at t = {self.model.link.last + self.model.link.timeout:.3f} s: no '
                f'valid frame from the station for link_timeout = {self.model.link.timeout} s; '
                f'stopped (link losses: {losses})')
        s = sample.state
        data = self.tx.pack(StateFrame, to_us(s.t), s.x, s.y, s.theta, s.v, sample.beta,
                            s.omega, sample.flags)
        self.counts['states_sent' if self.transport.send(data) else 'states_not_sent'] += 1

    def _publish_diagnostics(self):
        now = now_sec(self)
        model = self.model
        values = {'endpoint': self._endpoint()}
        values.update(self.counts)
        values.update(model.counts)
        values.update({'x': model.state.x, 'y': model.state.y, 'theta': model.state.theta,
                       'v': model.v, 'beta': model.beta, 'estop': model.estop})
        link = model.link.state(now)
        level = 'ok' if link == LinkMonitor.UP and not model.estop else 'warn'
        message = f'link {link}' + ('; emergency stop engaged' if model.estop else '')
        name = f'{self.get_fully_qualified_name()}: emulated MERLIN robot {self.rx.robot_id}'
        self.end.publish_status(name, level, message, model.link, now, values)

    def close(self):
        end = getattr(self, 'end', None)
        if end is not None:
            end.close()


def main(args=None):
    return run(EmulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
