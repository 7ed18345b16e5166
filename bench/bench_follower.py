"""
Follower compute per control step (target: <= 50 us median).

Replays the inputs of the v_formation scenario (PD law, 0.4-0.8 s delays)
twice and prints one labelled row each:

``library``
    merlin_formation.control.Follower: one step = on_leader (when a delayed
    message arrives) + on_own + command().
``node``
    FollowerNode.on_leader / FollowerNode.on_own end to end: Odometry ->
    State conversion, the law, the TwistStamped command, the ``formation``
    diagnostics update and the rate-limited monitoring outputs (defaults),
    with every publisher's ``publish`` replaced by a no-op: no DDS, no
    serialization.  The Odometry messages are built before timing.

    .venv/bin/python bench/bench_follower.py
"""
import statistics
import time

from merlin.ros_util import state_to_odom
from merlin_formation import scenario as S
from merlin_formation.control import Follower
from merlin_formation.delay import DelayLine
from merlin_formation.model import State
from merlin_formation.offline import simulate
from nav_msgs.msg import Odometry


def row(label, per_step):
    per_step = sorted(per_step)
    med = statistics.median(per_step) / 1000
    p99 = per_step[int(0.99 * len(per_step))] / 1000
    print(f'follower control step, {label}: median {med:.1f} us, p99 {p99:.1f} us '
          f'over {len(per_step)} steps (target: median <= 50 us)')


def inputs(scn, f, lead, res):
    own = [State(t, *row) for t, row in zip(res.t, res.states[f])]
    leader = [State(t, *row) for t, row in zip(res.t, res.states[lead])]
    line = DelayLine(scn.link_of(f).delay)
    arrivals = []
    for s in leader:
        line.push(s.t, s)
        arrivals.append(line.pop_due(s.t))
    return own, arrivals


def bench_library(scn, f, own, arrivals, runs):
    per_step = []
    for _ in range(runs):
        fol = Follower(scn.followers[f])
        for k, s in enumerate(own):
            t0 = time.perf_counter_ns()
            for m in arrivals[k]:
                fol.on_leader(m)
            fol.on_own(s)
            fol.command()
            per_step.append(time.perf_counter_ns() - t0)
    return per_step


def bench_node(scn, f, own, arrivals, runs):
    import rclpy
    from merlin_formation.follower_node import FollowerNode
    own_msgs = [state_to_odom(s, Odometry()) for s in own]
    lead_msgs = [[state_to_odom(m, Odometry()) for m in ms] for ms in arrivals]
    rclpy.init(args=[])
    per_step = []
    try:
        for _ in range(runs):
            node = FollowerNode(namespace=f'/{f}', cli_args=[
                '--ros-args', '--params-file', str(scn.path)], use_global_arguments=False)
            for name in dir(node):
                pub = getattr(node, name)
                if name.startswith('pub_') and pub is not None:
                    pub.publish = lambda msg: None          # no DDS
            for k, msg in enumerate(own_msgs):
                t0 = time.perf_counter_ns()
                for m in lead_msgs[k]:
                    node.on_leader(m)
                node.on_own(msg)
                per_step.append(time.perf_counter_ns() - t0)
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return per_step


def main():
    scn = S.load('v_formation')
    res = simulate(scn)
    f, lead = 'merlin5', 'merlin3'
    own, arrivals = inputs(scn, f, lead, res)
    row('library (control.Follower)', bench_library(scn, f, own, arrivals, 20))
    row('node (FollowerNode.on_own, no DDS)', bench_node(scn, f, own, arrivals, 5))


if __name__ == '__main__':
    main()
