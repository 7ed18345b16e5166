"""
Glue shared by every merlin node: start-up, parameters, message conversion.

Nodes stay thin adapters: they declare parameters through :func:`declare`,
convert messages with the functions here and call the pure libraries.
"""
import functools
import os
import re
import signal
import socket
import sys
import threading

from merlin.sim.model import quaternion_z_w, State, yaw_of

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange,
                                ParameterDescriptor, SetParametersResult)
import rclpy
import rclpy.exceptions
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
import rclpy.signals


class StartupError(Exception):
    """A node refuses to start; the message says which value and which bound."""


class NodeExit(Exception):
    """A running node must stop with exit code ``code``; the message says why (one line)."""

    def __init__(self, message, code=3):
        super().__init__(message)
        self.code = code


def node_options(argv):
    """Node keyword arguments for a node of ``merlin compose``: its own ``--ros-args`` only."""
    argv = list(argv)
    ros = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    _node_args.append(ros)          # for warn_undeclared: the shared sections of its files
    return {'cli_args': ros, 'use_global_arguments': False}


def run(node_factory, args=None, executor='single'):
    """
    Run one node (or several) the demo_nodes_py way; return a process exit code.

    ``node_factory()`` returns a node or a list of nodes that share the
    process and one executor: the SingleThreadedExecutor, or with
    ``executor='events'`` rclpy's experimental EventsExecutor.  A :class:`StartupError` raised
    while they are built (bad parameters, gains outside the stability
    region, ...) is logged as one clear line and gives exit code 2, never a
    traceback; so are rclpy's parameter exceptions (a ``-p`` value outside
    the declared range or of the wrong type) and a params file that is
    missing or that rcl cannot parse.

    SIGINT and SIGTERM end the spin, not the ROS context: the nodes'
    ``close()`` (which logs their counts) runs while the context and
    ``/rosout`` still work, then the nodes are destroyed and rclpy shut down.
    """
    global _init_args
    argv = sys.argv if args is None else args
    _init_args = list(argv)
    bad_file = params_file_error(argv)
    if bad_file:
        sys.stderr.write(f'[merlin] refused to start: {bad_file}\n')
        return 2
    try:
        # no rclpy signal handlers: they shut the context down at once (see _StopOnSignal)
        rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except _rclpy_error() as exc:
        sys.stderr.write(f'[merlin] refused to start: {rcl_error_line(exc)}\n')
        return 2
    nodes = []
    code = 0
    events = executor == 'events'
    if events:
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    # before the nodes: no signal is missed
    stop = _StopOnSignal(None if events else executor).__enter__()
    try:
        try:
            made = node_factory()
        except rclpy.exceptions.ParameterException as exc:
            raise StartupError(parameter_error_line(exc)) from None
        nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        for node in nodes:
            warn_undeclared(node)               # misspelled keys are not silently ignored
            executor.add_node(node)
        if events:
            # the C++ executor deadlocks when a thread completes its future: poll a flag
            while not stop.future.done():
                executor.spin_once(timeout_sec=0.2)
        else:
            executor.spin_until_future_complete(stop.future)
    except StartupError as exc:
        sys.stderr.write(f'[merlin] refused to start: {exc}\n')
        code = 2
    except NodeExit as exc:
        sys.stderr.write(f'[merlin] stopped: {exc}\n')
        code = exc.code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            closer = getattr(node, 'close', None)
            if closer is not None:
                closer()
            node.destroy_node()
        rclpy.try_shutdown()
        stop.__exit__(None, None, None)
    return code


def params_file_error(argv):
    """
    Name the first unreadable ``--params-file`` of ``argv``'s ROS arguments.

    Returns one line, or ``None`` when every file can be read (rcl's own
    error is a raw traceback).
    """
    ros = False
    items = list(argv or [])
    for i, a in enumerate(items):
        if a == '--ros-args':
            ros = True
        elif a == '--':
            ros = False
        elif ros and a == '--params-file':
            path = items[i + 1] if i + 1 < len(items) else None
            if path is None:
                return '--params-file needs a file name'
            if not os.path.isfile(path):
                return f"params file '{path}' does not exist"
            if not os.access(path, os.R_OK):
                return f"params file '{path}' is not readable"
            problem = _yaml_problem(path)
            if problem:
                return f"params file '{path}' {problem}"
    return None


