"""
The lockstep step protocol (docs/lockstep.md), shared by the sim, the sources and controllers.

Pure logic, no rclpy: the nodes convert messages and call these classes, so
the rules live in one place and are tested without DDS.

Roles
-----
sim
    Publishes step ``k`` (``/clock`` and every robot's odometry stamped
    ``t_k``) and advances to ``k + 1`` only when every controller has
    answered step ``k``: a command stamped exactly ``t_k`` and not marked
    :data:`WATCHDOG`.  See :class:`AnswerTracker`.
source
    A node that feeds a controller between the sim's odometry and the
    controller's answer (a delay buffer; a camera; a target estimator).  It
    publishes its data on topic ``X`` and, for every step, an ack on
    ``X + ACK_SUFFIX`` (``geometry_msgs/PointStamped``): ``header.stamp`` =
    ``t_k``, ``header.frame_id`` = the source node, ``point.x`` = its
    cumulative count of data messages published on ``X``.  A source acks
    step ``k`` only once it holds its own input of step ``k - 1``, and only
    after it published every message that the count announces.
controller
    Computes step ``k`` only when its inputs are complete
    (:class:`StepGate`): its own odometry stamped ``t_k``; for each direct
    input, that input's message stamped ``t_k``; for each acked input, the
    ack of ``t_k`` and every message that ack announces.  It then feeds the
    library exactly those messages, in order, and answers.

Stamps are compared as integer nanoseconds (:func:`step_ns`), the way they
travel in ``builtin_interfaces/Time``, never as floats.

"""
from collections import deque
import struct

#: Topic suffix of a source's acks: data on ``/merlin2/leader/odom``, acks on
#: ``/merlin2/leader/odom/lockstep_ack``.
ACK_SUFFIX = '/lockstep_ack'

#: ``header.frame_id`` of a command that a controller's watchdog sent on its
#: own; never an answer to a step.
WATCHDOG = 'watchdog'


def step_ns(k, ts):
    """
    Stamp of step ``k`` with period ``ts`` [s], in integer nanoseconds.

    The sim, the sources and the offline simulator all derive the step time
    as ``k * ts`` [s]; this is that time as it travels on the wire.
    """
    return int(round(k * ts * 1e9))


def step_time(k, ts):
    """
    Time of step ``k`` [s] as every node reads it from a stamp (``sec + nanosec * 1e-9``).

    The offline simulator uses this, not ``k * ts``, so that it computes
    with the very floats the nodes compute with (a tie between two release
    times of a delay line must break the same way in both).
    """
    sec, nsec = divmod(step_ns(k, ts), 1_000_000_000)
    return sec + nsec * 1e-9


