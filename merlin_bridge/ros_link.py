"""
ROS glue shared by the ``bridge`` and ``robot_emulator`` nodes.

Helpers that :mod:`merlin.ros_util` does not have: declaring a whole
parameter table with start-up and on-change validation, opening the key
file and the transport with clear refusals, handing frames from a
transport's reader thread to the executor, and publishing one diagnostics
status.
"""
import collections

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from merlin.ros_util import declare, diag_array, diag_status, now_sec, set_result, StartupError
from merlin_bridge.link import make_path
from merlin_bridge.protocol import load_key, Sender
from merlin_bridge.transport import open_transport, TransportError

from rclpy.clock import Clock, ClockType
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)


class ParameterTable:
    """
    Declare the parameters of ``table``; validate them at start and on every change.

    ``table`` rows are ``name: (default, description, unit, low, high)``
    (see :mod:`merlin_bridge.params`); ``check(values) -> error | None`` is
    the node's pure validator; ``apply(values)`` takes a change that passed.
    Parameters not in ``runtime`` are read-only: they set up the link.
    """

    def __init__(self, node, table, choices, runtime, check, apply=None):
        self.table = table
        self.check = check
        self.apply = apply
        values = {}
        for name, (default, description, unit, low, high) in table.items():
            try:
                values[name] = declare(node, name, default, description, unit, low, high,
                                       choices=choices.get(name),
                                       read_only=name not in runtime)
            except (InvalidParameterTypeException, InvalidParameterValueException,
                    ParameterException) as exc:
                raise StartupError(f'parameter {name}: {exc}') from None
        error = check(values)
        if error:
            raise StartupError(error)
        self.values = values
        node.add_on_set_parameters_callback(self._on_set)

    def __getitem__(self, name):
        return self.values[name]

    def _on_set(self, changes):
        values = dict(self.values)
        values.update({c.name: c.value for c in changes if c.name in self.table})
        error = self.check(values)
        if error is None:
            self.values = values
            if self.apply is not None:
                self.apply(values)
        return set_result(error)


