"""
Offline simulator of a convoy scenario: what the nodes do, step for step, without ROS.

Every step ``k`` (``t_k`` as the nodes read it from the stamps,
:func:`merlin.sim.lockstep.step_time`):

1. each car's pose at ``t_k`` is measured (the sim's odometry, the heading
   read back from its quaternion, :func:`merlin.sim.model.measured_yaw`);
2. the target's position, velocity, radius and radius rate at ``t_k`` are
   taken from the schedule (the ``target`` node);
3. each agent runs :class:`merlin_convoy.agent.ConvoyAgent` with its own pose,
   the ring neighbours' messages of :func:`~merlin_convoy.agent.message_step`
   (their poses and set-points of an earlier step) and the target, and
   commands ``cmd_vel`` = ``(v, v tan(beta) / l)``; the agents that send at
   ``k`` record their message;
4. each car is moved by :func:`merlin.sim.model.apply_command`, as the sim
   node moves it.

The arrays go into :class:`merlin_convoy.offline.Result`, so
:func:`merlin_convoy.offline.summarize` gives the metrics of docs/convoy.md;
the ``convoy_monitor`` builds the same arrays from the messages of a DDS
run, which is how a lockstep run equals this simulator exactly.
"""
import math

from merlin.sim.lockstep import step_time
from merlin.sim.model import apply_command, measured_yaw, saturate, State, yaw_rate
from merlin_convoy.agent import ConvoyAgent, Message, message_step, target_of
from merlin_convoy.offline import min_distances, Result, TWO_PI
import numpy as np


def target_at(schedule, t):
    """Return the target measurement at ``t`` [s] as the ``target`` node publishes it."""
    c, fc = schedule.c(t), schedule.f_c(t)
    return target_of(c[0], c[1], fc[0], fc[1], schedule.r(t), schedule.f_r(t))


def applied(v_cmd, omega_cmd, beta_last, limits):
    """
    Return what the sim applies for ``cmd_vel`` ``(v, omega)``: ``(v, beta, omega, state)``.

    The speed, steering and yaw rate after (3.5), and the steering state the
    sim keeps for the next step (:func:`merlin.sim.model.apply_command`).
    """
    s, beta_state = apply_command(State(0.0, 0.0, 0.0, 0.0), v_cmd, omega_cmd, beta_last,
                                  limits, 1.0)
    _, b = saturate(v_cmd, beta_state, limits)
    return s.v, b, s.omega, beta_state


def result_of(t, X, Y, TH, V, B, OMEGA, C, R, JJ, dt, phases):
    """Build a :class:`~merlin_convoy.offline.Result` from per-step arrays (rows = steps)."""
    N = X.shape[1]
    dx, dy = X - C[:, :1], Y - C[:, 1:]
    err = np.hypot(dx, dy) - R[:, None]
    ang = np.arctan2(dy, dx)
    gp = (np.roll(ang, -1, axis=1) - ang) % TWO_PI
    spacing = np.abs(gp - TWO_PI / N).max(axis=1)
    effort = (V ** 2 + OMEGA ** 2).sum(axis=1)
    return Result(t, X, Y, TH, V, B, OMEGA, C, R, err, gp, spacing, min_distances(X, Y), effort,
                  JJ, dt, tuple(phases))


def simulate(scn, duration=None):
    """Run convoy scenario ``scn`` for ``duration`` [s] (default its own); ``(Result, counts)``."""
    duration = scn.duration if duration is None else duration
    ts, lim = scn.ts, scn.limits
    steps = int(round(duration / ts)) + 1
    robots = scn.robots
    N = len(robots)
    agents = {r: ConvoyAgent(scn.agents[r]) for r in robots}
    state = {r: State(0.0, *scn.initial[r]) for r in robots}
    beta_state = dict.fromkeys(robots, 0.0)
    sent = {r: {} for r in robots}                # step -> Message
    X, Y, TH, V, B, OM, JJ = (np.empty((steps, N)) for _ in range(7))
    C = np.empty((steps, 2))
    R = np.empty(steps)
    t_arr = np.array([step_time(k, ts) for k in range(steps)])
    for k in range(steps):
        t = step_time(k, ts)
        tg = target_at(scn.schedule, t)
        C[k], R[k] = (tg.cx, tg.cy), tg.r
        # as the nodes read the odometry (the heading goes through a quaternion)
        pose = {r: (state[r].x, state[r].y, measured_yaw(state[r].theta)) for r in robots}
        cmds = {}
        for i, r in enumerate(robots):
            ag = agents[r]
            m = message_step(k, ag.cfg.comm_every)
            ahead, behind = scn.neighbours(r)
            # step 0: the neighbours' initial poses with the agent's own gamma0 (as the node)
            msgs = [Message(t, *pose[n], *ag.cfg.gamma0) if m is None else sent[n].get(m)
                    for n in (ahead, behind)]
            out = ag.step(t, pose[r], msgs[0], msgs[1], tg)
            cmds[r] = (out.v, yaw_rate(out.v, out.beta, ag.cfg.params.wheelbase))
            X[k, i], Y[k, i], TH[k, i] = pose[r]
            JJ[k, i] = out.J
        for r in robots:
            if agents[r].sends(k):
                sent[r][k] = Message(t, *pose[r], *agents[r].gamma)
                for old in [s for s in sent[r] if s < k - 2 * agents[r].cfg.comm_every]:
                    del sent[r][old]
        for i, r in enumerate(robots):
            V[k, i], B[k, i], OM[k, i], _ = applied(*cmds[r], beta_state[r], lim)
            state[r], beta_state[r] = apply_command(state[r], *cmds[r], beta_state[r], lim, ts)
    res = result_of(t_arr, X, Y, TH, V, B, OM, C, R, JJ, ts, scn.schedule.phase_starts())
    counts = {r: dict(agents[r].counts) for r in robots}
    return res, counts


def finite_or_none(x):
    """JSON-safe float: ``None`` for nan/inf."""
    return float(x) if math.isfinite(x) else None
