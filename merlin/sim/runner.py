"""
``scenario``: run a whole scenario (formation or convoy), every node in its own process.

    merlin scenario v_formation            # venv (ros2 run merlin scenario v_formation on ROS)
    merlin scenario --list
    merlin scenario my_robots.yaml --json
    merlin scenario v_formation --offline  # the same scenario in the offline simulator

The scenario file names its controller (``merlin_scenario.controller``,
default ``formation``), a plug-in found by :func:`merlin.sim.scenario.controller`
that gives the nodes, the offline run, the summary and the plots.  For a
formation that is ``sim``, ``leader``, one ``delay_buffer`` per link, one
``follower`` per robot and ``monitor``; for a convoy ``sim``, ``target``, one
``convoy_agent`` per robot and ``convoy_monitor``.  Each runs as a separate
process (as on robots) with the scenario file as its ``--params-file``; the
runner shows progress, records every topic to an MCAP bag, and at the end
prints the controller's summary (for a formation, each follower's mean +-
std of rho and alpha after the settling time, Table 3.1's form), writes its
plots, and with ``--json`` prints the summary as one JSON object (lengths
in m, angles in rad).
"""
import argparse
import faulthandler
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import threading
import time

from merlin.sim import faults as F
from merlin.sim import scenario as S
from merlin.sim.exit_timer import ExitTimer
from merlin.sim.lockstep import step_ns


