"""
MERLIN protocol v2 codec.

Golden frames, round trips, every refusal reason, direction, v1, framer,
replay window (wrap), receiver bounds, key files.
"""
import dataclasses
import math
import os
import pathlib
import re
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from merlin_bridge import protocol as P
from merlin_bridge.protocol import (AuthKey, CommandFlags, CommandFrame, decode, encode,
                                    EstopFrame, HeartbeatFrame, LinkMonitor, ProtocolError, Reason,
                                    Receiver, ReplayWindow, Sender, StateFlags, StateFrame,
                                    StreamFramer)

import pytest

DOC = pathlib.Path(__file__).resolve().parents[1] / 'docs' / 'protocol.md'
KEY = AuthKey(bytes(range(32)))
T0 = 1_700_000_000_123_456

GOLDEN_FRAMES = {
    'STATE': (StateFrame(7, 42, T0, 1.5, -2.25, 0.75, 0.5, 0.125, 0.25,
                         StateFlags.SATURATED), None),
    'COMMAND': (CommandFrame(7, 43, T0 + 100_000, 0.375, -0.0625, CommandFlags.CLAMPED), None),
    'HEARTBEAT': (HeartbeatFrame(7, 44, T0 + 200_000), None),
    'ESTOP': (EstopFrame(7, 45, T0 + 300_000, 1), None),
    'STATE_AUTH': (StateFrame(7, 42, T0, 1.5, -2.25, 0.75, 0.5, 0.125, 0.25,
                              StateFlags.SATURATED), KEY),
    'COMMAND_AUTH': (CommandFrame(7, 43, T0 + 100_000, 0.375, -0.0625,
                                  CommandFlags.CLAMPED), KEY),
    'HEARTBEAT_ROBOT_AUTH': (HeartbeatFrame(7, 46, T0 + 400_000), KEY),
}
#: who sends each golden frame (the direction bit)
GOLDEN_FROM_ROBOT = {'STATE': True, 'COMMAND': False, 'HEARTBEAT': False, 'ESTOP': False,
                     'STATE_AUTH': True, 'COMMAND_AUTH': False, 'HEARTBEAT_ROBOT_AUTH': True}
GOLDEN_HEX = {
    'STATE': 'a54d02010207002a00000040222018240a06003200000000000000f83f00000000000002c000'
             '0000000000e83f000000000000e03f000000000000c03f000000000000d03f04009ca4',
    'COMMAND': 'a54d02020007002b000000e0a82118240a06001200000000000000d83f000000000000b0bf'
               '0200372a',
    'HEARTBEAT': 'a54d02030007002c000000802f2318240a06000000528c',
    'ESTOP': 'a54d02040007002d00000020b62418240a06000100012176',
    'STATE_AUTH': 'a54d02010307002a00000040222018240a06003200000000000000f83f00000000000002'
                  'c0000000000000e83f000000000000e03f000000000000c03f000000000000d03f0400'
                  'e6cff1d68496b616851afb493fde861606e9',
    'COMMAND_AUTH': 'a54d02020107002b000000e0a82118240a06001200000000000000d83f000000000000'
                    'b0bf0200bfec03c1f708b173b687261761a1a98abcd0',
    'HEARTBEAT_ROBOT_AUTH': 'a54d02030307002e000000c03c2618240a0600000039d77e71fbed8369dcde'
                            '62e6104b87027686',
}
#: version 1 frames (the golden frames of protocol v1), decoded without a key only
V1_HEX = {
    'STATE': 'a54d01010007002a00000040222018240a06003200000000000000f83f00000000000002c000'
             '0000000000e83f000000000000e03f000000000000c03f000000000000d03f04002728',
    'COMMAND_AUTH': 'a54d01020107002b000000e0a82118240a06001200000000000000d83f000000000000'
                    'b0bf02000987a64fa3b5ab8e14128ff408be4718bfc6',
    'HEARTBEAT': 'a54d01030007002c000000802f2318240a0600000052fe',
}


