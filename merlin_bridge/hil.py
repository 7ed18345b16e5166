"""
Hardware in the loop: run a scenario with some robots behind ``bridge`` + ``robot_emulator``.

    merlin hil uncompensated --robot merlin2
    merlin hil uncompensated --robot merlin2 --transport serial
    merlin hil my_robots.yaml --robot merlin2 --robot merlin3 --json

Every node of the scenario runs in its own process, as with ``merlin
scenario``, except that each robot named by ``--robot`` is not simulated:
a ``robot_emulator`` stands in for it and a ``bridge`` connects it to ROS,
over UDP on 127.0.0.1 or over a pty (``--transport serial``: the emulator
creates the pty, the bridge opens it as its serial device).  So the robot's
controller runs the hardware-in-the-loop path

    follower -> cmd_vel -> bridge -> COMMAND -> robot_emulator
    follower <- odom <---- bridge <- STATE <--- robot_emulator

while ``sim`` simulates the other robots and drives ``/clock`` at ``--rate``
times real time (default 1: the emulator cannot run in lockstep).  At the
end the formation result (monitor summary, Table 3.1's form) is compared
with the offline simulator on the same scenario; the exit code is 0 when
every follower agrees within :data:`TOLERANCE`, 3 when not, 1 when the run
failed and 2 for bad arguments.  Logs, the derived params file ``hil.yaml``
and ``summary.json`` go to ``--out`` (default ``runs/hil-<scenario>-<time>``).

The emulated robot has the scenario's wheelbase and limits (3.5) and its
initial pose, samples at 1/ts (MOS: 10 Hz at ts = 0.1 s) and adds no
measurement noise.  See ``docs/bridge.md``.
"""
import argparse
import copy
from dataclasses import replace
import json
import math
from pathlib import Path
import sys
import time

from merlin_formation import scenario as S

import yaml

#: HIL against offline, per follower, after the settling time (docs/bridge.md)
TOLERANCE = {'rho_mean': 0.02,                    # [m]   |rho_mean(HIL) - rho_mean(offline)|
             'alpha_mean': math.radians(1.0),     # [rad] |alpha_mean(HIL) - alpha_mean(offline)|
             'rho_std': 0.02,                     # [m]   |rho_std(HIL) - rho_std(offline)|
             'samples': 0.8}                      # HIL samples >= this share of offline's
TRANSPORTS = ('udp', 'serial')
WAIT = 60.0                                       # [s] wall, for each start-up step


class _Dumper(yaml.SafeDumper):
    """rcl's params-file parser refuses YAML anchors and aliases: write every value out."""

    def ignore_aliases(self, data):
        return True


class HilError(ValueError):
    """Unusable arguments; the message names the value and what is allowed."""


# -- the plan (pure) ---------------------------------------------------------------------------

def robot_id(scn, robot):
    """Return a robot's protocol id: its position in the scenario's robot list, from 1."""
    return scn.robots.index(robot) + 1


def check_robots(scn, robots):
    """Return the robots to emulate, checked (default: the first follower)."""
    if not robots:
        if not scn.links:
            raise HilError(f'{scn.path.name}: no follower to emulate (no links)')
        robots = [S.order(scn)[0]]
    for r in robots:
        if r not in scn.robots:
            raise HilError(f'--robot {r}: not a robot of {scn.path.name} '
                           f"(robots: {', '.join(scn.robots)})")
    if len(set(robots)) != len(robots):
        raise HilError(f'--robot given twice: {robots}')
    if set(robots) == set(scn.robots):
        raise HilError('at least one robot must stay simulated: sim drives /clock')
    return list(robots)


def sim_sections(doc):
    """
    Return the keys of ``doc`` that are the ``sim`` node's own sections.

    Those whose parameters ``/sim`` receives and no other node does: not
    ``/**`` or ``/**/*``, which every node reads.
    """
    return [k for k, v in doc.items()
            if k != S.META and isinstance(v, dict) and S.key_matches(str(k), '/sim')
            and not S.key_matches(str(k), '/hil_probe/follower')]


