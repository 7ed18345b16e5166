"""Byte transports for MERLIN protocol v1: UDP datagrams, serial ports, ptys.

No ROS and no mathematics here: a transport moves bytes.  Each one runs a
reader thread that hands every received frame to ``on_frame(data, source)``:

* :class:`UdpTransport` -- one frame per datagram; ``source`` is the
  sender's ``(host, port)``, which the endpoint checks with
  :meth:`UdpTransport.is_peer`.
* :class:`SerialTransport` -- a pyserial port (a device path or a pyserial
  URL such as ``loop://``); the byte stream is cut into frames by
  :class:`~merlin_bridge.protocol.StreamFramer`, which resynchronises on the
  sync bytes and checks the CRC.  ``source`` is ``None``.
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
import threading
import tty

from merlin_bridge.protocol import StreamFramer

TRANSPORTS = ('udp', 'serial', 'pty')
_READ_TIMEOUT = 0.2          # [s] how often a reader thread looks at its stop flag
_DATAGRAM_MAX = 4096         # [B] larger than any v1 frame: longer datagrams fail the length check
_STREAM_CHUNK = 4096         # [B]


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

    def is_peer(self, source):
        """Whether a frame from ``source`` comes from the configured peer."""
        return True

    def learn_peer(self, source):
        """Called after a frame from ``source`` was accepted (see :class:`UdpTransport`)."""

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
    """One frame per datagram.

    ``peer_port = 0`` means: accept frames from any port of ``peer_address``
    and send to the source of the last *accepted* frame (a robot answering
    whichever station commands it).  Until then there is nowhere to send,
    and :meth:`send` counts ``tx_no_peer``.
    """

    def __init__(self, bind_address, bind_port, peer_address, peer_port):
        super().__init__()
        family, self._bind = _resolve(bind_address, bind_port, 'bind address')
        peer_family, peer = _resolve(peer_address, peer_port, 'peer address')
        if peer_family != family:
            raise TransportError(f'peer address {peer_address!r} and bind address '
                                 f'{bind_address!r} are of different IP versions')
        self._peer_host = peer[0]
        self._peer_port = peer_port
        self._reply_to = peer if peer_port else None
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind(self._bind)
        except OSError as exc:
            self._sock.close()
            raise TransportError(f'cannot bind UDP {bind_address}:{bind_port}: {exc}') from None
        self._sock.settimeout(_READ_TIMEOUT)

    @property
    def local_address(self):
        """``(host, port)`` actually bound (the port is chosen by the OS for port 0)."""
        return self._sock.getsockname()[:2]

    @property
    def peer(self):
        return self._reply_to

    def describe(self):
        host, port = self.local_address
        peer = f'{self._peer_host}:{self._peer_port or "*"}'
        return f'udp {host}:{port} <-> {peer}'

    def is_peer(self, source):
        return source[0] == self._peer_host and (not self._peer_port
                                                 or source[1] == self._peer_port)

    def learn_peer(self, source):
        if not self._peer_port:
            self._reply_to = source

    def _send(self, data):
        if self._reply_to is None:
            raise _NoPeer
        self._sock.sendto(data, self._reply_to)

    def _reader(self, on_frame):
        sock = self._sock
        while not self._stop.is_set():
            try:
                data, source = sock.recvfrom(_DATAGRAM_MAX)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                # e.g. ECONNREFUSED from an ICMP port-unreachable: keep listening
                self.counts['rx_errors'] += 1
                continue
            self.counts['rx_bytes'] += len(data)
            self._deliver(on_frame, data, source)

    def _close(self):
        self._sock.close()


# ---------------------------------------------------------------------------
# byte streams


class _StreamTransport(_Transport):
    """A byte stream cut into frames by a :class:`StreamFramer`."""

    def __init__(self):
        super().__init__()
        self.framer = StreamFramer()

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
                self._stop.wait(_READ_TIMEOUT)
                continue
            if not data:
                continue
            self.counts['rx_bytes'] += len(data)
            for frame in self.framer.feed(data):
                self._deliver(on_frame, frame, None)


class SerialTransport(_StreamTransport):
    """A serial port through pyserial: a device path or URL (``loop://``, ...)."""

    def __init__(self, device, baud):
        super().__init__()
        import serial  # pyserial; imported here so that UDP-only use does not need it
        self.device = device
        try:
            self._port = serial.serial_for_url(device, baudrate=baud, timeout=_READ_TIMEOUT,
                                               write_timeout=0.1)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f'cannot open serial device {device!r} '
                                 f'at {baud} baud: {exc}') from None

    def describe(self):
        return f'serial {self.device} @ {self._port.baudrate} baud'

    def _read(self):
        port = self._port
        return port.read(min(max(1, port.in_waiting), _STREAM_CHUNK))

    def _send(self, data):
        written = self._port.write(data)
        if written is not None and written != len(data):
            raise OSError(errno.EIO, f'wrote {written} of {len(data)} bytes')

    def _close(self):
        self._port.close()


class PtyTransport(_StreamTransport):
    """A new pseudo-terminal: this side holds the master, a peer opens :attr:`device`.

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
                   peer_port=0, device='', baud=115200):
    """Open the transport named ``kind`` (one of :data:`TRANSPORTS`)."""
    if kind == 'udp':
        return UdpTransport(bind_address, bind_port, peer_address, peer_port)
    if kind == 'serial':
        return SerialTransport(device, baud)
    if kind == 'pty':
        return PtyTransport()
    raise TransportError(f'transport {kind!r} is not one of {", ".join(TRANSPORTS)}')


# ---------------------------------------------------------------------------
# parameter checks (pure; the nodes run them at start and on every change)


BAUD_MIN, BAUD_MAX = 50, 4_000_000


def check_transport_params(p, kinds=TRANSPORTS, peer_port_min=0):
    """Error message for bad transport parameters in dict ``p``, else ``None``.

    Keys: ``transport``, ``bind_address``, ``bind_port``, ``peer_address``,
    ``peer_port``, ``serial_device``, ``baud``.
    """
    kind = p['transport']
    if kind not in kinds:
        return f'transport = {kind!r} is not one of: {", ".join(kinds)}'
    if kind == 'udp':
        for name, low in (('bind_port', 0), ('peer_port', peer_port_min)):
            port = p[name]
            if not low <= port <= 65535:
                return f'{name} = {port} outside [{low}, 65535]'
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
