r"""
``target``: a virtual target that follows a schedule of phases (Sec. 5.5.2, 5.6).

Publishes ``odom`` (``nav_msgs/Odometry``: position ``c(t)``, heading along
the velocity, ``twist.linear`` = ``f_c(t)`` [m/s]) and ``radius``
(``geometry_msgs/Vector3Stamped``: x = desired radius ``r(t)`` [m], y =
``f_r(t)`` [m/s]).  The schedule is ``c0``, ``r0``, ``r_min`` and one entry
per phase in ``phase_t0``, ``phase_vx``, ``phase_vy``, ``phase_r_rate``.

    ros2 run merlin target --ros-args --params-file config/convoy_decentralized.yaml \\
        -r __ns:=/target

Without lockstep it publishes every ``ts`` of its clock (sim time with
``use_sim_time``).  With ``lockstep: true`` (set by ``merlin scenario``) it
is a source of the step protocol (docs/lockstep.md) that never makes a
step wait: it publishes the sample of ``t_0`` at start and, on the message
of step ``k`` on ``tick`` (an agent's odometry), the sample of ``t_{k+1}``
(the schedule is known ahead), so the agents find every step's target data
already there; its outputs are then reliable and transient local (late
readers get them).
"""
import math

from geometry_msgs.msg import Vector3Stamped
from merlin.ros_util import (declare_table, lockstep_qos, node_options, now_sec,
                             refuse_live_changes, run, sec_to_stamp, stamp_to_sec, StartupError)
from merlin.sim.lockstep import stamp_ns, step_ns
from merlin.sim.model import quaternion_z_w
from merlin_convoy import params as P
from merlin_convoy.sim import target_at
from nav_msgs.msg import Odometry
from rclpy.node import Node


class TargetNode(Node):

    def __init__(self, **kw):
        super().__init__('target', **kw)
        values = declare_table(self, P.TARGET)
        try:
            self.schedule = P.schedule(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        refuse_live_changes(self, 'target')
        self.odom = Odometry()
        self.odom.header.frame_id = 'odom'
        self.odom.child_frame_id = 'target'
        self.radius = Vector3Stamped()
        self.radius.header.frame_id = 'odom'
        self.newest = None
        self.published = 0
        lockstep = values['lockstep']
        qos = lockstep_qos() if lockstep else 10
        self.pub_odom = self.create_publisher(Odometry, 'odom', qos)
        self.pub_radius = self.create_publisher(Vector3Stamped, 'radius', qos)
        self.ts = values['ts']
        if lockstep:
            self.create_subscription(Odometry, 'tick', self.on_tick, 50)
            self.publish_step(0)
        else:
            self.create_timer(values['ts'], lambda: self.publish(now_sec(self)))
        starts = self.schedule.phase_starts()
        self.get_logger().info(f'{len(starts)} phases from t = {starts}, r0 '
                               f'{self.schedule.r0} m' + (', paced by tick' if lockstep else ''))

    def on_tick(self, msg):
        t_ns = stamp_ns(msg.header.stamp)
        if self.newest is not None and t_ns <= self.newest:
            return                    # a resent step
        self.newest = t_ns
        self.publish_step(int(round(t_ns / step_ns(1, self.ts))) + 1)

    def publish_step(self, k):
        """Publish the sample of step ``k``, stamped ``t_k`` as the sim stamps it."""
        stamp = self.odom.header.stamp
        stamp.sec, stamp.nanosec = divmod(step_ns(k, self.ts), 1_000_000_000)
        self.publish(stamp_to_sec(stamp), stamp)

    def publish(self, t, stamp=None):
        tg = target_at(self.schedule, t)
        for m in (self.odom, self.radius):
            if stamp is not None:
                sec, nanosec = stamp.sec, stamp.nanosec
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
            else:
                sec_to_stamp(t, m.header.stamp)
        p = self.odom.pose.pose
        p.position.x, p.position.y = tg.cx, tg.cy
        heading = math.atan2(tg.vy, tg.vx) if (tg.vx or tg.vy) else 0.0
        p.orientation.z, p.orientation.w = quaternion_z_w(heading)
        self.odom.twist.twist.linear.x, self.odom.twist.twist.linear.y = tg.vx, tg.vy
        self.radius.vector.x, self.radius.vector.y = tg.r, tg.r_rate
        self.pub_odom.publish(self.odom)
        self.pub_radius.publish(self.radius)
        self.published += 1

    def close(self):
        self.get_logger().info(f'counts: published={self.published}')


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [TargetNode(**node_options(argv))]


def main(args=None):
    return run(TargetNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