def crc_bitwise(data, crc=0xFFFF):
    """Compute the reference CRC-16/CCITT-FALSE, bit by bit, straight from the definition."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def reseal(data):
    """Recompute the CRC of a (modified) frame: tests the checks behind the CRC."""
    body = bytes(data[:-2])
    return body + struct.pack('<H', crc_bitwise(body))


def reason_of(data, key=None):
    with pytest.raises(ProtocolError) as info:
        decode(data, key)
    return info.value.reason


STATE = GOLDEN_FRAMES['STATE'][0]
STATE_BYTES = bytes.fromhex(GOLDEN_HEX['STATE'])


# -- CRC ---------------------------------------------------------------------

def test_crc_is_ccitt_false_with_the_standard_check_value():
    assert P.crc16(b'123456789') == 0x29B1
    assert crc_bitwise(b'123456789') == 0x29B1
    assert P.crc16(b'') == 0xFFFF


@given(st.binary(max_size=200))
def test_crc_matches_the_bitwise_reference(data):
    assert P.crc16(data) == crc_bitwise(data)


# -- golden frames -------------------------------------------------------------

@pytest.mark.parametrize('name', GOLDEN_HEX)
def test_golden_frame_encodes_byte_exactly(name):
    frame, key = GOLDEN_FRAMES[name]
    assert encode(frame, key, GOLDEN_FROM_ROBOT[name]).hex() == GOLDEN_HEX[name]


@pytest.mark.parametrize('name', GOLDEN_HEX)
def test_golden_frame_decodes_to_its_fields(name):
    frame, key = GOLDEN_FRAMES[name]
    got = decode(bytes.fromhex(GOLDEN_HEX[name]), key, GOLDEN_FROM_ROBOT[name])
    assert got == frame
    assert type(got) is type(frame)
    assert dataclasses.astuple(got) == dataclasses.astuple(frame)


def test_golden_frames_in_the_spec_are_the_codecs():
    text = DOC.read_text(encoding='utf-8')
    found = dict(re.findall(r'golden `(\w+)`.*?```hex\n(.*?)```', text, flags=re.S))
    assert set(found) == set(GOLDEN_HEX)
    for name, block in found.items():
        assert ''.join(block.split()) == GOLDEN_HEX[name], name


def test_state_layout_matches_the_spec_table_field_by_field():
    """Build the golden STATE from the spec's offset table alone, not from the codec."""
    out = bytearray(73)
    out[0:2] = b'\xa5\x4d'
    out[2], out[3], out[4] = 2, 1, 0x02            # version 2, STATE, FROM_ROBOT
    out[5:7] = (7).to_bytes(2, 'little')
    out[7:11] = (42).to_bytes(4, 'little')
    out[11:19] = T0.to_bytes(8, 'little')
    out[19:21] = (50).to_bytes(2, 'little')
    for offset, value in zip(range(21, 69, 8), (1.5, -2.25, 0.75, 0.5, 0.125, 0.25)):
        out[offset:offset + 8] = struct.pack('<d', value)
    out[69:71] = (0x0004).to_bytes(2, 'little')
    out[71:73] = crc_bitwise(out[:71]).to_bytes(2, 'little')
    assert bytes(out) == STATE_BYTES


@pytest.mark.parametrize('name,label', [('COMMAND_AUTH', b'MERLIN v2 station->robot'),
                                        ('HEARTBEAT_ROBOT_AUTH', b'MERLIN v2 robot->station')])
def test_tag_is_truncated_hmac_sha256_with_the_direction_key(name, label):
    """Tag: HMAC-SHA256(K_dir, header | payload)[:16], K_dir = HMAC-SHA256(key, label)."""
    import hashlib
    import hmac
    data = bytes.fromhex(GOLDEN_HEX[name])
    end = len(data) - 2 - 16
    k_dir = hmac.new(bytes(range(32)), label, hashlib.sha256).digest()
    assert data[end:end + 16] == hmac.new(k_dir, data[:end], hashlib.sha256).digest()[:16]
    assert data[end:end + 16] != hmac.new(bytes(range(32)), data[:end],
                                          hashlib.sha256).digest()[:16]


def test_decoded_frames_are_ordinary_frozen_instances():
    got = decode(STATE_BYTES)
    assert type(got) is StateFrame
    assert hash(got) == hash(STATE)
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.x = 0.0
    assert repr(got).startswith('StateFrame(robot_id=7, seq=42,')
    assert dataclasses.replace(got, x=2.0).x == 2.0


def test_sizes():
    assert (P.HEADER_SIZE, P.MIN_FRAME, P.MAX_FRAME, P.VERSION) == (21, 23, 89, 2)
    assert [c.SIZE for c in (StateFrame, CommandFrame, HeartbeatFrame, EstopFrame)] == \
        [73, 41, 23, 24]


