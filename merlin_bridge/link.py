"""
The receive path of one end of a MERLIN link, with no sockets and no ROS.

What a node runs for every datagram or serial frame, in this order:

1. the peer check (UDP: the source address and port; :class:`PeerFilter`);
2. :meth:`merlin_bridge.protocol.Receiver.accept`: the codec (structure,
   CRC, direction bit, tag, values), the frame type this end takes, the
   robot id, the timestamp against the local clock, the replay window;
3. only for a frame that passed all of that: the link monitor
   (:class:`~merlin_bridge.protocol.LinkMonitor`) and, when learning is
   on, the peer's reply address.

The clock is a callable returning seconds, so that the whole path runs on a
fake clock in the tests (``test/test_fuzz.py``).  While it reads 0 (a node
on simulated time before its first ``/clock`` message) there is no time to
compare stamps with, and the timestamp bounds are not applied; real clocks
never read 0.  Refusals build no
strings: a rate-limited log reads :meth:`ReceivePath.refusal_report`.
"""
from merlin_bridge.protocol import LinkMonitor, Reason, Receiver


class PeerFilter:
    """
    Which UDP sources are the peer, and where to answer.

    ``port = 0`` with ``learn = True``: any port of ``host`` is the peer,
    and replies go to the source of the newest *accepted* frame.  Learning
    is opt-in; with a fixed port only ``(host, port)`` is the peer.
    """

    __slots__ = ('host', 'port', 'learn', 'reply_to')

    def __init__(self, host, port, learn=False):
        if learn != (port == 0):
            raise ValueError(f'peer_port = {port} with learn_peer = {learn}: learning needs '
                             f'peer_port 0, a fixed port needs learn_peer false')
        self.host, self.port, self.learn = host, port, learn
        self.reply_to = None if learn else (host, port)

    def matches(self, source):
        return source[0] == self.host and (self.learn or source[1] == self.port)

    def learned(self, source):
        """Record that a frame from ``source`` was accepted."""
        if self.learn:
            self.reply_to = (source[0], source[1])

    def describe(self):
        return f'{self.host}:{"*" if self.learn else self.port}'


class ReceivePath:
    """
    Peer check, :class:`~merlin_bridge.protocol.Receiver`, link state, learnt peer.

    Parameters
    ----------
    receiver : merlin_bridge.protocol.Receiver
    link : merlin_bridge.protocol.LinkMonitor
    clock : callable
        ``clock() -> now`` [s], read once per frame that reaches the decoder.
    peer : PeerFilter or None
        ``None`` for a byte stream (serial, pty): there is no source.

    """

    def __init__(self, receiver, link, clock, peer=None):
        self.rx = receiver
        self.link = link
        self.clock = clock
        self.peer = peer
        self._reported = dict(receiver.counts)

    def accept(self, data, source=None):
        """``(frame, now)`` for an accepted frame, else ``(None, None)`` (counted)."""
        peer = self.peer
        if peer is not None and not peer.matches(source):
            self.rx.reject(Reason.WRONG_PEER, lambda: f'frame from {source[0]}:{source[1]}, '
                                                      f'the peer is {peer.describe()}')
            return None, None
        now = self.clock()
        # [us]; a clock at 0 has no time yet (ROS time before the first /clock): no bound
        frame = self.rx.accept(data, int(round(now * 1e6)) if now > 0 else None)
        if frame is None:
            return None, None
        self.link.seen(now)
        if peer is not None:
            peer.learned(source)
        return frame, now

    def refusal_report(self):
        """``'n frames refused: reason=k, ...; last: ...'`` since the last call, or ``None``."""
        counts = self.rx.counts
        new = {r: n - self._reported[r] for r, n in counts.items() if n != self._reported[r]}
        if not new:
            return None
        self._reported = dict(counts)
        total = sum(new.values())
        by_reason = ', '.join(f'{r}={n}' for r, n in sorted(new.items()))
        return f'{total} frames refused ({by_reason}); last: {self.rx.last_error}'


def make_path(robot_id, key, window, from_robot, types, max_clock_offset, clock,
              peer=None, link_timeout=0.5, not_before=None):
    """
    Build a :class:`ReceivePath` as the nodes do (times in seconds).

    ``not_before`` defaults to ``clock()`` now: frames stamped before the
    receiver started are refused.  A clock at 0 (simulated time before the
    first ``/clock``) disables that bound.
    """
    if not_before is None:
        not_before = clock()
    rx = Receiver(robot_id, key, window, from_robot=from_robot, types=types,
                  max_offset_us=int(round(max_clock_offset * 1e6)),
                  not_before_us=int(round(not_before * 1e6)) if not_before > 0 else -1)
    return ReceivePath(rx, LinkMonitor(link_timeout), clock, peer)
