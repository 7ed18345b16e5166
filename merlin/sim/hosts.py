"""
Robots as separate hosts: one Linux network namespace per robot (``merlin scenario --hosts``).

Each robot's nodes (its follower or convoy agent, its delay buffers, its
camera) run in the robot's own network namespace; the sim, the leader or
target and the monitor (and the runner's recorder) run in a ``station``
namespace.  Every namespace has one veth link to a bridge, and the nodes
find each other with DDS's own UDP multicast discovery across that bridge,
as robots on an ad-hoc network do; with a discovery server it runs in a
namespace of its own.

**Containment.**  The run creates every namespace, link and address itself:
a switch namespace holding the bridge, and one namespace per host.  Nothing
is added to, or addressed in, the namespace the runner was started in (the
machine's own network): the bridge lives in the run's switch namespace, the
addresses are in ``10.213.0.0/24`` inside the run's namespaces only, and
the multicast route of each namespace points at its own veth.  Deleting the
namespaces removes every link with them.

**Names.**  Namespaces are ``mln<pid>-sw`` and ``mln<pid>-<i>``, after the
runner's process id, so two runs at once never collide; interface names
live inside those namespaces.  A run whose runner was killed (SIGKILL) is
cleaned up by its janitor, a small process that waits for the runner's end
on a pipe; namespaces of dead runners are swept at the next start as well.

This module runs ``ip`` (iproute2) and needs root (``CAP_SYS_ADMIN`` and
``CAP_NET_ADMIN``); :func:`missing_privileges` says why not, without
touching anything.  It imports no ROS.
"""
from dataclasses import dataclass, field
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import List

#: The run's private subnet; addresses exist only inside the run's namespaces.
SUBNET = '10.213.0'
#: Host addresses start here: ``SUBNET.FIRST + index``.
FIRST = 10
#: Namespace names of a run: ``mln<pid>-sw``, ``mln<pid>-<index>``.
PREFIX = 'mln'
_NAME = re.compile(rf'^{PREFIX}(\d+)-(sw|\d+)$')
_CAP_NET_ADMIN, _CAP_SYS_ADMIN = 12, 21
_CLONE_NEWNET = 0x40000000
#: Fast DDS's discovery server port (``fast-discovery-server -p``).
SERVER_PORT = 11811


class HostsError(RuntimeError):
    """The namespaces cannot be made (privileges, ``ip``); the message says why."""


def ip_command():
    """Return the path of ``ip`` (iproute2), or ``None``."""
    return shutil.which('ip') or next(
        (p for p in ('/usr/sbin/ip', '/sbin/ip', '/usr/bin/ip') if os.access(p, os.X_OK)), None)


def missing_privileges():
    """
    Say why ``--hosts`` cannot run here, or return ``None`` when it can.

    Reads the effective capabilities of this process (``/proc/self/status``)
    and looks for ``ip``; creates nothing.
    """
    if not sys.platform.startswith('linux'):
        return f'--hosts needs Linux network namespaces (this is {sys.platform})'
    if ip_command() is None:
        return '--hosts needs the ip command (iproute2), which is not on PATH'
    try:
        cap = next(int(line.split()[1], 16) for line in open('/proc/self/status')
                   if line.startswith('CapEff:'))
    except (OSError, StopIteration, ValueError):
        return '--hosts cannot read its capabilities from /proc/self/status'
    lacking = [name for bit, name in ((_CAP_SYS_ADMIN, 'CAP_SYS_ADMIN'),
                                      (_CAP_NET_ADMIN, 'CAP_NET_ADMIN')) if not cap >> bit & 1]
    if lacking:
        return ('--hosts creates network namespaces and needs root (' + ' and '.join(lacking)
                + ' missing): run as root, e.g. sudo -E merlin scenario ... --hosts')
    return None


