"""The step protocol's rules (merlin.sim.lockstep), without DDS: arrival order never matters."""
import itertools
import random

from merlin.sim.lockstep import (AckedInput, AnswerTracker, DirectInput, next_step_ns, step_ns,
                                 StepGate, WATCHDOG)

import pytest

TS = 0.1


def test_step_stamps_are_the_sim_s_k_times_ts_in_integer_nanoseconds():
    assert step_ns(3, 0.1) == 300_000_000          # 3 * 0.1 = 0.30000000000000004 s
    assert [next_step_ns(step_ns(k, TS), TS) for k in range(1000)] == \
        [step_ns(k + 1, TS) for k in range(1000)]
    assert next_step_ns(step_ns(599, 0.01), 0.01) == step_ns(600, 0.01)


def _acked_events(steps, released):
    """
    Return the events a follower sees for ``steps`` steps: (kind, step, payload).

    Its buffer releases ``released[k]`` messages at step k.
    """
    ev, seq = [], 0
    for k in range(steps):
        ev.append(('own', k, f'own{k}'))
        msgs = []
        for _ in range(released[k]):
            seq += 1
            msgs.append(('data', k, f'm{seq}'))
        ev += msgs + [('ack', k, seq)]
    return ev


def _run(events, acked=True):
    inp = AckedInput('leader') if acked else DirectInput('leader')
    gate = StepGate([inp])
    out = []
    for kind, k, payload in events:
        if kind == 'own':
            gate.on_own(step_ns(k, TS), payload)
        elif kind == 'data':
            if acked:
                inp.on_data(payload)
            else:
                inp.on_data(step_ns(k, TS), payload)
        else:
            inp.on_ack(step_ns(k, TS), payload, '/r/delay_buffer')
        out += [(t, own, tuple(ins['leader'])) for t, own, ins in gate.ready_steps()]
    return out, gate


def _shuffle_across_writers(events, rng):
    """Any interleaving that keeps each writer's own order (DDS orders per writer only)."""
    streams = {}
    for e in events:
        streams.setdefault('own' if e[0] == 'own' else e[0], []).append(e)
    order = [w for w, s in streams.items() for _ in s]
    rng.shuffle(order)
    pos = dict.fromkeys(streams, 0)
    out = []
    for w in order:
        out.append(streams[w][pos[w]])
        pos[w] += 1
    return out


def test_every_step_gets_exactly_the_messages_its_ack_announces_in_any_arrival_order():
    released = [0, 0, 1, 2, 0, 1, 3, 1, 0, 1]
    events = _acked_events(len(released), released)
    want, _ = _run(events)
    assert [len(m) for _, _, m in want] == released
    assert [t for t, _, _ in want] == [step_ns(k, TS) for k in range(len(released))]
    rng = random.Random(7)
    for _ in range(300):
        got, gate = _run(_shuffle_across_writers(events, rng))
        assert got == want
        assert gate.parked() is None


def test_a_step_waits_for_the_ack_and_for_every_announced_message():
    inp = AckedInput('leader')
    gate = StepGate([inp])
    gate.on_own(step_ns(0, TS), 'own0')
    assert list(gate.ready_steps()) == [] and 'ack of t = 0.000 s' in gate.waiting_for()
    inp.on_ack(step_ns(0, TS), 2, '/merlin4/delay_buffer')
    assert list(gate.ready_steps()) == []
    assert gate.waiting_for() == ('2 of 2 messages announced by /merlin4/delay_buffer for '
                                  't = 0.000 s')
    inp.on_data('a')
    assert list(gate.ready_steps()) == []
    inp.on_data('b')
    inp.on_data('c')                        # already the next step's: not fed now
    assert list(gate.ready_steps()) == [(0, 'own0', {'leader': ['a', 'b']})]
    gate.on_own(step_ns(1, TS), 'own1')
    inp.on_ack(step_ns(1, TS), 3)
    assert list(gate.ready_steps()) == [(step_ns(1, TS), 'own1', {'leader': ['c']})]


def test_a_direct_input_waits_for_the_message_of_the_same_stamp_and_drops_repeats():
    events = list(itertools.chain.from_iterable(
        [('own', k, f'own{k}'), ('data', k, f'lead{k}')] for k in range(5)))
    want, _ = _run(events, acked=False)
    assert want == [(step_ns(k, TS), f'own{k}', (f'lead{k}',)) for k in range(5)]
    inp = DirectInput('leader')
    gate = StepGate([inp])
    gate.on_own(0, 'own0')
    gate.on_own(0, 'own0 again')             # the sim's resend of step 0
    inp.on_data(0, 'lead0')
    inp.on_data(0, 'lead0 again')
    assert list(gate.ready_steps()) == [(0, 'own0', {'leader': ['lead0']})]
    assert gate.own_duplicates == 1 and inp.duplicates == 1


