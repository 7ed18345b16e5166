"""
Byte transports for MERLIN protocol v2: UDP datagrams, serial ports, ptys.

No ROS and no mathematics here: a transport moves bytes.  Each one runs a
reader thread that hands every received frame to ``on_frame(data, source)``:

* :class:`UdpTransport` -- one frame per datagram; ``source`` is the
  sender's ``(host, port)``, which the endpoint checks against
  :attr:`UdpTransport.peer` (a :class:`~merlin_bridge.link.PeerFilter`).
  Datagrams the kernel drops because the receive buffer is full are
  counted (``rx_kernel_drops``, from ``SO_RXQ_OVFL``).
* :class:`SerialTransport` -- a pyserial port (a device path or a pyserial
  URL such as ``loop://``); the byte stream is cut into frames by
  :class:`~merlin_bridge.protocol.StreamFramer`, which resynchronises on the
  sync bytes and checks the CRC.  ``source`` is ``None``.  When the device
  fails or goes away, it is closed and reopened with exponential backoff
  until it is back (``reopen_attempts``, ``reconnects``).
* :class:`PtyTransport` -- a new pseudo-terminal whose master end this
  process holds; another process opens :attr:`PtyTransport.device` as its
  serial port.  The robot emulator uses it to stand in for a serial link.

Nothing is dropped silently: :meth:`stats` counts frames and bytes in and
out, send failures and, for streams, the framer's refusals.
"""
import errno
import ipaddress
import os
import select
import socket
import struct
import sys
import threading
import tty

from merlin_bridge.link import PeerFilter
from merlin_bridge.protocol import StreamFramer

TRANSPORTS = ('udp', 'serial', 'pty')
_READ_TIMEOUT = 0.2          # [s] how often a reader thread looks at its stop flag
_DATAGRAM_MAX = 4096         # [B] larger than any frame: longer datagrams fail the length check
_STREAM_CHUNK = 4096         # [B]
#: Linux socket option: every datagram carries the socket's drop count (u32)
SO_RXQ_OVFL = getattr(socket, 'SO_RXQ_OVFL', 40 if sys.platform.startswith('linux') else None)
_U32 = struct.Struct('=I')
RX_BUFFER_DEFAULT = 1 << 20  # [B] asked-for receive buffer (the kernel caps it at rmem_max)
REOPEN_MIN, REOPEN_MAX = 0.05, 2.0   # [s] serial reopen backoff: first and longest wait


class TransportError(Exception):
    """A transport cannot be opened; the message names the address or device."""


class _NoPeer(Exception):
    """Nowhere to send yet (a UDP transport still learning its peer)."""