def parse_args(argv):
    ap = argparse.ArgumentParser(prog='merlin scenario',
                                 description=__doc__.strip().split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('scenario', nargs='?', help='shipped scenario name or a YAML file')
    ap.add_argument('--list', action='store_true', help='list the shipped scenarios')
    ap.add_argument('--json', action='store_true', help='print the summary as JSON on stdout')
    ap.add_argument('--out', help='output directory (default: runs/<scenario>-<time>)')
    ap.add_argument('--duration', type=float, help='override the duration [s of sim time]')
    ap.add_argument('--rate', type=float, default=0.0,
                    help='sim seconds per wall second; 0 = as fast as lockstep allows (default)')
    ap.add_argument('--free-run', action='store_true',
                    help='free-running clock at --rate instead of lockstep (needs --rate > 0)')
    ap.add_argument('--group-buffers', type=int, nargs='?', const=5, default=0, metavar='N',
                    help='run the delay buffers N to a process (one node per link; N = 5 '
                         'without a value); default: one process per node, as on robots')
    ap.add_argument('--compose', type=int, nargs='?', const=1, default=0, metavar='N',
                    help='run the nodes like a component container (merlin compose): sim, '
                         'leader and monitor in one process, followers and delay buffers in N '
                         'more (N = 1 without a value); default: one process per node')
    ap.add_argument('--executor', choices=('events', 'single'), default='events',
                    help="with --compose: each process's executor, rclpy's EventsExecutor "
                         '(default) or the SingleThreadedExecutor (slower per callback the more '
                         'nodes share it)')
    ap.add_argument('--lockstep-timeout', type=float, metavar='S',
                    help="the sim's lockstep_timeout [s wall]: a controller silent this long "
                         'fails the run, naming it and the step (default: the file, else 10)')
    ap.add_argument('--keep-going', action='store_true',
                    help='fault tests: a node process that exits is reported (summary key '
                         '"exited") and the run goes on; default: the run fails at once')
    ap.add_argument('--hosts', action='store_true',
                    help="each robot's nodes in a network namespace of their own, the sim, "
                         'leader or target and monitor in a station namespace, linked by a '
                         'bridge; DDS over UDP multicast between them, as across a network '
                         '(needs root; docs/reliability.md)')
    ap.add_argument('--discovery-server', action='store_true',
                    help='with --hosts: Fast DDS discovery server in a namespace of its own '
                         '(ROS_DISCOVERY_SERVER) instead of multicast discovery')
    ap.add_argument('--discovery-backup', action='store_true',
                    help='with --discovery-server: a second, backup server in another namespace')
    ap.add_argument('--fault', action='append', default=[], metavar='KIND:PROCESS@T',
                    help='fault tests (with --free-run): at sim time T do KIND (kill, restart, '
                         'freeze, thaw) to the node process PROCESS (its log name, e.g. '
                         'merlin2_follower or merlin2/follower), or with --hosts link_down / '
                         'link_up to a robot host (link_down:merlin5@10); repeat for more; '
                         'each is recorded in the summary (key "faults"); see '
                         'merlin/sim/faults.py')
    ap.add_argument('--udp', action='append', default=[], metavar='PROCESS',
                    help='the node process PROCESS (its log name, as for --fault) talks UDP '
                         'on 127.0.0.1, not shared memory, from its start: for a process '
                         'that you will pause (SIGSTOP, a debugger), since Fast DDS 2.14 can '
                         'leave a paused process with no data after it goes on; a freeze '
                         'fault implies it; repeat for more (docs/reliability.md)')
    ap.add_argument('--offline', action='store_true',
                    help='run the offline simulator instead of ROS nodes')
    ap.add_argument('--no-record', action='store_true', help='do not write the MCAP bag')
    ap.add_argument('--no-plot', action='store_true', help='do not write the plot')
    ap.add_argument('--seed', type=int, help='seed of the initial poses, where the scenario '
                    'draws them (convoy)')
    ap.add_argument('--agents', type=int, help='number of agents, where the scenario allows '
                    'it (convoy)')
    ap.add_argument('--quiet', action='store_true', help='no progress lines')
    ap.add_argument('--timeout', type=float, default=600.0,
                    help='give up after this many wall seconds (default 600)')
    return ap.parse_args(argv)


def log(quiet, text):
    if not quiet:
        sys.stderr.write(text + '\n')
        sys.stderr.flush()


def default_out(name):
    return Path('runs') / f'{name}-{time.strftime("%Y%m%d-%H%M%S")}'


def run_offline(scn, args, out):
    """Run the controller's offline simulator on the same scenario; return its summary."""
    return scn.controller.run_offline(scn, args.duration, out, plot=not args.no_plot)


class Processes:
    """The scenario's node processes; all are stopped on exit, whatever happens."""

    def __init__(self, out, network=None, station=(), udp_env=None, udp=()):
        self.out = out
        self.procs = []
        self.network = network          # --hosts: a merlin.sim.hosts.Network
        self.station = station
        self.udp_env = udp_env or {}    # on top of the run's: restarted, paused (udp_labels)
        self.udp = frozenset(udp)       # labels of the processes that get udp_env from the start

    def start(self, spec, params_file, restart=False):
        cmd = [sys.executable, '-m', 'merlin', spec.executable] + spec.ros_args(params_file)
        label = spec_label(spec)
        if self.network is not None:
            from merlin.sim.hosts import placement
            host = placement(spec, self.station)
            if label not in self.network.host(host).nodes:     # not again when restarted
                self.network.host(host).nodes.append(label)
            cmd = self.network.wrap(cmd, host)
        logf = open(self.out / 'logs' / f'{label}.log', 'w')
        # the node stops if this runner dies (merlin.cli.die_with_parent)
        env = dict(os.environ, MERLIN_PARENT_PID=str(os.getpid()),
                   **(self.udp_env if restart or label in self.udp else {}))
        p = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True, env=env)
        self.procs.append((label, p, logf))
        return p

    def dead(self):
        return [(label, p.returncode) for label, p, _ in self.procs if p.poll() is not None]

    def usage(self):
        """``{label: (VmHWM [MB], CPU [s])}`` of the running processes (Linux /proc)."""
        out = {}
        tick = os.sysconf('SC_CLK_TCK')
        for label, p, _ in self.procs:
            try:
                rss = next(int(line.split()[1]) / 1024.0 for line in open(f'/proc/{p.pid}/status')
                           if line.startswith('VmHWM:'))
                stat = open(f'/proc/{p.pid}/stat').read().rsplit(')', 1)[1].split()
                out[label] = (rss, (int(stat[11]) + int(stat[12])) / tick)
            except (OSError, StopIteration, IndexError, ValueError):
                pass
        return out

    def stop(self, grace=10.0):
        for _, p, _ in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        end = time.monotonic() + grace
        for _, p, logf in self.procs:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            logf.close()

    def tail(self, label, n=15):
        text = (self.out / 'logs' / f'{label}.log').read_text(errors='replace')
        return '\n'.join(text.splitlines()[-n:])

    def failure(self, label, code):
        """
        Say why process ``label`` died: its log tail and those of the nodes it names.

        The tail may name other nodes (the sim names the controller that did
        not answer, a parked controller names the source it waits for); their
        tails follow.
        """
        text = f'process {label} exited with code {code}:\n' + self.tail(label)
        seen, todo = {label}, [text]
        while todo:
            chunk = todo.pop()
            for other, _, _ in self.procs:
                node = '/' + other.replace('_', '/', 1) if '_' in other else '/' + other
                if other not in seen and (node in chunk or f'/{other}' in chunk):
                    seen.add(other)
                    more = f'\n--- log of {other} (last lines) ---\n' + self.tail(other)
                    text += more
                    todo.append(more)
        return text


