"""
Offline simulator: a leader and a tree of followers, no ROS, deterministic.

Every step of ``Ts``: each robot's odometry is measured (with optional
seeded noise); each link's :class:`~merlin_formation.delay.DelayLine`
receives the leader's measurement and releases what is due (rules 1-4 of
3.7); each follower runs the same :class:`~merlin_formation.control.Follower`
the ``follower`` node runs; the leader follows its path; all robots are
integrated exactly with (2.20) under the limits (3.5).  The same scenario
file drives this simulator and the ROS nodes.  A camera link (Sec. 3.7.3)
replaces the delay line by the ``camera`` node's
:class:`~merlin_formation.camera.Camera` (capture at every step, in the same
order of draws) and the follower by a
:class:`~merlin_formation.relative.RelativeTracker`.
"""
from dataclasses import dataclass, field
import random
from typing import Dict

from merlin.sim.lockstep import step_time
from merlin_formation.camera import Camera
from merlin_formation.control import Follower
from merlin_formation.delay import DelayLine
from merlin_formation.model import formation_outputs, saturate, State, step
from merlin_formation.relative import RelativeTracker
from merlin_formation.scenario import order
from merlin_formation.summary import summarize

import numpy as np


@dataclass
class Result:
    """Time series of one run (all arrays have one row per step)."""

    t: np.ndarray                       # [s]
    states: Dict[str, np.ndarray]       # robot -> (K, 5): x, y, theta, v, omega
    rho: Dict[str, np.ndarray]          # follower -> true rho (3.1) [m]
    alpha: Dict[str, np.ndarray]        # follower -> true alpha (3.1) [rad]
    delay: Dict[str, np.ndarray]        # follower -> measured delay (rule 4) [s]
    leader_t: Dict[str, np.ndarray]     # follower -> stamp of the leader data used [s]
    status: Dict[str, list]             # follower -> Command.status per step
    counts: Dict[str, dict]             # follower -> Follower counts + link counts
    measured: Dict[str, tuple] = field(default_factory=dict)   # camera follower -> rho, alpha
    #                                     the law used per step [m], [rad]

    def summary(self, scn, settle_time=None):
        settle = scn.settle_time if settle_time is None else settle_time
        out = {'followers': {f: summarize(self.t, self.rho[f], self.alpha[f], settle,
                                          scn.followers[f].rho_d, scn.followers[f].alpha_d)
                             for f in order(scn)},
               'settle_time': settle, 'duration': float(self.t[-1]) if len(self.t) else 0.0}
        if self.measured:
            from merlin_formation.visual import camera_estimates
            for f, (rho, alpha) in self.measured.items():
                c = scn.followers[f]
                out['followers'][f]['camera'] = camera_estimates(
                    self.leader_t[f], rho, alpha, settle, c.rho_d, c.alpha_d)
        return out


def truth(states_leader, states_follower):
    """Compute the true outputs (3.1) at equal times from two ``(K, >=3)`` state arrays."""
    rho, alpha = [], []
    for lq, fq in zip(states_leader, states_follower):
        r, a, _ = formation_outputs(State(0, *lq[:3]), State(0, *fq[:3]))
        rho.append(r)
        alpha.append(a)
    return np.array(rho), np.array(alpha)


def simulate(scn, duration=None):
    """Run scenario ``scn`` for ``duration`` [s] of sim time (default: its own)."""
    duration = scn.duration if duration is None else duration
    ts, lim = scn.ts, scn.limits
    steps = int(round(duration / ts)) + 1
    rng = random.Random(scn.noise_seed)   # the same noise stream as the sim node
    sig_xy, sig_th = scn.noise
    true = {r: State(0.0, *scn.initial[r]) for r in scn.robots}
    followers = {f: RelativeTracker(Follower(scn.followers[f]), scn.relative[f])
                 if f in scn.cameras else Follower(scn.followers[f]) for f in order(scn)}
    cameras = {f: Camera(c) for f, c in scn.cameras.items()}
    measured = {f: (np.full(steps, np.nan), np.full(steps, np.nan)) for f in cameras}
    lines = {lk.follower: DelayLine(lk.delay) for lk in scn.links if lk.delay is not None}
    links = {lk.follower: lk.leader for lk in scn.links}
    log = {r: np.zeros((steps, 5)) for r in scn.robots}
    delay = {f: np.full(steps, np.nan) for f in followers}
    leader_t = {f: np.full(steps, np.nan) for f in followers}
    status = {f: [] for f in followers}
    t_arr = np.array([step_time(k, ts) for k in range(steps)])   # [s], as stamped
    for k in range(steps):
        t = step_time(k, ts)            # as the nodes read it from the stamp [s]
        meas = {}
        for r in scn.robots:
            s = true[r]._replace(t=t)
            log[r][k] = (s.x, s.y, s.theta, s.v, s.omega)
            if sig_xy or sig_th:
                g = rng.gauss
                s = s._replace(x=s.x + g(0.0, sig_xy), y=s.y + g(0.0, sig_xy),
                               theta=s.theta + g(0.0, sig_th))
            meas[r] = s
        inputs = {scn.leader: scn.leader_path.inputs(t)}
        for f, fol in followers.items():
            if f in cameras:
                cameras[f].capture(t, meas[links[f]], meas[f])
                for frame in cameras[f].pop_due(t):
                    if frame.detected and fol.cfg.target_speed == 'topic':
                        fol.on_twist(frame.t, frame.v, frame.omega)   # target/twist
                    fol.on_frame(frame, t)
            elif f in lines:
                lines[f].push(t, meas[links[f]])
                for m in lines[f].pop_due(t):
                    fol.on_leader(m, t)
            else:
                fol.on_leader(meas[links[f]], t)
            fol.on_own(meas[f])
            cmd = fol.command()
            inputs[f] = (cmd.v, cmd.beta)
            delay[f][k] = cmd.delay
            if fol.leader is not None:
                leader_t[f][k] = fol.leader.t
            status[f].append(cmd.status)
            if f in measured:
                measured[f][0][k], measured[f][1][k] = cmd.rho, cmd.alpha
        for r in scn.robots:
            v, beta = saturate(*inputs.get(r, (0.0, 0.0)), lim)   # Eq. (3.5)
            true[r] = step(true[r]._replace(t=t), v, beta, ts, lim.wheelbase)  # Eq. (2.20)
    rho, alpha, counts = {}, {}, {}
    for f, fol in followers.items():
        rho[f], alpha[f] = truth(log[links[f]], log[f])
        counts[f] = dict(fol.counts)
        if f in lines:
            counts[f].update({f'link_{k}': v for k, v in lines[f].counts.items()})
        if f in cameras:
            counts[f].update({f'camera_{k}': v for k, v in cameras[f].counts.items()})
    return Result(t_arr, log, rho, alpha, delay, leader_t, status, counts, measured)
