r"""
``camera``: a simulated camera that sees the target's pose relative to its robot (3.7.3).

Subscribes ``target/odom`` (the target's odometry, remap it) and ``odom``
(its own robot's), pairs them by stamp and, for every step, captures a frame
with :class:`merlin_formation.camera.Camera` (field of view, range limits,
dropouts, noise and a processing delay drawn in ``[delay_min, delay_max]``
and rounded up to ``N * ts``; one seeded stream).  It publishes each frame
when its processing is done on ``target/pose``
(``geometry_msgs/PoseWithCovarianceStamped``): ``header.stamp`` = the
capture time (rule 4), ``header.frame_id`` = the robot's base frame
(``merlin_p/base_link``), the pose = the target's position and heading in
that frame, the covariance from the noise parameters (x, y, yaw; the other
entries 0).  A frame without the target has ``header.frame_id`` =
``no_target:<reason>`` (``out_of_fov``, ``out_of_range``) and a NaN pose, so
that the follower can stop and say why; a dropout publishes nothing.

With ``lockstep: true`` (set by ``merlin scenario``) it is a *source* of the
step protocol (docs/lockstep.md), like a delay buffer: when both inputs of
step ``k - 1`` have arrived it captures that step's frame, publishes every
frame due at ``t_k`` and acks step ``k`` on ``target/pose/lockstep_ack``
(``point.x`` = frames published so far, ``point.y`` = newest capture stamp
[s], ``point.z`` = frames lost to dropouts so far).

    ros2 run merlin camera --ros-args --params-file config/visual_tracking.yaml \
        -r __ns:=/merlin_pd -r target/odom:=/merlin1/odom
"""
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from merlin.ros_util import (declare_table, diag_array, diag_status, lockstep_qos, node_options,
                             now_sec, odom_to_state, refuse_live_changes, run, sec_to_stamp,
                             stamp_to_sec, StartupError, yaw_from_quaternion)
from merlin.sim.lockstep import ACK_SUFFIX, next_step_ns, stamp_ns, step_ns
from merlin_formation import params as P
from merlin_formation.camera import Camera, Frame
from merlin_formation.monitoring import frame_prefix
from nav_msgs.msg import Odometry
from rclpy.node import Node

#: ``header.frame_id`` prefix of a frame that holds no target.
NO_TARGET = 'no_target:'
#: Indices of x, y, yaw in the 6x6 row-major pose covariance (x, y, z, rot x, rot y, rot z).
_COV = (0, 1, 5)


def frame_to_msg(frame, msg, base_frame):
    """Fill ``PoseWithCovarianceStamped`` from a :class:`Frame`; return it."""
    sec_to_stamp(frame.t, msg.header.stamp)
    p = msg.pose.pose
    if frame.reason:
        msg.header.frame_id = NO_TARGET + frame.reason
        p.position.x = p.position.y = math.nan
        p.orientation.z, p.orientation.w = 0.0, 1.0
        msg.pose.covariance = [-1.0] + [0.0] * 35
        return msg
    msg.header.frame_id = base_frame
    p.position.x, p.position.y, p.position.z = float(frame.x), float(frame.y), 0.0
    p.orientation.x = p.orientation.y = 0.0
    p.orientation.z, p.orientation.w = math.sin(frame.yaw / 2.0), math.cos(frame.yaw / 2.0)
    cov = [0.0] * 36
    for i, a in enumerate(_COV):
        for j, b in enumerate(_COV):
            cov[6 * a + b] = float(frame.cov[3 * i + j])
    msg.pose.covariance = cov
    return msg


def frame_from_msg(msg):
    """``PoseWithCovarianceStamped`` -> :class:`Frame` (stamp = capture time)."""
    t = stamp_to_sec(msg.header.stamp)
    fid = msg.header.frame_id
    if fid.startswith(NO_TARGET):
        return Frame(t, t, fid[len(NO_TARGET):] or 'unknown')
    p = msg.pose.pose
    return Frame(t, t, '', p.position.x, p.position.y, yaw_from_quaternion(p.orientation))


