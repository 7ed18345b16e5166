"""Fuzzing the v1 decoder and the serial framer (docs/protocol.md, "no corrupt frame accepted").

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

import pytest

from merlin_bridge import protocol as P
from merlin_bridge.protocol import (AuthKey, CommandFrame, EstopFrame, HeartbeatFrame,
                                    ProtocolError, Reason, Sender, StateFrame, StreamFramer,
                                    decode)

TOTAL = int(os.environ.get('MERLIN_FUZZ_FRAMES', '1000000'))
SHARDS = 4
KEY = AuthKey(bytes(range(100, 132)))
CRC_RATE = 2.0 ** -16
TAIL = 1e-9


def corpus(rng, n=48):
    """Valid frames of every type, with and without a tag: ``[(bytes, key), ...]``."""
    out = []
    for i in range(n):
        key = KEY if i % 2 else None
        tx = Sender(rng.randrange(65536), key, seq=rng.randrange(2 ** 32))
        stamp = rng.randrange(2 ** 64)
        kind = i % 6
        if kind < 3:
            values = [rng.uniform(-1e3, 1e3) for _ in range(6)]
            data = tx.pack(StateFrame, stamp, *values, rng.randrange(8))
        elif kind == 3:
            data = tx.pack(CommandFrame, stamp, rng.uniform(-2, 2), rng.uniform(-.5, .5),
                           rng.randrange(4))
        elif kind == 4:
            data = tx.pack(HeartbeatFrame, stamp)
        else:
            data = tx.pack(EstopFrame, stamp, rng.randrange(2))
        out.append((data, key))
    return out


def reseal(data, key):
    """New tag (if keyed) and CRC over modified bytes."""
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
    """A value the format can carry but v1 forbids, with CRC (and tag) recomputed."""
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
        out[4] |= rng.randrange(1, 128) << 1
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
BEHIND_CRC = {Reason.BAD_CRC, Reason.BAD_AUTH, Reason.NON_FINITE, Reason.BAD_VALUE}


def try_decode(data, key, stats):
    """``(accepted, reached_crc)``; refusals counted by reason in ``stats``."""
    try:
        frame = decode(data, key)
    except ProtocolError as exc:
        stats[exc.reason] = stats.get(exc.reason, 0) + 1
        return False, exc.reason in BEHIND_CRC
    assert P.encode(frame, key) == bytes(data), 'accepted input is not canonical'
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
    print(f'\nshard {shard}: {decodes} decodes; ' + ', '.join(f'{k}={v}' for k, v in
                                                           counts.items())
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
    """20,000 good frames in a stream of garbage, truncated and bit-flipped frames.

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