class _Transport:
    """Reader thread, counters and the send wrapper shared by all transports."""

    def __init__(self):
        self._stop = threading.Event()
        self._thread = None
        self.counts = {'rx_frames': 0, 'rx_bytes': 0, 'rx_errors': 0,
                       'tx_frames': 0, 'tx_bytes': 0, 'tx_errors': 0, 'tx_no_peer': 0}
        self.last_tx_error = ''

    def start(self, on_frame):
        """Start the reader thread; ``on_frame(data, source)`` runs in it."""
        self._thread = threading.Thread(target=self._reader, args=(on_frame,),
                                        name=f'merlin-{type(self).__name__}', daemon=True)
        self._thread.start()

    def send(self, data):
        """Send one frame; ``False`` (and counted) if it could not be sent."""
        try:
            self._send(data)
        except _NoPeer:
            self.counts['tx_no_peer'] += 1
            return False
        except (OSError, ValueError) as exc:
            self.counts['tx_errors'] += 1
            self.last_tx_error = str(exc)
            return False
        self.counts['tx_frames'] += 1
        self.counts['tx_bytes'] += len(data)
        return True

    def close(self):
        """Stop the reader thread and release the socket, port or pty."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close()

    def stats(self):
        return dict(self.counts)

    #: the :class:`~merlin_bridge.link.PeerFilter` of a datagram transport, else ``None``
    peer = None

    def _deliver(self, on_frame, data, source):
        self.counts['rx_frames'] += 1
        on_frame(data, source)


# ---------------------------------------------------------------------------
# UDP


def _resolve(host, port, what):
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError, OverflowError) as exc:
        raise TransportError(f'{what} {host!r}:{port} cannot be resolved: {exc}') from None
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


class UdpTransport(_Transport):
    """
    One frame per datagram.

    ``peer_port`` is the peer's fixed port; ``learn_peer=True`` (with
    ``peer_port = 0``) accepts frames from any port of ``peer_address`` and
    sends to the source of the last *accepted* frame (see
    :class:`~merlin_bridge.link.PeerFilter`).  Until then there is nowhere
    to send, and :meth:`send` counts ``tx_no_peer``.

    With a fixed peer (on Linux) the peer has a receive queue of its own: a
    second socket on the same port, *connected* to the peer, gets every
    datagram from the peer's address and port, and the first socket gets
    everyone else's.  The reader empties the peer's queue first and takes
    the others in batches, so a flood from anywhere else cannot push the
    peer's frames out of a full buffer (``rx_peer_queue`` in :meth:`stats`
    says whether this is in use).  Both sockets are bound without
    ``SO_REUSEPORT`` in the end: another socket cannot join the port.

    ``rx_buffer`` [B] is the receive buffer asked for (``SO_RCVBUF``) for
    each socket; the kernel may grant less (``rx_buffer_bytes`` in
    :meth:`stats`, as the kernel reports it).  Datagrams dropped because a
    buffer was full are counted in ``rx_kernel_drops`` (of them
    ``rx_kernel_drops_peer`` from the peer): the kernel's count for each
    socket, which arrives with the next datagram it queues after the drops.
    """

    def __init__(self, bind_address, bind_port, peer_address, peer_port, learn_peer=False,
                 rx_buffer=RX_BUFFER_DEFAULT):
        super().__init__()
        family, self._bind = _resolve(bind_address, bind_port, 'bind address')
        peer_family, peer = _resolve(peer_address, peer_port, 'peer address')
        if peer_family != family:
            raise TransportError(f'peer address {peer_address!r} and bind address '
                                 f'{bind_address!r} are of different IP versions')
        try:
            self.peer = PeerFilter(peer[0], peer_port, learn_peer)
        except ValueError as exc:
            raise TransportError(str(exc)) from None
        self._family = family
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._setup(self._sock, rx_buffer)
            self._sock.bind(self._bind)
        except OSError as exc:
            self._sock.close()
            raise TransportError(f'cannot bind UDP {bind_address}:{bind_port}: {exc}') from None
        self._peer_sock = None if learn_peer else self._connected_twin(peer, rx_buffer)
        self._drops = [0, 0]                 # kernel drops: [the peer's socket, the others']
        self.counts['rx_kernel_drops'] = 0 if self._drops_ok else -1     # -1: not available
        self.counts['rx_kernel_drops_peer'] = 0 if self._drops_ok else -1
        self.counts['rx_buffer_bytes'] = self._sock.getsockopt(socket.SOL_SOCKET,
                                                               socket.SO_RCVBUF)
        self.counts['rx_peer_queue'] = self._peer_sock is not None
        self._sock.setblocking(False)

    def _setup(self, sock, rx_buffer):
        if rx_buffer:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rx_buffer)
        self._drops_ok = False
        if SO_RXQ_OVFL is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                self._drops_ok = True
            except OSError:
                pass

    def _connected_twin(self, peer, rx_buffer):
        """Return a socket on our port connected to ``peer``, or ``None`` where that cannot be."""
        reuse = getattr(socket, 'SO_REUSEPORT', None)
        if reuse is None:
            return None
        twin = socket.socket(self._family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, reuse, 1)
            twin.setsockopt(socket.SOL_SOCKET, reuse, 1)
            twin.bind(self._sock.getsockname())
            twin.connect(peer)
            self._setup(twin, rx_buffer)
            twin.setblocking(False)
        except OSError:
            twin.close()
            twin = None
        finally:
            try:   # closed to others again: nobody else can bind our port
                self._sock.setsockopt(socket.SOL_SOCKET, reuse, 0)
                if twin is not None:
                    twin.setsockopt(socket.SOL_SOCKET, reuse, 0)
            except OSError:
                pass
        return twin

    @property
    def local_address(self):
        """``(host, port)`` actually bound (the port is chosen by the OS for port 0)."""
        return self._sock.getsockname()[:2]

    def describe(self):
        host, port = self.local_address
        return f'udp {host}:{port} <-> {self.peer.describe()}'

    def _send(self, data):
        if self._peer_sock is not None:
            try:
                self._peer_sock.send(data)
            except ConnectionRefusedError:
                # an ICMP error from an earlier datagram (the peer was down) is reported
                # by this call, which then sent nothing: send again
                self._peer_sock.send(data)
            return
        to = self.peer.reply_to
        if to is None:
            raise _NoPeer
        self._sock.sendto(data, to)

    def _reader(self, on_frame):
        counts = self.counts
        stop = self._stop
        anc_size = socket.CMSG_SPACE(_U32.size) if self._drops_ok else 0
        ovfl = SO_RXQ_OVFL
        sol = socket.SOL_SOCKET
        unpack = _U32.unpack_from
        deliver = self._deliver
        drops = self._drops
        # the peer's queue first, emptied each round; then everyone else's, a batch at a time
        queues = [(self._sock, 1, 64)]
        if self._peer_sock is not None:
            queues.insert(0, (self._peer_sock, 0, 1 << 30))
        fds = [q[0].fileno() for q in queues]
        while not stop.is_set():
            idle = True
            for sock, which, batch in queues:
                for _ in range(batch):
                    try:
                        data, anc, _, source = sock.recvmsg(_DATAGRAM_MAX, anc_size)
                    except BlockingIOError:
                        break
                    except OSError:
                        if stop.is_set():
                            return
                        # e.g. ECONNREFUSED from an ICMP port-unreachable: keep listening
                        counts['rx_errors'] += 1
                        continue
                    idle = False
                    for level, kind, value in anc:
                        if level == sol and kind == ovfl and len(value) >= 4:
                            drops[which] = unpack(value)[0]
                            counts['rx_kernel_drops'] = drops[0] + drops[1]
                            counts['rx_kernel_drops_peer'] = drops[0]
                    counts['rx_bytes'] += len(data)
                    deliver(on_frame, data, source)
            if idle:
                try:
                    select.select(fds, [], [], _READ_TIMEOUT)
                except (OSError, ValueError):
                    if stop.is_set():
                        return
                    raise

    def _close(self):
        self._sock.close()
        if self._peer_sock is not None:
            self._peer_sock.close()


# ---------------------------------------------------------------------------
# byte streams


class _StreamTransport(_Transport):
    """A byte stream cut into frames by a :class:`StreamFramer`."""

    def __init__(self):
        super().__init__()
        self.framer = StreamFramer()

    def _recover(self):
        """After a read error: wait a little (the serial port reopens itself)."""
        self._stop.wait(_READ_TIMEOUT)

    def stats(self):
        out = dict(self.counts)
        out.update({f'framer_{k}': v for k, v in self.framer.counts.items()})
        out['framer_pending_bytes'] = self.framer.pending
        return out

    def _reader(self, on_frame):
        while not self._stop.is_set():
            try:
                data = self._read()
            except (OSError, ValueError, TypeError, AttributeError):
                # pyserial raises SerialException (an OSError) on a closed or
                # vanished port, and sometimes TypeError/AttributeError when
                # closed from another thread mid-read
                if self._stop.is_set():
                    return
                self.counts['rx_errors'] += 1
                self._recover()
                continue
            if not data:
                continue
            self.counts['rx_bytes'] += len(data)
            for frame in self.framer.feed(data):
                self._deliver(on_frame, frame, None)


class SerialTransport(_StreamTransport):
    """
    A serial port through pyserial: a device path or URL (``loop://``, ...).

    The first open must succeed (else :class:`TransportError`).  After
    that, a read error (the device went away: a USB adapter unplugged, a
    pty closed) closes the port and reopens it, waiting ``REOPEN_MIN`` s
    before the first attempt and twice as long after each failure, up to
    ``REOPEN_MAX`` s, until the device is back.  :meth:`stats` counts
    ``reopen_attempts``, ``reopen_failures`` and ``reconnects`` and says
    whether the port is ``connected``; :attr:`last_reopen_error` holds the
    newest failure.  Frames sent while it is away fail (``tx_errors``).
    """

    def __init__(self, device, baud):
        super().__init__()
        import serial  # pyserial; imported here so that UDP-only use does not need it
        self._serial = serial
        self.device = device
        self.baud = baud
        self.counts.update(reopen_attempts=0, reopen_failures=0, reconnects=0)
        self.last_reopen_error = ''
        self._lock = threading.Lock()
        try:
            self._port = self._open()
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f'cannot open serial device {device!r} '
                                 f'at {baud} baud: {exc}') from None

    def _open(self):
        return self._serial.serial_for_url(self.device, baudrate=self.baud,
                                           timeout=_READ_TIMEOUT, write_timeout=0.1)

    def describe(self):
        return f'serial {self.device} @ {self.baud} baud'

    def stats(self):
        out = super().stats()
        out['connected'] = self._port is not None
        return out

    def _read(self):
        port = self._port
        if port is None:
            raise OSError(errno.ENODEV, f'{self.device} is not open')
        return port.read(min(max(1, port.in_waiting), _STREAM_CHUNK))

    def _send(self, data):
        port = self._port
        if port is None:
            raise OSError(errno.ENODEV, f'{self.device} is not open (reconnecting)')
        written = port.write(data)
        if written is not None and written != len(data):
            raise OSError(errno.EIO, f'wrote {written} of {len(data)} bytes')

    def _recover(self):
        """Close the port, then reopen it with backoff until it works or we stop."""
        with self._lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - a vanished device may fail to close
                pass
        self.framer.flush()                  # a frame cut by the failure is garbage
        wait = REOPEN_MIN
        while not self._stop.wait(wait):
            self.counts['reopen_attempts'] += 1
            try:
                port = self._open()
            except (self._serial.SerialException, ValueError, OSError) as exc:
                self.counts['reopen_failures'] += 1
                self.last_reopen_error = str(exc)
                wait = min(2.0 * wait, REOPEN_MAX)
                continue
            with self._lock:
                if self._stop.is_set():
                    port.close()
                    return
                self._port = port
            self.counts['reconnects'] += 1
            return

    def _close(self):
        with self._lock:
            port, self._port = self._port, None
        if port is not None:
            port.close()


class PtyTransport(_StreamTransport):
    """
    A new pseudo-terminal: this side holds the master, a peer opens :attr:`device`.

    The slave end is put in raw mode (no echo, no line editing, no CR/LF
    mapping) and kept open here so that the pty survives the peer closing
    and reopening it.  Writes never block: when nobody drains the slave,
    frames are dropped and counted in ``tx_errors``.
    """

    def __init__(self):
        super().__init__()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.device = os.ttyname(self._slave)

    def describe(self):
        return f'pty {self.device}'

    def _read(self):
        ready, _, _ = select.select([self._master], [], [], _READ_TIMEOUT)
        if not ready:
            return b''
        try:
            return os.read(self._master, _STREAM_CHUNK)
        except BlockingIOError:
            return b''

    def _send(self, data):
        written = os.write(self._master, data)
        if written != len(data):
            raise OSError(errno.EAGAIN, f'pty full: wrote {written} of {len(data)} bytes')

    def _close(self):
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


def open_transport(kind, bind_address='0.0.0.0', bind_port=0, peer_address='127.0.0.1',
                   peer_port=0, device='', baud=115200, learn_peer=None,
                   rx_buffer=RX_BUFFER_DEFAULT):
    """
    Open the transport named ``kind`` (one of :data:`TRANSPORTS`).

    ``learn_peer=None`` learns exactly when ``peer_port`` is 0.
    """
    if kind == 'udp':
        learn = peer_port == 0 if learn_peer is None else learn_peer
        return UdpTransport(bind_address, bind_port, peer_address, peer_port, learn, rx_buffer)
    if kind == 'serial':
        return SerialTransport(device, baud)
    if kind == 'pty':
        return PtyTransport()
    raise TransportError(f'transport {kind!r} is not one of {", ".join(TRANSPORTS)}')


# ---------------------------------------------------------------------------
# parameter checks (pure; the nodes run them at start and on every change)


BAUD_MIN, BAUD_MAX = 50, 4_000_000


def check_transport_params(p, kinds=TRANSPORTS, peer_port_min=0):
    """
    Error message for bad transport parameters in dict ``p``, else ``None``.

    Keys: ``transport``, ``bind_address``, ``bind_port``, ``peer_address``,
    ``peer_port``, ``serial_device``, ``baud``, and optionally
    ``learn_peer`` (then ``peer_port`` must be 0 exactly when it is true).
    """
    kind = p['transport']
    if kind not in kinds:
        return f'transport = {kind!r} is not one of: {", ".join(kinds)}'
    if kind == 'udp':
        for name, low in (('bind_port', 0), ('peer_port', peer_port_min)):
            port = p[name]
            if not low <= port <= 65535:
                return f'{name} = {port} outside [{low}, 65535]'
        if 'learn_peer' in p:
            if p['learn_peer'] and p['peer_port'] != 0:
                return (f'learn_peer = true needs peer_port = 0 (any port of peer_address), '
                        f'got peer_port = {p["peer_port"]}')
            if not p['learn_peer'] and p['peer_port'] == 0:
                return ("peer_port = 0 outside [1, 65535]: set the station's port, or "
                        'learn_peer: true to answer any port of peer_address')
        for name in ('bind_address', 'peer_address'):
            if not p[name].strip():
                return f'{name} is empty'
        try:
            bind = ipaddress.ip_address(p['bind_address'])
            peer = ipaddress.ip_address(p['peer_address'])
        except ValueError:
            return None          # host names: resolved (and refused if unknown) at start
        if bind.version != peer.version:
            return (f'bind_address = {p["bind_address"]!r} and peer_address = '
                    f'{p["peer_address"]!r} are of different IP versions')
    elif kind == 'serial':
        if not p['serial_device'].strip():
            return 'serial_device is empty (a device path such as /dev/ttyUSB0 or a pyserial URL)'
        if not BAUD_MIN <= p['baud'] <= BAUD_MAX:
            return f'baud = {p["baud"]} outside [{BAUD_MIN}, {BAUD_MAX}]'
    return None