def fastdds_profile(comment, transports, builtin=''):
    """
    Return a Fast DDS profile (XML) that makes ``transports`` every participant's only ones.

    ``transports`` are ``(id, type, extra XML)``, in the order of preference;
    ``builtin`` is the participant's ``<builtin>`` element (discovery), if any.
    """
    desc = ''.join(f"""
      <transport_descriptor>
        <transport_id>{tid}</transport_id>
        <type>{kind}</type>{extra}
      </transport_descriptor>""" for tid, kind, extra in transports)
    user = ''.join(f"""
          <transport_id>{tid}</transport_id>""" for tid, _, _ in transports)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- {comment} -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>{desc}
    </transport_descriptors>
    <participant profile_name="merlin_scenario" is_default_profile="true">
      <rtps>{builtin}
        <userTransports>{user}
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def localhost_profile(peers):
    """Return the profile of a run on one machine: shared memory, ``peers`` localhost ports."""
    return fastdds_profile(
        """Written by merlin scenario.  With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
     Fast DDS announces itself to the first 4 participant ports of 127.0.0.1
     only, so two processes that both started late never discover each other.
     This widens that range to cover every process of the scenario and keeps
     shared memory for the data.""",
        [('merlin_shm', 'SHM', ''),
         ('merlin_udp', 'UDPv4', f"""
        <maxInitialPeersRange>{peers}</maxInitialPeersRange>""")])


def udp_profile(peers):
    """
    Return the profile of a process restarted or paused on one machine: UDP on 127.0.0.1 only.

    Fast DDS 2.14 shared memory fails two kinds of process:

    * a restarted one: it takes over the shared-memory port of the killed
      one (a "zombie") by deleting its segment, while the other processes
      can go on writing into the deleted segment (eProsima/Fast-DDS#5053,
      #4728), and it gets no message at all (stress, 2026-12-25: a
      restarted follower received 0 messages in 26 s; its first process 60
      own messages in 6 s);
    * a paused one (SIGSTOP, ``--fault freeze``): after SIGCONT it can get
      no message at all (stress on 87ba943 and CI on 0b44092: a delay
      buffer frozen 3 s, a convoy agent frozen 2 s; everything they
      received came before the freeze).  Likely the port health check: a
      listener that does not answer it within ``healthy_check_timeout_ms``
      (default 1000 ms) is taken for dead and its port is made anew.

    With no shared-memory transport such a process opens no port to lose.
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` would make rmw_fastrtps
    add shared memory again, so the process gets ``SYSTEM_DEFAULT``
    (:func:`udp_environment`) and this profile keeps it on localhost: only
    the loopback interface, and 127.0.0.1 as its initial peers (``peers``
    participant ports, as :func:`localhost_profile`).
    """
    return fastdds_profile(
        """Written by merlin scenario for the processes that a restart fault
     starts again, a freeze fault pauses, or the udp option names.  UDP on 127.0.0.1
     only: with shared memory, Fast DDS 2.14 can leave such a process with no
     data (a restarted one: eProsima/Fast-DDS#5053; a paused one: its port
     taken for dead).""",
        [('merlin_udp', 'UDPv4', f"""
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>{peers}</maxInitialPeersRange>""")],
        builtin="""
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>""")


def hosts_profile():
    """Return the profile of a run across hosts (``--hosts``): UDP only."""
    return fastdds_profile(
        """Written by merlin scenario for its hosts option.  Every host is a network
     namespace of its own: UDP only (no shared memory, which would pass the
     network by), discovery by multicast on the run's bridge, or by the
     discovery server that ROS_DISCOVERY_SERVER names.""",
        [('merlin_udp', 'UDPv4', '')])


def dds_environment(out, processes):
    """
    Give every process a Fast DDS profile that discovers ``processes`` peers on localhost.

    Left alone when the user chose another RMW or their own profile.  Also
    writes the profile of restarted and paused processes (:func:`udp_profile`);
    :func:`udp_environment` gives it to them.
    """
    rmw = os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if rmw != 'rmw_fastrtps_cpp' or os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') \
            or os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return None
    path = (out / 'fastdds_profile.xml').resolve()
    peers = max(32, 2 * processes + 8)
    path.write_text(localhost_profile(peers))
    path.with_name(UDP_PROFILE).write_text(udp_profile(peers))
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    return path


#: the file name of :func:`udp_profile`, beside the run's localhost profile
UDP_PROFILE = 'fastdds_profile_udp.xml'