def plan(scn, robots, transport, rate, summary_file, key_file=''):
    """
    ``(params doc, emulator specs, bridge spec maker, other specs, sim spec, expect)``.

    The params doc is the scenario with ``sim`` simulating only the robots
    not emulated; ``bridge_spec(robot, endpoint)`` makes a bridge's spec
    once its emulator's endpoint (``host:port`` or pty path) is known;
    ``expect[robot]`` is how many subscribers its ``odom`` gets.
    """
    # the emulated robot runs at its own real-time pace, outside the step protocol: the
    # controllers and buffers run free on sim time (docs/lockstep.md), the sim still
    # waits for the answers of the robots it simulates
    specs = S.node_specs(scn, summary_file=summary_file, lockstep=False,
                         sim_overrides=(('rate', float(rate)), ('lockstep', True)))
    sim, others = specs[0], specs[1:]
    sim_params = dict(sim.parameters)
    expect = dict(zip(scn.robots, sim_params['expect_subscribers']))
    simulated = [r for r in scn.robots if r not in robots]
    sim_params.update(robots=simulated, expect_subscribers=[expect[r] for r in simulated])
    sim = replace(sim, parameters=tuple(sim_params.items()))
    doc = copy.deepcopy(scn.doc)
    # only the sim's own sections: its lockstep, duration and robots are the sim's alone
    keys = sim_sections(doc) or ['/**/sim']
    for k in keys:
        # node-specific params-file keys beat -p: the sim's own sections say it too
        body = doc.setdefault(k, {}).setdefault('ros__parameters', {})
        body.update(sim_params)
    lim = scn.limits

    def link_params(robot):
        """Return what both ends of one robot's link share: id, geometry, limits (3.5), key."""
        return (('robot_id', robot_id(scn, robot)), ('wheelbase', lim.wheelbase),
                ('v_max', lim.v_max), ('beta_max', lim.beta_max), ('key_file', key_file),
                ('diagnostics_period', 0.5))

    emulators = {}
    for r in robots:
        x0, y0, theta0 = scn.initial[r]
        link = (('transport', 'pty'),) if transport == 'serial' else (
            ('transport', 'udp'), ('bind_address', '127.0.0.1'), ('bind_port', 0),
            # the bridge's port is the OS's choice: the emulator learns it (opt-in)
            ('peer_address', '127.0.0.1'), ('peer_port', 0), ('learn_peer', True))
        emulators[r] = S.NodeSpec('robot_emulator', 'robot_emulator', f'/{r}', parameters=(
            link + link_params(r) + (('x0', float(x0)), ('y0', float(y0)),
                                     ('theta0', float(theta0)), ('rate', 1.0 / scn.ts))))

    def bridge_spec(robot, endpoint):
        if transport == 'serial':
            link = (('transport', 'serial'), ('serial_device', endpoint))
        else:
            link = (('transport', 'udp'), ('bind_address', '127.0.0.1'), ('bind_port', 0),
                    ('peer_address', '127.0.0.1'), ('peer_port', int(endpoint.rsplit(':', 1)[1])))
        return S.NodeSpec('bridge', 'bridge', f'/{robot}',
                          parameters=link + link_params(robot)
                          + (('cmd_timeout', float(scn.cmd_timeout)),))

    return doc, emulators, bridge_spec, others, sim, expect


def compare(hil, offline, tolerance=TOLERANCE):
    """Per follower: the differences HIL - offline and whether they are within ``tolerance``."""
    out = {}
    for f, want in offline.items():
        got = hil.get(f)
        if got is None:
            out[f] = {'ok': False, 'why': 'no HIL result'}
            continue
        d = {k: got[k] - want[k] for k in ('rho_mean', 'alpha_mean', 'rho_std')}
        share = got['samples'] / want['samples'] if want['samples'] else 0.0
        bad = [f'{k} differs by {d[k]:+.4g} (tolerance {tolerance[k]:g})'
               for k in d if not abs(d[k]) < tolerance[k]]
        if not share >= tolerance['samples']:
            bad.append(f'{got["samples"]} samples, fewer than {tolerance["samples"]:g} x '
                       f'{want["samples"]} offline')
        out[f] = dict(d, samples_share=share, ok=not bad, why='; '.join(bad))
    return out


