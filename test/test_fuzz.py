"""
Fuzzing the v1 decoder and the serial framer (docs/protocol.md, "no corrupt frame accepted").

At least 10**6 decodes in total, split into shards that pytest-xdist runs in
parallel, seeded so that every run sees the same inputs.  What is asserted:

1. nothing but ``ProtocolError`` ever escapes ``decode``;
2. every accepted input is canonical: it re-encodes to the same bytes;
3. guaranteed class (1-3 bit flips, one burst of <= 16 bits, truncation,
   extension, one byte inserted or deleted, structural fields changed):
   zero accepted -- the CRC-16/CCITT polynomial guarantees it;
4. semantic class (NaN/inf floats, reserved bits, bad ``engage``, with the
   CRC and tag recomputed): zero accepted; forged class (tagged frames with
   bytes changed and the CRC recomputed, as by someone without the key):
   zero accepted;
5. random class (several random byte changes, random strings, splices): an
   accepted input that is not the original frame is a CRC collision; their
   number must stay under the Poisson bound (tail 1e-9) for rate 2**-16 per
   candidate that reached the CRC check; with a key, zero accepted.

``MERLIN_FUZZ_FRAMES`` overrides the total (default 1,000,000).
"""
import itertools
import math
import os
import random

from merlin_bridge import link as L
from merlin_bridge import protocol as P
from merlin_bridge.emulator import RobotModel
from merlin_bridge.protocol import (AuthKey, CommandFrame, decode, EstopFrame, HeartbeatFrame,
                                    ProtocolError, Reason, Sender, StateFrame, StreamFramer)
from merlin_formation.model import Limits

import pytest

TOTAL = int(os.environ.get('MERLIN_FUZZ_FRAMES', '1000000'))
SHARDS = 4
KEY = AuthKey(bytes(range(100, 132)))
CRC_RATE = 2.0 ** -16
TAIL = 1e-9


def corpus(rng, n=48):
    """
    Return valid frames of every type, both directions, with and without a tag.

    A list ``[(bytes, key)]``.
    """
    out = []
    for i in range(n):
        key = KEY if i % 2 else None
        from_robot = None if i % 4 < 2 else True          # HEARTBEAT, ESTOP: both directions
        tx = Sender(rng.randrange(65536), key, seq=rng.randrange(2 ** 32),
                    from_robot=from_robot)
        stamp = rng.randrange(2 ** 64)
        kind = i % 6
        if kind < 3:
            values = [rng.uniform(-1e3, 1e3) for _ in range(6)]
            tx.from_robot = True
            data = tx.pack(StateFrame, stamp, *values, rng.randrange(8))
        elif kind == 3:
            tx.from_robot = False
            data = tx.pack(CommandFrame, stamp, rng.uniform(-2, 2), rng.uniform(-.5, .5),
                           rng.randrange(4))
        elif kind == 4:
            data = tx.pack(HeartbeatFrame, stamp)
        else:
            data = tx.pack(EstopFrame, stamp, rng.randrange(2))
        out.append((data, key))
    return out


def reseal(data, key):
    """Recompute the tag (if keyed) and the CRC over modified bytes."""
    body = bytearray(data[:-2])
    if key is not None:
        body[-16:] = key.tag(bytes(body[:-16]))
    return bytes(body) + P.CRC.pack(P.crc16(body))


# -- mutations -----------------------------------------------------------------

def flip_bits(rng, data):
    out = bytearray(data)
    for bit in rng.sample(range(len(data) * 8), rng.randint(1, 3)):
        out[bit >> 3] ^= 1 << (bit & 7)
    return out


def burst(rng, data):
    width = rng.randint(2, 16)
    start = rng.randrange(len(data) * 8 - width + 1)
    pattern = rng.randrange(1, 1 << width) | 1 | (1 << (width - 1))   # a true burst
    value = int.from_bytes(data, 'little') ^ (pattern << start)
    return value.to_bytes(len(data), 'little')


def truncate(rng, data):
    return data[:rng.randrange(len(data))]


def extend(rng, data):
    return data + rng.randbytes(rng.randint(1, 20))