def udp_environment(profile):
    """
    Return the environment variables a restarted or paused process gets on top of the run's.

    ``profile`` is what :func:`dds_environment` returned: with the runner's
    localhost profile, the UDP-only profile beside it, and a discovery range
    under which rmw_fastrtps leaves the profile's transports alone; otherwise
    (``--hosts``, already UDP only; another RMW; the user's own profile) nothing.
    """
    if profile is None:
        return {}
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile.with_name(UDP_PROFILE)),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}


def robot_hosts(scn, specs):
    """Return the robot hosts of ``--hosts`` (every host but the station), in start order."""
    from merlin.sim.hosts import placement
    robots = []
    for spec in specs:
        h = placement(spec, scn.controller.STATION)
        if h != 'station' and h not in robots:
            robots.append(h)
    return robots


def hosts_network(scn, specs, args, out):
    """
    ``--hosts``: build the namespaces (station, each robot, discovery servers) and the DDS setup.

    Replaces the localhost profile and ``ROS_AUTOMATIC_DISCOVERY_RANGE``
    of every process (this one included: the recorder runs in the station).
    """
    from merlin.sim.hosts import Network
    robots = robot_hosts(scn, specs)
    server, backup = (getattr(args, k, False) for k in ('discovery_server', 'discovery_backup'))
    servers = ['discovery'] + (['discovery_backup'] if backup else []) if server else []
    net = Network(['station'] + robots + servers).create()
    path = (out / 'fastdds_profile.xml').resolve()
    path.write_text(hosts_profile())
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    os.environ.pop('FASTDDS_DEFAULT_PROFILES_FILE', None)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ.pop('ROS_DISCOVERY_SERVER', None)
    return net, servers


def discovery_figures(args, rec, t_first, traffic):
    """
    How long discovery took and what it sent: from the first node's start to the sim's first step.

    The sim starts stepping once every subscriber it expects has matched, so
    ``time_s`` is the fleet's discovery time (and the processes' start-up);
    ``frames``/``bytes`` are what the hosts sent into the bridge meanwhile,
    ``*_total`` the whole run's (``--hosts`` only).
    """
    t0 = rec.started_at()
    out = {'mode': 'localhost' if not args.hosts else
           'server' if args.discovery_server else 'multicast',
           'servers': (2 if args.discovery_backup else 1) if args.discovery_server else 0,
           'time_s': (t0 - t_first) if t0 else None}
    if args.hosts:
        setup = traffic.get('setup', (0, 0))
        disc = traffic.get('discovered', traffic.get('end', setup))
        end = traffic.get('end', disc)
        out.update(frames=disc[0] - setup[0], bytes=disc[1] - setup[1],
                   frames_total=end[0] - setup[0], bytes_total=end[1] - setup[1])
    return out


def start_servers(net, servers, out):
    """Start the discovery servers (server i has id i) and point every process at them."""
    from merlin.sim.hosts import SERVER_PORT
    procs = []
    for i, label in enumerate(servers):
        addr = net.host(label).address
        logf = open(out / 'logs' / f'{label}.log', 'w')
        exe = shutil.which('fast-discovery-server') or str(
            Path(sys.executable).with_name('fast-discovery-server'))
        cmd = net.wrap([exe, '-i', str(i), '-l', addr,
                        '-p', str(SERVER_PORT)], label)
        net.host(label).nodes.append(label)
        procs.append((label, subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT,
                                              stdin=subprocess.DEVNULL,
                                              start_new_session=True), logf))
    os.environ['ROS_DISCOVERY_SERVER'] = ';'.join(
        f'{net.host(label).address}:{SERVER_PORT}' for label in servers)
    return procs


def clock_readers(specs):
    """Count the nodes of ``specs`` that run on sim time (each reads ``/clock``)."""
    n = 0
    for spec in specs:
        if spec.executable == 'compose':
            n += clock_readers(spec.arguments)
        elif spec.executable != 'sim' and spec.sim_time:
            n += spec.nodes
    return n


def spin_while(ex, busy, seconds, alive):
    """
    Spin the executor ``ex`` while ``busy()`` and ``alive()`` hold, for at most ``seconds``.

    Returns the last ``busy()``: truthy when the wait ended without it clearing.
    """
    end = time.monotonic() + seconds
    while busy() and alive() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    return busy()


