"""
MCAP recordings (rosbag2 layout) written and read with ``rosbags``; no rclpy.

The scenario runner records every topic of a run with :class:`BagWriter`
(serialized CDR straight from the subscriptions), so that
``ros2 bag play`` / ``ros2 bag info`` work on the result.  The readers turn a
recording back into state arrays for plots and statistics.
"""
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagWriter:
    """A rosbag2 directory with one MCAP file; counts messages per topic."""

    def __init__(self, path):
        self.path = Path(path)
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._w.open()
        self._conn = {}
        self.counts = {}

    def add(self, topic, msgtype):
        """Register ``topic`` with ROS type name ``pkg/msg/Type``."""
        self._conn[topic] = self._w.add_connection(topic, msgtype, typestore=TYPESTORE)
        self.counts[topic] = 0

    def write(self, topic, t_ns, raw):
        self._w.write(self._conn[topic], int(t_ns), bytes(raw))
        self.counts[topic] += 1

    def close(self):
        self._w.close()


def stamp_of(msg):
    """Return the header stamp of ``msg`` [s]."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def read_rows(path, topic_of, row):
    """
    Read a recording into ``{key: [row, ...]}``, the rows sorted (by stamp first).

    ``topic_of`` maps each topic to read to its key; ``row(msg)`` turns a
    deserialized message into a tuple that starts with its stamp [s], or
    ``None`` to skip it.  Every reader of this package goes through here.
    """
    rows = {k: [] for k in topic_of.values()}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in topic_of]
        for conn, _, raw in reader.messages(connections=conns):
            r = row(reader.deserialize(raw, conn.msgtype))
            if r is not None:
                rows[topic_of[conn.topic]].append(r)
    return {k: sorted(v) for k, v in rows.items()}


def _odometry_row(m):
    q = m.pose.pose.orientation
    yaw = np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return (stamp_of(m), m.pose.pose.position.x, m.pose.pose.position.y, yaw,
            m.twist.twist.linear.x, m.twist.twist.angular.z)


def read_odometry(path, robots):
    """``{robot: (K, 6) array of t, x, y, theta, v, omega}`` from ``/<robot>/odom``."""
    rows = read_rows(path, {f'/{r}/odom': r for r in robots}, _odometry_row)
    return {r: np.array(v).reshape(-1, 6) for r, v in rows.items()}