class CameraNode(Node):

    def __init__(self, **kw):
        super().__init__('camera', **kw)
        values = declare_table(self, P.CAMERA)
        try:
            cfg = P.camera_config(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        self.cfg = cfg
        self.camera = Camera(cfg)
        self.base_frame = frame_prefix(values['frame_prefix'], self.get_namespace()) + 'base_link'
        self.lockstep = values['lockstep']
        self.pending = {}            # stamp [ns] -> {'target': state, 'own': state}
        self.newest_ns = None        # newest step captured [ns]
        self.newest_in = 0.0         # its time [s]
        self.visible = None          # reason of the last capture ('' = seen), for the log
        self.lock_counts = {'input_duplicates': 0, 'input_gaps': 0}
        self.msg = PoseWithCovarianceStamped()
        self.pub = self.create_publisher(PoseWithCovarianceStamped, 'target/pose',
                                         lockstep_qos() if self.lockstep else 50)
        self.twist_pub = None
        if values['publish_twist']:
            from geometry_msgs.msg import TwistStamped
            self.twist = TwistStamped()
            self.twists = 0
            self.twist_pub = self.create_publisher(TwistStamped, 'target/twist',
                                                   lockstep_qos() if self.lockstep else 50)
        self.create_subscription(Odometry, 'target/odom', lambda m: self.on_input('target', m),
                                 50)
        self.create_subscription(Odometry, 'odom', lambda m: self.on_input('own', m), 50)
        self.diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        refuse_live_changes(self, 'camera')
        if self.lockstep:
            self.ack = PointStamped()
            self.ack.header.frame_id = self.get_fully_qualified_name()
            self.ack_pub = self.create_publisher(
                PointStamped, self.resolve_topic_name('target/pose') + ACK_SUFFIX, lockstep_qos())
            if self.twist_pub is not None:
                self.twist_ack_pub = self.create_publisher(
                    PointStamped, self.resolve_topic_name('target/twist') + ACK_SUFFIX,
                    lockstep_qos())
            self.send_ack(step_ns(0, cfg.ts))       # step 0: nothing can be due yet
        else:
            self.create_timer(cfg.ts / 2.0, self.release)
        self.create_timer(1.0, self.report)
        self.get_logger().info(
            f'camera: delay {cfg.delay_min}-{cfg.delay_max} s (up to {cfg.effective_max:.3f} s '
            f'after rounding up to N*{cfg.ts} s), noise rho {cfg.noise_rho} m, alpha '
            f'{cfg.noise_alpha} rad, yaw {cfg.noise_yaw} rad, fov {math.degrees(cfg.fov):.1f} '
            f'deg, range {cfg.range_min}-{cfg.range_max} m, dropout {cfg.dropout}, seed '
            f'{cfg.seed}' + (', lockstep source' if self.lockstep else ''))

    def on_input(self, which, msg):
        t_ns = stamp_ns(msg.header.stamp)
        if self.newest_ns is not None and t_ns <= self.newest_ns:
            self.lock_counts['input_duplicates'] += 1      # the sim's resend of step 0
            return
        self.pending.setdefault(t_ns, {})[which] = odom_to_state(msg)
        while self.pending:
            first = min(self.pending)
            pair = self.pending[first]
            if len(pair) < 2:
                return
            del self.pending[first]
            self.capture(first, pair)

    def capture(self, t_ns, pair):
        """Capture the frame of step ``t_ns``; in lockstep release what is due next, then ack."""
        ts = self.cfg.ts
        if self.newest_ns is not None and t_ns != next_step_ns(self.newest_ns, ts):
            self.lock_counts['input_gaps'] += 1
            self.get_logger().error(f'input stamped {t_ns * 1e-9:.3f} s does not follow '
                                    f'{self.newest_ns * 1e-9:.3f} s: a step was lost')
        self.newest_ns = t_ns
        sec, nsec = divmod(t_ns, 1_000_000_000)
        t = sec + nsec * 1e-9                     # as every node reads a stamp [s]
        self.newest_in = t
        frame = self.camera.capture(t, pair['target']._replace(t=t), pair['own']._replace(t=t))
        if frame is not None and frame.reason != self.visible:
            if frame.reason:
                self.get_logger().warning(f'no target at t = {t:.2f} s: {frame.reason}')
            elif self.visible is not None:
                self.get_logger().info(f'target seen again at t = {t:.2f} s')
            self.visible = frame.reason
        if self.lockstep:
            nxt = next_step_ns(t_ns, ts)
            sec, nsec = divmod(nxt, 1_000_000_000)
            self.release(sec + nsec * 1e-9)
            self.send_ack(nxt)
        else:
            self.release()

    def release(self, now=None):
        now = max(now_sec(self), self.newest_in) if now is None else now
        for frame in self.camera.pop_due(now):
            if self.twist_pub is not None and frame.detected:
                sec_to_stamp(frame.t, self.twist.header.stamp)
                self.twist.header.frame_id = self.base_frame
                self.twist.twist.linear.x = float(frame.v)
                self.twist.twist.angular.z = float(frame.omega)
                self.twist_pub.publish(self.twist)
                self.twists += 1
            self.pub.publish(frame_to_msg(frame, self.msg, self.base_frame))

    def send_ack(self, t_ns):
        self.ack.header.stamp.sec, self.ack.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        c = self.camera.counts
        self.ack.point.x = float(c['released'])
        self.ack.point.y = float(self.newest_in)
        self.ack.point.z = float(c['dropped'])
        self.ack_pub.publish(self.ack)
        if self.twist_pub is not None:
            self.ack.point.x = float(self.twists)
            self.twist_ack_pub.publish(self.ack)

    def report(self):
        values = dict(self.camera.counts, pending=len(self.camera), **self.lock_counts)
        level = DiagnosticStatus.WARN if self.visible else DiagnosticStatus.OK
        text = f'no target: {self.visible}' if self.visible else 'tracking the target'
        self.diag.publish(diag_array(now_sec(self), [diag_status(
            self.get_fully_qualified_name(), level, text, values)]))

    def close(self):
        counts = dict(self.camera.counts, **self.lock_counts)
        self.get_logger().info('counts: ' + ', '.join(
            f'{k}={v}' for k, v in counts.items()) + f', pending={len(self.camera)}')


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [CameraNode(**node_options(argv))]


def main(args=None):
    return run(CameraNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