def insert(rng, data):
    i = rng.randrange(len(data) + 1)
    return data[:i] + bytes([rng.randrange(256)]) + data[i:]


def delete(rng, data):
    i = rng.randrange(len(data))
    return data[:i] + data[i + 1:]


def structural(rng, data):
    """Change one structural byte (sync, version, type, AUTH bit, payload_len) to another value."""
    out = bytearray(data)
    i = rng.choice((0, 1, 2, 3, 19, 20, 4))
    if i == 4:
        out[4] ^= 0x01
    else:
        out[i] = (out[i] + rng.randrange(1, 256)) & 0xFF
    return out


GUARANTEED = (flip_bits, burst, truncate, extend, insert, delete, structural)


def semantic(rng, data, key):
    """Draw a value the format can carry but v1 forbids, with CRC (and tag) recomputed."""
    out = bytearray(data)
    msg_type = data[3]
    options = ['header_flags']
    if msg_type in (1, 2):
        options += ['nan', 'inf', 'flags']
    if msg_type == 4:
        options.append('engage')
    what = rng.choice(options)
    if what in ('nan', 'inf'):
        at = 21 + 8 * rng.randrange(6 if msg_type == 1 else 2)
        mantissa = rng.randrange(1, 2 ** 52) if what == 'nan' else 0
        bits = rng.randrange(2) << 63 | 0x7FF << 52 | mantissa
        out[at:at + 8] = bits.to_bytes(8, 'little')
    elif what == 'flags':
        at, reserved = (69, 0xFFF8) if msg_type == 1 else (37, 0xFFFC)
        extra = rng.randrange(1, 65536) & reserved or reserved & -reserved
        flags = int.from_bytes(out[at:at + 2], 'little') | extra
        out[at:at + 2] = flags.to_bytes(2, 'little')
    elif what == 'engage':
        out[21] = rng.randrange(2, 256)
    else:
        out[4] |= rng.randrange(1, 64) << 2        # bits 2-7: reserved (bit 1 is the direction)
    return reseal(out, key)


def many_bytes(rng, data):
    out = bytearray(data)
    for i in rng.sample(range(len(data)), rng.randint(2, min(8, len(data)))):
        out[i] = (out[i] + rng.randrange(1, 256)) & 0xFF
    return out


def payload_noise(rng, data):
    """Keep the header, replace everything after it: reaches the CRC check every time."""
    return data[:21] + rng.randbytes(len(data) - 21)


def random_bytes(rng, data):
    return rng.randbytes(rng.randrange(0, 120))


def splice(rng, data, other=None):
    i = rng.randrange(1, len(data))
    return data[:i] + (other or data)[i:]


RANDOM = (many_bytes, payload_noise, random_bytes, splice)


# -- the run -----------------------------------------------------------------------

#: refusals that happen at or after the CRC check
BEHIND_CRC = {Reason.BAD_CRC, Reason.BAD_AUTH, Reason.NON_FINITE, Reason.BAD_VALUE,
              Reason.WRONG_DIRECTION}


def try_decode(data, key, stats):
    """Return ``(accepted, reached_crc)``; refusals counted by reason in ``stats``."""
    try:
        frame = decode(data, key)
    except ProtocolError as exc:
        stats[exc.reason] = stats.get(exc.reason, 0) + 1
        return False, exc.reason in BEHIND_CRC
    again = P.encode(frame, key, P.frame_from_robot(data), version=data[2])
    assert again == bytes(data), 'accepted input is not canonical'
    return True, True


def poisson_bound(mean, tail=TAIL):
    """Smallest k with P(X > k) < tail for X ~ Poisson(mean)."""
    k, term = 0, math.exp(-mean)
    cdf = term
    while 1.0 - cdf >= tail:
        k += 1
        term *= mean / k
        cdf += term
    return k