class Endpoint:
    """
    What both nodes share: parameters, key, link, receive path, sender and diagnostics.

    ``params`` is the :class:`ParameterTable`; ``path`` the
    :class:`~merlin_bridge.link.ReceivePath` (peer check, then
    :class:`~merlin_bridge.protocol.Receiver`: direction and type, robot id,
    key, timestamp bound, replay window; then ``path.link``), ``rx`` its
    receiver and ``tx`` the :class:`~merlin_bridge.protocol.Sender` of this
    end; ``transport`` the open link (not yet reading: see :meth:`start`).
    ``from_robot`` is the direction this end receives, ``types`` the frame
    classes it takes.  Raises :class:`StartupError` naming the value when
    any of them cannot be set up.
    """

    def __init__(self, node, table, choices, runtime, check, apply, from_robot, types):
        self.params = ParameterTable(node, table, choices, runtime, check, apply)
        p = self.params
        self._node = node
        self._logger = node.get_logger()
        self.key = load_key_file(p['key_file'])
        # frames stamped before this end started are refused (a recording of an earlier
        # session); the bound is read before the link opens: a frame that the other end
        # sent while the port was opening (a serial port flushes its input at open) is
        # this session's
        started = now_sec(node)
        self.transport = open_link(p.values)
        self.path = make_path(p['robot_id'], self.key, p['replay_window'], from_robot, types,
                              p['max_clock_offset'], lambda: now_sec(node),
                              peer=self.transport.peer, link_timeout=p['link_timeout'],
                              not_before=started)
        self.rx = self.path.rx
        self.link = self.path.link
        self.tx = Sender(p['robot_id'], self.key, from_robot=not from_robot)
        self.diag_pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.inbox = None
        self.handler_errors = 0

    def start(self, on_frame, on_diagnostics, in_reader_thread=False):
        """
        Start reading: ``on_frame(frame, now)`` gets every accepted frame.

        ``now`` is the node's clock on arrival.  By default ``on_frame`` runs
        in the executor thread (see :class:`Inbox`), so it may touch any
        node state.  With ``in_reader_thread`` it runs in the transport's
        reader thread as soon as the frame is in, which saves a wake-up of
        the executor (a large part of the STATE -> ``odom`` latency); then it
        may only touch state no executor callback writes.  An exception in
        it is logged and counted (``handler_errors``) and reading goes on.
        ``on_diagnostics()`` runs every ``diagnostics_period`` on the steady
        clock; refused frames are logged once a second at most, with counts.
        """
        node = self._node
        accept = self.path.accept

        def handle(data, source):
            try:
                frame, now = accept(data, source)
                if frame is not None:
                    on_frame(frame, now)
            except Exception as exc:  # noqa: BLE001 - a bug here must not stop the link
                self.handler_errors += 1
                if node.context.ok():        # not while shutting down (publishers go first)
                    self._logger.error(f'frame handler failed: {exc!r}',
                                       throttle_duration_sec=1.0)
        if in_reader_thread:
            reader = handle
        else:
            self.inbox = Inbox(node, handle)
            reader = self.inbox.put
        wall_timer(node, self.params['diagnostics_period'], on_diagnostics)
        wall_timer(node, REFUSAL_LOG_PERIOD, self._log_refusals)
        self.transport.start(reader)

    def _log_refusals(self):
        report = self.path.refusal_report()
        if report:
            self._logger.warning(report)

    def refuse(self, reason, detail):
        """Count a frame refused by the node itself; returns ``None``."""
        self.rx.reject(reason, detail)

    def describe(self):
        """One line for the start-up log: robot, link and authentication."""
        return (f'robot {self.rx.robot_id}: {self.transport.describe()}, '
                f'authentication {"on" if self.key else "off"}, '
                f'max_clock_offset {self.rx.max_offset_us * 1e-6:g} s')

    def publish_status(self, name, level, message, link, now, values):
        """
        Publish this end's status: link and refusal counters, ``values``, transport counters.

        ``link`` is the :class:`~merlin_bridge.protocol.LinkMonitor` of frames
        from the other end; ``level`` a :data:`LEVEL` key.
        """
        rx = self.rx
        age = link.age(now)
        out = {'link': link.state(now), 'last_frame_age': '' if age is None else age,
               'transport': self.transport.describe(), 'robot_id': rx.robot_id,
               'authentication': 'on' if rx.key else 'off',
               'frames_accepted': rx.accepted, 'frames_rejected': rx.rejected,
               'handler_errors': self.handler_errors}
        out.update({f'rejected_{reason}': n for reason, n in rx.counts.items()})
        out['replay_window_restarts'] = rx.window.restarts
        out.update(values)
        out.update(self.transport.stats())
        status = diag_status(name, LEVEL[level], message, out, f'merlin-{rx.robot_id}')
        self.diag_pub.publish(diag_array(now, [status]))
        return out

    def close(self):
        self.transport.close()
        try:
            self._log_refusals()             # the counts since the last line
        except Exception:  # noqa: BLE001 - shutting down: the logger may be gone
            pass


REFUSAL_LOG_PERIOD = 1.0     # [s] refused frames are logged at most this often, with counts


def load_key_file(path):
    """
    Load the :class:`~merlin_bridge.protocol.AuthKey` in ``path``, ``None`` for ``''``.

    Refuses to start (:class:`StartupError`) on a missing or malformed
    file, and unless the file belongs to the running user with mode 0600
    or stricter (the message says how to fix it).
    """
    if not path:
        return None
    try:
        return load_key(path)
    except ValueError as exc:
        raise StartupError(str(exc)) from None


def open_link(p):
    """Open the transport described by parameter values ``p``, or refuse to start."""
    try:
        return open_transport(p['transport'], bind_address=p['bind_address'],
                              bind_port=p['bind_port'], peer_address=p['peer_address'],
                              peer_port=p['peer_port'], device=p['serial_device'],
                              baud=p['baud'], learn_peer=p.get('learn_peer', False),
                              rx_buffer=p['rx_buffer'])
    except TransportError as exc:
        raise StartupError(str(exc)) from None


class Inbox:
    """
    Frames from a transport's reader thread, handled in the executor thread.

    The reader thread calls :meth:`put`; a guard condition wakes the
    executor, which runs ``handler(data, source)`` for each queued frame in
    arrival order.  All node state is thus touched by one thread only.
    """

    def __init__(self, node, handler):
        self._queue = collections.deque()
        self._handler = handler
        self._wake = node.create_guard_condition(self._drain)

    def put(self, data, source):
        self._queue.append((data, source))
        self._wake.trigger()

    def _drain(self):
        queue = self._queue
        while queue:
            self._handler(*queue.popleft())


LEVEL = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
         'error': DiagnosticStatus.ERROR}


def wall_timer(node, period, callback):
    """Make a timer on the steady clock: diagnostics keep coming while sim time stands still."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
