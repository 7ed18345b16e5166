"""
Piecewise-constant communication delays, following the rules of 3.7.

Rule 1: every delay is rounded up to a whole number of sampling periods
``N * Ts``; each packet carries its own delay.  The delay value is drawn
uniformly in ``[delay_min, delay_max]`` and held for ``hold_time`` seconds,
which gives the piecewise-constant delays of Figs. 3.15, 3.17 and 3.18.
Rule 4: stamps are never changed, so the receiver reads the delay from them.
Rules 2 and 3 (drop older packets, keep the newest) are the receiver's:
:class:`merlin_formation.control.Follower`.

Everything here is a pure function of the seed and the message stamps, so
the offline simulator and the ``delay_buffer`` node produce the same delays.
"""
from dataclasses import dataclass
import heapq
import math
import random

from merlin_formation.model import finite_errors


def round_up_to_period(delay, ts):
    """Rule 1: the smallest ``N * ts >= delay``, ``N`` a natural number [s]."""
    n = math.ceil(delay / ts - 1e-9)  # rule 1
    return max(n, 0) * ts


@dataclass(frozen=True)
class DelayConfig:
    """
    Parameters of one link's delay process.

    ``delay_min``/``delay_max`` [s] bound the drawn delay, ``hold_time`` [s]
    is how long a value is held, ``ts`` [s] the sampling period of rule 1,
    ``loss`` the probability of dropping a packet, ``seed`` makes it
    reproducible.
    """

    delay_min: float = 0.4
    delay_max: float = 0.8
    hold_time: float = 2.0
    ts: float = 0.1
    loss: float = 0.0
    seed: int = 0
    max_pending: int = 10000

    def __post_init__(self):
        errors = validate_delay(self)
        if errors:
            raise ValueError('; '.join(errors))

    @property
    def effective_max(self):
        """Largest delay after rule 1's rounding [s]."""
        return round_up_to_period(self.delay_max, self.ts)


def validate_delay(cfg):
    """Return error strings (empty = valid), each naming the value and its bound."""
    errors = finite_errors(cfg, ('delay_min', 'delay_max', 'hold_time', 'ts', 'loss'))
    if errors:
        return errors
    if cfg.delay_min < 0.0:
        errors.append(f'delay_min = {cfg.delay_min} s must be >= 0')
    if cfg.delay_max < cfg.delay_min:
        errors.append(f'delay_max = {cfg.delay_max} s must be >= delay_min = {cfg.delay_min} s')
    if cfg.ts <= 0.0:
        errors.append(f'ts = {cfg.ts} s must be > 0')
    if cfg.hold_time <= 0.0:
        errors.append(f'hold_time = {cfg.hold_time} s must be > 0')
    if not 0.0 <= cfg.loss < 1.0:
        errors.append(f'loss = {cfg.loss} must lie in [0, 1)')
    if cfg.seed < 0:
        errors.append(f'seed = {cfg.seed} must be >= 0')
    if cfg.max_pending < 1:
        errors.append(f'max_pending = {cfg.max_pending} must be >= 1')
    return errors


class PiecewiseConstantDelay:
    """
    ``delay(t)``: constant on ``[j*hold_time, (j+1)*hold_time)``, rounded up (rule 1).

    The value of segment ``j`` depends only on ``(seed, j)``.
    """

    def __init__(self, cfg):
        self.cfg = cfg
        self._seg = None
        self._val = 0.0

    def __call__(self, t):
        j = math.floor(t / self.cfg.hold_time)
        if j != self._seg:
            # an integer seed gives the same stream on every platform and version
            rng = random.Random((self.cfg.seed << 40) ^ (j & 0xFFFFFFFFFF))
            raw = rng.uniform(self.cfg.delay_min, self.cfg.delay_max)
            self._seg, self._val = j, round_up_to_period(raw, self.cfg.ts)
        return self._val


class DelayLine:
    """
    Holds each message for its own delay; releases in release-time order.

    :meth:`push` takes a message stamped ``t`` (its measurement time, which
    is never changed); :meth:`pop_due` returns every message whose release
    time ``t + delay(t)`` has come.  Losses and overflows are counted.
    """

    def __init__(self, cfg):
        self.cfg = cfg
        self.delay = PiecewiseConstantDelay(cfg)
        self._loss_rng = random.Random((cfg.seed << 40) ^ (1 << 39))
        self._heap = []
        self._n = 0
        self.counts = {'received': 0, 'released': 0, 'lost': 0, 'overflow': 0}

    def __len__(self):
        return len(self._heap)

    def reconfigure(self, cfg):
        """Use ``cfg`` for new messages; pending messages and counts are kept."""
        self.cfg = cfg
        self.delay = PiecewiseConstantDelay(cfg)

    def push(self, t, payload):
        """Queue ``payload`` stamped ``t`` [s]; return its release time or ``None`` if lost."""
        self.counts['received'] += 1
        if self.cfg.loss > 0.0 and self._loss_rng.random() < self.cfg.loss:
            self.counts['lost'] += 1
            return None
        if len(self._heap) >= self.cfg.max_pending:
            self.counts['overflow'] += 1
            return None
        release = t + self.delay(t)
        self._n += 1
        heapq.heappush(self._heap, (release, self._n, payload))
        return release

    def next_release(self):
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now):
        """All payloads with release time ``<= now`` [s], oldest release first."""
        out = []
        heap = self._heap
        while heap and heap[0][0] <= now + 1e-9:
            out.append(heapq.heappop(heap)[2])
        self.counts['released'] += len(out)
        return out
