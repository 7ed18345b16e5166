"""
MERLIN protocol v2: frame codec, stream framer, authentication, replay window.

This module has no sockets and no ROS: bytes in, frames out (and back).
The wire format is specified in ``docs/protocol.md``; the tables there and
the constants here describe the same layout.

A frame is::

    header (21 B) | payload (fixed length per type) | [tag (16 B)] | CRC (2 B)

All fields are little-endian.  The CRC is CRC-16/CCITT-FALSE (polynomial
0x1021, initial value 0xFFFF, no reflection, no final XOR; check value 0x29B1
for ``b"123456789"``) over every byte before it, tag included.  The optional
tag is HMAC-SHA256 over header and payload, truncated to 16 bytes, with a
key derived per direction from the shared key.  Version 2 added the
direction bit ``FROM_ROBOT`` to the header flags (covered by the tag) and
the per-direction keys; v1 frames are still decoded, without a key only.

Decoding checks, in this order, before trusting any field: total length,
sync bytes, version, message type, payload length against the type, total
length against the payload length, CRC; then reserved header bits, the
direction, the authentication tag, and the payload values.  Every failure
raises one :class:`ProtocolError` whose :attr:`~ProtocolError.reason` says
which check failed.

The design follows websockets' ``frames.py``: an :class:`~enum.IntEnum` of
message types, one frozen dataclass per frame type, ``parse`` and
``serialize`` sharing one ``check()``.
"""
import binascii
import dataclasses
from dataclasses import dataclass
import enum
import hmac
import math
import operator
import os
import struct
from typing import ClassVar

VERSION = 2
#: the previous version: decoded without a key only (no downgrade when a key is set)
VERSION_1 = 1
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
    """Header flags byte (offset 4).  Reserved bits must be zero."""

    AUTH = 0x01          # a 16-byte HMAC tag follows the payload
    FROM_ROBOT = 0x02    # v2: sent by the robot (clear: sent by the station)


class StateFlags(enum.IntFlag):
    """Status flags of a STATE frame.  Reserved bits must be zero."""

    ESTOP = 0x0001       # emergency stop engaged: the robot holds v = 0
    LINK_LOSS = 0x0002   # no valid frame from the station within the link timeout: stopped
    SATURATED = 0x0004   # the last command was clamped to the actuator limits (3.5)


class CommandFlags(enum.IntFlag):
    """Flags of a COMMAND frame.  Reserved bits must be zero."""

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
    WRONG_DIRECTION = 'wrong_direction'
    # refused by the receiving endpoint rather than by the codec
    WRONG_ROBOT = 'wrong_robot'
    WRONG_PEER = 'wrong_peer'
    UNEXPECTED = 'unexpected_type'
    BAD_STAMP = 'bad_stamp'


class ProtocolError(ValueError):
    """Bad input.  :attr:`reason` is a :class:`Reason`; the message names the value."""

    def __init__(self, reason, detail):
        super().__init__(f'{reason.value}: {detail}')
        self.reason = reason
        self.detail = detail


# ---------------------------------------------------------------------------
# authentication


#: labels of the per-direction keys, ``HMAC-SHA256(key, label)``
KEY_LABELS = (b'MERLIN v2 station->robot', b'MERLIN v2 robot->station')


class AuthKey:
    """
    The shared HMAC-SHA256 key and the two direction keys derived from it.

    ``K_dir = HMAC-SHA256(key, KEY_LABELS[dir])``: one key for the frames
    the station sends, another for the robot's, so that a tag made in one
    direction is never valid in the other, and never equal to a v1 tag
    (made with the shared key itself).  :meth:`tag` picks the direction
    key from the ``FROM_ROBOT`` bit of the header it is given.
    """

    __slots__ = ('_keys',)

    def __init__(self, key):
        key = bytes(key)
        if len(key) < MIN_KEY_BYTES:
            raise ValueError(f'authentication key has {len(key)} bytes, '
                             f'at least {MIN_KEY_BYTES} are required')
        self._keys = tuple(hmac.digest(key, label, 'sha256') for label in KEY_LABELS)

    def tag(self, data):
        """16-byte tag of ``data`` (header and payload; header flags at offset 4)."""
        return hmac.digest(self._keys[data[4] >> 1 & 1], data, 'sha256')[:TAG_SIZE]

    def __repr__(self):
        return 'AuthKey(<secret>)'