def test_the_sim_counts_only_answers_stamped_like_the_step_never_a_watchdog_stop():
    a = AnswerTracker(['r1', 'r2'])
    a.start(step_ns(4, TS))
    assert not a.on_command('r1', step_ns(4, TS), WATCHDOG, None)
    assert not a.on_command('r1', step_ns(3, TS), 'base_link', None)      # late
    assert not a.on_command('r1', step_ns(5, TS), 'base_link', None)      # early
    assert a.missing() == ['r1', 'r2'] and not a.complete()
    assert a.on_command('r1', step_ns(4, TS), 'base_link', None)
    assert not a.on_command('r1', step_ns(4, TS), 'base_link', None)      # once only
    assert a.missing() == ['r2']
    assert a.on_command('r2', step_ns(4, TS), 'base_link', None) and a.complete()
    assert a.counts == {'answers': 2, 'watchdog_commands': 1, 'late_answers': 1,
                        'early_answers': 1, 'repeated_answers': 1}
    a.start(step_ns(5, TS))
    # a controller's second answer to the resent odometry of a step it answered arrives
    # after the sim went on: a repeat, not a late answer
    assert not a.on_command('r2', step_ns(4, TS), 'base_link', None)
    assert a.counts['repeated_answers'] == 2 and a.counts['late_answers'] == 1
    a.drop('r2')
    assert a.missing() == ['r1']


@pytest.mark.parametrize('released_first', [0, 1])
def test_acks_of_steps_already_computed_are_forgotten(released_first):
    inp = AckedInput('leader')
    inp.on_ack(step_ns(0, TS), released_first)
    inp.on_ack(step_ns(1, TS), released_first)
    for _ in range(released_first):
        inp.on_data('x')
    assert inp.ready(step_ns(1, TS))
    inp.take(step_ns(1, TS))
    assert inp.acks == {}


def test_observer_progress_is_the_slowest_live_stream_reported_every_few_steps():
    from merlin.sim.lockstep import ObserverProgress, ObserverWindow
    p = ObserverProgress(['a', 'b'], TS, every=5, dead_after=12)
    assert p.on_stamp('a', step_ns(3, TS)) is None            # b has not spoken yet
    assert p.on_stamp('b', step_ns(1, TS)) == step_ns(1, TS)
    assert p.on_stamp('b', step_ns(5, TS)) is None             # a (3) holds it back
    assert p.on_stamp('a', step_ns(6, TS)) is None             # 5: 4 steps since 1
    assert p.on_stamp('b', step_ns(6, TS)) == step_ns(6, TS)  # 6: 5 steps since 1
    assert p.on_stamp('a', step_ns(6, TS)) is None             # repeats change nothing
    assert p.final() == step_ns(6, TS)
    # b stops (a dropped robot): once it is more than 12 steps behind it no longer counts
    assert p.on_stamp('a', step_ns(18, TS)) is None and p.final() == step_ns(6, TS)
    assert p.on_stamp('a', step_ns(19, TS)) == step_ns(19, TS)
    w = ObserverWindow(['/monitor'], step_ns(25, TS))
    assert w.lagging(step_ns(25, TS)) == []                    # nothing needed yet
    assert w.lagging(step_ns(26, TS)) == ['/monitor']
    w.on_progress('/monitor', step_ns(1, TS))
    assert w.lagging(step_ns(26, TS)) == [] and w.lagging(step_ns(27, TS)) == ['/monitor']
    w.on_progress('/someone_else', step_ns(100, TS))
    assert list(w.progress) == ['/monitor']


def _header_cdr(sec, nanosec, frame_id, tail=b''):
    """CDR (little-endian) of a message that starts with a std_msgs/Header."""
    import struct
    f = frame_id.encode() + b'\0'
    raw = b'\x00\x01\x00\x00' + struct.pack('<iII', sec, nanosec, len(f)) + f
    return raw + b'\0' * (-len(raw) % 8) + tail


@pytest.mark.parametrize('raw, want', [
    (_header_cdr(4, 500_000_000, 'base_link', b'\0' * 48), 4_500_000_000),
    (_header_cdr(1798078242, 230192700, 'watchdog', b'\0' * 48), None),    # no step's
    (_header_cdr(7, 0, 'watchdogs', b'\0' * 48), 7_000_000_000),           # just another name
    (_header_cdr(7, 0, 'watchdo', b'\0' * 48), 7_000_000_000),
    (_header_cdr(0, 100_000_000, ''), 100_000_000),
    (b'\x00\x01\x00\x00\x0c\x00\x00\x00\x00\xe1\xf5\x05', 12_100_000_000),  # a /clock
], ids=['command', 'watchdog-stop', 'longer-frame', 'shorter-frame', 'empty-frame', 'clock'])
def test_step_stamp_reads_the_cdr_stamp_and_skips_watchdog_stops(raw, want):
    from merlin.sim.lockstep import step_stamp
    assert step_stamp(raw) == want


def test_observers_that_never_reported_are_told_apart():
    from merlin.sim.lockstep import ObserverWindow, step_ns
    w = ObserverWindow(['/monitor', '/scenario_recorder'], step_ns(25, 0.1))
    assert w.unheard() == ['/monitor', '/scenario_recorder']
    w.on_progress('/monitor', step_ns(3, 0.1))
    assert w.unheard() == ['/scenario_recorder']
    assert w.lagging(step_ns(30, 0.1)) == ['/monitor', '/scenario_recorder']