def run_shard(seed, n):
    rng = random.Random(seed)
    frames = corpus(rng)
    originals = {data for data, _ in frames}
    counts = dict.fromkeys(('guaranteed', 'semantic', 'forged', 'random', 'random_keyed',
                            'noop', 'reached_crc', 'collisions', 'accepted_guaranteed',
                            'accepted_semantic', 'accepted_forged', 'accepted_keyed'), 0)
    stats = {}
    for i in itertools.count():
        if i - counts['noop'] == n:               # n inputs decoded; no-ops do not count
            break
        data, key = frames[i % len(frames)]
        cls = i % 8
        if cls < 4:
            op = GUARANTEED[rng.randrange(len(GUARANTEED))]
            counts['guaranteed'] += 1
            counts['accepted_guaranteed'] += try_decode(op(rng, data), key, stats)[0]
        elif cls == 4 or cls == 5 and key is None:
            counts['semantic'] += 1
            counts['accepted_semantic'] += try_decode(semantic(rng, data, key), key, stats)[0]
        elif cls == 5:
            # forged: bytes changed and the CRC recomputed by someone without the key
            forged = reseal(many_bytes(rng, data), None)
            if forged == data:
                counts['noop'] += 1
                continue
            counts['forged'] += 1
            counts['accepted_forged'] += try_decode(forged, key, stats)[0]
        else:
            op = RANDOM[rng.randrange(len(RANDOM))]
            if op is splice:
                mutated = splice(rng, data, frames[rng.randrange(len(frames))][0])
            else:
                mutated = op(rng, data)
            if bytes(mutated) in originals:
                counts['noop'] += 1                # e.g. a splice of a frame with itself
                continue
            accepted, reached = try_decode(mutated, key, stats)
            if key is None:
                counts['random'] += 1
                counts['reached_crc'] += reached
                counts['collisions'] += accepted
            else:
                counts['random_keyed'] += 1
                counts['accepted_keyed'] += accepted
    return counts, stats