def check_key_file(path):
    """
    Error message unless ``path`` belongs to the running user with mode 0600 or stricter.

    ``None`` when the file is private; the message names the path, what is
    wrong and the command that fixes it.
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        return f'key_file {path!r}: cannot read: {exc}'
    uid = os.geteuid()
    if st.st_uid != uid:
        return (f'key_file {path!r} belongs to uid {st.st_uid}, not to the running user '
                f'(uid {uid}): chown {uid} {path!r}')
    mode = st.st_mode & 0o777
    if mode & 0o077:
        return (f'key_file {path!r} has mode {mode:04o}: group or others may read it; '
                f'mode 0600 or stricter is required: chmod 600 {path!r}')
    return None


def load_key(path, require_private=True):
    """
    Read an :class:`AuthKey` from a file holding the key as hex digits.

    The file holds at least 32 hex digits (16 bytes; 64 digits = 32 bytes are
    recommended), surrounding whitespace ignored.  With ``require_private``
    the file must belong to the running user and have mode 0600 or
    stricter (:func:`check_key_file`).  Raises ``ValueError`` naming the
    path and the problem.
    """
    if require_private:
        error = check_key_file(path)
        if error:
            raise ValueError(error)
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
    """Return ``True`` unless group or others may read the key file."""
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
    """
    Behaviour shared by the frame dataclasses.

    Header fields come first, in wire order: ``robot_id``, ``seq``,
    ``stamp_us`` [us]; the payload fields follow in wire order.  The
    :func:`_frame_type` decorator attaches the wire constants.
    """

    __slots__ = ()
    TYPE: ClassVar[MsgType]
    #: who sends this type: ``True`` robot, ``False`` station, ``None`` either
    FROM: ClassVar = None
    #: float payload fields (must be finite)
    FLOATS: ClassVar[tuple] = ()
    #: allowed bits of the ``flags`` field, ``None`` if the type has none
    FLAGS: ClassVar = None

    def check(self):
        """
        Raise :class:`ProtocolError` unless the field values are valid.

        :meth:`serialize` and :func:`decode` both run the same test,
        :meth:`_check`, on the tuple of field values.
        """
        type(self)._check(self._values(self))

    @classmethod
    def _check(cls, values):
        """
        Check a tuple of field values in wire order (see :meth:`check`).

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

    def serialize(self, key=None, from_robot=None, version=VERSION):
        """
        Encode to bytes; ``key`` (:class:`AuthKey`) appends the HMAC tag.

        ``from_robot`` sets the direction bit; ``None`` means the type's own
        direction (STATE: robot, COMMAND: station) and the station's for
        HEARTBEAT and ESTOP.  ``version=1`` writes a v1 frame (no
        direction bit, never with a key): for tests and v1 peers.
        """
        cls = type(self)
        values = cls._values(self)
        cls._check(values)
        if from_robot is None:
            from_robot = cls.FROM is True
        elif cls.FROM is not None and from_robot is not cls.FROM:
            raise ProtocolError(Reason.WRONG_DIRECTION, f'{cls.TYPE.name} frames are sent by '
                                                        f'the {_SIDE[cls.FROM]} only')
        hflags = 0 if key is None else _AUTH
        if version == VERSION:
            hflags |= _FROM_ROBOT if from_robot else 0
        elif version != VERSION_1 or key is not None:
            raise ProtocolError(Reason.BAD_VERSION, f'cannot encode version {version!r}'
                                + (' with a key' if version == VERSION_1 else ''))
        try:
            body = cls._BODY.pack(SYNC, version, cls.TYPE, hflags,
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
    def parse(cls, data, key=None, from_robot=None):
        """Decode ``data`` as a frame of this type (see :func:`decode`)."""
        frame = decode(data, key, from_robot)
        if type(frame) is not cls:
            raise ProtocolError(Reason.UNEXPECTED,
                                f'expected {cls.TYPE.name}, got {frame.TYPE.name}')
        return frame


def _mutable_twin(cls):
    """
    Make a private mutable dataclass with the fields, hence the slot layout, of ``cls``.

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
_FROM_ROBOT = int(HeaderFlags.FROM_ROBOT)
_SIDE = {True: 'robot', False: 'station'}
_CRC_PACK = CRC.pack
_set_class = object.__setattr__
_STATE_FLAGS = int(StateFlags.ESTOP | StateFlags.LINK_LOSS | StateFlags.SATURATED)
_COMMAND_FLAGS = int(CommandFlags.WATCHDOG | CommandFlags.CLAMPED)


@_frame_type(MsgType.STATE, '6dH')
@dataclass(frozen=True, slots=True)
class StateFrame(_Frame):
    """
    Robot -> station: measured state at ``stamp_us``.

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
    FROM: ClassVar = True


@_frame_type(MsgType.COMMAND, '2dH')
@dataclass(frozen=True, slots=True)
class CommandFrame(_Frame):
    """
    Station -> robot: drive at ``v`` [m/s] with steering angle ``beta`` [rad].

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
    FROM: ClassVar = False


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
_V2_HFLAGS = _AUTH | _FROM_ROBOT
_LAYOUT = {}
for _cls in _TYPES.values():
    _LAYOUT[_cls.TYPE] = (_cls, _cls.PAYLOAD_LEN, _cls.SIZE)
    _LAYOUT[_cls.TYPE | _AUTH << 8] = (_cls, _cls.PAYLOAD_LEN, _cls.SIZE_AUTH)
del _cls


def _layout(header):
    """
    ``(class, total length)`` announced by a header, or raise :class:`ProtocolError`.

    ``header`` holds at least :data:`HEADER_SIZE` bytes starting with the
    sync bytes.  Only the structural fields are read: version (2, or 1),
    type, the AUTH bit and the payload length.  Shared by :func:`decode`
    and :class:`StreamFramer`.
    """
    if header[2] != VERSION and header[2] != VERSION_1:
        raise ProtocolError(Reason.BAD_VERSION, f'version {header[2]}, expected {VERSION} '
                                                f'(or {VERSION_1} without a key)')
    layout = _LAYOUT.get(header[3] | (header[4] & _AUTH) << 8)
    if layout is None:
        raise ProtocolError(Reason.BAD_TYPE, f'message type {header[3]} is not defined')
    cls, payload_len, total = layout
    got = header[19] | header[20] << 8
    if got != payload_len:
        raise ProtocolError(Reason.BAD_LENGTH, f'{cls.TYPE.name} payload length {got}, '
                                               f'expected {payload_len}')
    return cls, total


def frame_from_robot(data):
    """
    Return the direction bit of a decoded v2 frame's bytes: ``True`` if the robot sent it.

    ``None`` for a v1 frame, which has no direction bit.
    """
    return bool(data[4] & _FROM_ROBOT) if data[2] == VERSION else None


def decode(data, key=None, from_robot=None):
    """
    Decode one complete frame; raise :class:`ProtocolError` on bad input.

    ``key`` is an :class:`AuthKey` or ``None``.  With a key, only v2 frames
    with a valid tag are accepted (a v1 frame is ``bad_version``: no
    downgrade); without one, tagged frames are refused too (they cannot be
    verified) and v1 frames are decoded.  A v2 frame's direction bit must
    match its type (STATE from the robot, COMMAND from the station) and,
    unless ``from_robot`` is ``None``, equal ``from_robot``
    (``wrong_direction``); so must the type of a v1 frame.
    """
    n = len(data)
    if n < MIN_FRAME:
        raise ProtocolError(Reason.TOO_SHORT, f'{n} bytes, a frame has at least {MIN_FRAME}')
    if data[0] != _SYNC0 or data[1] != _SYNC1:
        raise ProtocolError(Reason.BAD_SYNC,
                            f'sync {bytes(data[:2]).hex()}, expected {SYNC.hex()}')
    version = data[2]
    layout = _LAYOUT.get(data[3] | (data[4] & _AUTH) << 8) \
        if version == VERSION or version == VERSION_1 else None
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
    if version == VERSION:
        if hflags & ~_V2_HFLAGS:
            raise ProtocolError(Reason.BAD_VALUE, f'header flags 0x{hflags:02x} set reserved '
                                                  f'bits 0x{hflags & ~_V2_HFLAGS:02x}')
        sent_by_robot = bool(hflags & _FROM_ROBOT)
    else:
        if key is not None:
            raise ProtocolError(Reason.BAD_VERSION, f'version {VERSION_1} frames are refused '
                                                    f'when a key is configured (no downgrade)')
        if hflags & ~_AUTH:
            raise ProtocolError(Reason.BAD_VALUE, f'header flags 0x{hflags:02x} set reserved '
                                                  f'bits 0x{hflags & ~_AUTH:02x}')
        sent_by_robot = cls.FROM if cls.FROM is not None else from_robot
    if (cls.FROM is not None and sent_by_robot is not cls.FROM) or \
            (from_robot is not None and sent_by_robot is not from_robot):
        raise ProtocolError(Reason.WRONG_DIRECTION,
                            f'{cls.TYPE.name} from the {_SIDE[bool(sent_by_robot)]}'
                            + ('' if from_robot is None else
                               f', this end takes frames from the {_SIDE[from_robot]}'))
    if hflags & _AUTH:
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


def encode(frame, key=None, from_robot=None, version=VERSION):
    """Encode ``frame``; the same as ``frame.serialize(key, from_robot, version)``."""
    return frame.serialize(key, from_robot, version)


# ---------------------------------------------------------------------------
# serial stream framing


class StreamFramer:
    """
    Cut a byte stream into candidate frames, resynchronising on the sync bytes.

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


SEQ_HALF = 1 << 31          # serial number arithmetic on the u32 seq (RFC 1982)


class ReplayWindow:
    """
    Sliding anti-replay window on the sequence number (RFC 4303 style).

    Sequence numbers are compared in serial number arithmetic modulo 2**32
    (RFC 1982): ``seq`` is *ahead* of the newest accepted number
    ``highest`` when ``(seq - highest) mod 2**32`` is in ``[1, 2**31)``,
    otherwise it is *behind* by ``(highest - seq) mod 2**32``.  So the wrap
    from 0xFFFFFFFF to 0 is one step ahead, whatever the timestamps, and a
    frame reordered across the wrap is inside the window like any other.

    ``highest`` and the ``size - 1`` numbers behind it are tracked in a
    bitmap.  A frame is accepted if it is ahead, or inside the window and
    not seen before.  A number seen before is ``REPLAYED``, one behind the
    window ``STALE``, unless the frame's timestamp is newer than every
    timestamp accepted so far: then the sender has restarted its counter
    (reboot) and the window restarts at this frame (counted in
    :attr:`restarts`).  A replayed frame can never be newer than the frames
    it was copied from.  After a restart, frames stamped before the restart
    frame belong to the old session and are ``STALE`` whatever their
    number, so the old session's frames cannot be replayed into the new one.

    The window trusts the timestamps it is given: the receiver bounds them
    against its clock first (:class:`Receiver`), so that one forged
    far-future stamp cannot make every later frame look old.
    """

    def __init__(self, size=64):
        if not 1 <= size <= 1024:
            raise ValueError(f'replay window size {size} outside [1, 1024]')
        self.size = size
        self.highest = None
        self._bits = 0
        self._mask = (1 << size) - 1
        self.newest_stamp = -1
        self.session_stamp = -1      # stamp of the frame that began the current session
        self.restarts = 0

    def accept(self, seq, stamp_us):
        """Accept ``(seq, stamp_us)`` or raise ``STALE``/``REPLAYED``."""
        highest = self.highest
        if stamp_us < self.session_stamp:
            raise ProtocolError(Reason.STALE, f'seq {seq} stamped {stamp_us} us, before the '
                                              f'sender restarted at {self.session_stamp} us')
        ahead = self.size if highest is None else (seq - highest) & U32_MAX
        if 0 < ahead < SEQ_HALF:
            self._bits = ((self._bits << ahead) | 1) & self._mask if ahead < self.size else 1
            self.highest = seq
        else:
            offset = (highest - seq) & U32_MAX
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
    """
    Accept frames for one robot: codec, direction and type, robot id, timestamp, replay window.

    :meth:`accept` returns the frame or ``None``; every refusal is counted in
    :attr:`counts` under its :class:`Reason` value and described by
    :attr:`last_error` (built only when asked for).  Checks run cheapest
    first, and nothing is changed by a frame that did not pass everything:
    the replay window only sees frames of the right direction, type and
    robot whose stamp is within ``max_offset_us`` of the receiver's clock
    and not before ``not_before_us`` (the receiver's start, by default: a
    frame stamped before this receiver existed belongs to a session it
    never saw, so a recording replayed after a restart is ``STALE``).

    Parameters
    ----------
    robot_id : int
    key : AuthKey or None
    window : int
        Replay window size.
    from_robot : bool or None
        The direction this end takes (``True`` at the station); ``None``:
        either (tests, tools).
    types : iterable of frame classes, optional
        The frame types this end takes; others are ``unexpected_type``.
    max_offset_us : int or None
        [us] bound on ``|stamp_us - now_us|``; ``None``: no bound.  It is
        not applied to a frame given ``now_us = None`` (no clock yet).
    not_before_us : int
        [us] frames stamped earlier are ``STALE``.

    """

    def __init__(self, robot_id, key=None, window=64, from_robot=None, types=None,
                 max_offset_us=None, not_before_us=-1):
        self.robot_id = robot_id
        self.key = key
        self.window = ReplayWindow(window)
        self.from_robot = from_robot
        self.types = None if types is None else frozenset(types)
        self.max_offset_us = max_offset_us
        self.not_before_us = not_before_us
        self.counts = {r.value: 0 for r in Reason}
        self.accepted = 0
        self._last = None           # (reason, detail or a callable that makes it)

    def reject(self, reason, detail):
        """
        Count a frame refused outside the codec (e.g. ``WRONG_PEER``).

        ``detail`` is a string or a callable making one when
        :attr:`last_error` is read: the refusal path builds no string.
        """
        self.counts[reason.value] += 1
        self._last = (reason, detail)
        return None

    @property
    def last_error(self):
        """Return the newest refusal as a :class:`ProtocolError`, ``None`` before the first."""
        if self._last is None:
            return None
        reason, detail = self._last
        if isinstance(detail, ProtocolError):
            return detail
        return ProtocolError(reason, detail() if callable(detail) else detail)

    def accept(self, data, now_us=None):
        """Return the frame in ``data`` received at ``now_us`` [us], or ``None`` (counted)."""
        try:
            frame = decode(data, self.key, self.from_robot)
            if self.types is not None and type(frame) not in self.types:
                raise ProtocolError(Reason.UNEXPECTED,
                                    f'{frame.TYPE.name} frames are not taken at this end')
            if frame.robot_id != self.robot_id:
                raise ProtocolError(Reason.WRONG_ROBOT,
                                    f'robot_id {frame.robot_id}, expected {self.robot_id}')
            stamp = frame.stamp_us
            if self.max_offset_us is not None and now_us is not None and \
                    not -self.max_offset_us <= stamp - now_us <= self.max_offset_us:
                raise ProtocolError(Reason.BAD_STAMP,
                                    f'stamp {stamp} us is {(stamp - now_us) * 1e-6:+.6f} s from '
                                    f'the clock ({now_us} us), beyond max_clock_offset = '
                                    f'{self.max_offset_us * 1e-6:g} s')
            if stamp < self.not_before_us:
                raise ProtocolError(Reason.STALE,
                                    f'stamp {stamp} us is before this receiver started '
                                    f'({self.not_before_us} us): a recording from an earlier '
                                    f'session')
            self.window.accept(frame.seq, stamp)
        except ProtocolError as exc:
            self.counts[exc.reason.value] += 1
            self._last = (exc.reason, exc)
            return None
        self.accepted += 1
        return frame

    @property
    def rejected(self):
        return sum(self.counts.values())


class Sender:
    """
    Number and encode the frames of one sender (one sequence counter).

    ``from_robot``: the direction bit of every frame (``None``: each type's
    own, the station's for HEARTBEAT and ESTOP).
    """

    def __init__(self, robot_id, key=None, seq=0, from_robot=None):
        self.robot_id = robot_id
        self.key = key
        self.seq = seq
        self.from_robot = from_robot

    def pack(self, cls, stamp_us, *payload, **fields):
        frame = cls(self.robot_id, self.seq, stamp_us, *payload, **fields)
        data = frame.serialize(self.key, self.from_robot)
        self.seq = (self.seq + 1) & U32_MAX
        return data


def check_robot_id(value):
    """Error message for a robot id outside the u16 field, else ``None``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= U16_MAX:
        return f'robot_id = {value!r} outside [0, {U16_MAX}]'
    return None


class LinkMonitor:
    """
    Link supervision: the link is ``up`` while valid frames keep arriving.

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