# -- round trips -------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
header = {'robot_id': st.integers(0, P.U16_MAX), 'seq': st.integers(0, P.U32_MAX),
          'stamp_us': st.integers(0, P.U64_MAX)}
frames = st.one_of(
    st.builds(StateFrame, **header, x=finite, y=finite, theta=finite, v=finite, beta=finite,
              omega=finite, flags=st.integers(0, 7)),
    st.builds(CommandFrame, **header, v=finite, beta=finite, flags=st.integers(0, 3)),
    st.builds(HeartbeatFrame, **header),
    st.builds(EstopFrame, **header, engage=st.integers(0, 1)),
)


@settings(max_examples=300)
@given(frames, st.booleans())
def test_round_trip(frame, keyed):
    key = KEY if keyed else None
    from_robot = type(frame).FROM if type(frame).FROM is not None else keyed
    data = encode(frame, key, from_robot)
    assert len(data) == (type(frame).SIZE_AUTH if keyed else type(frame).SIZE)
    back = decode(data, key, from_robot)
    assert back == frame
    assert encode(back, key, from_robot) == data
    assert type(frame).parse(data, key) == frame
    assert P.frame_from_robot(data) is from_robot


# -- every refusal reason, with its boundary ------------------------------------------

def test_too_short_boundary():
    heartbeat = bytes.fromhex(GOLDEN_HEX['HEARTBEAT'])
    assert len(heartbeat) == 23 and decode(heartbeat) == GOLDEN_FRAMES['HEARTBEAT'][0]
    assert reason_of(heartbeat[:22]) is Reason.TOO_SHORT
    assert reason_of(b'') is Reason.TOO_SHORT


@pytest.mark.parametrize('index,value', [(0, 0xA4), (1, 0x4C), (0, 0x4D)])
def test_bad_sync(index, value):
    data = bytearray(STATE_BYTES)
    data[index] = value
    assert reason_of(reseal(data)) is Reason.BAD_SYNC


@pytest.mark.parametrize('version', [0, 3, 255])
def test_unknown_version(version):
    data = bytearray(STATE_BYTES)
    data[2] = version
    assert reason_of(reseal(data)) is Reason.BAD_VERSION


@pytest.mark.parametrize('msg_type', [0, 5, 255])
def test_unknown_type(msg_type):
    data = bytearray(bytes.fromhex(GOLDEN_HEX['ESTOP']))
    data[3] = msg_type
    assert reason_of(reseal(data)) is Reason.BAD_TYPE
    data[3] = 4
    assert decode(reseal(data)) == GOLDEN_FRAMES['ESTOP'][0]


@pytest.mark.parametrize('payload_len', [49, 51, 0])
def test_payload_length_must_match_the_type(payload_len):
    data = bytearray(STATE_BYTES)
    data[19:21] = payload_len.to_bytes(2, 'little')
    assert reason_of(reseal(data)) is Reason.BAD_LENGTH


def test_frame_length_must_match_the_header():
    assert reason_of(reseal(STATE_BYTES[:-3] + STATE_BYTES[-2:])) is Reason.BAD_LENGTH
    assert reason_of(STATE_BYTES + b'\x00') is Reason.BAD_LENGTH
    assert reason_of(STATE_BYTES[:-1]) is Reason.BAD_LENGTH
    # the AUTH bit announces 16 more bytes
    data = bytearray(STATE_BYTES)
    data[4] |= 1
    assert reason_of(reseal(data), KEY) is Reason.BAD_LENGTH


@pytest.mark.parametrize('bit', [8 * 5, 8 * 18 + 7, 8 * 30 + 3, 8 * 70 + 7, 8 * 71, 8 * 72 + 7])
def test_crc_mismatch(bit):
    """One flipped bit anywhere after the structural fields, CRC included."""
    assert reason_of(flip(STATE_BYTES, bit)) is Reason.BAD_CRC


@pytest.mark.parametrize('hflags', [0x04, 0x80, 0xFE])
def test_reserved_header_flags_are_refused(hflags):
    data = bytearray(STATE_BYTES)
    data[4] = hflags | 0x02
    assert reason_of(reseal(data)) is Reason.BAD_VALUE
    data[4] = 0x02
    assert decode(reseal(data)) == STATE


# -- direction (v2) ----------------------------------------------------------------------------