def _yaml_problem(path):
    """Why rcl's parser would refuse the params file ``path`` (syntax, top level), or ``None``."""
    import yaml
    try:
        with open(path, encoding='utf-8') as f:
            data = yaml.safe_load(f)
    except (OSError, UnicodeDecodeError) as exc:
        return f'cannot be read: {exc}'
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        return f'is not valid YAML{where}: {getattr(exc, "problem", None) or exc}'
    if not isinstance(data, dict):
        return ('is not a ROS params file: its top level must map node names to '
                "'ros__parameters'")
    return None


def _rclpy_error():
    from rclpy.impl.implementation_singleton import rclpy_implementation
    return rclpy_implementation.RCLError


def rcl_error_line(exc):
    """Put rcl's error text on one line, without its C source locations."""
    text = ' '.join(str(exc).split())
    return re.sub(r',? at /\S+:\d+', '', text)


_RANGE = re.compile(r'Parameter (\S+) out of range Min: (\S+), Max: (\S+), value: (\S+)')
_TYPE = re.compile(r"Trying to set parameter '([^']*)' to '(.*)' of type '(\w+)', "
                   r"expecting type '(?:Type\.)?(\w+)'")


def parameter_error_line(exc):
    """Write rclpy's parameter exception ``exc`` as one line naming the parameter and the bound."""
    text = ' '.join(str(exc).split())
    m = _RANGE.search(text)
    if m:
        name, low, high, value = m.groups()
        value = value.rstrip(':')
        return f'parameter {name} = {value} is outside its range [{low}, {high}]'
    m = _TYPE.search(text)
    if m:
        name, value, got, want = m.groups()
        hint = f' (write {value}.0)' if (got, want) == ('INTEGER', 'DOUBLE') else ''
        return f'parameter {name} = {value} is {got.lower()}, expected {want.lower()}{hint}'
    return text


class _StopOnSignal:
    """
    SIGINT / SIGTERM complete :attr:`future` (ending the spin) instead of the context.

    Python runs signal handlers only between bytecodes, and the executor
    waits inside rcl.  So the signal's wake-up byte (``signal.set_wakeup_fd``)
    is read by a helper thread, which completes the future and wakes the
    ``executor``.  With ``executor=None`` (the EventsExecutor, which spins in
    short slices) only the handler completes the future, on the main thread.
    A second signal raises ``KeyboardInterrupt`` (a stuck shutdown can still
    be broken).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, executor):
        from rclpy.task import Future
        self.executor = executor
        self.future = Future()
        self._old = {}
        self._old_fd = -1
        self._sock = None
        self._signals = 0
        self._lock = threading.Lock()

    def _finish(self, signum):
        with self._lock:
            if not self.future.done():
                self.future.set_result(signum)
        if self.executor is not None:
            self.executor.wake()

    def _handler(self, signum, frame):
        self._signals += 1
        if self._signals > 1:
            raise KeyboardInterrupt
        self._finish(signum)

    def _waker(self, sock):
        while True:
            try:
                data = sock.recv(64)
            except OSError:
                return
            if not data:
                return
            self._finish(data[0])

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self                        # signals only reach the main thread
        for s in self.SIGNALS:
            self._old[s] = signal.signal(s, self._handler)
        if self.executor is not None:
            r, w = socket.socketpair()
            w.setblocking(False)
            self._sock = (r, w)
            self._old_fd = signal.set_wakeup_fd(w.fileno())
            threading.Thread(target=self._waker, args=(r,), daemon=True,
                             name='merlin-signal-waker').start()
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
        if self._sock is not None:
            signal.set_wakeup_fd(self._old_fd)
            r, w = self._sock
            self._sock = None
            w.close()
            r.shutdown(socket.SHUT_RDWR)
            r.close()
        return False


_TYPE_OF = {float: 'double', int: 'integer', bool: 'bool', str: 'string'}


def declare(node, name, default, description, unit=None, low=None, high=None,
            choices=None, read_only=False):
    """
    Declare a parameter with a descriptor carrying description, unit and range.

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
    """Return the current values of ``names`` as a plain dict."""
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
    return yaw_of(q.x, q.y, q.z, q.w)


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
    p.orientation.z, p.orientation.w = quaternion_z_w(state.theta)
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
    """Return the current values of ``table``'s parameters with the pending ``changes`` applied."""
    values = params_dict(node, [p.name for p in table])
    values.update({c.name: c.value for c in changes if c.name in values})
    return values