def _ip(*args, check=True):
    """Run ``ip ARGS``; raise :class:`HostsError` with its message on failure."""
    r = subprocess.run([ip_command(), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                       text=True)
    if check and r.returncode != 0:
        raise HostsError(f'ip {" ".join(args)}: {r.stderr.strip() or r.returncode}')
    return r.stdout


def namespaces():
    """Return the names of every named network namespace (``ip netns list``)."""
    return [line.split()[0] for line in _ip('netns', 'list', check=False).splitlines()
            if line.strip()]


def run_namespaces(pid):
    """Return the namespaces of the run of runner ``pid``."""
    return [n for n in namespaces() if (m := _NAME.match(n)) and int(m.group(1)) == pid]


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def pids_in(netns):
    """Return the process ids running in ``netns`` (``ip netns pids``)."""
    return [int(p) for p in _ip('netns', 'pids', netns, check=False).split()]


def remove(names, grace=2.0):
    """
    Stop every process in ``names`` (SIGTERM, then SIGKILL after ``grace`` s), delete them.

    The host namespaces go first, the switch last; their links go with them.
    Idempotent: names that no longer exist are skipped.
    """
    names = sorted(names, key=lambda n: n.endswith('-sw'))
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 2.0)):
        pids = [p for n in names for p in pids_in(n) if p != os.getpid()]
        for p in pids:
            try:
                os.kill(p, sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + wait
        while pids and time.monotonic() < end:
            pids = [p for p in pids if _alive(p) and not _zombie(p)]
            time.sleep(0.05)
    for n in names:
        _ip('netns', 'del', n, check=False)


def _zombie(pid):
    try:
        return open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[0] == 'Z'
    except (OSError, IndexError):
        return True


def sweep():
    """Remove the namespaces of runs whose runner is gone (killed before it cleaned up)."""
    stale = [n for n in namespaces()
             if (m := _NAME.match(n)) and not _alive(int(m.group(1)))]
    if stale:
        remove(stale, grace=0.5)
    return stale


@dataclass
class Host:
    """One host of the run: its label, namespace, address and the processes it runs."""

    label: str
    netns: str
    address: str
    veth: str                     # its link's end in the switch namespace
    nodes: List[str] = field(default_factory=list)


class Network:
    """
    The run's namespaces: a switch (a bridge) and one namespace per host.

    ``labels`` name the hosts (``station``, each robot, ``discovery``).
    :meth:`create` builds them, :meth:`wrap` puts a command into a host,
    :meth:`link` takes a host's link down or up, :meth:`traffic` reads the
    frames the hosts sent, :meth:`close` removes everything.
    """

    def __init__(self, labels, pid=None):
        self.pid = os.getpid() if pid is None else pid
        if len(labels) > 240:
            raise HostsError(f'{len(labels)} hosts: at most 240 fit the subnet {SUBNET}.0/24')
        self.switch = f'{PREFIX}{self.pid}-sw'
        self.hosts = {lab: Host(lab, f'{PREFIX}{self.pid}-{i}', f'{SUBNET}.{FIRST + i}', f'h{i}')
                      for i, lab in enumerate(labels)}
        self._janitor = None

    def create(self):
        """Build the switch and every host; on any failure remove what was built."""
        sweep()
        remove(run_namespaces(self.pid))      # a dead run's that had this pid before
        try:
            self._janitor = subprocess.Popen(
                [sys.executable, '-m', 'merlin.sim.hosts', 'janitor', str(self.pid)],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True)
            sw = self.switch
            _ip('netns', 'add', sw)
            _ip('-n', sw, 'link', 'add', 'br0', 'type', 'bridge', 'mcast_snooping', '0')
            _ip('-n', sw, 'link', 'set', 'br0', 'up')
            for h in self.hosts.values():
                _ip('netns', 'add', h.netns)
                # both ends are made inside the run's namespaces, never in the caller's
                _ip('-n', sw, 'link', 'add', h.veth, 'type', 'veth', 'peer', 'name', 'eth0',
                    'netns', h.netns)
                _ip('-n', sw, 'link', 'set', h.veth, 'master', 'br0')
                _ip('-n', sw, 'link', 'set', h.veth, 'up')
                _ip('-n', h.netns, 'link', 'set', 'lo', 'up')
                _ip('-n', h.netns, 'addr', 'add', f'{h.address}/24', 'dev', 'eth0')
                _ip('-n', h.netns, 'link', 'set', 'eth0', 'up')
                # DDS discovery multicast (239.255.0.1) leaves by the run's own link
                _ip('-n', h.netns, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')
        except BaseException:
            self.close()
            raise
        return self

    def host(self, label):
        return self.hosts[label]

    def wrap(self, cmd, label):
        """``cmd`` run in host ``label``'s namespace (``ip netns exec``: same pid, no shell)."""
        return [ip_command(), 'netns', 'exec', self.hosts[label].netns] + list(cmd)

    def enter(self, label):
        """
        Move this process's network into host ``label`` (``setns``).

        Threads started afterwards (DDS's) and child processes follow; call
        it before ``rclpy.init``.
        """
        fd = os.open(f'/var/run/netns/{self.hosts[label].netns}', os.O_RDONLY)
        try:
            if hasattr(os, 'setns'):                 # Python >= 3.12
                os.setns(fd, _CLONE_NEWNET)
            else:
                import ctypes
                libc = ctypes.CDLL(None, use_errno=True)
                if libc.setns(fd, _CLONE_NEWNET) != 0:
                    err = ctypes.get_errno()
                    raise HostsError(f'setns into {self.hosts[label].netns}: '
                                     f'{os.strerror(err)}')
        finally:
            os.close(fd)

    def link(self, label, up):
        """Take host ``label``'s link down (``up=False``) or bring it back up."""
        _ip('-n', self.switch, 'link', 'set', self.hosts[label].veth, 'up' if up else 'down')

    def traffic(self):
        """``(frames, bytes)`` the hosts have sent into the switch so far."""
        frames = octets = 0
        veths = {h.veth for h in self.hosts.values()}
        for link in json.loads(_ip('-n', self.switch, '-j', '-s', 'link', 'show') or '[]'):
            if link.get('ifname') in veths:
                rx = link.get('stats64', {}).get('rx', {})
                frames += rx.get('packets', 0)
                octets += rx.get('bytes', 0)
        return frames, octets

    def describe(self):
        """``{label: {netns, address, nodes}}`` for the run's summary."""
        return {h.label: {'netns': h.netns, 'address': h.address, 'nodes': list(h.nodes)}
                for h in self.hosts.values()}

    def close(self):
        """Stop what runs in the namespaces and delete them (idempotent)."""
        remove([self.switch] + [h.netns for h in self.hosts.values()])
        if self._janitor is not None:
            try:
                self._janitor.stdin.close()          # it finds nothing left and exits
                self._janitor.wait(5.0)
            except (OSError, subprocess.TimeoutExpired):
                self._janitor.kill()
            self._janitor = None


def placement(spec, station):
    """
    Return the host of ``spec``: ``station`` for the ground station's executables, else its robot.

    ``station`` names the ground station's executables (the plug-in's
    ``STATION``); every other node runs on the robot its namespace names.
    """
    if spec.executable == 'compose':
        raise HostsError('--hosts runs one process per node; it does not combine with '
                         '--compose or --group-buffers')
    ns = spec.namespace.strip('/')
    return 'station' if spec.executable in station or not ns else ns.split('/')[0]


def _janitor(pid):
    """Wait until the runner ``pid`` is gone (stdin closes), then remove its namespaces."""
    try:
        sys.stdin.buffer.read()
    except (OSError, KeyboardInterrupt):
        pass
    remove(run_namespaces(pid), grace=1.0)


if __name__ == '__main__':
    if len(sys.argv) == 3 and sys.argv[1] == 'janitor':
        signal.signal(signal.SIGINT, signal.SIG_IGN)     # a Ctrl-C of the run is not its own
        _janitor(int(sys.argv[2]))
    else:
        sys.stderr.write('usage: python -m merlin.sim.hosts janitor RUNNER_PID\n')
        raise SystemExit(2)