@pytest.mark.parametrize('name,flip_to', [('STATE', 0x00), ('COMMAND', 0x02)])
def test_state_comes_from_the_robot_and_command_from_the_station(name, flip_to):
    data = bytearray(bytes.fromhex(GOLDEN_HEX[name]))
    data[4] = flip_to
    assert reason_of(reseal(data)) is Reason.WRONG_DIRECTION
    with pytest.raises(ProtocolError) as info:
        GOLDEN_FRAMES[name][0].serialize(from_robot=not GOLDEN_FROM_ROBOT[name])
    assert info.value.reason is Reason.WRONG_DIRECTION


def test_a_reflected_frame_is_refused_before_its_tag_is_checked():
    """The station's own HEARTBEAT sent back to it: wrong direction (keyed and not)."""
    station_hb = GOLDEN_FRAMES['HEARTBEAT'][0]
    for key in (None, KEY):
        data = station_hb.serialize(key)
        assert decode(data, key, from_robot=False) == station_hb
        with pytest.raises(ProtocolError) as info:
            decode(data, key, from_robot=True)
        assert info.value.reason is Reason.WRONG_DIRECTION
    # the direction bit is under the tag: setting it needs the robot's key
    forged = bytearray(station_hb.serialize(KEY))
    forged[4] |= 0x02
    assert reason_of(reseal(forged), KEY) is Reason.BAD_AUTH


# -- version 1 ------------------------------------------------------------------------------

def test_v1_frames_decode_without_a_key():
    assert decode(bytes.fromhex(V1_HEX['STATE'])) == STATE
    assert decode(bytes.fromhex(V1_HEX['STATE']), from_robot=True) == STATE
    assert decode(bytes.fromhex(V1_HEX['HEARTBEAT']), from_robot=True) == \
        GOLDEN_FRAMES['HEARTBEAT'][0]
    assert encode(STATE, version=1).hex() == V1_HEX['STATE']
    assert reason_of(bytes.fromhex(V1_HEX['STATE'])[:2] + b'\x01' + STATE_BYTES[3:]) \
        is Reason.BAD_CRC


def test_v1_frames_are_refused_with_a_key_no_downgrade():
    for name in V1_HEX:
        with pytest.raises(ProtocolError, match='no downgrade') as info:
            decode(bytes.fromhex(V1_HEX[name]), KEY)
        assert info.value.reason is Reason.BAD_VERSION
    with pytest.raises(ProtocolError) as info:
        STATE.serialize(KEY, version=1)
    assert info.value.reason is Reason.BAD_VERSION


def test_v1_state_arriving_at_the_robot_is_the_wrong_direction():
    with pytest.raises(ProtocolError) as info:
        decode(bytes.fromhex(V1_HEX['STATE']), from_robot=False)
    assert info.value.reason is Reason.WRONG_DIRECTION


def test_authentication_failures():
    tagged = bytes.fromhex(GOLDEN_HEX['STATE_AUTH'])
    assert decode(tagged, KEY) == STATE
    assert reason_of(tagged) is Reason.BAD_AUTH                          # no key here
    assert reason_of(STATE_BYTES, KEY) is Reason.BAD_AUTH                # untagged
    assert reason_of(tagged, AuthKey(bytes(range(1, 33)))) is Reason.BAD_AUTH  # other key
    forged = bytearray(tagged)
    forged[73] ^= 0x01                                                   # tag bit, CRC redone
    assert reason_of(reseal(forged), KEY) is Reason.BAD_AUTH
    changed = bytearray(tagged)
    changed[21] ^= 0x01                                                  # payload, CRC redone
    assert reason_of(reseal(changed), KEY) is Reason.BAD_AUTH


@pytest.mark.parametrize('field', StateFrame.FLOATS)
@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_non_finite_state_values_are_refused_both_ways(field, value):
    offset = 21 + 8 * StateFrame.FLOATS.index(field)
    data = bytearray(STATE_BYTES)
    data[offset:offset + 8] = struct.pack('<d', value)
    with pytest.raises(ProtocolError) as info:
        decode(reseal(data))
    assert info.value.reason is Reason.NON_FINITE and field in str(info.value)
    with pytest.raises(ProtocolError) as info:
        dataclasses.replace(STATE, **{field: value}).serialize()
    assert info.value.reason is Reason.NON_FINITE and field in str(info.value)


def test_largest_finite_values_pass():
    big = StateFrame(1, 1, 1, 1.7976931348623157e308, 1.7976931348623157e308, -5e-324,
                     -1.7976931348623157e308, 0.0, -0.0)
    assert decode(big.serialize()) == big


