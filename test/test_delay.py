"""Piecewise-constant delays and the delay line (rules 1 and 4 of 3.7)."""
from merlin_formation.delay import (DelayConfig, DelayLine, PiecewiseConstantDelay,
                                    round_up_to_period)

import pytest


@pytest.mark.parametrize('d,expect', [(0.0, 0.0), (0.4, 0.4), (0.4000001, 0.5), (0.41, 0.5),
                                      (0.79, 0.8), (0.8, 0.8), (0.0001, 0.1)])
def test_rule_1_rounds_up_to_whole_periods(d, expect):
    assert round_up_to_period(d, 0.1) == pytest.approx(expect)


def test_delays_are_piecewise_constant_multiples_of_ts_within_bounds_and_seeded():
    cfg = DelayConfig(0.4, 0.8, 2.0, 0.1, seed=5)
    d = PiecewiseConstantDelay(cfg)
    values = [d(0.1 * k) for k in range(2000)]
    for k in range(0, 2000, 20):           # constant over each hold_time = 20 samples
        assert len(set(values[k:k + 20])) == 1
    assert all(0.4 - 1e-9 <= v <= 0.8 + 1e-9 for v in values)
    assert all(abs(v / 0.1 - round(v / 0.1)) < 1e-9 for v in values)
    # a draw in (0.4, 0.5] is rounded up to 0.5, so 0.5 ... 0.8 occur (0.4 has probability 0)
    assert sorted({round(v, 9) for v in values}) == [0.5, 0.6, 0.7, 0.8]
    assert values == [PiecewiseConstantDelay(cfg)(0.1 * k) for k in range(2000)]
    other = PiecewiseConstantDelay(DelayConfig(0.4, 0.8, 2.0, 0.1, seed=6))
    assert values != [other(0.1 * k) for k in range(2000)]


def test_delay_line_holds_each_message_for_its_delay_and_keeps_stamps():
    line = DelayLine(DelayConfig(0.3, 0.3, 1.0, 0.1))
    for k in range(10):
        line.push(0.1 * k, ('msg', 0.1 * k))
    assert line.pop_due(0.29) == []
    out = line.pop_due(0.3)
    assert out == [('msg', 0.0)]
    assert [m[1] for m in line.pop_due(1.2)] == pytest.approx([0.1 * k for k in range(1, 10)])
    assert line.counts == {'received': 10, 'released': 10, 'lost': 0, 'overflow': 0}


def test_loss_is_seeded_and_counted():
    def run(seed):
        line = DelayLine(DelayConfig(0.0, 0.0, 1.0, 0.1, loss=0.3, seed=seed))
        got = [line.push(0.1 * k, k) is not None for k in range(2000)]
        return got, line.counts
    a, ca = run(1)
    b, _ = run(1)
    assert a == b
    assert ca['lost'] == a.count(False) and 450 < ca['lost'] < 750


def test_overflow_is_counted():
    line = DelayLine(DelayConfig(1.0, 1.0, 1.0, 0.1, max_pending=3))
    for k in range(5):
        line.push(0.01 * k, k)
    assert line.counts['overflow'] == 2 and len(line) == 3


@pytest.mark.parametrize('kw,needle', [
    ({'delay_min': -0.1}, 'delay_min = -0.1'),
    ({'delay_min': 0.9}, 'delay_max = 0.8 s must be >= delay_min'),
    ({'loss': 1.0}, 'loss = 1.0'), ({'ts': 0.0}, 'ts = 0.0'),
    ({'hold_time': float('nan')}, 'hold_time must be finite')])
def test_bad_delay_parameters_are_named(kw, needle):
    with pytest.raises(ValueError, match=needle):
        DelayConfig(**kw)
