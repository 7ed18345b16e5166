"""
Convoy PMPC speed (issue 8, targets in README "Benchmarks"), all in one run.

* per-agent decentralized step (:func:`merlin_convoy.decentralized.agent_step`,
  one agent, two neighbours, t_f = 2 s, dt = 0.01 s): median <= 0.5 ms;
* the same step inside rings of N = 4 .. 64 agents: flat in N;
* Alg. 2 (:func:`merlin_convoy.centralized.plan`) for 10 agents, static
  target, the text's gamma_0, dt = 0.001 s, t_f = 2 s: <= 2 s to convergence;
* a 64-agent decentralized convoy, offline, 60 s of sim time, agents batched
  in numpy (:func:`merlin_convoy.offline.simulate`): <= 20 s wall (CPU time
  beside it, the machine being shared), then its first seconds again with
  one call per agent (``batch=False``, as the nodes): time per step and
  whether the two runs are equal bit for bit;
* baselines on the same cost and horizon: a conventional NMPC over 20
  piecewise-constant (v, beta) intervals with scipy SLSQP and, when the
  ``casadi`` package is installed (bench-only, ``pip install casadi``), with
  CasADi + IPOPT (multiple-shooting Euler on the 200-step grid, warm
  started).  Per-step time, ratio to the PMPC and the closed-loop cost each
  reaches over the same short scenario (4 agents, static target), side by side.

    .venv/bin/python bench/bench_convoy.py [--repeat N] [--closed-loop-seconds S] [--skip-64]
        [--unbatched-seconds S] [--no-keep-heap]

Exit code 0 when every target is met, 1 otherwise.
"""
import argparse
import math
import os
import resource
import statistics
import sys
import time

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the work tree

# The work tree must be on sys.path first, so these imports follow code (E402) and, being
# third-party to flake8-import-order, sort before the numpy/scipy imports above (I100).
from merlin_convoy import centralized as cen  # noqa: E402, I100
from merlin_convoy import decentralized as dz  # noqa: E402
from merlin_convoy import offline as off  # noqa: E402
from merlin_convoy.decentralized import AgentParams, Neighbour, Pose, Target  # noqa: E402
from merlin_convoy.model import arc, on_circle, Schedule  # noqa: E402

STEP_TARGET_MS = 0.5
IPOPT_RATIO_TARGET = 50.0
ALG2_TARGET_S = 2.0
CONVOY64_TARGET_S = 20.0
M_INTERVALS = 20          # NMPC input intervals over t_f (0.1 s each)


def verdict(ok):
    return 'PASS' if ok else 'FAIL'


