"""
Own-state history: the follower looks up its own state at a leader stamp.

The delay compensation of Eq. (3.10) compares the delayed leader state with
the follower's *own* state at the same measurement time ``t - T``.  The
follower therefore stores its recent odometry and interpolates it at the
stamp of each leader message.
"""
import bisect
import math

from merlin_formation.model import State, wrap


class StateHistory:
    """
    Time-ordered states over a sliding window of ``horizon`` seconds.

    Parameters
    ----------
    horizon : float
        How far back states are kept [s].  Must exceed the largest delay
        that will be compensated.

    """

    def __init__(self, horizon):
        if not (math.isfinite(horizon) and horizon > 0.0):
            raise ValueError(f'horizon must be a finite time > 0 s, got {horizon}')
        self.horizon = float(horizon)
        self._t = []
        self._s = []
        self.out_of_order = 0  # states older than the newest one, dropped

    def __len__(self):
        return len(self._s)

    @property
    def newest(self):
        return self._s[-1] if self._s else None

    @property
    def oldest(self):
        return self._s[0] if self._s else None

    def append(self, state):
        """Add a state; a state not newer than the newest is dropped and counted."""
        if self._t and state.t <= self._t[-1]:
            self.out_of_order += 1
            return False
        self._t.append(state.t)
        self._s.append(state)
        cut = bisect.bisect_left(self._t, state.t - self.horizon)
        if cut > 32:  # trim in batches: amortised O(1)
            del self._t[:cut]
            del self._s[:cut]
        return True

    def at(self, t, max_extrapolation=0.0):
        """
        State at time ``t`` [s], linearly interpolated (angles on the circle).

        Returns ``None`` when ``t`` lies before the window, or after the
        newest state by more than ``max_extrapolation`` seconds (then the
        newest state is returned, stamped ``t``).
        """
        ts = self._t
        if not ts or t < ts[0] or t < ts[-1] - self.horizon:
            return None
        if t >= ts[-1]:
            if t - ts[-1] > max_extrapolation:
                return None
            return self._s[-1]._replace(t=t)
        i = bisect.bisect_right(ts, t)
        a, b = self._s[i - 1], self._s[i]
        if t == a.t:
            return a
        w = (t - a.t) / (b.t - a.t)
        return State(t,
                     a.x + w * (b.x - a.x),
                     a.y + w * (b.y - a.y),
                     wrap(a.theta + w * wrap(b.theta - a.theta)),
                     a.v + w * (b.v - a.v),
                     a.omega + w * (b.omega - a.omega))