@pytest.mark.parametrize('good,bad', [(7, 8), (7, 0x8000)])
def test_reserved_state_flags(good, bad):
    data = bytearray(STATE_BYTES)
    data[69:71] = good.to_bytes(2, 'little')
    assert decode(reseal(data)).flags == good
    data[69:71] = bad.to_bytes(2, 'little')
    assert reason_of(reseal(data)) is Reason.BAD_VALUE
    with pytest.raises(ProtocolError, match='reserved'):
        dataclasses.replace(STATE, flags=bad).serialize()


def test_reserved_command_flags():
    frame = GOLDEN_FRAMES['COMMAND'][0]
    assert decode(dataclasses.replace(frame, flags=3).serialize()).flags == 3
    with pytest.raises(ProtocolError, match='0x0004'):
        dataclasses.replace(frame, flags=4).serialize()


def test_estop_engage_must_be_0_or_1():
    data = bytearray(bytes.fromhex(GOLDEN_HEX['ESTOP']))
    data[21] = 0
    assert decode(reseal(data)).engage == 0
    data[21] = 2
    assert reason_of(reseal(data)) is Reason.BAD_VALUE
    with pytest.raises(ProtocolError, match='engage'):
        EstopFrame(1, 1, 1, 2).serialize()
    assert decode(EstopFrame(1, 1, 1, True).serialize()).engage == 1


@pytest.mark.parametrize('field,good,bad', [
    ('robot_id', P.U16_MAX, P.U16_MAX + 1), ('robot_id', 0, -1),
    ('seq', P.U32_MAX, P.U32_MAX + 1), ('stamp_us', P.U64_MAX, P.U64_MAX + 1),
    ('stamp_us', 0, -1), ('seq', 3, 3.0), ('robot_id', 1, '1'),
])
def test_encoder_names_header_values_out_of_range(field, good, bad):
    assert decode(dataclasses.replace(STATE, **{field: good}).serialize())
    with pytest.raises(ProtocolError) as info:
        dataclasses.replace(STATE, **{field: bad}).serialize()
    assert info.value.reason is Reason.BAD_VALUE and field in str(info.value)


@pytest.mark.parametrize('bad', ['1.0', None, 10 ** 400])
def test_encoder_refuses_non_numbers_and_huge_ints(bad):
    with pytest.raises(ProtocolError) as info:
        dataclasses.replace(STATE, v=bad).serialize()
    assert info.value.reason is Reason.BAD_VALUE and 'v ' in str(info.value)


def test_parse_of_a_different_type_is_unexpected():
    with pytest.raises(ProtocolError) as info:
        CommandFrame.parse(STATE_BYTES)
    assert info.value.reason is Reason.UNEXPECTED


def test_decode_accepts_bytearray_and_memoryview():
    assert decode(bytearray(STATE_BYTES)) == STATE
    assert decode(memoryview(STATE_BYTES)) == STATE


# -- replay window -------------------------------------------------------------------

def test_replay_window_boundaries():
    w = ReplayWindow(64)
    w.accept(100, 1000)
    w.accept(37, 900)                       # offset 63: inside, unseen
    with pytest.raises(ProtocolError) as info:
        w.accept(36, 900)                   # offset 64: outside
    assert info.value.reason is Reason.STALE
    with pytest.raises(ProtocolError) as info:
        w.accept(37, 900)
    assert info.value.reason is Reason.REPLAYED
    with pytest.raises(ProtocolError) as info:
        w.accept(100, 1000)
    assert info.value.reason is Reason.REPLAYED
    w.accept(99, 999)                       # reordered, unseen
    w.accept(101, 1001)
    w.accept(300, 1300)                     # a jump larger than the window
    with pytest.raises(ProtocolError):
        w.accept(101, 1001)
    w.accept(299, 1299)


def test_replay_window_size_one():
    w = ReplayWindow(1)
    w.accept(5, 5)
    with pytest.raises(ProtocolError) as info:
        w.accept(4, 4)
    assert info.value.reason is Reason.STALE
    w.accept(6, 6)


