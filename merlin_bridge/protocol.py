"""MERLIN protocol v1: frame codec, stream framer, authentication, replay window.

This module has no sockets and no ROS: bytes in, frames out (and back).
The wire format is specified in ``docs/protocol.md``; the tables there and
the constants here describe the same layout.

A frame is::

    header (21 B) | payload (fixed length per type) | [tag (16 B)] | CRC (2 B)

All fields are little-endian.  The CRC is CRC-16/CCITT-FALSE (polynomial
0x1021, initial value 0xFFFF, no reflection, no final XOR; check value 0x29B1
for ``b"123456789"``) over every byte before it, tag included.  The optional
tag is HMAC-SHA256 over header and payload, truncated to 16 bytes.

Decoding checks, in this order, before trusting any field: total length,
sync bytes, version, message type, payload length against the type, total
length against the payload length, CRC; then reserved header bits, the
authentication tag, and the payload values.  Every failure raises one
:class:`ProtocolError` whose :attr:`~ProtocolError.reason` says which check
failed.

The design follows websockets' ``frames.py``: an :class:`~enum.IntEnum` of
message types, one frozen dataclass per frame type, ``parse`` and
``serialize`` sharing one ``check()``.
"""
import binascii
import dataclasses
import enum
import hmac
import math
import operator
import os
import struct
from dataclasses import dataclass
from typing import ClassVar

VERSION = 1
SYNC = b'\xa5\x4d'
_SYNC0, _SYNC1 = SYNC
#: sync, version, type, header flags, robot id, sequence, timestamp [us], payload length
HEADER = struct.Struct('<2sBBBHIQH')
HEADER_SIZE = HEADER.size                    # 21
CRC = struct.Struct('<H')
CRC_SIZE = CRC.size                          # 2
CRC_INIT = 0xFFFF                            # CRC-16/CCITT-FALSE
TAG_SIZE = 16                                # truncated HMAC-SHA256
MIN_FRAME = HEADER_SIZE + CRC_SIZE           # 23
MIN_KEY_BYTES = 16

U16_MAX = 0xFFFF
U32_MAX = 0xFFFF_FFFF
U64_MAX = 0xFFFF_FFFF_FFFF_FFFF

_crc = binascii.crc_hqx