def run_ros(scn, args, out):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from merlin.sim.recorder import ClockWatch, Recorder

    duration = scn.duration if args.duration is None else args.duration
    scn.duration = duration
    summary_file = out / 'summary.json'
    if summary_file.exists():
        summary_file.unlink()                     # an older run's, in the same --out
    record = not args.no_record
    plug = scn.controller
    overrides = (('rate', float(args.rate)),) + (
        (('lockstep_timeout', float(args.lockstep_timeout)),)
        if args.lockstep_timeout is not None else ())

    def node_specs(more=()):
        return plug.node_specs(scn, summary_file=summary_file, sim_overrides=overrides + more,
                               extra_subscribers=1 if record else 0,   # the recorder's bag
                               group_buffers=args.group_buffers, lockstep=not args.free_run,
                               compose=args.compose, executor=args.executor,
                               observers=('/scenario_recorder',) if record else ())
    # the sim starts once /clock has every reader: the nodes on sim time and the
    # recorder (progress; a short lockstep run could otherwise end before it matched)
    specs = node_specs((('expect_clock_subscribers', clock_readers(node_specs()) + 1),))
    schedule = fault_schedule(args, specs, duration,
                              robot_hosts(scn, specs) if args.hosts else None)
    net = profile = None
    if args.hosts:
        net, servers = hosts_network(scn, specs, args, out)
    else:
        profile = dds_environment(out, len(specs) + 1)
    procs = Processes(out, net, plug.STATION, udp_environment(profile),
                      udp_labels(args.udp, schedule, [spec_label(s) for s in specs]))
    if procs.udp and procs.udp_env:
        log(args.quiet, '[scenario] UDP on 127.0.0.1, not shared memory: '
            + ', '.join(sorted(procs.udp)))
    rec = watch = None
    done = False
    traffic = {}
    try:
        if net is not None:
            procs.procs += start_servers(net, servers, out)
            net.enter('station')               # the recorder is on the ground station
            traffic['setup'] = net.traffic()
        rclpy.init(args=[])
        rec = Recorder(plug.recorded_topics(scn), plug.station_topics(scn), scn.ts,
                       out / 'bag' if record else None,
                       acks=() if args.free_run else plug.source_ack_topics(scn),
                       durable=() if args.free_run else getattr(
                           plug, 'durable_topics', lambda scn: ())(scn))
        ex = SingleThreadedExecutor()
        ex.add_node(rec)
        # the newest /clock for the faults; none without faults (a delivery per step)
        watch = ClockWatch() if schedule.pending else None
        # the station (the sim's process) starts last, once the recorder hears every
        # other node's topics: a reader that matches late misses the first messages
        station = specs[0]
        t_first = time.monotonic()
        for spec in specs[1:]:
            procs.start(spec, scn.params_file)

        def alive():
            return not procs.dead()
        if record and spin_while(ex, lambda: rec.unmatched(exclude_station=True), 30.0, alive):
            log(args.quiet, '[scenario] recording starts without publishers on '
                f'{rec.unmatched(exclude_station=True)}')
        procs.start(station, scn.params_file)
        log(args.quiet, f'[scenario] {scn.name}: {len(specs)} processes, logs in {out / "logs"}'
            + (f', {len(net.hosts)} hosts' if net is not None else ''))
        t_wall0 = time.monotonic()
        last = 0.0
        exited = {}
        while rec.t < duration - 1e-6:
            ex.spin_once(timeout_sec=0.1)
            dead = [d for d in procs.dead() if d[0] not in exited]
            for label, code in dead:
                if not (args.keep_going or label in schedule.killed()) or \
                        label in ('sim', 'compose0'):                       # the station
                    raise RuntimeError(procs.failure(label, code))
                exited[label] = code
                log(args.quiet, f'[scenario] process {label} exited with code {code} at '
                    f't = {rec.t:.2f} s; going on (--keep-going)')
            fire_faults(schedule, procs, specs, scn.params_file,
                        rec.t if watch is None else max(rec.t, watch.now()),
                        time.monotonic() - t_wall0, exited, args.quiet, net)
            now = time.monotonic()
            if now - t_wall0 > args.timeout:
                raise RuntimeError(f'timed out after {args.timeout} s wall at t = {rec.t:.2f} s')
            if net is not None and 'discovered' not in traffic and rec.started_at():
                traffic['discovered'] = net.traffic()      # the sim's first step is out
            if now - last >= 1.0:
                last = now
                rtf = rec.real_time_factor()
                log(args.quiet, f'[scenario] t = {rec.t:6.1f} / {duration:g} s'
                    + (f'  ({rtf:.1f}x real time)' if rtf else '  (waiting for discovery)'))
        rtf = rec.real_time_factor()
        wall = rec.wall_elapsed()
        # the monitor writes its summary once it has every robot's last odometry;
        # stopping it earlier would cut samples that are still in its queue
        spin_while(ex, lambda: not summary_file.is_file(), 30.0,
                   lambda: len(procs.dead()) <= len(exited))
        # and the recording holds every controller's report of every step
        steps = int(round(duration / scn.ts)) + 1
        gapless = not (exited or schedule.fired)      # a fault leaves gaps in the recording
        if record and gapless:
            def short():
                return {t: rec.counts().get(t, 0) for t in plug.per_step_topics(scn)
                        if rec.counts().get(t, 0) < steps}
            if spin_while(ex, short, 10.0, alive):
                log(args.quiet, f'[scenario] the recording misses messages: {short()} of '
                    f'{steps} per topic (summary: recorded)')
        # and every lockstep source has handled the last step's input (it then acks
        # the step after it): no controller waits for that input, so a source
        # stopped earlier would log final counts that miss it (docs/lockstep.md)
        after_end = step_ns(steps, scn.ts)
        if gapless:
            rec.watch_acks()        # transient local: the newest acks, read only now
        if gapless and spin_while(ex, lambda: rec.unacked(after_end), 10.0, alive):
            log(args.quiet, f'[scenario] no ack of t = {after_end * 1e-9:.2f} s (the end) from '
                f'{rec.unacked(after_end)}: their final counts may miss the last step')
        usage = procs.usage()
        if net is not None:
            traffic['end'] = net.traffic()
        done = True
    finally:
        thaw_frozen(schedule, procs)
        # after a failure a node may be stopped or hung: do not wait long for it
        procs.stop(grace=10.0 if done else 1.0)
        if watch is not None:
            DDS_TEARDOWN.append(watch.node.destroy_node)
        if rec is not None:
            rec.close()
            DDS_TEARDOWN.append(rec.destroy_node)   # once the results are out (main): may hang
        if net is not None:
            net.close()
    if not summary_file.is_file():
        raise RuntimeError('the monitor wrote no summary:\n' + procs.tail('monitor'))
    summary = json.loads(summary_file.read_text())
    if exited:
        summary['exited'] = exited
    if schedule.fired or schedule.pending:
        summary['faults'] = schedule.fired
    summary['real_time_factor'] = rtf
    summary['wall_time'] = wall
    summary['peak_rss_mb'] = {k: v[0] for k, v in usage.items()}
    summary['cpu_seconds'] = {k: v[1] for k, v in usage.items()}
    summary['recorded'] = rec.counts() if record else {}
    summary['discovery'] = discovery_figures(args, rec, t_first, traffic)
    if net is not None:
        summary['hosts'] = net.describe()
    if record:
        summary['bag'] = str(out / 'bag')
        if hasattr(plug, 'add_from_bag'):       # what only the recording holds
            plug.add_from_bag(scn, summary, out / 'bag')
        if not args.no_plot:
            summary['plot'] = str(plug.plot_bag(scn, out / 'bag', out))
    return summary


