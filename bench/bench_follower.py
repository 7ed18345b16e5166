"""Follower compute per control step (target: <= 50 us median).

Replays the inputs of the v_formation scenario (PD law, 0.4-0.8 s delays)
through merlin_formation.control.Follower: one step = on_leader (when a
delayed message arrives) + on_own + command(), i.e. everything the follower
node does per own odometry message apart from message conversion.

    .venv/bin/python bench/bench_follower.py
"""
import statistics
import time

from merlin_formation import scenario as S
from merlin_formation.control import Follower
from merlin_formation.delay import DelayLine
from merlin_formation.model import State
from merlin_formation.offline import simulate


def main():
    scn = S.load('v_formation')
    res = simulate(scn)
    f, lead = 'merlin5', 'merlin3'
    own = [State(t, *row) for t, row in zip(res.t, res.states[f])]
    leader = [State(t, *row) for t, row in zip(res.t, res.states[lead])]
    per_step = []
    for _ in range(20):
        fol = Follower(scn.followers[f])
        line = DelayLine(scn.link_of(f).delay)
        arrivals = []
        for s in leader:
            line.push(s.t, s)
            arrivals.append(line.pop_due(s.t))
        for k, s in enumerate(own):
            t0 = time.perf_counter_ns()
            for m in arrivals[k]:
                fol.on_leader(m)
            fol.on_own(s)
            fol.command()
            per_step.append(time.perf_counter_ns() - t0)
    per_step.sort()
    med = statistics.median(per_step) / 1000
    p99 = per_step[int(0.99 * len(per_step))] / 1000
    print(f'follower control step: median {med:.1f} us, p99 {p99:.1f} us '
          f'over {len(per_step)} steps (target: median <= 50 us)')


if __name__ == '__main__':
    main()