def diag_status(name, level, message, values, hardware_id=''):
    """
    Build a ``diagnostic_msgs/DiagnosticStatus`` with ``values`` as key/value strings.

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
    """
    One reusable ``DiagnosticArray`` with a single status, updated in place.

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


def lockstep_qos(depth=50):
    """
    Return the QoS of a lockstep source's data and acks.

    Reliable, transient local: late joiners get what they missed (docs/lockstep.md).
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def now_sec(node):
    return node.get_clock().now().nanoseconds * 1e-9


#: The arguments :func:`run` handed ``rclpy.init`` (``None``: ``sys.argv``).
_init_args = None
#: The ROS arguments :func:`node_options` gave nodes of ``merlin compose``.
_node_args = []


def _ros_args(argv):
    """``(params files, -p names)`` of the ROS arguments in ``argv`` (rcl's syntax)."""
    files, names, ros = [], [], False
    items = list(argv or [])
    for i, a in enumerate(items):
        if a == '--ros-args':
            ros = True
        elif a == '--':
            ros = False
        elif ros and i + 1 < len(items):
            if a == '--params-file':
                files.append(items[i + 1])
            elif a in ('-p', '--param'):
                names.append(items[i + 1].split(':=', 1)[0])
            elif a.startswith('--param='):
                names.append(a[len('--param='):].split(':=', 1)[0])
    return files, names


def shared_section(key):
    """
    Tell a params-file key that names no node (last token a wildcard: ``/**``, ``/**/*``).

    Such a section is meant for several nodes, so a node ignores the keys it
    does not use without a warning.
    """
    return '*' in str(key).rstrip('/').rsplit('/', 1)[-1]


def shared_param_names(argv):
    """
    Names set in a shared section (:func:`shared_section`) of any params file of ``argv``.

    Each distinct file is parsed once per process and content (``merlin
    compose`` checks every node against the arguments of all its nodes: 40
    nodes sharing one file would otherwise parse it 1600 times, tens of
    seconds of CPU before the executor spins).
    """
    out = set()
    for path in dict.fromkeys(_ros_args(argv)[0]):
        try:
            st = os.stat(path)
        except OSError:
            continue
        out.update(_shared_names_of_file(path, st.st_mtime_ns, st.st_size))
    return out


@functools.lru_cache(maxsize=64)
def _shared_names_of_file(path, mtime_ns, size):
    """Shared-section names of the params file ``path`` (cached by its mtime and size)."""
    import yaml
    try:
        with open(path, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return frozenset()
    out = set()
    for key, body in (doc.items() if isinstance(doc, dict) else ()):
        if shared_section(key) and isinstance(body, dict):
            out.update(_flat_names(body.get('ros__parameters') or {}))
    return frozenset(out)


def _flat_names(d, prefix=''):
    names = []
    for k, v in d.items():
        if isinstance(v, dict):
            names += _flat_names(v, f'{prefix}{k}.')
        else:
            names.append(f'{prefix}{k}')
    return names


def undeclared_overrides(node, argv):
    """
    Return the overrides rclpy handed ``node`` (``-p``, params files) that it did not declare.

    Keys of shared sections (``/**``, ``/**/*``) are exempt: they are meant
    for several nodes.  ``argv`` are the node's ROS arguments (to tell the
    shared sections apart).
    """
    exempt = shared_param_names(argv)
    return sorted(n for n in node._parameter_overrides
                  if not node.has_parameter(n) and n not in exempt)


def warn_undeclared(node, argv=None):
    """
    Warn once at start about node-specific overrides ``node`` does not declare.

    :func:`run` calls this for every node it starts, after the node
    declared its parameters.  ``argv`` (default: the arguments :func:`run`
    passed to ``rclpy.init`` and those of every ``merlin compose`` node)
    only tells the shared sections apart.  Each unknown name gets a "did you
    mean" hint from the declared ones (difflib).  Returns the names.
    """
    import difflib
    if argv is None:
        argv = list(sys.argv if _init_args is None else _init_args)
        for extra in _node_args:
            argv += ['--'] + list(extra)
    bad = undeclared_overrides(node, argv)
    if bad:
        declared = list(node._parameters)
        hints = []
        for n in bad:
            close = difflib.get_close_matches(n, declared, n=1)
            hints.append(f"{n} (did you mean '{close[0]}'?)" if close else n)
        node.get_logger().warning(
            f'{node.get_fully_qualified_name()} ignores parameters it does not declare: '
            + ', '.join(hints))
    return bad


def clock_publishers(node):
    """Nodes publishing ``/clock`` (fully qualified names), other than ``node`` itself."""
    me = node.get_fully_qualified_name()
    names = {(i.node_namespace.rstrip('/') + '/' + i.node_name)
             for i in node.get_publishers_info_by_topic('/clock')}
    return sorted(n for n in names if n != me)


class SimTimeCheck:
    """
    Warn once when a ``/clock`` publisher exists but ``use_sim_time`` is false.

    For nodes that need sim time (they compare a simulation's stamps with
    their node clock: on wall time a delay buffer releases at once, the
    leader's teleop timeout and the monitor's table period are wrong).
    Polls the graph every ``period`` s (wall) until it warned; costs
    nothing per message.
    """

    def __init__(self, node, period=1.0):
        self.node = node
        self.timer = None
        self.warned = None
        if node.get_parameter('use_sim_time').value:
            return
        from rclpy.clock import Clock, ClockType
        self.timer = node.create_timer(period, self.check,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    def check(self):
        pubs = clock_publishers(self.node)
        if pubs:
            self.timer.cancel()
            self.warned = pubs
            self.node.get_logger().warning(
                f'{", ".join(pubs)} publishes /clock but use_sim_time is false: this node '
                'would compare sim stamps with wall time; start it with -p use_sim_time:=true')
        return pubs


def check_parked(node):
    """
    Say once per step what a lockstep step parked for over a second (wall) waits for.

    The timer body of a lockstep controller (follower, convoy agent): reads
    ``node.gate`` (a :class:`merlin.sim.lockstep.StepGate`) and keeps
    ``node.parked_since`` = ``(stamp [ns], wall time [s] or None)``.
    """
    import time
    t_ns = node.gate.parked()
    since_t, since_wall = node.parked_since
    wall = time.monotonic()
    if t_ns is None or t_ns != since_t:
        node.parked_since = (t_ns, wall)
        return
    if since_wall is not None and wall - since_wall >= 1.0:
        node.get_logger().warning(f'step t = {t_ns * 1e-9:.3f} s parked for '
                                  f'{wall - since_wall:.1f} s: waiting for '
                                  + node.gate.waiting_for())
        node.parked_since = (t_ns, None)


def own_watchdog(node, stop_cmd):
    """
    Stop the robot once when its own odometry is silent for ``node.own_timeout`` (node clock).

    The timer body of a controller: reads ``node.last_own_wall`` (set on each
    own odometry message, with ``node.watchdog_stopped = False``) and
    publishes ``stop_cmd`` (a TwistStamped) marked ``frame_id: watchdog`` on
    ``node.pub_cmd``.  Returns whether it stopped the robot now.
    """
    if node.last_own_wall is None or node.watchdog_stopped:
        return False
    age = now_sec(node) - node.last_own_wall
    if age <= node.own_timeout:
        return False
    node.watchdog_stopped = True
    from merlin.sim.lockstep import WATCHDOG
    node.pub_cmd.publish(fill_cmd(stop_cmd, now_sec(node), 0.0, 0.0, frame_id=WATCHDOG))
    node.get_logger().warning(f'own odometry silent for {age:.2f} s > own_timeout '
                              f'{node.own_timeout} s: stopping the robot')
    return True