def test_sender_restart_is_recognised_by_a_newer_timestamp():
    w = ReplayWindow(64)
    for seq in range(1000, 1010):
        w.accept(seq, seq * 10)
    with pytest.raises(ProtocolError):
        w.accept(0, 1009 * 10)              # same timestamp as the newest: stale
    w.accept(0, 1009 * 10 + 1)              # newer: the sender restarted
    assert w.restarts == 1
    w.accept(1, 1009 * 10 + 2)
    for seq in (1005, 1010, 5000):          # replays from before the restart, any seq
        with pytest.raises(ProtocolError) as info:
            w.accept(seq, 1005 * 10)
        assert info.value.reason is Reason.STALE
    w.accept(2, 1009 * 10 + 1)              # same stamp as the restart frame: new session
    with pytest.raises(ProtocolError) as info:
        w.accept(1, 1009 * 10 + 2)
    assert info.value.reason is Reason.REPLAYED


# -- sequence wrap (serial number arithmetic, RFC 1982) ------------------------------------

U32 = P.U32_MAX


def test_wrap_with_equal_timestamps_is_one_step_ahead():
    w = ReplayWindow(64)
    for seq in (U32 - 2, U32 - 1, U32, 0, 1):
        w.accept(seq, 5000)                         # all stamped alike
    assert (w.highest, w.restarts) == (1, 0)
    with pytest.raises(ProtocolError) as info:
        w.accept(U32, 5000)
    assert info.value.reason is Reason.REPLAYED


def test_frame_reordered_across_the_wrap_is_accepted_once():
    w = ReplayWindow(64)
    w.accept(U32 - 1, 10)
    w.accept(1, 13)                                 # U32 and 0 still in flight
    w.accept(U32, 11)                               # 2 behind: inside the window
    w.accept(0, 12)
    for seq in (U32, 0):
        with pytest.raises(ProtocolError) as info:
            w.accept(seq, 12)
        assert info.value.reason is Reason.REPLAYED
    assert w.restarts == 0


@pytest.mark.parametrize('ahead,accepted', [(P.SEQ_HALF - 1, True), (P.SEQ_HALF, False)])
def test_half_the_sequence_space_is_ahead(ahead, accepted):
    """2**31 - 1 ahead is newer; 2**31 ahead counts as behind (far below the window)."""
    w = ReplayWindow(64)
    w.accept(U32 - 5, 100)
    seq = (U32 - 5 + ahead) & U32
    if accepted:
        w.accept(seq, 100)
        assert w.highest == seq
    else:
        with pytest.raises(ProtocolError) as info:
            w.accept(seq, 100)
        assert info.value.reason is Reason.STALE


def test_window_edge_across_the_wrap():
    w = ReplayWindow(64)
    w.accept(30, 100)                               # the window covers U32 - 32 .. 30
    w.accept((30 - 63) & U32, 99)                   # 63 behind, across the wrap
    with pytest.raises(ProtocolError) as info:
        w.accept((30 - 64) & U32, 99)
    assert info.value.reason is Reason.STALE


@pytest.mark.parametrize('size', [0, 1025])
def test_replay_window_size_bounds(size):
    with pytest.raises(ValueError, match=str(size)):
        ReplayWindow(size)


# -- receiver and sender ---------------------------------------------------------------

