"""
In-process recorder of the scenario runner: every scenario topic to MCAP.

Subscriptions take the serialized CDR bytes (``raw=True``) and hand them to
:class:`merlin_formation.record.BagWriter` unchanged, stamped with sim time.
It also follows ``/clock`` for the runner's progress and real-time factor;
without a bag that is all it subscribes to.
"""
import struct
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped

from merlin.lockstep import OBSERVED_TOPIC, ObserverProgress
from merlin.ros_util import stamp_to_sec

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

#: Every recorded message starts with a stamp (a ``std_msgs/Header`` or, for
#: ``/clock``, a ``builtin_interfaces/Time``) right after the 4-byte CDR
#: encapsulation header.
_STAMP = struct.Struct('<iI')


def scenario_topics(scn):
    """``[(topic, type, ros type name)]`` of everything a scenario run publishes."""
    out = [('/clock', Clock, 'rosgraph_msgs/msg/Clock'),
           ('/diagnostics', DiagnosticArray, 'diagnostic_msgs/msg/DiagnosticArray')]
    for r in scn.robots:
        out.append((f'/{r}/odom', Odometry, 'nav_msgs/msg/Odometry'))
        out.append((f'/{r}/cmd_vel', TwistStamped, 'geometry_msgs/msg/TwistStamped'))
    for lk in scn.links:
        if lk.delay is not None:
            out.append((f'/{lk.follower}/leader/odom', Odometry, 'nav_msgs/msg/Odometry'))
        out.append((f'/{lk.follower}/formation', DiagnosticArray,
                    'diagnostic_msgs/msg/DiagnosticArray'))
    return out


class Recorder(Node):

    def __init__(self, scn, bag_path=None):
        super().__init__('scenario_recorder')
        self.scn = scn
        self.t = 0.0
        self._wall0 = None
        self._t0 = 0.0
        self._wall_last = None
        self.bag = None
        if bag_path is not None:
            from merlin_formation.record import BagWriter
            self.bag = BagWriter(bag_path)
        qos = QoSProfile(depth=200)
        topics = scenario_topics(scn) if self.bag is not None else ()
        # a lockstep observer (docs/lockstep.md): the sim stays a window behind it. The
        # delayed buffer outputs and the 1 Hz diagnostics do not set the pace.
        self.progress = ObserverProgress(
            [t for t, _, _ in topics if t != '/diagnostics' and not t.endswith('/leader/odom')],
            scn.ts) if topics else None
        self.observed = Header(frame_id=self.get_fully_qualified_name())
        self.observed_pub = self.create_publisher(Header, OBSERVED_TOPIC, 50)
        for topic, mtype, name in topics:
            self.bag.add(topic, name)
            self.create_subscription(mtype, topic,
                                     lambda raw, topic=topic: self.on_raw(topic, raw),
                                     qos, raw=True)
        # /clock also deserialized, for progress
        self.create_subscription(Clock, '/clock', self.on_clock, qos)

    def unmatched(self, exclude_station=False):
        """
        Return the recorded topics without a publisher yet.

        The station's own (sim, leader, monitor) are left out with ``exclude_station``.
        """
        station = {'/clock', '/diagnostics', f'/{self.scn.leader}/cmd_vel'} | {
            f'/{r}/odom' for r in self.scn.robots}
        return [t for t, _, _ in (scenario_topics(self.scn) if self.bag is not None else ())
                if not (exclude_station and t in station) and self.count_publishers(t) == 0]

    def on_clock(self, msg):
        t = stamp_to_sec(msg.clock)
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0, self._t0 = now, t
        self._wall_last = now
        self.t = max(self.t, t)

    def on_raw(self, topic, raw):
        if self.bag is not None:
            self.bag.write(topic, int(self.t * 1e9), raw)
            sec, nsec = _STAMP.unpack_from(raw, 4)
            p = self.progress.on_stamp(topic, sec * 1_000_000_000 + nsec)
            if p is not None:
                self.observed.stamp.sec, self.observed.stamp.nanosec = divmod(p, 1_000_000_000)
                self.observed_pub.publish(self.observed)

    def wall_elapsed(self):
        return 0.0 if self._wall0 is None else self._wall_last - self._wall0

    def real_time_factor(self):
        wall = self.wall_elapsed()
        return (self.t - self._t0) / wall if wall > 0 else 0.0

    def counts(self):
        return dict(self.bag.counts) if self.bag is not None else {}

    def close(self):
        if self.bag is not None:
            self.bag.close()
