"""
Steady state of one follower under clock skew (docs/reliability.md), no ROS.

The follower's own stamps and clock are ``t + skew``, the leader's ``t``; the
leader's messages arrive ``true delay`` late; a leader at 0.5 m/s on a line
(``beta_L = 0``) or an arc (``beta_L = 0.1`` rad); default gains, mode ``p``,
``ts = 0.1`` s, 60 s, exact kinematics (2.20).  Run::

    .venv/bin/python tools/skew_bias.py
"""
from merlin.sim.model import Limits
from merlin_formation.control import Follower, FollowerConfig, Gains
from merlin_formation.model import formation_outputs, State, step, wrap


def run(skew, true_delay, beta_L=0.0, duration=60.0, ts=0.1):
    """Return ``(e_rho, e_alpha, measured delay, statuses, counts)`` at the end."""
    lim = Limits()
    cfg = FollowerConfig(rho_d=2.0, alpha_d=0.0, gains=Gains(0.6767, 0.6767, -0.1353, -0.1353),
                         mode='p', limits=lim, delay_max=0.8, leader_timeout=1.5)
    f = Follower(cfg)
    lead = State(0.0, 0.0, 0.0, 0.0, 0.5, 0.0)
    me = State(0.0, -2.0, 0.0, 0.0, 0.5, 0.0)
    queue, statuses = [], {}
    for k in range(int(round(duration / ts)) + 1):
        t = k * ts
        lead, me = lead._replace(t=t), me._replace(t=t)
        queue.append(lead)
        while queue and queue[0].t <= t - true_delay + 1e-9:
            f.on_leader(queue.pop(0), clock=t + skew)            # as the node: its clock
        f.on_own(me._replace(t=t + skew), clock=t + skew)
        cmd = f.command()
        statuses[cmd.status] = statuses.get(cmd.status, 0) + 1
        lead = step(lead, 0.5, beta_L, ts, lim.wheelbase)
        me = step(me, cmd.v, cmd.beta, ts, lim.wheelbase)
    rho, alpha, _ = formation_outputs(lead._replace(t=me.t), me)
    return rho - 2.0, wrap(alpha), cmd.delay, statuses, f.counts


def main():
    for path, beta_L in (('line', 0.0), ('arc', 0.1)):
        for T in (0.0, 0.5):
            for s in (-0.3, 0.0, 0.3):
                e_rho, e_alpha, d, st, c = run(s, T, beta_L)
                print(f'{path:4s} true delay {T:.1f} s skew {s:+.1f} s: e_rho {e_rho:+.4f} m '
                      f'e_alpha {e_alpha:+.4f} rad, measured delay {d:.3f} s, steps {st}, '
                      f"leader_future {c['leader_future']}")


if __name__ == '__main__':
    main()