# -- fault injection (--fault; the schedule's rules are in merlin.sim.faults) ----
def spec_label(spec):
    """Return the process label of ``spec``: its log name, as :meth:`Processes.start` gives it."""
    return spec.label or ((spec.namespace.strip('/') + '_' if spec.namespace else '')
                          + spec.name)


def fault_schedule(args, specs, duration, hosts=None):
    """Return the run's :class:`merlin.sim.faults.FaultSchedule`; refuse a process not in it."""
    try:
        faults = F.check_faults(F.parse_faults(args.fault), [spec_label(s) for s in specs],
                                duration=duration, hosts=hosts)
    except ValueError as exc:
        raise RuntimeError(str(exc)) from None
    return F.FaultSchedule(faults)


def udp_labels(udp, schedule, labels):
    """
    Return the labels of the processes that talk UDP from their start (:func:`udp_profile`).

    Those named by ``--udp`` (``udp``, as for ``--fault``: ``merlin2/follower``
    or ``merlin2_follower``) and every process a ``freeze`` fault of
    ``schedule`` pauses.  A name that is not a process of the run
    (``labels``) is refused with the list of them.
    """
    out = {F.normalize_label(name) for name in udp}
    for name in sorted(out):
        if name not in labels:
            raise RuntimeError(f"--udp {name}: '{name}' is not a process of this run; "
                               f"the processes are {', '.join(labels)}")
    return out | {f.label for f in schedule.pending if f.kind == 'freeze'}


def _entry(procs, label):
    return next(e for e in procs.procs if e[0] == label)