def format_comparison(hil, offline, diff):
    lines = [f'{"follower":<10} {"rho HIL":>9} {"offline":>9} {"diff":>8}   '
             f'{"alpha HIL":>9} {"offline":>9} {"diff":>7}  [deg]   {"rho std":>7}  '
             f'{"n":>5}  result']
    for f, want in offline.items():
        got, d = hil.get(f), diff[f]
        if got is None:
            lines.append(f'{f:<10} {"(no HIL result)":>29}')
            continue
        deg = math.degrees
        lines.append(f'{f:<10} {got["rho_mean"]:9.4f} {want["rho_mean"]:9.4f} '
                     f'{d["rho_mean"]:+8.4f}   {deg(got["alpha_mean"]):9.3f} '
                     f'{deg(want["alpha_mean"]):9.3f} {deg(d["alpha_mean"]):+7.3f}         '
                     f'{got["rho_std"]:7.4f}  {got["samples"]:5d}  '
                     + ('ok' if d['ok'] else 'OUTSIDE: ' + d['why']))
    tol = TOLERANCE
    lines.append(f'tolerance: |diff rho_mean| < {tol["rho_mean"] * 100:g} cm, '
                 f'|diff alpha_mean| < {math.degrees(tol["alpha_mean"]):g} deg, '
                 f'|diff rho_std| < {tol["rho_std"] * 100:g} cm, '
                 f'samples >= {tol["samples"]:g} x offline')
    return '\n'.join(lines)


# -- the run -------------------------------------------------------------------------------------