def timed(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        ts.append(time.perf_counter_ns() - t0)
    ts.sort()
    return statistics.median(ts) / 1e6, ts[int(0.95 * (len(ts) - 1))] / 1e6


def ring_state(N, r=2.5):
    x, y, th = on_circle(2 * math.pi * np.arange(N) / N + 0.05 * np.sin(np.arange(N)), r)
    return x, y, th


def one_agent_inputs(N, i=0, P=None):
    P = P or AgentParams()
    x, y, th = ring_state(N)
    v, b = 0.4, math.atan(P.wheelbase / 2.5)
    a, bh = (i + 1) % N, (i - 1) % N
    return (Pose(x[i], y[i], th[i]), (v, b), Neighbour(x[a], y[a], th[a], v, b, P.dt),
            Neighbour(x[bh], y[bh], th[bh], v, b, P.dt), Target(0.0, 0.0, 0.0, 0.0, 2.5, 0.0), P)


# ------------------------------------------------------------- NMPC baselines

def nmpc_predict(own, u, P):
    """Chained exact arcs of piecewise-constant inputs ``u = [v_0, b_0, ..]`` on the grid."""
    per = P.K // M_INTERVALS
    s = P.dt * np.arange(1, per + 1)
    x, y, th = own.x, own.y, own.theta
    zs, ths, vs = [], [], []
    for j in range(M_INTERVALS):
        v, b = u[2 * j], u[2 * j + 1]
        xx, yy, tt = arc(x, y, th, v, b, s, P.wheelbase)
        zs.append(xx + 1j * yy)
        ths.append(tt)
        vs.append(np.full(per, v))
        x, y, th = xx[-1], yy[-1], tt[-1]
    return np.concatenate(zs), np.concatenate(ths), np.concatenate(vs)


class SlsqpAgent:
    """Conventional NMPC over 2 M inputs with scipy SLSQP (finite-difference gradients)."""

    name = 'scipy SLSQP'

    def __init__(self, P, gamma0):
        self.P = P
        self.u = np.tile(gamma0, M_INTERVALS)
        self.bounds = [(P.v_min, P.v_max), (-P.beta_max, P.beta_max)] * M_INTERVALS

    def solve(self, own, ahead, behind, target):
        P = self.P

        def J(u):
            z, th, v = nmpc_predict(own, u, P)
            return dz.trajectory_cost(z, th, v, ahead, behind, target, P)
        res = minimize(J, self.u, method='SLSQP', bounds=self.bounds,
                       options={'maxiter': 50, 'ftol': 1e-6})
        u = res.x
        self.u = np.concatenate([u[2:], u[-2:]])             # warm start: shift
        return u[0], u[1]


class IpoptAgent:
    """Conventional NMPC with CasADi Opti + IPOPT, multiple-shooting Euler, warm started."""

    name = 'CasADi + IPOPT'

    def __init__(self, P, gamma0):
        import casadi as ca
        self.ca, self.P = ca, P
        K, per, ell = P.K, P.K // M_INTERVALS, P.wheelbase
        r1, r2, r3, r4, r5 = P.weights
        opti = ca.Opti()
        U = opti.variable(2, M_INTERVALS)
        X = opti.variable(3, K + 1)
        q0 = opti.parameter(3)
        nb = opti.parameter(4, K)           # ahead x, y; behind x, y on the grid
        cpar = opti.parameter(2, K)         # target on the grid
        rend = opti.parameter()
        opti.subject_to(X[:, 0] == q0)
        J = 0
        for k in range(K):
            v, b = U[0, k // per], U[1, k // per]
            xk = X[:, k]
            opti.subject_to(X[:, k + 1] == xk + P.dt * ca.vertcat(v * ca.cos(xk[2]),
                                                                  v * ca.sin(xk[2]),
                                                                  v * ca.tan(b) / ell))
            p = X[:, k + 1]
            dx, dy = p[0] - cpar[0, k], p[1] - cpar[1, k]
            d2 = dx * dx + dy * dy
            thd = math.pi / 2 + ca.atan2(dy, dx)
            L = 0.5 * r1 * v * v / d2 - 0.5 * r2 * ca.cos(p[2] - thd)
            for o in (0, 2):
                ex, ey = p[0] - nb[o, k], p[1] - nb[o + 1, k]
                L += 0.5 * r3 * ca.exp(-(ex * ex + ey * ey))
            J += P.dt * L
        p = X[:, K]
        dx, dy = p[0] - cpar[0, K - 1], p[1] - cpar[1, K - 1]
        e = ca.sqrt(dx * dx + dy * dy) - rend
        J += 0.5 * r4 * e * e
        ax, ay = nb[0, K - 1] - cpar[0, K - 1], nb[1, K - 1] - cpar[1, K - 1]
        bx, by = nb[2, K - 1] - cpar[0, K - 1], nb[3, K - 1] - cpar[1, K - 1]
        g_a = ca.atan2(dx * ay - dy * ax, dx * ax + dy * ay)        # gaps < pi on a ring
        g_b = ca.atan2(bx * dy - by * dx, bx * dx + by * dy)
        J += 0.5 * r5 * (g_a - g_b) ** 2
        opti.minimize(J)
        opti.subject_to(opti.bounded(P.v_min, U[0, :], P.v_max))
        opti.subject_to(opti.bounded(-P.beta_max, U[1, :], P.beta_max))
        opti.solver('ipopt', {'print_time': False}, {'print_level': 0, 'sb': 'yes',
                                                     'max_iter': 100, 'tol': 1e-6})
        self.opti, self.U, self.X, self.q0 = opti, U, X, q0
        self.nb, self.c, self.rend = nb, cpar, rend
        self.u = np.tile(np.asarray(gamma0, float)[:, None], (1, M_INTERVALS))
        self.x = None

    def solve(self, own, ahead, behind, target):
        P, opti = self.P, self.opti
        s = P.horizon
        za, _ = dz.neighbour_arc(ahead, s, P.wheelbase)
        zb, _ = dz.neighbour_arc(behind, s, P.wheelbase)
        za, zb = za.ravel(), zb.ravel()
        pred = P.target_prediction == 'constant_velocity'
        c = (target.cx + 1j * target.cy + ((target.vx + 1j * target.vy) * s if pred else 0.0)
             + 0 * s)
        opti.set_value(self.q0, [own.x, own.y, own.theta])
        opti.set_value(self.nb, np.vstack([za.real, za.imag, zb.real, zb.imag]))
        opti.set_value(self.c, np.vstack([c.real, c.imag]))
        opti.set_value(self.rend,
                       max(P.r_min, target.r + (target.r_rate * P.t_f if pred else 0.0)))
        opti.set_initial(self.U, self.u)
        if self.x is None:                                    # cold start: Euler on the initial u
            x = np.empty((3, P.K + 1))
            x[:, 0] = own.x, own.y, own.theta
            per = P.K // M_INTERVALS
            for k in range(P.K):
                v, b = self.u[:, k // per]
                x[:, k + 1] = x[:, k] + P.dt * np.array([v * math.cos(x[2, k]),
                                                         v * math.sin(x[2, k]),
                                                         v * math.tan(b) / P.wheelbase])
            self.x = x
        else:                                                 # warm start: shift by one step
            self.x = np.hstack([self.x[:, 1:], self.x[:, -1:]])
            self.x[:, 0] = own.x, own.y, own.theta
        opti.set_initial(self.X, self.x)
        try:
            sol = opti.solve()
            u, x = sol.value(self.U), sol.value(self.X)
        except RuntimeError:                                  # not converged: take the iterate
            u, x = opti.debug.value(self.U), opti.debug.value(self.X)
        self.u = np.hstack([u[:, 1:], u[:, -1:]])
        self.x = x
        return float(u[0, 0]), float(u[1, 0])


def closed_loop(N, seconds, make_agent, P, seed=3):
    """Run N agents on a static target, each solving every step; return (cost, step times)."""
    cfg = off.ConvoyConfig(N=N, duration=seconds, jitter=0.6, seed=seed, params=P)
    ang = off.initial_angles(N, seed, cfg.min_gap, cfg.jitter)
    x, y, th = on_circle(ang, 2.5)
    v = np.full(N, 0.4)
    b = np.full(N, 0.0)
    agents = [make_agent(P, (0.4, 0.0)) for _ in range(N)] if make_agent else None
    tg = Target(0.0, 0.0, 0.0, 0.0, 2.5, 0.0)
    times, cost = [], 0.0
    msg = (x.copy(), y.copy(), th.copy(), v.copy(), b.copy())
    r1, r2, r3 = P.weights[:3]
    for k in range(int(round(seconds / P.dt))):
        nv, nb = np.empty(N), np.empty(N)
        for i in range(N):
            a, h = (i + 1) % N, (i - 1) % N
            ahead = Neighbour(*(m[a] for m in msg), P.dt)
            behind = Neighbour(*(m[h] for m in msg), P.dt)
            own = Pose(x[i], y[i], th[i])
            t0 = time.perf_counter_ns()
            if agents is None:
                res = dz.agent_step(own, (v[i], b[i]), ahead, behind, tg, P)
                nv[i], nb[i] = float(res.v), float(res.beta)
            else:
                nv[i], nb[i] = agents[i].solve(own, ahead, behind, tg)
            times.append(time.perf_counter_ns() - t0)
        v, b = nv, nb
        # closed-loop running cost (5.29b)-(5.31b) on the actual state, summed over agents
        d2 = x * x + y * y
        thd = math.pi / 2 + np.arctan2(y, x)
        ex = [np.exp(-((x - np.roll(x, s)) ** 2 + (y - np.roll(y, s)) ** 2)) for s in (1, -1)]
        cost += P.dt * float((0.5 * r1 * v * v / d2 - 0.5 * r2 * np.cos(th - thd)
                              + 0.5 * r3 * (ex[0] + ex[1])).sum())
        x, y, th = arc(x, y, th, v, b, P.dt, P.wheelbase)
        msg = (x.copy(), y.copy(), th.copy(), v.copy(), b.copy())
    r4, r5 = P.weights[3:]
    e = np.hypot(x, y) - 2.5
    ang = np.arctan2(y, x)
    g = (np.roll(ang, -1) - ang) % (2 * math.pi)
    cost += float(0.5 * r4 * (e * e).sum() + 0.5 * r5 * ((g - np.roll(g, 1)) ** 2).sum())
    times.sort()
    return cost, statistics.median(times) / 1e6, times[int(0.95 * (len(times) - 1))] / 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--repeat', type=int, default=2000,
                    help='calls for the per-agent step (default 2000)')
    ap.add_argument('--closed-loop-seconds', type=float, default=1.0,
                    help='sim time of the baseline comparison [s] (default 1.0)')
    ap.add_argument('--skip-64', action='store_true', help='skip the 64-agent 60 s convoy')
    ap.add_argument('--unbatched-seconds', type=float, default=2.0,
                    help='sim time of the one-call-per-agent 64-agent run [s] (default 2)')
    ap.add_argument('--no-keep-heap', action='store_true',
                    help='leave glibc trimming the heap (see offline.keep_heap)')
    args = ap.parse_args(argv)
    ok_all = True
    load = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'{os.cpu_count()} cores, load average {load} (1/5/15 min), numpy {np.__version__}')
    P = AgentParams()

    med, p95 = timed(lambda: dz.agent_step(*one_agent_inputs(8)), args.repeat)
    ok = med <= STEP_TARGET_MS
    ok_all &= ok
    print(f'per-agent step (t_f = 2 s, dt = 0.01 s, 200 samples): median {med:.3f} ms, '
          f'p95 {p95:.3f} ms  target <= {STEP_TARGET_MS} ms {verdict(ok)}')

    print(f'{"N":>4} {"one agent median ms":>20} {"batched step ms":>16} {"per agent ms":>13}')
    for N in (4, 8, 16, 32, 64):
        m1, _ = timed(lambda: dz.agent_step(*one_agent_inputs(N, N // 2)),
                      max(args.repeat // 4, 50))
        x, y, th = ring_state(N)
        a, h = (np.arange(N) + 1) % N, (np.arange(N) - 1) % N
        v = np.full(N, 0.4)
        b = np.full(N, 0.1)
        batch = (Pose(x, y, th), (v, b), Neighbour(x[a], y[a], th[a], v[a], b[a], P.dt),
                 Neighbour(x[h], y[h], th[h], v[h], b[h], P.dt),
                 Target(0.0, 0.0, 0.0, 0.0, 2.5, 0.0), P)
        mb, _ = timed(lambda: dz.agent_step(*batch), max(args.repeat // 20, 20))
        print(f'{N:>4} {m1:>20.3f} {mb:>16.3f} {mb / N:>13.4f}')

    q0 = on_circle(2 * math.pi * np.arange(10) / 10, 2.5)
    t0 = time.perf_counter()
    res = cen.plan(q0, cen.GAMMA0_STATIC, Schedule(r0=2.5), cen.CentralParams(), max_iter=30)
    wall = time.perf_counter() - t0
    ok = wall <= ALG2_TARGET_S and res.converged
    ok_all &= ok
    print(f'Alg. 2, 10 agents, static target, gamma0 = {list(cen.GAMMA0_STATIC)}: '
          f'{len(res.J) - 1} iterations, J {res.J[0]:.2f} -> {res.J[-1]:.2f}, '
          f'gamma* = [{", ".join(f"{g:.3f}" for g in res.gamma)}], {wall:.2f} s  '
          f'target <= {ALG2_TARGET_S} s {verdict(ok)}')

    if not args.skip_64:
        if not args.no_keep_heap:
            off.keep_heap()
        cfg = off.ConvoyConfig(N=64, duration=60.0, jitter=0.5, seed=0, schedule=Schedule(r0=10.0))
        t0, c0 = time.perf_counter(), time.process_time()
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        sim = off.simulate(cfg)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
        ok = wall <= CONVOY64_TARGET_S
        ok_all &= ok
        steps = sim.t.size
        heap = 'glibc heap kept' if not args.no_keep_heap else 'glibc heap trimmed (default)'
        print(f'64 agents, 60 s sim (r = 10 m), batched, {heap}: {wall:.1f} s wall, '
              f'{cpu:.1f} s CPU ({1e3 * wall / steps:.2f} / {1e3 * cpu / steps:.2f} ms per step, '
              f'{faults / steps:.0f} page faults per step)  '
              f'target <= {CONVOY64_TARGET_S} s {verdict(ok)}; '
              f'final spacing error {math.degrees(sim.spacing_error[-1]):.2f} deg, '
              f'min distance {sim.min_distance.min():.2f} m')
        # the same run with one agent_step call per agent (as the nodes), over its first seconds
        short = off.ConvoyConfig(N=64, duration=args.unbatched_seconds, jitter=0.5, seed=0,
                                 schedule=Schedule(r0=10.0))
        t0, c0 = time.perf_counter(), time.process_time()
        one = off.simulate(short, batch=False)
        wall1, cpu1 = time.perf_counter() - t0, time.process_time() - c0
        n = one.t.size
        same = all(np.array_equal(getattr(one, f), getattr(sim, f)[:n])
                   for f in ('x', 'y', 'theta', 'v', 'beta', 'J'))
        print(f'  one call per agent (batch=False), first {args.unbatched_seconds:g} s: '
              f'{1e3 * wall1 / n:.2f} ms wall, {1e3 * cpu1 / n:.2f} ms CPU per step '
              f'({cpu1 / n / (cpu / steps):.1f}x the batched step in CPU time; 60 s would take '
              f'about {cpu1 / n * steps:.0f} s of CPU); its {n} steps equal the batched run bit '
              f'for bit: '
              f'{"yes" if same else "NO"}')
        ok_all &= same

    secs = args.closed_loop_seconds
    print(f'baselines, 4 agents, static target, {secs:g} s closed loop, same cost and horizon '
          f'({M_INTERVALS} input intervals for the NMPC):')
    print(f'{"method":<16} {"median ms":>10} {"p95 ms":>8} {"ratio":>8} {"closed-loop cost":>17}')
    cost, med, p95 = closed_loop(4, secs, None, P)
    print(f'{"PMPC (Alg. 3)":<16} {med:>10.3f} {p95:>8.3f} {1.0:>8.1f} {cost:>17.4f}')
    pm = med
    makers = [SlsqpAgent]
    try:
        import casadi  # noqa: F401  (bench-only dependency)
        makers.append(IpoptAgent)
    except ImportError:
        print(f'{"CasADi + IPOPT":<16} skipped: casadi is not installed (pip install casadi)')
    for maker in makers:
        cost, med, p95 = closed_loop(4, secs, maker, P)
        ratio = med / pm
        line = f'{maker.name:<16} {med:>10.3f} {p95:>8.3f} {ratio:>8.1f} {cost:>17.4f}'
        if maker is IpoptAgent:
            ok = ratio >= IPOPT_RATIO_TARGET
            ok_all &= ok
            line += f'  target ratio >= {IPOPT_RATIO_TARGET:g} {verdict(ok)}'
        print(line)
    return 0 if ok_all else 1


if __name__ == '__main__':
    sys.exit(main())
