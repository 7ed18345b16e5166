"""Glue shared by every merlin node: start-up, parameters, message conversion.

Nodes stay thin adapters: they declare parameters through :func:`declare`,
convert messages with the functions here and call the pure libraries.
"""
import math
import sys

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange,
                                ParameterDescriptor, SetParametersResult)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from merlin_formation.model import State


class StartupError(Exception):
    """A node refuses to start; the message says which value and which bound."""


def run(node_factory, args=None):
    """Run one node (or several) the demo_nodes_py way; return a process exit code.

    ``node_factory()`` returns a node or a list of nodes that share the
    process and one SingleThreadedExecutor.  A :class:`StartupError` raised
    while they are built (bad parameters, gains outside the stability
    region, ...) is logged as one clear line and gives exit code 2, never a
    traceback.
    """
    rclpy.init(args=args)
    nodes = []
    code = 0
    try:
        made = node_factory()
        nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except StartupError as exc:
        sys.stderr.write(f'[merlin] refused to start: {exc}\n')
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            closer = getattr(node, 'close', None)
            if closer is not None:
                closer()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


_TYPE_OF = {float: 'double', int: 'integer', bool: 'bool', str: 'string'}


def declare(node, name, default, description, unit=None, low=None, high=None,
            choices=None, read_only=False):
    """Declare a parameter with a descriptor carrying description, unit and range.

    The range in the descriptor lets ``ros2 param describe`` show it; the
    node's own pure validator is still the one that refuses bad values.
    """
    text = description + (f' [{unit}]' if unit else '')
    if choices:
        text += ' (one of: ' + ', '.join(choices) + ')'
    desc = ParameterDescriptor(description=text, read_only=read_only)
    if isinstance(default, float) and low is not None and high is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                        to_value=float(high), step=0.0)]
    elif isinstance(default, int) and not isinstance(default, bool) \
            and low is not None and high is not None:
        desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    return node.declare_parameter(name, default, desc).value


def refuse_live_changes(node, what):
    """Refuse every live parameter change of ``node`` with a reason (fixed at start)."""
    reason = f'{what} parameters are fixed at start; restart {what} to change them'
    node.add_on_set_parameters_callback(lambda changes: set_result(reason))


def params_dict(node, names):
    """Current values of ``names`` as a plain dict."""
    return {n: node.get_parameter(n).value for n in names}


def set_result(error):
    """``SetParametersResult`` from a validator's error string (``None`` = ok)."""
    return SetParametersResult(successful=error is None, reason=error or '')


def stamp_to_sec(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_stamp(t, stamp):
    """Fill a ``builtin_interfaces/Time`` from seconds; return it."""
    ns = int(round(t * 1e9))
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def yaw_from_quaternion(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odom_to_state(msg):
    """``nav_msgs/Odometry`` -> :class:`State` (stamp = measurement time)."""
    p = msg.pose.pose
    return State(t=stamp_to_sec(msg.header.stamp), x=p.position.x, y=p.position.y,
                 theta=yaw_from_quaternion(p.orientation),
                 v=msg.twist.twist.linear.x, omega=msg.twist.twist.angular.z)


def state_to_odom(state, msg, frame_id='odom', child_frame_id='base_link'):
    """Fill ``nav_msgs/Odometry`` from a :class:`State`; return it."""
    sec_to_stamp(state.t, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = float(state.x), float(state.y), 0.0
    p.orientation.x = p.orientation.y = 0.0
    p.orientation.z = math.sin(state.theta / 2.0)
    p.orientation.w = math.cos(state.theta / 2.0)
    msg.twist.twist.linear.x = float(state.v)
    msg.twist.twist.angular.z = float(state.omega)
    return msg


def fill_cmd(msg, t, v, omega, frame_id='base_link'):
    """Fill ``geometry_msgs/TwistStamped``: linear.x = v [m/s], angular.z = omega [rad/s]."""
    sec_to_stamp(t, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.twist.linear.x = float(v)
    msg.twist.angular.z = float(omega)
    return msg


def declare_table(node, table):
    """Declare every :class:`merlin_formation.params.Param` of ``table``; return the values."""
    for p in table:
        declare(node, p.name, p.default, p.description, p.unit, p.low, p.high, p.choices)
    return params_dict(node, [p.name for p in table])


def updated(node, table, changes):
    """Current values of ``table``'s parameters with the pending ``changes`` applied."""
    values = params_dict(node, [p.name for p in table])
    values.update({c.name: c.value for c in changes if c.name in values})
    return values


def diag_status(name, level, message, values, hardware_id=''):
    """A ``diagnostic_msgs/DiagnosticStatus`` with ``values`` as key/value strings.

    Floats are written with ``repr`` so that readers get full precision back.
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    st = DiagnosticStatus()
    st.level = level
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=(repr(float(v)) if isinstance(v, float) else str(v)))
                 for k, v in values.items()]
    return st


def diag_array(t, statuses):
    from diagnostic_msgs.msg import DiagnosticArray
    msg = DiagnosticArray()
    sec_to_stamp(t, msg.header.stamp)
    msg.status = list(statuses)
    return msg


class DiagReport:
    """One reusable ``DiagnosticArray`` with a single status, updated in place.

    Cheaper than building a fresh message per control step (the key/value
    objects are kept; only their strings change).
    """

    def __init__(self, name, hardware_id=''):
        from diagnostic_msgs.msg import DiagnosticArray
        self.msg = DiagnosticArray()
        self.status = diag_status(name, 0, '', {}, hardware_id)
        self.msg.status = [self.status]
        self._kv = {}

    def update(self, t, level, message, values):
        from diagnostic_msgs.msg import KeyValue
        sec_to_stamp(t, self.msg.header.stamp)
        self.status.level = level
        self.status.message = message
        new = False
        for k, v in values.items():
            kv = self._kv.get(k)
            if kv is None:
                kv = self._kv[k] = KeyValue(key=str(k))
                new = True
            kv.value = repr(float(v)) if isinstance(v, float) else str(v)
        if new:
            self.status.values = list(self._kv.values())
        return self.msg


def diag_values(status):
    """``{key: value}`` of a DiagnosticStatus, numbers parsed back to float."""
    out = {}
    for kv in status.values:
        try:
            out[kv.key] = float(kv.value)
        except ValueError:
            out[kv.key] = kv.value
    return out


def now_sec(node):
    return node.get_clock().now().nanoseconds * 1e-9
