"""
In-process recorder of the scenario runner: every scenario topic to MCAP.

Subscriptions take the serialized CDR bytes (``raw=True``) and hand them to
:class:`merlin.sim.record.BagWriter` unchanged, stamped with sim time.
It also follows ``/clock`` for the runner's progress and real-time factor
and, at the end of a run, the lockstep sources' acks, so that the runner
stops the nodes only once every source has handled the last step's input;
without a bag ``/clock`` is all it subscribes to while the run goes on.
"""
import importlib
import time

from geometry_msgs.msg import PointStamped
from merlin.ros_util import lockstep_qos, stamp_to_sec
from merlin.sim.lockstep import OBSERVED_TOPIC, ObserverProgress, stamp_ns, step_stamp

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header


def message_type(name):
    """Return the message class of a ROS type name such as ``nav_msgs/msg/Odometry``."""
    pkg, _, cls = name.rpartition('/')
    return getattr(importlib.import_module(pkg.replace('/', '.')), cls)


class ClockWatch:
    """
    The newest ``/clock`` [s]: :meth:`now` takes it straight from a reader of its own.

    The runner fires faults at this time and records it: the recorder's
    own view (:attr:`Recorder.t`) lags when it falls behind on the
    recording (a loaded machine), and a fault fired late but recorded at
    the earlier time would make a process seem to outlive its kill.  The
    reader keeps one sample (depth 1) and is in no executor: no thread, and
    nothing queues behind the recording.
    """

    def __init__(self):
        self.t = 0.0
        self.node = Node('scenario_clock')
        self._sub = self.node.create_subscription(Clock, '/clock', lambda msg: None,
                                                  QoSProfile(depth=1))

    def now(self):
        """Return the newest ``/clock`` [s] received so far (0 before the first)."""
        with self._sub.handle:                    # what an executor's take does
            got = self._sub.handle.take_message(Clock, False)
        if got is not None:
            self.t = max(self.t, stamp_to_sec(got[0].clock))
        return self.t


class Recorder(Node):
    """
    Record ``topics`` of a scenario run to an MCAP bag, and report progress.

    ``topics`` are ``(topic, ros type name, paced)`` (the controller
    plug-in's ``recorded_topics``); ``station`` names the topics that the
    station process (sim, leader or target, monitor) publishes, which the
    runner does not wait for before starting it.  Without a bag only
    ``/clock`` is read, for progress.  ``acks`` are the ack topics of the
    lockstep sources (the plug-in's ``source_ack_topics``); their readers
    are made only by :meth:`watch_acks`, at the end of the run: read all
    along, each ack would cost a delivery to this process every step (20
    per step for 1 + 20 robots).  They are transient local, as the sources'
    writers, so a reader made late still gets each source's newest acks.
    :meth:`unacked` then says which have not acked a step yet.

    ``durable`` (lockstep only: the plug-in's ``durable_topics``) are the station's
    topics that are transient local; this node reads them so.  The station starts after
    this node, and its readers can match the station's writers after the first steps
    went out; a transient-local reader still gets them.  So of the station's paced
    topics only the durable ones set the pace: one whose first messages this node never
    got would hold it back for ever, because the sim waits for it a window ahead.
    """

    def __init__(self, topics, station, ts, bag_path=None, acks=(), durable=()):
        super().__init__('scenario_recorder')
        self.topics = list(topics)
        self.station = set(station)
        self.durable = set(durable)
        self.t = 0.0
        self._wall0 = None
        self._t0 = 0.0
        self._wall_last = None
        self.bag = None
        if bag_path is not None:
            from merlin.sim.record import BagWriter
            self.bag = BagWriter(bag_path)
        qos = QoSProfile(depth=200)
        topics = self.topics if self.bag is not None else ()
        # a lockstep observer (docs/lockstep.md): the sim stays a window behind it. The
        # delayed buffer outputs and the 1 Hz diagnostics do not set the pace.
        self.progress = ObserverProgress(
            [t for t, _, paced in topics if paced and (t not in self.station
                                                       or t in self.durable)],
            ts) if topics else None
        self.observed = Header(frame_id=self.get_fully_qualified_name())
        self.observed_pub = self.create_publisher(Header, OBSERVED_TOPIC, 50)
        for topic, name, _ in topics:
            self.bag.add(topic, name)
            self.create_subscription(message_type(name), topic,
                                     lambda raw, topic=topic: self.on_raw(topic, raw),
                                     lockstep_qos(200) if topic in self.durable else qos,
                                     raw=True)
        # /clock also deserialized, for progress
        self.create_subscription(Clock, '/clock', self.on_clock, qos)
        self.acked = dict.fromkeys(acks)         # ack topic -> newest stamp [ns]
        self.watching_acks = False

    def watch_acks(self):
        """Subscribe to the sources' acks (the end of a run; transient local: none missed)."""
        if self.watching_acks:
            return
        self.watching_acks = True
        for topic in self.acked:
            self.create_subscription(PointStamped, topic,
                                     lambda m, topic=topic: self.on_ack(topic, m), lockstep_qos())

    def on_ack(self, topic, msg):
        t_ns = stamp_ns(msg.header.stamp)
        old = self.acked[topic]
        self.acked[topic] = t_ns if old is None else max(old, t_ns)

    def unacked(self, t_ns):
        """Return the ack topics whose newest ack is older than step ``t_ns`` [ns]."""
        return [t for t, got in self.acked.items() if got is None or got < t_ns]

    def unmatched(self, exclude_station=False):
        """
        Return the recorded topics without a publisher yet.

        The station's own (sim, leader, monitor) are left out with ``exclude_station``.
        """
        return [t for t, _, _ in (self.topics if self.bag is not None else ())
                if not (exclude_station and t in self.station) and self.count_publishers(t) == 0]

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
            t_ns = step_stamp(raw)              # None: a watchdog stop answers no step
            p = None if t_ns is None else self.progress.on_stamp(topic, t_ns)
            if p is not None:
                self.observed.stamp.sec, self.observed.stamp.nanosec = divmod(p, 1_000_000_000)
                self.observed_pub.publish(self.observed)

    def started_at(self):
        """Wall time (``time.monotonic``) of the first ``/clock``, or ``None`` before it."""
        return self._wall0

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