def test_receiver_counts_each_refusal_and_keeps_the_window_clean():
    rx = Receiver(robot_id=7, key=KEY)
    tx = Sender(7, KEY, seq=10)
    other_robot = Sender(8, KEY, seq=5000)
    good = tx.pack(StateFrame, 100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert rx.accept(other_robot.pack(StateFrame, 200, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) is None
    assert rx.accept(good) is not None          # seq 10 not made stale by robot 8's seq 5000
    assert rx.accept(good) is None              # replay
    assert rx.accept(Sender(7).pack(HeartbeatFrame, 300)) is None     # no tag
    assert rx.accept(b'\x00' * 40) is None
    assert rx.accept(tx.pack(HeartbeatFrame, 101)) is not None
    rx.reject(Reason.WRONG_PEER, 'from 10.0.0.9:1')
    assert rx.counts['wrong_robot'] == 1
    assert rx.counts['replayed'] == 1
    assert rx.counts['bad_auth'] == 1
    assert rx.counts['bad_sync'] == 1
    assert rx.counts['wrong_peer'] == 1
    assert (rx.accepted, rx.rejected) == (2, 5)
    assert rx.last_error.reason is Reason.WRONG_PEER
    assert set(rx.counts) == {r.value for r in Reason}


def test_receiver_checks_type_and_direction_before_anything_changes():
    rx = Receiver(robot_id=7, from_robot=True, types=(StateFrame, HeartbeatFrame))
    station = Sender(7, seq=10**6)
    robot = Sender(7, from_robot=True)
    assert rx.accept(station.pack(HeartbeatFrame, 100)) is None        # reflected
    assert rx.accept(station.pack(CommandFrame, 100, 0.5, 0.0)) is None
    assert rx.accept(robot.pack(EstopFrame, 100)) is None              # not taken here
    assert (rx.counts['wrong_direction'], rx.counts['unexpected_type']) == (2, 1)
    assert rx.window.highest is None and rx.accepted == 0
    assert rx.accept(robot.pack(HeartbeatFrame, 101)) is not None


@pytest.mark.parametrize('offset_us,accepted', [(1_000_000, True), (1_000_001, False),
                                                (-1_000_000, True), (-1_000_001, False)])
def test_receiver_bounds_the_stamp_by_the_clock(offset_us, accepted):
    now = 5_000_000_000
    rx = Receiver(robot_id=1, max_offset_us=1_000_000)
    got = rx.accept(Sender(1).pack(HeartbeatFrame, now + offset_us), now)
    assert (got is not None) == accepted
    if not accepted:
        assert rx.last_error.reason is Reason.BAD_STAMP and rx.window.highest is None


def test_far_future_stamp_and_top_seq_do_not_wedge_the_receiver():
    """Issue 10, item 3: seq 0xFFFFFFFF with a far-future stamp, then real frames."""
    now = 1_700_000_000_000_000
    rx = Receiver(robot_id=1, max_offset_us=1_000_000)
    forged = StateFrame(1, U32, P.U64_MAX // 2, *[0.0] * 6).serialize()
    assert rx.accept(forged, now) is None and rx.last_error.reason is Reason.BAD_STAMP
    tx = Sender(1, seq=3)
    for i in range(5):
        assert rx.accept(tx.pack(StateFrame, now + i, *[0.0] * 6), now + i) is not None


@pytest.mark.parametrize('stamp,accepted', [(2_000_000, True), (1_999_999, False)])
def test_receiver_refuses_frames_stamped_before_it_started(stamp, accepted):
    rx = Receiver(robot_id=1, max_offset_us=10**9, not_before_us=2_000_000)
    got = rx.accept(Sender(1).pack(HeartbeatFrame, stamp), 2_500_000)
    assert (got is not None) == accepted
    if not accepted:
        assert rx.last_error.reason is Reason.STALE and 'before this receiver' in \
            str(rx.last_error)


def test_sender_numbers_frames_and_wraps():
    tx = Sender(3, seq=P.U32_MAX)
    assert decode(tx.pack(HeartbeatFrame, 1)).seq == P.U32_MAX
    assert decode(tx.pack(CommandFrame, 2, 0.5, 0.1)).seq == 0
    assert decode(tx.pack(EstopFrame, 3, engage=0)).seq == 1


def test_link_monitor_boundary():
    link = LinkMonitor(0.5)
    assert link.state(10.0) == 'never' and link.age(10.0) is None
    link.seen(10.0)
    assert link.state(10.5) == 'up'
    assert link.state(10.5000001) == 'down'
    assert link.age(11.0) == pytest.approx(1.0)


def test_microsecond_conversion():
    assert P.to_us(1.000001) == 1_000_001
    assert P.from_us(P.to_us(1700000000.123456)) == pytest.approx(1700000000.123456, abs=1e-6)


# -- stream framer ---------------------------------------------------------------------

def good_frames(n, start=0):
    tx = Sender(1, seq=start)
    return [tx.pack(StateFrame, 1000 + i, i * 0.1, -i * 0.2, 0.01 * i, 0.5, 0.1, 0.2, 0)
            if i % 3 else tx.pack(CommandFrame, 1000 + i, 0.5, -0.1, 0) for i in range(n)]


def flip(data, bit):
    out = bytearray(data)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def hostile_stream(rng, good):
    """Good frames with garbage, truncated frames and bit-flipped frames between them."""
    parts = []
    bad = good_frames(len(good), start=10_000)
    for i, frame in enumerate(good):
        kind = i % 5
        if kind == 0:
            parts.append(rng.randbytes(rng.randrange(1, 60)))
        elif kind == 1:
            parts.append(bad[i][:rng.randrange(1, len(bad[i]))])
        elif kind == 2:
            parts.append(flip(bad[i], rng.randrange(len(bad[i]) * 8)))
        elif kind == 3:
            parts.append(P.SYNC + bytes([1, 1, 0]))   # a false start
        parts.append(frame)
    return b''.join(parts)


def test_framer_recovers_every_good_frame_from_a_hostile_stream():
    import random
    rng = random.Random(1234)
    good = good_frames(400)
    stream = hostile_stream(rng, good)
    framer = StreamFramer()
    out = []
    pos = 0
    while pos < len(stream):
        n = rng.randrange(1, 100)
        out += framer.feed(stream[pos:pos + n])
        pos += n
    assert out == good
    counts = framer.counts
    assert counts['frames'] == len(good)
    assert counts['bad_crc'] >= 80                  # the 80 bit-flipped frames at least
    assert counts['garbage_bytes'] + sum(map(len, out)) + framer.pending == len(stream)


@settings(max_examples=60)
@given(st.lists(st.integers(1, 200), min_size=1, max_size=60), st.integers(0, 2**32 - 1))
def test_framer_output_does_not_depend_on_chunking(cuts, seed):
    import random
    stream = hostile_stream(random.Random(seed), good_frames(30))
    framer = StreamFramer()
    out, pos, i = [], 0, 0
    while pos < len(stream):
        n = cuts[i % len(cuts)]
        out += framer.feed(stream[pos:pos + n])
        pos, i = pos + n, i + 1
    whole = StreamFramer()
    assert out == whole.feed(stream)
    assert framer.counts == whole.counts


def test_framer_finds_a_frame_inside_a_truncated_one():
    a, b = good_frames(2)
    stream = a[:30] + b                       # a's header announces 41+ bytes, b starts inside
    assert StreamFramer().feed(stream) == [b]


def test_framer_keeps_a_trailing_sync_byte_and_flushes():
    (a,) = good_frames(1)
    framer = StreamFramer()
    assert framer.feed(b'\x00\x01' + a[:1]) == []
    assert framer.pending == 1
    assert framer.feed(a[1:]) == [a]
    framer.feed(a[:10])
    framer.flush()
    assert framer.pending == 0
    assert framer.counts['garbage_bytes'] == 2 + 10


# -- keys -------------------------------------------------------------------------------

def test_load_key(tmp_path):
    path = tmp_path / 'robot.key'
    path.write_text('  ' + bytes(range(32)).hex() + '\n')
    os.chmod(path, 0o600)
    key = P.load_key(str(path))
    assert key.tag(STATE_BYTES[:71]) == KEY.tag(STATE_BYTES[:71])
    assert P.key_file_is_private(str(path))
    assert 'secret' in repr(key) and '0001' not in repr(key)
    os.chmod(path, 0o644)
    assert not P.key_file_is_private(str(path))


@pytest.mark.parametrize('text,match', [('00' * 15, '15 bytes'), ('zz' * 16, 'not a hex'),
                                        ('', '0 bytes')])
def test_bad_key_files_are_named(tmp_path, text, match):
    path = tmp_path / 'bad.key'
    path.write_text(text)
    os.chmod(path, 0o600)
    with pytest.raises(ValueError, match=match) as info:
        P.load_key(str(path))
    assert str(path) in str(info.value)


def test_missing_key_file_is_named(tmp_path):
    with pytest.raises(ValueError, match='cannot read') as info:
        P.load_key(str(tmp_path / 'none.key'))
    assert 'none.key' in str(info.value)


@pytest.mark.parametrize('mode,ok', [(0o600, True), (0o400, True), (0o640, False),
                                     (0o604, False), (0o644, False)])
def test_key_file_must_be_private(tmp_path, mode, ok):
    path = tmp_path / 'robot.key'
    path.write_text(bytes(range(32)).hex())
    os.chmod(path, mode)
    if ok:
        assert P.check_key_file(str(path)) is None and P.load_key(str(path))
    else:
        with pytest.raises(ValueError) as info:
            P.load_key(str(path))
        message = str(info.value)
        assert f'mode {mode:04o}' in message and f"chmod 600 '{path}'" in message
    assert P.load_key(str(path), require_private=False)


def test_key_file_of_another_user_is_refused(tmp_path, monkeypatch):
    path = tmp_path / 'robot.key'
    path.write_text(bytes(range(32)).hex())
    os.chmod(path, 0o600)
    monkeypatch.setattr(os, 'geteuid', lambda: os.stat(path).st_uid + 1)
    with pytest.raises(ValueError, match='not to the running user') as info:
        P.load_key(str(path))
    assert 'chown' in str(info.value)


def test_key_length_boundary():
    AuthKey(bytes(16))
    with pytest.raises(ValueError, match='15 bytes'):
        AuthKey(bytes(15))