def crc16(data, value=CRC_INIT):
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, no reflection, no xorout)."""
    return _crc(data, value)


class MsgType(enum.IntEnum):
    """Message type byte (header offset 3)."""

    STATE = 1
    COMMAND = 2
    HEARTBEAT = 3
    ESTOP = 4


class HeaderFlags(enum.IntFlag):
    """Header flags byte (offset 4).  Reserved bits must be zero in v1."""

    AUTH = 0x01          # a 16-byte HMAC tag follows the payload


class StateFlags(enum.IntFlag):
    """Status flags of a STATE frame.  Reserved bits must be zero in v1."""

    ESTOP = 0x0001       # emergency stop engaged: the robot holds v = 0
    LINK_LOSS = 0x0002   # no valid frame from the station within the link timeout: stopped
    SATURATED = 0x0004   # the last command was clamped to the actuator limits (3.5)


class CommandFlags(enum.IntFlag):
    """Flags of a COMMAND frame.  Reserved bits must be zero in v1."""

    WATCHDOG = 0x0001    # a stop sent by the station's watchdog (cmd_vel went silent)
    CLAMPED = 0x0002     # the station clamped this command to the limits (3.5)


class Reason(str, enum.Enum):
    """Why a frame was refused.  The value is the diagnostics counter key."""

    TOO_SHORT = 'too_short'
    BAD_SYNC = 'bad_sync'
    BAD_VERSION = 'bad_version'
    BAD_TYPE = 'bad_type'
    BAD_LENGTH = 'bad_length'
    BAD_CRC = 'bad_crc'
    BAD_AUTH = 'bad_auth'
    STALE = 'stale'
    REPLAYED = 'replayed'
    NON_FINITE = 'non_finite'
    BAD_VALUE = 'bad_value'
    # refused by the receiving endpoint rather than by the codec
    WRONG_ROBOT = 'wrong_robot'
    WRONG_PEER = 'wrong_peer'
    UNEXPECTED = 'unexpected_type'


class ProtocolError(ValueError):
    """Bad input.  :attr:`reason` is a :class:`Reason`; the message names the value."""

    def __init__(self, reason, detail):
        super().__init__(f'{reason.value}: {detail}')
        self.reason = reason
        self.detail = detail


# ---------------------------------------------------------------------------
# authentication


class AuthKey:
    """An HMAC-SHA256 key; :meth:`tag` gives the 16-byte truncated tag."""

    __slots__ = ('_key',)

    def __init__(self, key):
        key = bytes(key)
        if len(key) < MIN_KEY_BYTES:
            raise ValueError(f'authentication key has {len(key)} bytes, '
                             f'at least {MIN_KEY_BYTES} are required')
        self._key = key

    def tag(self, data):
        return hmac.digest(self._key, data, 'sha256')[:TAG_SIZE]

    def __repr__(self):
        return 'AuthKey(<secret>)'


def load_key(path):
    """Read an :class:`AuthKey` from a file holding the key as hex digits.

    The file holds at least 32 hex digits (16 bytes; 64 digits = 32 bytes are
    recommended), surrounding whitespace ignored.  Raises ``ValueError``
    naming the path and the problem.
    """
    try:
        with open(path, encoding='ascii') as f:
            text = f.read().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'key_file {path!r}: cannot read: {exc}') from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError(f'key_file {path!r}: not a hex string') from None
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f'key_file {path!r}: key has {len(key)} bytes, '
                         f'at least {MIN_KEY_BYTES} ({2 * MIN_KEY_BYTES} hex digits) are required')
    return AuthKey(key)


def key_file_is_private(path):
    """``True`` unless group or others may read the key file."""
    return not os.stat(path).st_mode & 0o077


# ---------------------------------------------------------------------------
# frames


def _check_uint(name, value, high):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(Reason.BAD_VALUE, f'{name} must be an integer, got {value!r}')
    if not 0 <= value <= high:
        raise ProtocolError(Reason.BAD_VALUE, f'{name} = {value} outside [0, {high}]')


def _check_float(name, value):
    try:
        ok = math.isfinite(value)
    except (TypeError, OverflowError):
        raise ProtocolError(Reason.BAD_VALUE, f'{name} must be a real number, got {value!r}') \
            from None
    if not ok:
        raise ProtocolError(Reason.NON_FINITE, f'{name} = {value!r} is not finite')


_isfinite = math.isfinite


class _Frame:
    """Behaviour shared by the frame dataclasses.

    Header fields come first, in wire order: ``robot_id``, ``seq``,
    ``stamp_us`` [us]; the payload fields follow in wire order.  The
    :func:`_frame_type` decorator attaches the wire constants.
    """

    __slots__ = ()
    TYPE: ClassVar[MsgType]
    #: float payload fields (must be finite)
    FLOATS: ClassVar[tuple] = ()
    #: allowed bits of the ``flags`` field, ``None`` if the type has none
    FLAGS: ClassVar = None

    def check(self):
        """Raise :class:`ProtocolError` unless the field values are valid for v1.

        :meth:`serialize` and :func:`decode` both run the same test,
        :meth:`_check`, on the tuple of field values.
        """
        type(self)._check(self._values(self))

    @classmethod
    def _check(cls, values):
        """Check a tuple of field values in wire order (see :meth:`check`).

        It checks what the wire format cannot: floats finite, no reserved
        flag bits.  The header integers are range-checked by their struct
        fields (and named by :meth:`serialize` when they do not fit).  The
        fast test covers the common case; the field-by-field one names the
        culprit.
        """
        floats = values[cls._FLOAT_SLICE]
        try:
            # any NaN or infinity makes the sum non-finite (a finite overflow
            # only sends us down the exact path)
            ok = _isfinite(sum(floats))
        except (TypeError, OverflowError):
            ok = False
        if not ok:
            for name, value in zip(cls.FLOATS, floats):
                _check_float(name, value)
        allowed = cls.FLAGS
        if allowed is not None:
            flags = values[-1]
            if type(flags) is not int or not 0 <= flags <= U16_MAX or flags & ~allowed:
                _check_uint('flags', flags, U16_MAX)
                if flags & ~allowed:
                    raise ProtocolError(Reason.BAD_VALUE, f'flags = 0x{flags:04x} sets reserved '
                                                          f'bits 0x{flags & ~allowed:04x}')

    def serialize(self, key=None):
        """Encode to bytes; ``key`` (:class:`AuthKey`) appends the HMAC tag."""
        cls = type(self)
        values = cls._values(self)
        cls._check(values)
        try:
            body = cls._BODY.pack(SYNC, VERSION, cls.TYPE, 0 if key is None else _AUTH,
                                  values[0], values[1], values[2], cls.PAYLOAD_LEN, *values[3:])
        except (struct.error, TypeError, OverflowError) as exc:
            _check_uint('robot_id', values[0], U16_MAX)
            _check_uint('seq', values[1], U32_MAX)
            _check_uint('stamp_us', values[2], U64_MAX)
            raise ProtocolError(Reason.BAD_VALUE, f'cannot encode {self!r}: {exc}') from None
        if key is not None:
            body += key.tag(body)
        return body + _CRC_PACK(_crc(body, CRC_INIT))

    @classmethod
    def parse(cls, data, key=None):
        """Decode ``data`` as a frame of this type (see :func:`decode`)."""
        frame = decode(data, key)
        if type(frame) is not cls:
            raise ProtocolError(Reason.UNEXPECTED,
                                f'expected {cls.TYPE.name}, got {frame.TYPE.name}')
        return frame


def _mutable_twin(cls):
    """A private mutable dataclass with the fields, hence the slot layout, of ``cls``.

    The frozen ``__init__`` goes through ``object.__setattr__`` once per
    field, which would dominate decoding.  :func:`decode` builds the twin
    with its plain ``__init__`` and turns it into a ``cls`` by ``__class__``
    assignment, which Python allows between layout-identical classes.  The
    result is an ordinary frozen ``cls`` instance, equal to ``cls(*values)``
    (``test_protocol`` checks equality, hash, type and immutability).
    """
    return dataclasses.make_dataclass(
        '_Mutable' + cls.__name__, [(f.name, f.type) for f in dataclasses.fields(cls)],
        bases=cls.__bases__, slots=True, eq=False, repr=False)


def _frame_type(msg_type, payload_format):
    """Class decorator: attach the wire constants of one message type."""
    def attach(cls):
        cls.TYPE = msg_type
        cls._BODY = struct.Struct(HEADER.format + payload_format)
        # the same layout with the fixed header fields skipped: only the frame's fields
        cls._FIELDS = struct.Struct('<5xHIQ2x' + payload_format)
        cls.PAYLOAD_LEN = cls._BODY.size - HEADER_SIZE
        cls.SIZE = cls._BODY.size + CRC_SIZE
        cls.SIZE_AUTH = cls.SIZE + TAG_SIZE
        names = tuple(f.name for f in dataclasses.fields(cls))
        cls._values = operator.attrgetter(*names)        # every type has >= 3 fields
        first = names.index(cls.FLOATS[0]) if cls.FLOATS else 3
        cls._FLOAT_SLICE = slice(first, first + len(cls.FLOATS))
        assert names[cls._FLOAT_SLICE] == cls.FLOATS
        assert cls.FLAGS is None or names[-1] == 'flags'
        cls._Twin = _mutable_twin(cls)
        _TYPES[msg_type] = cls
        return cls
    return attach


_TYPES = {}
_AUTH = int(HeaderFlags.AUTH)
_CRC_PACK = CRC.pack
_set_class = object.__setattr__
_STATE_FLAGS = int(StateFlags.ESTOP | StateFlags.LINK_LOSS | StateFlags.SATURATED)
_COMMAND_FLAGS = int(CommandFlags.WATCHDOG | CommandFlags.CLAMPED)


@_frame_type(MsgType.STATE, '6dH')
@dataclass(frozen=True, slots=True)
class StateFrame(_Frame):
    """Robot -> station: measured state at ``stamp_us``.

    ``x, y`` [m], ``theta`` [rad], ``v`` [m/s], ``beta`` [rad], ``omega``
    (yaw rate) [rad/s], ``flags``: :class:`StateFlags`.
    """

    robot_id: int
    seq: int
    stamp_us: int
    x: float
    y: float
    theta: float
    v: float
    beta: float
    omega: float
    flags: int = 0

    FLOATS: ClassVar[tuple] = ('x', 'y', 'theta', 'v', 'beta', 'omega')
    FLAGS: ClassVar = _STATE_FLAGS


@_frame_type(MsgType.COMMAND, '2dH')
@dataclass(frozen=True, slots=True)
class CommandFrame(_Frame):
    """Station -> robot: drive at ``v`` [m/s] with steering angle ``beta`` [rad].

    ``flags``: :class:`CommandFlags`.
    """

    robot_id: int
    seq: int
    stamp_us: int
    v: float
    beta: float
    flags: int = 0

    FLOATS: ClassVar[tuple] = ('v', 'beta')
    FLAGS: ClassVar = _COMMAND_FLAGS


@_frame_type(MsgType.HEARTBEAT, '')
@dataclass(frozen=True, slots=True)
class HeartbeatFrame(_Frame):
    """Either direction: the sender is alive.  Empty payload."""

    robot_id: int
    seq: int
    stamp_us: int


@_frame_type(MsgType.ESTOP, 'B')
@dataclass(frozen=True, slots=True)
class EstopFrame(_Frame):
    """Either direction: ``engage = 1`` engages the emergency stop, ``0`` releases it."""

    robot_id: int
    seq: int
    stamp_us: int
    engage: int = 1

    @classmethod
    def _check(cls, values):
        engage = values[3]
        if type(engage) not in (bool, int) or engage not in (0, 1):
            raise ProtocolError(Reason.BAD_VALUE, f'engage = {engage!r} is not 0 or 1')


MAX_FRAME = max(cls.SIZE_AUTH for cls in _TYPES.values())
#: type byte | AUTH bit << 8  ->  (frame class, payload length, total length)
_LAYOUT = {}
for _cls in _TYPES.values():
    _LAYOUT[_cls.TYPE] = (_cls, _cls.PAYLOAD_LEN, _cls.SIZE)
    _LAYOUT[_cls.TYPE | _AUTH << 8] = (_cls, _cls.PAYLOAD_LEN, _cls.SIZE_AUTH)
del _cls


def _layout(header):
    """``(class, total length)`` announced by a header, or raise :class:`ProtocolError`.

    ``header`` holds at least :data:`HEADER_SIZE` bytes starting with the
    sync bytes.  Only the structural fields are read: version, type, the
    AUTH bit and the payload length.  Shared by :func:`decode` and
    :class:`StreamFramer`.
    """
    if header[2] != VERSION:
        raise ProtocolError(Reason.BAD_VERSION, f'version {header[2]}, expected {VERSION}')
    layout = _LAYOUT.get(header[3] | (header[4] & _AUTH) << 8)
    if layout is None:
        raise ProtocolError(Reason.BAD_TYPE, f'message type {header[3]} is not defined in v1')
    cls, payload_len, total = layout
    got = header[19] | header[20] << 8
    if got != payload_len:
        raise ProtocolError(Reason.BAD_LENGTH, f'{cls.TYPE.name} payload length {got}, '
                                               f'expected {payload_len}')
    return cls, total


def decode(data, key=None):
    """Decode one complete frame; raise :class:`ProtocolError` on bad input.

    ``key`` is an :class:`AuthKey` or ``None``.  With a key, only frames with
    a valid tag are accepted; without one, tagged frames are refused too
    (they cannot be verified).
    """
    n = len(data)
    if n < MIN_FRAME:
        raise ProtocolError(Reason.TOO_SHORT, f'{n} bytes, a frame has at least {MIN_FRAME}')
    if data[0] != _SYNC0 or data[1] != _SYNC1:
        raise ProtocolError(Reason.BAD_SYNC, f'sync {bytes(data[:2]).hex()}, expected {SYNC.hex()}')
    layout = _LAYOUT.get(data[3] | (data[4] & _AUTH) << 8) if data[2] == VERSION else None
    if layout is None or data[19] | data[20] << 8 != layout[1]:
        _layout(data)                               # raises, naming the field
    cls, _, total = layout
    if n != total:
        raise ProtocolError(Reason.BAD_LENGTH, f'{n} bytes, the header announces {total}')
    body_end = n - CRC_SIZE
    got = data[body_end] | data[body_end + 1] << 8
    want = _crc(data[:body_end], CRC_INIT)
    if got != want:
        raise ProtocolError(Reason.BAD_CRC, f'CRC 0x{got:04x}, computed 0x{want:04x}')
    hflags = data[4]
    if hflags:
        if hflags != _AUTH:
            raise ProtocolError(Reason.BAD_VALUE,
                                f'header flags 0x{hflags:02x} set reserved bits')
        if key is None:
            raise ProtocolError(Reason.BAD_AUTH, 'frame carries a tag but no key is configured')
        tag_at = body_end - TAG_SIZE
        if not hmac.compare_digest(key.tag(data[:tag_at]), data[tag_at:body_end]):
            raise ProtocolError(Reason.BAD_AUTH, 'HMAC tag does not match')
    elif key is not None:
        raise ProtocolError(Reason.BAD_AUTH, 'frame has no tag but a key is configured')
    values = cls._FIELDS.unpack_from(data)
    cls._check(values)
    frame = cls._Twin(*values)
    _set_class(frame, '__class__', cls)         # see _mutable_twin
    return frame


def encode(frame, key=None):
    """Encode ``frame``; the same as ``frame.serialize(key)``."""
    return frame.serialize(key)


# ---------------------------------------------------------------------------
# serial stream framing


class StreamFramer:
    """Cut a byte stream into candidate frames, resynchronising on the sync bytes.

    :meth:`feed` returns the complete frames whose structure and CRC are
    valid, in stream order.  A candidate that fails is dropped and the search
    resumes one byte after its sync bytes, so a good frame hidden inside a
    corrupt or truncated one is still found.  Nothing is dropped silently:
    :attr:`counts` holds ``garbage_bytes`` (bytes outside any accepted
    frame), ``frames`` (accepted) and one counter per :class:`Reason` value
    for refused candidates.  Authentication and payload values are checked
    later by :func:`decode`.
    """

    #: the refusals a candidate can meet before :func:`decode` (its structure and CRC)
    REASONS = (Reason.BAD_VERSION, Reason.BAD_TYPE, Reason.BAD_LENGTH, Reason.BAD_CRC)

    def __init__(self):
        self._buf = bytearray()
        self.counts = {'frames': 0, 'garbage_bytes': 0, **{r.value: 0 for r in self.REASONS}}

    def feed(self, data):
        buf = self._buf
        buf += data
        out = []
        pos = 0          # everything before pos is consumed
        scan = 0         # where to look for the next sync
        size = len(buf)
        while True:
            i = buf.find(SYNC, scan)
            if i < 0:
                # keep a trailing first sync byte: the second may come next
                keep = size - 1 if size > pos and buf[-1] == SYNC[0] else size
                break
            if size - i < HEADER_SIZE:
                keep = i
                break
            try:
                total = _layout(buf[i:i + HEADER_SIZE])[1]
            except ProtocolError as exc:
                self.counts[exc.reason.value] += 1
                scan = i + 1
                continue
            if size - i < total:
                keep = i
                break
            end = i + total
            crc_at = end - CRC_SIZE
            if _crc(buf[i:crc_at], CRC_INIT) != (buf[crc_at] | buf[crc_at + 1] << 8):
                self.counts['bad_crc'] += 1
                scan = i + 1
                continue
            self.counts['garbage_bytes'] += i - pos
            self.counts['frames'] += 1
            out.append(bytes(buf[i:end]))
            pos = scan = end
        self.counts['garbage_bytes'] += keep - pos
        del buf[:keep]
        return out

    @property
    def pending(self):
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def flush(self):
        """End of stream: count what is held back as garbage and drop it."""
        self.counts['garbage_bytes'] += len(self._buf)
        self._buf.clear()


# ---------------------------------------------------------------------------
# replay window and endpoints


class ReplayWindow:
    """Sliding anti-replay window on the sequence number (RFC 4303 style).

    The newest accepted sequence number ``highest`` and the ``size - 1``
    numbers below it are tracked in a bitmap.  A frame is accepted if its
    number is above ``highest``, or inside the window and not seen before.
    A number seen before is ``REPLAYED``, one below the window ``STALE``,
    unless the frame's timestamp is newer than every timestamp accepted so
    far: then the sender has restarted its counter (reboot or wrap-around)
    and the window restarts at this frame (counted in :attr:`restarts`).
    A replayed frame can never be newer than the frames it was copied from.
    After a restart, frames stamped before the restart frame belong to the
    old session and are ``STALE`` whatever their number, so the old
    session's frames cannot be replayed into the new one.
    """

    def __init__(self, size=64):
        if not 1 <= size <= 1024:
            raise ValueError(f'replay window size {size} outside [1, 1024]')
        self.size = size
        self.highest = None
        self._bits = 0
        self.newest_stamp = -1
        self.session_stamp = -1      # stamp of the frame that began the current session
        self.restarts = 0

    def accept(self, seq, stamp_us):
        """Accept ``(seq, stamp_us)`` or raise ``STALE``/``REPLAYED``."""
        highest = self.highest
        if stamp_us < self.session_stamp:
            raise ProtocolError(Reason.STALE, f'seq {seq} stamped {stamp_us} us, before the '
                                              f'sender restarted at {self.session_stamp} us')
        if highest is None or seq > highest:
            shift = self.size if highest is None else seq - highest
            self._bits = ((self._bits << shift) | 1) & ((1 << self.size) - 1) \
                if shift < self.size else 1
            self.highest = seq
        else:
            offset = highest - seq
            if offset < self.size and not self._bits >> offset & 1:
                self._bits |= 1 << offset
            elif stamp_us > self.newest_stamp:
                self.restarts += 1
                self.highest, self._bits, self.session_stamp = seq, 1, stamp_us
            elif offset >= self.size:
                raise ProtocolError(Reason.STALE, f'seq {seq} is {offset} behind {highest}, '
                                                  f'window {self.size}')
            else:
                raise ProtocolError(Reason.REPLAYED, f'seq {seq} was already accepted')
        if stamp_us > self.newest_stamp:
            self.newest_stamp = stamp_us


class Receiver:
    """Accept frames for one robot: codec, authentication, robot id, replay window.

    :meth:`accept` returns the frame or ``None``; every refusal is counted in
    :attr:`counts` under its :class:`Reason` value and kept in
    :attr:`last_error`.  Checks run cheapest first, and the replay window is
    updated only by frames that passed everything else, so forged or foreign
    frames cannot move it.
    """

    def __init__(self, robot_id, key=None, window=64):
        self.robot_id = robot_id
        self.key = key
        self.window = ReplayWindow(window)
        self.counts = {r.value: 0 for r in Reason}
        self.accepted = 0
        self.last_error = None

    def reject(self, reason, detail):
        """Count a frame refused outside the codec (e.g. ``WRONG_PEER``)."""
        self.counts[reason.value] += 1
        self.last_error = ProtocolError(reason, detail)
        return None

    def accept(self, data):
        try:
            frame = decode(data, self.key)
            if frame.robot_id != self.robot_id:
                raise ProtocolError(Reason.WRONG_ROBOT,
                                    f'robot_id {frame.robot_id}, expected {self.robot_id}')
            self.window.accept(frame.seq, frame.stamp_us)
        except ProtocolError as exc:
            self.counts[exc.reason.value] += 1
            self.last_error = exc
            return None
        self.accepted += 1
        return frame

    @property
    def rejected(self):
        return sum(self.counts.values())


class Sender:
    """Number and encode the frames of one sender (one sequence counter)."""

    def __init__(self, robot_id, key=None, seq=0):
        self.robot_id = robot_id
        self.key = key
        self.seq = seq

    def pack(self, cls, stamp_us, *payload, **fields):
        frame = cls(self.robot_id, self.seq, stamp_us, *payload, **fields)
        data = frame.serialize(self.key)
        self.seq = (self.seq + 1) & U32_MAX
        return data


def check_robot_id(value):
    """Error message for a robot id outside the u16 field, else ``None``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= U16_MAX:
        return f'robot_id = {value!r} outside [0, {U16_MAX}]'
    return None


class LinkMonitor:
    """Link supervision: the link is ``up`` while valid frames keep arriving.

    ``never`` before the first frame, ``up`` while the newest one is at most
    ``timeout`` [s] old, ``down`` after that.  Times are in seconds on any
    one clock.
    """

    NEVER, UP, DOWN = 'never', 'up', 'down'

    def __init__(self, timeout):
        self.timeout = timeout
        self.last = None

    def seen(self, now):
        self.last = now

    def age(self, now):
        """Seconds since the newest frame, ``None`` before the first one."""
        return None if self.last is None else now - self.last

    def state(self, now):
        if self.last is None:
            return self.NEVER
        return self.UP if now - self.last <= self.timeout else self.DOWN


def to_us(t):
    """Seconds -> the integer microseconds of a frame timestamp."""
    return int(round(t * 1e6))


def from_us(stamp_us):
    """Frame timestamp [us] -> seconds."""
    return stamp_us * 1e-6