def parse_args(argv):
    ap = argparse.ArgumentParser(prog='merlin hil',
                                 description=__doc__.strip().split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('scenario', help='shipped scenario name or a YAML file')
    ap.add_argument('--robot', action='append', default=[],
                    help='robot to emulate behind a bridge (repeatable; default: the first '
                         'follower)')
    ap.add_argument('--transport', choices=TRANSPORTS, default='udp',
                    help='udp: UDP on 127.0.0.1; serial: a pty (default udp)')
    ap.add_argument('--duration', type=float, help='override the duration [s of sim time]')
    ap.add_argument('--rate', type=float, default=1.0,
                    help='sim seconds per wall second (default 1: real time)')
    ap.add_argument('--hosts', action='store_true',
                    help='each robot in a network namespace of its own (its controller, delay '
                         'buffer, bridge and emulator), the sim, leader and monitor in a station '
                         'namespace; DDS across a bridge (needs root; docs/reliability.md)')
    ap.add_argument('--key-file', default='',
                    help='HMAC key file for every bridge and emulator (default: none)')
    ap.add_argument('--out', help='output directory (default: runs/hil-<scenario>-<time>)')
    ap.add_argument('--json', action='store_true', help='print the result as JSON on stdout')
    ap.add_argument('--quiet', action='store_true', help='no progress lines')
    ap.add_argument('--timeout', type=float, default=600.0,
                    help='give up after this many wall seconds (default 600)')
    return ap.parse_args(argv)


def _watch_node():
    """Make a node that follows ``/clock`` and keeps each ``/diagnostics`` name's newest status."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from merlin.ros_util import diag_values, stamp_to_sec

    class Watch(Node):
        def __init__(self):
            super().__init__('merlin_hil')
            self.t = 0.0
            self.status = {}
            self.received = {}
            self.create_subscription(Clock, '/clock', self._on_clock, 10)
            self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

        def _on_clock(self, msg):
            self.t = max(self.t, stamp_to_sec(msg.clock))

        def _on_diag(self, msg):
            for st in msg.status:
                name = st.name.split(':', 1)[0]
                self.status[name] = diag_values(st)
                self.received[name] = self.received.get(name, 0) + 1

    return Watch()


def run_hil(scn, robots, a, out):
    """Run the scenario with ``robots`` emulated; return the result dict."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from merlin.sim.runner import dds_environment, hosts_network, log, Processes

    summary_file = out / 'summary.json'
    doc, emulators, bridge_spec, others, sim, expect = plan(
        scn, robots, a.transport, a.rate, summary_file, a.key_file)
    params_file = out / 'hil.yaml'
    params_file.write_text(yaml.dump(doc, Dumper=_Dumper, sort_keys=False))
    net = None
    if a.hosts:
        # each robot's emulator and bridge in the robot's namespace (their link is on its
        # own 127.0.0.1), the station's nodes and this process in the station's
        net, _ = hosts_network(scn, [sim] + list(emulators.values()) + list(others), a, out)
        net.enter('station')
    else:
        dds_environment(out, len(others) + 2 * len(robots) + 2)
    rclpy.init(args=[])
    procs = Processes(out, net, scn.controller.STATION)
    watch = _watch_node()
    ex = SingleThreadedExecutor()
    ex.add_node(watch)
    deadline = time.monotonic() + a.timeout

    def alive(what):
        dead = procs.dead()
        if dead:
            label, code = dead[0]
            raise RuntimeError(f'{what}: process {label} exited with code {code}:\n'
                               + procs.tail(label))

    def spin_until(cond, what, limit=WAIT):
        end = min(deadline, time.monotonic() + limit)
        while not cond():
            ex.spin_once(timeout_sec=0.05)
            alive(what)
            if time.monotonic() > end:
                raise RuntimeError(f'timed out after {limit:g} s waiting for {what}')

    try:
        for spec in emulators.values():
            procs.start(spec, params_file)
        endpoints = {}
        for r in robots:
            spin_until(lambda: 'endpoint' in watch.status.get(f'/{r}/robot_emulator', {}),
                       f'the {r} emulator')
            endpoints[r] = watch.status[f'/{r}/robot_emulator']['endpoint']
            procs.start(bridge_spec(r, endpoints[r]), params_file)
        for spec in others:
            procs.start(spec, params_file)

        def chain_up():
            n = watch
            return all(n.count_publishers(f'/{r}/odom') >= 1
                       and n.count_subscribers(f'/{r}/odom') >= expect[r]
                       and n.count_publishers(f'/{r}/cmd_vel') >= 1
                       and n.count_subscribers(f'/{r}/cmd_vel') >= 1 for r in robots)
        spin_until(chain_up, 'the bridges and their controllers on DDS')
        procs.start(sim, params_file)
        log(a.quiet, f'[hil] {scn.name}: {", ".join(robots)} through bridge and emulator '
                     f'over {a.transport} ({", ".join(endpoints.values())}); '
                     f'{len(procs.procs)} processes, logs in {out / "logs"}')
        last = 0.0
        spin_until(lambda: watch.t > 0.0, 'the clock')
        while watch.t < scn.duration - 1e-6:
            ex.spin_once(timeout_sec=0.1)
            alive(f'the scenario at t = {watch.t:.2f} s')
            if time.monotonic() > deadline:
                raise RuntimeError(f'timed out after {a.timeout} s wall at t = {watch.t:.2f} s')
            if time.monotonic() - last >= 1.0:
                last = time.monotonic()
                log(a.quiet, f'[hil] t = {watch.t:6.1f} / {scn.duration:g} s')
        odom_publishers = {r: watch.count_publishers(f'/{r}/odom') for r in robots}
        for r, n in odom_publishers.items():
            if n != 1:
                raise RuntimeError(f'/{r}/odom has {n} publishers; the bridge must be the '
                                   'only one')
        # one more status of every bridge and emulator, all sent after the end
        names = [f'/{r}/{n}' for r in robots for n in ('bridge', 'robot_emulator')]
        seen = {n: watch.received.get(n, 0) for n in names}
        spin_until(lambda: all(watch.received.get(n, 0) > seen[n] for n in names),
                   'the final diagnostics', limit=10.0)
        chain = {r: {'bridge': watch.status[f'/{r}/bridge'],
                     'robot_emulator': watch.status[f'/{r}/robot_emulator'],
                     'odom_publishers': odom_publishers[r]} for r in robots}
        if net is not None:
            chain['hosts'] = net.describe()
    finally:
        procs.stop()
        watch.destroy_node()
        rclpy.try_shutdown()
        if net is not None:
            net.close()
    if not summary_file.is_file():
        raise RuntimeError('the monitor wrote no summary:\n' + procs.tail('monitor'))
    return json.loads(summary_file.read_text()), chain


def main(args=None):
    """Run ``merlin hil`` as every merlin executable: ``args`` is argv, program name first."""
    argv = list(sys.argv if args is None else args)[1:]
    if '--ros-args' in argv:             # ros2 run may append it; the runner takes none
        argv = argv[:argv.index('--ros-args')]
    a = parse_args(argv)
    from merlin_bridge.protocol import load_key
    from merlin_formation.offline import simulate
    from merlin.sim.runner import guarded, log, open_out
    from merlin_formation.scenario_plugin import check
    try:
        scn = S.load(a.scenario)
        check(scn)
        if a.duration is not None:
            if not a.duration > scn.ts:
                raise HilError(f'--duration {a.duration} must be > ts = {scn.ts} s')
            scn.duration = a.duration
        if not (math.isfinite(a.rate) and a.rate > 0.0):
            raise HilError(f'--rate {a.rate} must be > 0 (sim seconds per wall second)')
        if not a.timeout > 0.0:
            raise HilError(f'--timeout {a.timeout} must be > 0 s')
        if a.key_file:
            load_key(a.key_file)
            a.key_file = str(Path(a.key_file).resolve())
        robots = check_robots(scn, a.robot)
        if a.hosts:
            from merlin.sim.hosts import missing_privileges
            why = missing_privileges()
            if why:
                raise HilError(why)
    except (S.ScenarioError, ValueError) as exc:
        sys.stderr.write(f'merlin hil: {exc}\n')
        return 2
    if any(scn.noise):
        log(a.quiet, '[hil] note: the emulator adds no measurement noise; the sim and the '
                     'offline simulator do')
    out = open_out(a.out, f'hil-{scn.name}')
    result, code = guarded('merlin hil', run_hil, scn, robots, a, out)
    if code is not None:
        return code
    summary, chain = result
    hosts = chain.pop('hosts', None)
    offline = simulate(scn).summary(scn)['followers']
    diff = compare(summary['followers'], offline)
    ok = all(d['ok'] for d in diff.values())
    result = {'scenario': scn.name, 'robots': robots, 'transport': a.transport,
              'duration': scn.duration, 'settle_time': scn.settle_time,
              'followers': summary['followers'], 'offline': offline, 'difference': diff,
              'tolerance': TOLERANCE, 'within_tolerance': ok, 'chain': chain, 'out': str(out)}
    if hosts is not None:
        result['hosts'] = hosts
    (out / 'hil.json').write_text(json.dumps(result, indent=2))
    if a.json:
        print(json.dumps(result))
    else:
        print(f'HIL ({", ".join(robots)} over {a.transport}) against the offline simulator, '
              f'after t >= {scn.settle_time:g} s:')
        print(format_comparison(summary['followers'], offline, diff))
        for r, c in chain.items():
            b, e = c['bridge'], c['robot_emulator']
            print(f'{r}: bridge accepted {b["frames_accepted"]:.0f} frames, refused '
                  f'{b["frames_rejected"]:.0f}; emulator accepted {e["frames_accepted"]:.0f}, '
                  f'refused {e["frames_rejected"]:.0f}, link losses {e["link_losses"]:.0f}')
        print('within tolerance' if ok else 'OUTSIDE the tolerance')
        print(f'out: {out}')
    return 0 if ok else 3


if __name__ == '__main__':
    raise SystemExit(main())