def stamp_ns(stamp):
    """``builtin_interfaces/Time`` (anything with ``sec``/``nanosec``) -> integer ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def next_step_ns(t_ns, ts):
    """Stamp of the step after the one stamped ``t_ns`` [ns], period ``ts`` [s]."""
    return step_ns(int(round(t_ns * 1e-9 / ts)) + 1, ts)


class AckedInput:
    """
    One acked input of a controller: data messages and the source's acks.

    Messages from one DDS writer arrive in order, so the ``n``-th message
    received is the ``n``-th the source published; an ack announcing count
    ``c`` for step ``t`` means "messages ``1..c`` are everything up to and
    including step ``t``".
    """

    __slots__ = ('name', 'source', 'pending', 'received', 'taken', 'acks', 'newest_ack')

    def __init__(self, name, source=''):
        self.name = name            # what the controller calls it ('leader')
        self.source = source        # the source node, once its first ack names it
        self.pending = deque()      # received, not yet fed: (seq, payload)
        self.received = 0
        self.taken = 0
        self.acks = {}              # step stamp [ns] -> announced cumulative count
        self.newest_ack = None      # [ns]

    def on_data(self, payload):
        self.received += 1
        self.pending.append((self.received, payload))

    def on_ack(self, t_ns, count, source=''):
        if source:
            self.source = source
        self.acks[t_ns] = int(count)
        if self.newest_ack is None or t_ns > self.newest_ack:
            self.newest_ack = t_ns

    def ready(self, t_ns):
        c = self.acks.get(t_ns)
        return c is not None and self.received >= c

    def take(self, t_ns):
        """Messages announced up to step ``t_ns`` and not yet taken, in order."""
        c = self.acks.pop(t_ns)
        out = []
        while self.pending and self.pending[0][0] <= c:
            out.append(self.pending.popleft()[1])
        self.taken = c
        for old in [s for s in self.acks if s < t_ns]:   # acks of steps already computed
            del self.acks[old]
        return out

    def waiting_for(self, t_ns):
        c = self.acks.get(t_ns)
        who = self.source or f'the source of {self.name}'
        if c is None:
            newest = 'none' if self.newest_ack is None else f'{self.newest_ack * 1e-9:.3f} s'
            return f'ack of t = {t_ns * 1e-9:.3f} s from {who} (newest ack: {newest})'
        return (f'{c - self.received} of {c} messages announced by {who} '
                f'for t = {t_ns * 1e-9:.3f} s')


class DirectInput:
    """A direct input: the message of a robot stamped like the step (``stamp_of(payload)``)."""

    __slots__ = ('name', 'pending', 'newest', 'duplicates')

    def __init__(self, name):
        self.name = name
        self.pending = deque()       # (t_ns, payload), increasing stamps
        self.newest = None
        self.duplicates = 0          # resent or repeated stamps, ignored

    def on_data(self, t_ns, payload):
        if self.newest is not None and t_ns <= self.newest:
            self.duplicates += 1
            return
        self.newest = t_ns
        self.pending.append((t_ns, payload))

    def ready(self, t_ns):
        return self.newest is not None and self.newest >= t_ns

    def take(self, t_ns):
        out = []
        while self.pending and self.pending[0][0] <= t_ns:
            out.append(self.pending.popleft()[1])
        return out

    def waiting_for(self, t_ns):
        newest = 'none' if self.newest is None else f'{self.newest * 1e-9:.3f} s'
        return f'{self.name} message stamped t = {t_ns * 1e-9:.3f} s (newest: {newest})'


class StepGate:
    """
    A controller's gate: releases step ``k`` once all its inputs of ``t_k`` are there.

    Parameters
    ----------
    inputs : list of AckedInput or DirectInput
        Everything the controller reads besides its own odometry.

    Feed the own odometry with :meth:`on_own` and the inputs through their
    objects; :meth:`ready_steps` yields ``(t_ns, own, {name: [payloads]})``
    for every complete step, oldest first.  Own messages whose stamp is not
    newer than the newest one seen are duplicates (the sim's resends) and
    are counted, not used.

    """

    def __init__(self, inputs):
        self.inputs = list(inputs)
        self.own = deque()
        self.newest_own = None
        self.own_duplicates = 0

    def on_own(self, t_ns, payload):
        if self.newest_own is not None and t_ns <= self.newest_own:
            self.own_duplicates += 1
            return
        self.newest_own = t_ns
        self.own.append((t_ns, payload))

    def parked(self):
        """Stamp [ns] of the oldest step waiting for inputs, or ``None``."""
        return self.own[0][0] if self.own else None

    def ready_steps(self):
        while self.own:
            t_ns, own = self.own[0]
            if not all(i.ready(t_ns) for i in self.inputs):
                return
            self.own.popleft()
            yield t_ns, own, {i.name: i.take(t_ns) for i in self.inputs}

    def waiting_for(self):
        """Return what the oldest parked step waits for (one line), or ``''``."""
        t_ns = self.parked()
        if t_ns is None:
            return ''
        return '; '.join(i.waiting_for(t_ns) for i in self.inputs if not i.ready(t_ns))


class AnswerTracker:
    """
    The sim's side: which controllers have answered the current step.

    Only a command stamped exactly like the step counts; a watchdog stop
    (``frame_id`` :data:`WATCHDOG`) never does.  ``counts`` says what was
    ignored.  A controller answers again when the sim resends the odometry
    of a step it already answered (its first answer can go out before its
    writer matched the sim's reader, and is lost): such a repeat of an
    answer already counted is a ``repeated_answer``, not a late one.
    """

    def __init__(self, robots):
        self.robots = list(robots)
        self.step = None
        self.answers = {}
        self.answered = {}          # robot -> stamp [ns] of its newest counted answer
        self.counts = {'answers': 0, 'watchdog_commands': 0, 'late_answers': 0,
                       'early_answers': 0, 'repeated_answers': 0}

    def start(self, t_ns, robots=None):
        if robots is not None:
            self.robots = list(robots)
        self.step = t_ns
        self.answers = {}

    def drop(self, robot):
        self.robots = [r for r in self.robots if r != robot]

    def on_command(self, robot, t_ns, frame_id, payload):
        """Record ``robot``'s command; ``True`` if it is an answer to the current step."""
        if frame_id == WATCHDOG:
            self.counts['watchdog_commands'] += 1
            return False
        if self.step is not None and t_ns <= self.answered.get(robot, -1):
            self.counts['repeated_answers'] += 1
            return False
        if self.step is None or t_ns < self.step:
            self.counts['late_answers'] += 1
            return False
        if t_ns > self.step:
            self.counts['early_answers'] += 1
            return False
        self.answers[robot] = payload
        self.answered[robot] = t_ns
        self.counts['answers'] += 1
        return True

    def missing(self):
        return [r for r in self.robots if r not in self.answers]

    def complete(self):
        return self.step is not None and all(r in self.answers for r in self.robots)


#: Observers (the monitor, the runner's recorder) report on this topic
#: (``std_msgs/Header``: ``frame_id`` = the observer, ``stamp`` = the newest
#: step it has processed completely), so that the sim never runs more than a
#: window of steps ahead of them and no queue between them overflows.
OBSERVED_TOPIC = '/lockstep/observed'


#: A recorded message starts with a stamp (a ``std_msgs/Header`` or, for
#: ``/clock``, a ``builtin_interfaces/Time``) right after the 4-byte CDR
#: encapsulation header (little-endian); a header's ``frame_id`` follows it.
_STAMP = struct.Struct('<iI')
_WATCHDOG_FRAME = struct.pack('<I', len(WATCHDOG) + 1) + WATCHDOG.encode() + b'\0'


def step_stamp(raw):
    """
    Return the stamp [ns] of a paced message from its CDR bytes, or ``None`` for a watchdog stop.

    A controller's watchdog stop (``frame_id`` :data:`WATCHDOG`) answers no
    step, and in lockstep it is stamped by the wall clock (about 1.8e9 s).
    Taken as a step, that stamp puts the stream so far ahead that an
    :class:`ObserverProgress` counts every other stream as stopped and
    reports the watchdog's stamp: the sim then ran with no observer window,
    and the recorder's readers overflowed (stress, 2026-12-24: about 60
    messages missing on every recorded topic after three watchdog stops in
    a starved run).
    """
    if raw[12:12 + len(_WATCHDOG_FRAME)] == _WATCHDOG_FRAME:
        return None
    sec, nsec = _STAMP.unpack_from(raw, 4)
    return sec * 1_000_000_000 + nsec


class ObserverProgress:
    """
    An observer's side: the newest step every one of its streams has reached.

    ``streams`` are names (topics); :meth:`on_stamp` records a stream's
    stamp [ns] and returns the new progress when it advanced by at least
    ``every`` steps since the last report (else ``None``).  A stream more
    than ``dead_after`` steps behind the newest one has stopped (a robot the
    sim dropped, see ``lockstep_drop_after``) and no longer holds progress
    back; in lockstep a live stream is never more than a step or two behind
    the others, and ``dead_after`` must stay below the sim's window.
    """

    def __init__(self, streams, ts, every=5, dead_after=12):
        self.newest = dict.fromkeys(streams)
        self.every_ns = step_ns(every, ts)
        self.dead_ns = step_ns(dead_after, ts)
        self.reported = None

    def on_stamp(self, stream, t_ns):
        old = self.newest.get(stream, 0)
        if stream not in self.newest or (old is not None and t_ns <= old):
            return None
        self.newest[stream] = t_ns
        if any(v is None for v in self.newest.values()):
            return None
        p = self._progress()
        if self.reported is None or p - self.reported >= self.every_ns:
            self.reported = p
            return p
        return None

    def final(self):
        """Progress now, to report once at the end (``None`` before every stream spoke)."""
        if any(v is None for v in self.newest.values()):
            return None
        return self._progress()

    def _progress(self):
        top = max(self.newest.values())
        return min(v for v in self.newest.values() if v >= top - self.dead_ns)


class ObserverWindow:
    """The sim's side: step ``k`` goes out only when every observer reached ``k - window``."""

    def __init__(self, observers, window_ns):
        self.progress = dict.fromkeys(observers)
        self.window_ns = window_ns

    def on_progress(self, observer, t_ns):
        if observer in self.progress:
            old = self.progress[observer]
            self.progress[observer] = t_ns if old is None else max(old, t_ns)

    def lagging(self, t_ns):
        """Observers that are more than the window behind step ``t_ns``."""
        need = t_ns - self.window_ns
        if need <= 0:
            return []
        return [o for o, p in self.progress.items() if p is None or p < need]

    def unheard(self):
        """Observers that have not reported yet (still discovering the streams they watch)."""
        return [o for o, p in self.progress.items() if p is None]


class PeerInput:
    """
    Data of a peer that answers in the same step, taken from an earlier step.

    Two controllers that read each other (the convoy's ring neighbours)
    would deadlock if step ``k`` waited for the other's answer of step
    ``k``.  Instead step ``k`` uses the peer's message of step
    ``required(k)`` < ``k`` (issue 5's rule: step ``k - 1``, or the last
    step the peer sent on at a lower communication rate).

    Parameters
    ----------
    name : str
        What the input is, for :meth:`waiting_for`.
    required : callable
        ``t_ns -> stamp [ns]`` of the message step ``t_ns`` needs, or
        ``None`` when it needs none (the first step, which starts from the
        initial values).

    Notes
    -----
    :meth:`take` returns ``[payload]`` of the required stamp (``[]`` when
    none is required) and forgets older messages.

    """

    __slots__ = ('name', 'required', 'items', 'newest', 'duplicates')

    def __init__(self, name, required):
        self.name = name
        self.required = required
        self.items = {}              # t_ns -> payload
        self.newest = None
        self.duplicates = 0

    def on_data(self, t_ns, payload):
        if t_ns in self.items or (self.newest is not None and t_ns <= self.newest):
            self.duplicates += 1
            return
        self.newest = t_ns
        self.items[t_ns] = payload

    def ready(self, t_ns):
        r = self.required(t_ns)
        return r is None or r in self.items

    def take(self, t_ns):
        r = self.required(t_ns)
        if r is None:
            return []
        for old in [s for s in self.items if s < r]:
            del self.items[old]
        return [self.items[r]]

    def waiting_for(self, t_ns):
        r = self.required(t_ns)
        newest = 'none' if self.newest is None else f'{self.newest * 1e-9:.3f} s'
        return f'{self.name} message stamped t = {r * 1e-9:.3f} s (newest: {newest})'