def fire_faults(schedule, procs, specs, params_file, t, wall, exited, quiet, net=None):
    """Do every fault due at sim time ``t``; record each (sim and wall time, pid, exit code)."""
    due = schedule.due(t)
    for fault in due:          # every kill's signal first: one host dies at one moment
        if fault.kind == 'kill':
            _entry(procs, fault.label)[1].send_signal(signal.SIGKILL)
    for fault in due:
        if fault.kind in F.LINK_KINDS:
            net.link(fault.label, up=fault.kind == 'link_up')
            schedule.record(fault, t, wall)
            log(quiet, f'[scenario] fault {fault.text()} fired at t = {t:.2f} s')
            continue
        _, p, logf = _entry(procs, fault.label)
        code = None
        if fault.kind == 'kill':
            code = p.wait()                 # signalled above
        elif fault.kind == 'freeze':
            p.send_signal(signal.SIGSTOP)
        elif fault.kind == 'thaw':
            p.send_signal(signal.SIGCONT)
        elif fault.kind == 'restart':
            # the killed process's log is kept as LABEL.N.log; the new one writes LABEL.log
            logf.close()
            logs = procs.out / 'logs'
            n = 1 + sum(1 for _ in logs.glob(f'{fault.label}.*.log'))
            (logs / f'{fault.label}.log').rename(logs / f'{fault.label}.{n}.log')
            procs.procs.remove(_entry(procs, fault.label))
            exited.pop(fault.label, None)
            p = procs.start(next(s for s in specs if spec_label(s) == fault.label), params_file,
                            restart=True)
        schedule.record(fault, t, wall, pid=p.pid, code=code)
        log(quiet, f'[scenario] fault {fault.text()} fired at t = {t:.2f} s (pid {p.pid})')


def thaw_frozen(schedule, procs):
    """SIGCONT every process a ``freeze`` left stopped, so that it can stop cleanly."""
    state = {}
    for e in schedule.fired:
        state[e['process']] = e['kind']
    for label, kind in state.items():
        if kind == 'freeze':
            _entry(procs, label)[1].send_signal(signal.SIGCONT)


def open_out(out_arg, name):
    """Create the run folder (``--out`` or ``runs/<name>-<time>``) with ``logs/`` for ROS logs."""
    out = Path(out_arg) if out_arg else default_out(name)
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    os.environ.setdefault('ROS_LOG_DIR', str((out / 'logs' / 'ros').resolve()))
    return out


#: [s] the runner's own DDS teardown may take (:func:`teardown_dds`)
TEARDOWN_TIMEOUT = 10.0
#: what :func:`teardown_dds` destroys: the runner's node, once its results are out
DDS_TEARDOWN = []