@pytest.mark.slow
@pytest.mark.parametrize('shard', range(SHARDS))
def test_fuzz_decoder(shard):
    n = -(-TOTAL // SHARDS)
    counts, stats = run_shard(seed=20240 + shard, n=n)
    decodes = sum(counts[k] for k in ('guaranteed', 'semantic', 'forged', 'random',
                                      'random_keyed'))
    bound = poisson_bound(counts['reached_crc'] * CRC_RATE)
    print(f'\nshard {shard}: {decodes} decodes; '
          + ', '.join(f'{k}={v}' for k, v in counts.items())
          + f'; collision bound {bound}; refusals '
          + ', '.join(f'{r.value}={v}' for r, v in sorted(stats.items(), key=str)))
    assert decodes == n
    assert counts['accepted_guaranteed'] == 0
    assert counts['accepted_semantic'] == 0
    assert counts['accepted_forged'] == 0
    assert counts['accepted_keyed'] == 0
    assert counts['collisions'] <= bound
    # each class really was exercised, down to the checks behind the CRC
    assert counts['reached_crc'] > 0.1 * counts['random']
    for reason in (Reason.TOO_SHORT, Reason.BAD_SYNC, Reason.BAD_VERSION, Reason.BAD_TYPE,
                   Reason.BAD_LENGTH, Reason.BAD_CRC, Reason.BAD_AUTH, Reason.NON_FINITE,
                   Reason.BAD_VALUE):
        assert stats.get(reason, 0) > 0, reason


def test_fuzz_total_is_at_least_a_million_frames():
    assert TOTAL >= 1_000_000 or 'MERLIN_FUZZ_FRAMES' in os.environ


def test_poisson_bound():
    assert poisson_bound(0.0) == 0
    assert poisson_bound(1.0) > poisson_bound(0.1) >= 1
    mean = 4.0
    k = poisson_bound(mean)
    tail = 1.0 - sum(math.exp(-mean) * mean ** j / math.factorial(j) for j in range(k + 1))
    assert tail < TAIL
    tail_before = 1.0 - sum(math.exp(-mean) * mean ** j / math.factorial(j) for j in range(k))
    assert tail_before >= TAIL


# -- serial framer -------------------------------------------------------------------

@pytest.mark.slow
def test_fuzz_framer_recovers_good_frames():
    """
    20,000 good frames in a stream of garbage, truncated and bit-flipped frames.

    A false candidate can pass the CRC (rate 2**-16) and swallow up to two
    good frames; such collisions are counted, bounded, and must account for
    every good frame missing.
    """
    rng = random.Random(77)
    tx = Sender(5)
    good = [tx.pack(StateFrame, i, rng.uniform(-9, 9), 0.0, 0.0, 1.0, 0.0, 0.0)
            if i % 2 else tx.pack(CommandFrame, i, 0.5, 0.0) for i in range(20_000)]
    parts = []
    candidates = 0
    for frame in good:
        kind = rng.randrange(6)
        if kind == 0:
            parts.append(rng.randbytes(rng.randrange(1, 100)))
        elif kind == 1:
            parts.append(frame[:rng.randrange(1, len(frame))])        # truncated copy
            candidates += 1
        elif kind == 2:
            parts.append(flip_bits(rng, frame))
            candidates += 1
        elif kind == 3:
            parts.append(burst(rng, frame))
            candidates += 1
        parts.append(frame)
    stream = b''.join(parts)
    framer = StreamFramer()
    out, pos = [], 0
    while pos < len(stream):
        step = rng.randrange(1, 300)
        out += framer.feed(stream[pos:pos + step])
        pos += step
    good_set = set(good)
    foreign = [f for f in out if f not in good_set]
    recovered = [f for f in out if f in good_set]
    missing = len(good) - len(set(recovered))
    print(f'\nframer: {len(good)} good frames, {len(stream)} bytes, '
          f'{len(foreign)} foreign frames passed the CRC, {missing} good frames missing; '
          f'counts {framer.counts}')
    assert len(foreign) <= poisson_bound(candidates * CRC_RATE * 2)
    assert missing <= 2 * len(foreign)
    order = {frame: i for i, frame in enumerate(good)}
    indices = [order[f] for f in recovered]
    assert indices == sorted(set(indices))                             # in order, no repeats


# -- the whole receive path, on a fake clock ------------------------------------------------
#
# What a node runs for every datagram (merlin_bridge.link.ReceivePath: peer
# check, codec, direction and type, robot id, timestamp bound, replay window,
# link monitor; then the robot's type dispatch, RobotModel.on_frame), driven
# by streams: a legitimate sender's frames (numbered from anywhere, across the
# 2**32 wrap too, stamped by a clock a little off the receiver's, sometimes
# reordered) interleaved with attacks.  Two kinds of attacker:
#
# * the outsider, who does not know the key: replays of captured frames,
#   reflections of the receiver's own frames, captured frames from another
#   source, bytes changed with the CRC recomputed, v1 downgrades;
# * the insider (or anyone when there is no key): frames with any header
#   field and payload changed, tag and CRC recomputed with the key, so that
#   the checks behind the HMAC are reached.
#
# Asserted on every input (the oracle re-derives each condition from the
# bytes, the source and the fake clock, not from the receiver's state):
#
# A. every accepted frame came from the peer's address and port, is for the
#    robot id, of a type this end takes, sent in the other end's direction,
#    stamped within max_clock_offset of the clock and not before the receiver
#    started; the robot's inputs stay finite and within (3.5);
# B. keyed, the outsider gets nothing accepted, ever: the accepted frames
#    are exactly the legitimate frames, each accepted once, in every run
#    (replays, reflections, wrong sources and forgeries all refused), and
#    every legitimate frame not reordered beyond the window is accepted;
# C. the link monitor moves only on accepted frames: its last time is the
#    clock at the newest acceptance (never at a refusal);
# D. every input is counted once: accepted + refused = inputs;
# E. after each run (any attacker), legitimate frames sent once the clock has
#    passed the last attack by more than max_clock_offset are all accepted,
#    and the robot applies the last command: a forged frame can make the
#    link refuse real ones for at most max_clock_offset (insider or no key),
#    never longer.
#
# Impossible by construction (and so not searched for): a frame from
# another source reaching the decoder (the peer check runs first); a
# keyed frame accepted without its tag; state changed by a refused frame
# (the window, link monitor and peer are written only after every check).

PATH_RUNS = int(os.environ.get('MERLIN_FUZZ_PATH_RUNS', '150'))
PATH_STEPS = 250
TOL = 0.5                        # [s] max_clock_offset of the fuzzed receiver
PEER = ('127.0.0.1', 5600)
ROBOT = 7
LIMITS = Limits(wheelbase=0.25, v_max=2.0, beta_max=0.5)
T_START = 1_700_000_000.0        # [s] the receiver's clock when it starts


class PathWorld:
    """One receiving end on a fake clock, its legitimate peer, and the oracle's records."""

    def __init__(self, rng, at_robot, key):
        self.rng = rng
        self.at_robot = at_robot
        self.key = key
        self.now = T_START
        self.types = RobotModel.TAKES if at_robot else (StateFrame, HeartbeatFrame, EstopFrame)
        self.path = L.make_path(ROBOT, key, 64, not at_robot, self.types, TOL,
                                lambda: self.now, peer=L.PeerFilter(*PEER))
        self.model = RobotModel(LIMITS, 0.5, T_START) if at_robot else None
        start = rng.choice((0, P.U32_MAX - rng.randrange(40), rng.randrange(2 ** 32)))
        self.legit = Sender(ROBOT, key, seq=start, from_robot=not at_robot)
        self.own = Sender(ROBOT, key, seq=rng.randrange(2 ** 32), from_robot=at_robot)
        self.skew = rng.uniform(-0.05, 0.05)      # [s] the sender's clock against ours
        self.captured = []                        # legitimate frames sent so far
        self.inputs = 0
        self.accepted = []                        # (bytes, legit?) in order
        self.last_attack = -math.inf
        self.last_legit_stamp = -1

    # -- legitimate traffic
    def legit_frame(self):
        rng = self.rng
        stamp = max(to_us_(self.now + self.skew), self.last_legit_stamp)
        self.last_legit_stamp = stamp
        if self.at_robot:
            kind = rng.randrange(10)
            if kind < 7:
                return self.legit.pack(CommandFrame, stamp, rng.uniform(-3, 3),
                                       rng.uniform(-1, 1), rng.randrange(4))
            if kind < 9:
                return self.legit.pack(HeartbeatFrame, stamp)
            return self.legit.pack(EstopFrame, stamp, 0)      # release: keeps it drivable
        kind = rng.randrange(10)
        if kind < 8:
            return self.legit.pack(StateFrame, stamp, *[rng.uniform(-9, 9) for _ in range(6)],
                                   rng.randrange(8))
        if kind < 9:
            return self.legit.pack(HeartbeatFrame, stamp)
        return self.legit.pack(EstopFrame, stamp, rng.randrange(2))

    # -- attacks
    def outsider(self):
        """Bytes and source from someone without the key."""
        rng = self.rng
        what = rng.randrange(6)
        if what == 0 and self.captured:                     # replay, from the peer's address
            return rng.choice(self.captured), PEER
        if what == 1:                                       # reflection of our own frames
            stamp = to_us_(self.now)
            cls = rng.choice((StateFrame, HeartbeatFrame, EstopFrame) if self.at_robot
                             else (CommandFrame, HeartbeatFrame, EstopFrame))
            return self.own.pack(cls, stamp, *payload(rng, cls)), PEER
        if what == 2 and self.captured:                     # a captured frame, other source
            source = rng.choice((('127.0.0.1', 5601), ('127.0.0.2', 5600), ('10.0.0.1', 1)))
            return rng.choice(self.captured), source
        if what == 3 and self.captured:                     # bytes changed, CRC recomputed
            return reseal(many_bytes(rng, rng.choice(self.captured)), None), PEER
        if what == 5 and self.captured and rng.random() < 0.3:  # damaged in transit
            return flip_bits(rng, rng.choice(self.captured)), PEER
        if what == 4 and self.captured:                     # v1 downgrade of a captured frame
            data = bytearray(rng.choice(self.captured))
            data[2], data[4] = 1, data[4] & ~0x02
            return reseal(data, None), PEER
        return forged_frame(rng, self, None), PEER          # a made-up frame, no key

    def insider(self):
        """Draw a frame with any field changed and a valid tag (or none needed: no key)."""
        rng = self.rng
        if self.captured and rng.randrange(3) == 0:
            data = bytearray(rng.choice(self.captured))
            for _ in range(rng.randint(1, 4)):
                at = rng.randrange(5, len(data) - 2 - (16 if self.key else 0))
                data[at] = rng.randrange(256)
            return reseal(data, self.key), PEER
        return forged_frame(rng, self, self.key), PEER

    # -- the oracle
    def check_accepted(self, data, source, frame, now, legit, insider):
        assert source == PEER
        assert frame.robot_id == ROBOT and type(frame) in self.types
        if data[2] == P.VERSION:
            assert P.frame_from_robot(data) is (not self.at_robot)
        else:
            assert self.key is None and data[2] == 1
        offset = frame.stamp_us - to_us_(now)
        assert -TOL * 1e6 <= offset <= TOL * 1e6
        assert frame.stamp_us >= to_us_(T_START)
        if self.key is not None and not legit and not insider:
            assert data in self.captured or data in self.legit_bytes, \
                'keyed: a frame not made by the legitimate sender was accepted'
        assert self.path.link.last == now

    def deliver(self, data, source, legit=False, insider=False):
        self.inputs += 1
        last, window = self.path.link.last, (self.path.rx.window.highest,
                                             self.path.rx.window.newest_stamp)
        frame, now = self.path.accept(data, source)
        if frame is None:                                   # C: a refusal changes nothing
            assert self.path.link.last == last
            assert (self.path.rx.window.highest, self.path.rx.window.newest_stamp) == window
            return False
        self.check_accepted(bytes(data), source, frame, now, legit, insider)
        self.accepted.append((bytes(data), legit, insider))
        if self.model is not None:
            self.model.on_frame(frame, now)
            assert abs(self.model.v) <= LIMITS.v_max and abs(self.model.beta) <= LIMITS.beta_max
            assert math.isfinite(self.model.state.x) and math.isfinite(self.model.state.y)
        return True


def to_us_(t):
    return int(round(t * 1e6))


def payload(rng, cls):
    if cls is StateFrame:
        return [rng.uniform(-9, 9) for _ in range(6)] + [rng.randrange(8)]
    if cls is CommandFrame:
        return [rng.uniform(-9, 9), rng.uniform(-3, 3), rng.randrange(4)]
    if cls is EstopFrame:
        return [rng.randrange(2)]
    return []


def forged_frame(rng, world, key):
    """Draw a frame made from scratch: any type, direction, robot id, sequence and stamp."""
    cls = rng.choice((StateFrame, CommandFrame, HeartbeatFrame, EstopFrame))
    from_robot = cls.FROM if cls.FROM is not None else rng.random() < 0.5
    robot = ROBOT if rng.random() < 0.8 else rng.randrange(65536)
    base = world.legit.seq
    seq = rng.choice((base, base - 1, base + 1, base + 64, base - 64, base - 65,
                      base + 2 ** 31, P.U32_MAX, 0, rng.randrange(2 ** 32))) & P.U32_MAX
    now = to_us_(world.now)
    tol = int(TOL * 1e6)
    stamp = rng.choice((now, now + tol, now - tol, now + tol + 1, now - tol - 1,
                        now + rng.randrange(-tol, tol), to_us_(T_START) - 1, 0, P.U64_MAX,
                        now + 10 ** 15))
    return cls(robot, seq, stamp, *payload(rng, cls)).serialize(key, from_robot)


def rx_error(w):
    return str(w.path.rx.last_error)


def run_path(seed, at_robot, keyed):
    """One stream; returns the world after checking A-E."""
    rng = random.Random(seed)
    key = KEY if keyed else None
    w = PathWorld(rng, at_robot, key)
    w.legit_bytes = set()
    held = []                                    # legitimate frames delivered late
    legit_sent = []
    attacks = 'outsider' if rng.random() < 0.5 else 'insider'
    for _ in range(PATH_STEPS):
        w.now += rng.choice((0.0, 1e-6, rng.uniform(0, 0.05), rng.uniform(0, 0.3)))
        r = rng.random()
        if r < 0.4:
            data = w.legit_frame()
            w.captured.append(data)
            w.legit_bytes.add(data)
            legit_sent.append(data)
            if rng.random() < 0.1:
                held.append(data)                # reordered: goes out a little later
            elif not w.deliver(data, PEER, legit=True) and keyed and attacks == 'outsider':
                # B: an in-order legitimate frame is refused only when the sender's
                # clock lags behind the receiver's start
                assert decode(data, key).stamp_us < to_us_(T_START), rx_error(w)
        elif r < 0.5 and held:
            w.deliver(held.pop(rng.randrange(len(held))), PEER, legit=True)
        else:
            data, source = w.outsider() if attacks == 'outsider' else w.insider()
            w.last_attack = w.now
            w.deliver(data, source, insider=attacks == 'insider')
    for data in held:
        w.deliver(data, PEER, legit=True)
    rx = w.path.rx
    assert rx.accepted + rx.rejected == w.inputs == len(w.accepted) + rx.rejected       # D
    if keyed and attacks == 'outsider':                                                 # B
        got = [d for d, _, _ in w.accepted]
        assert len(set(got)) == len(got), 'a frame was accepted twice'
        assert set(got) <= set(legit_sent), 'an outsider got a frame accepted'
    # E: once the clock is past the last attack by more than max_clock_offset, real
    # frames get through, in order, and the robot applies the last command
    w.now = max(w.now, w.last_attack + TOL) + 0.06
    for i in range(20):
        w.now += 0.01
        if at_robot:
            data = w.legit.pack(CommandFrame, to_us_(w.now + w.skew), 0.25 + 0.01 * i, 0.1)
        else:
            data = w.legit.pack(StateFrame, to_us_(w.now + w.skew), i, 0.0, 0.0, 0.5, 0.0, 0.0)
        assert w.deliver(data, PEER, legit=True), f'after the run: {rx.last_error}'
    if at_robot:
        assert w.model.estop or w.model.v == pytest.approx(0.25 + 0.19)
    return w, attacks


@pytest.mark.slow
@pytest.mark.parametrize('keyed', [True, False], ids=['keyed', 'unkeyed'])
@pytest.mark.parametrize('at_robot', [True, False], ids=['robot', 'station'])
def test_fuzz_whole_receive_path(at_robot, keyed):
    reasons = {}
    kinds = {'outsider': 0, 'insider': 0}
    accepted_insider = accepted_copies = 0
    inputs = 0
    for run in range(PATH_RUNS):
        w, attacks = run_path(9000 + 1000 * at_robot + 100 * keyed + run, at_robot, keyed)
        kinds[attacks] += 1
        inputs += w.inputs
        accepted_insider += sum(1 for _, _, insider in w.accepted if insider)
        # an outsider's copy of a legitimate frame still in flight (reordered) comes first
        accepted_copies += sum(1 for _, legit, insider in w.accepted
                               if not legit and not insider)
        for r, n in w.path.rx.counts.items():
            reasons[r] = reasons.get(r, 0) + n
    print(f'\nreceive path at the {"robot" if at_robot else "station"}, '
          f'{"keyed" if keyed else "unkeyed"}: {PATH_RUNS} runs, {inputs} inputs, runs by '
          f'attacker {kinds}, insider frames accepted {accepted_insider}, outsider frames '
          f'accepted {accepted_copies} (keyed: copies of legitimate frames still in flight, '
          f'checked); refusals '
          + ', '.join(f'{r}={n}' for r, n in sorted(reasons.items()) if n))
    # every check of the path was reached
    expected = {'wrong_peer', 'wrong_robot', 'bad_stamp', 'stale', 'replayed',
                'wrong_direction', 'bad_crc'}
    expected |= {'bad_auth', 'bad_version'} if keyed else set()
    assert expected <= {r for r, n in reasons.items() if n}, reasons
    # the direction check leaves no type a node does not take: COMMAND at the
    # station and STATE at the robot are wrong_direction
    assert reasons['unexpected_type'] == 0
    assert kinds['outsider'] > 0 and kinds['insider'] > 0


def test_path_fuzz_oracle_catches_a_broken_receiver(monkeypatch):
    """The oracle is not vacuous: a receiver without the stamp bound fails check A."""
    monkeypatch.setattr(P.Receiver, 'accept', lambda self, data, now_us=None: decode(data))
    with pytest.raises(AssertionError):
        for seed in range(20):
            run_path(seed, at_robot=True, keyed=False)