def teardown_dds(code=0):
    """
    Destroy the runner's node and shut rclpy down, bounded by ``TEARDOWN_TIMEOUT``.

    Fast DDS 2.14 can deadlock while it deletes a DataWriter: the deleting
    thread holds the GIL and waits for the event thread, which waits for a
    lock the deleting thread holds (seen once with gdb, and once in a stress
    run of the DDS tests).  No Python thread can time that out, so two C threads
    do: after ``TEARDOWN_TIMEOUT`` :mod:`faulthandler`'s watchdog prints
    ``Timeout`` and the stacks (through this function) on stderr, and half a
    second later an :class:`merlin.sim.exit_timer.ExitTimer` ends the process
    with ``code``, the run's own exit code.  :func:`main` calls this after the
    summary is printed and written, so a hang loses no result and does not
    turn a run that passed into a failure; the runner's shared-memory
    segment is then left behind (``fastdds shm clean`` removes it).  Where the
    C library has no POSIX timers the watchdog ends the process with 1.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        timer = ExitTimer(TEARDOWN_TIMEOUT + 0.5, code if 0 <= code <= 255 else 1).arm()
    except OSError:
        timer = None
    faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT, exit=timer is None)
    try:
        while DDS_TEARDOWN:
            DDS_TEARDOWN.pop()()
        if 'rclpy' in sys.modules:
            sys.modules['rclpy'].try_shutdown()
    finally:
        faulthandler.cancel_dump_traceback_later()
        if timer is not None:
            timer.cancel()


def guarded(prog, fn, *args):
    """
    ``(fn(*args), None)``, or ``(None, exit code)`` after one clear line on stderr.

    A Ctrl-C (SIGINT) while ``fn`` runs gives exit code 130, whatever error
    it surfaces as.  rclpy's own handler shuts the ROS context down from
    another thread at the signal, so the rclpy call the main thread is in
    can fail with an error of its own (a pybind11 ``Unable to convert call
    argument``, an ``RCLError``) before Python raises ``KeyboardInterrupt``.
    The handler that records the signal is installed here, before
    ``rclpy.init``, so that rclpy chains to it.
    """
    signals = []

    def on_sigint(signum, frame):
        signals.append(signum)
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
    try:
        return fn(*args), None
    except KeyboardInterrupt:
        sys.stderr.write(f'{prog}: interrupted\n')
        return None, 130
    except Exception as exc:
        if signals:                            # the error is the Ctrl-C's, seen through rclpy
            sys.stderr.write(f'{prog}: interrupted ({type(exc).__name__}: {exc})\n')
            return None, 130
        if isinstance(exc, RuntimeError):
            sys.stderr.write(f'{prog}: {exc}\n')
            return None, 1
        if type(exc).__name__ != 'ExternalShutdownException':   # rclpy's: SIGTERM
            raise
        sys.stderr.write(f'{prog}: terminated\n')
        return None, 143
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, old)


def main(args=None):
    code = 1                     # an exception's; a hung teardown then ends with it
    try:
        code = _main(args)
        return code
    except SystemExit as exc:
        code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
        raise
    finally:
        teardown_dds(code or 0)


def _main(args=None):
    argv = list(sys.argv if args is None else args)[1:]
    # ros2 run may append --ros-args; the runner takes none itself
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    a = parse_args(argv)
    if a.list:
        for name, desc in S.list_scenarios().items():
            print(f'{name:<20} {desc}')
        print(f'\n(from {S.config_dir()})')
        return 0
    if not a.scenario:
        sys.stderr.write('merlin scenario: give a scenario name or file (see --list)\n')
        return 2
    try:
        scn = S.load(a.scenario)
        plug = scn.controller
        if a.seed is not None or a.agents is not None:
            if not hasattr(plug, 'with_options'):
                raise S.ScenarioError(f'{scn.name}: --seed and --agents apply to scenarios that '
                                      'draw their robots (convoy), not to this one')
            scn = plug.with_options(scn, seed=a.seed, agents=a.agents)
        if a.duration is not None and not a.duration > scn.ts:
            raise S.ScenarioError(f'--duration {a.duration} must be > ts = {scn.ts} s')
        if a.group_buffers < 0:
            raise S.ScenarioError(f'--group-buffers {a.group_buffers} must be >= 1 '
                                  '(links per process)')
        if a.lockstep_timeout is not None and not 0.0 < a.lockstep_timeout <= 60.0:
            raise S.ScenarioError(f'--lockstep-timeout {a.lockstep_timeout} must lie in '
                                  '(0, 60] s')
        if a.compose < 0:
            raise S.ScenarioError(f'--compose {a.compose} must be >= 1 (processes for the '
                                  'followers and delay buffers)')
        if a.fault:
            try:
                F.parse_faults(a.fault)
            except ValueError as exc:
                raise S.ScenarioError(str(exc)) from None
            if a.offline or not a.free_run:
                raise S.ScenarioError('--fault needs --free-run (in lockstep a stopped node '
                                      'stops the clock) and a ROS run, not --offline')
        if a.udp and a.offline:
            raise S.ScenarioError('--udp names node processes of a ROS run, not --offline')
        if a.rate < 0 or (a.free_run and not a.rate > 0):
            raise S.ScenarioError(f'--rate {a.rate} must be >= 0, and > 0 with --free-run')
        if (a.discovery_server or a.discovery_backup) and not a.hosts:
            raise S.ScenarioError('--discovery-server and --discovery-backup need --hosts')
        if a.discovery_backup and not a.discovery_server:
            raise S.ScenarioError('--discovery-backup needs --discovery-server')
        if a.hosts and (a.compose or a.group_buffers):
            raise S.ScenarioError('--hosts runs one process per node, each on its host: it '
                                  'does not combine with --compose or --group-buffers')
        plug.check(scn)
        if not a.offline and getattr(scn, 'offline_only', None):
            raise S.ScenarioError(f'{scn.name}: {scn.offline_only}')
        if a.hosts and not a.offline:
            from merlin.sim.hosts import missing_privileges
            why = missing_privileges()
            if why:
                raise S.ScenarioError(why)
    except S.ScenarioError as exc:
        sys.stderr.write(f'merlin scenario: {exc}\n')
        return 2
    out = open_out(a.out, scn.name)
    scn.params_file = plug.params_file(scn, out)
    summary, code = guarded('merlin scenario', run_offline if a.offline else run_ros, scn, a, out)
    if code is not None:
        return code
    summary['scenario'] = scn.name
    summary['out'] = str(out)
    S.write_summary(out / 'summary.json', summary)
    if a.json:
        print(json.dumps(summary))
    else:
        print(plug.format_summary(summary))
        if summary.get('real_time_factor'):
            print(f'real-time factor {summary["real_time_factor"]:.1f}x '
                  f'({summary["wall_time"]:.1f} s wall)')
        for key in ('plot', 'bag'):
            if key in summary:
                print(f'{key}: {summary[key]}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
