"""
Fault schedules of ``merlin scenario --fault`` and the recovery figures of a fault run; no rclpy.

A fault is ``KIND:PROCESS@T``: at sim time ``T`` [s] the runner does
``KIND`` to the node process ``PROCESS``, named by its label in the run's
``logs/`` folder (``merlin2_follower``, ``merlin1_leader``,
``merlin2_delay_buffer``, ``monitor``; ``merlin2/follower`` is the same):

``kill``
    SIGKILL, as a crash or a power cut of that process does;
``restart``
    start the same node again (same arguments, same params file) after a
    ``kill``; a restarted follower rebuilds its history from fresh odometry;
``freeze`` / ``thaw``
    SIGSTOP / SIGCONT: a process that hangs and comes back;
``link_down`` / ``link_up``
    with ``--hosts``, ``PROCESS`` names a robot's host (``merlin5``): its
    link to the bridge goes down (no frame in or out, as a robot out of
    radio range) and comes back.

    merlin scenario v_formation --free-run --rate 1 \
        --fault kill:merlin2/follower@10 --fault restart:merlin2/follower@12

Faults need ``--free-run``: in lockstep a killed controller stops the clock.
The station process (``sim``, or ``compose0`` with ``--compose``) drives the
clock and is never a target.  Every fault fired is recorded with the sim
time and the wall time at which it fired (summary key ``faults``), so that
recovery times are computed from the recording (:func:`settled_since`,
:func:`first_stop`).
"""
from dataclasses import dataclass
import math

import numpy as np

#: Fault kinds, in the order the help lists them.
KINDS = ('kill', 'restart', 'freeze', 'thaw', 'link_down', 'link_up')
#: The kinds done to a host's network link (``--hosts``) rather than to a process.
LINK_KINDS = ('link_down', 'link_up')
#: What each kind needs the process (or link) to be in, and what it leaves it in.
_NEEDS = {'kill': ('running', 'frozen'), 'restart': ('killed',), 'freeze': ('running',),
          'thaw': ('frozen',), 'link_down': ('up',), 'link_up': ('down',)}
_LEAVES = {'kill': 'killed', 'restart': 'running', 'freeze': 'frozen', 'thaw': 'running',
           'link_down': 'down', 'link_up': 'up'}
SYNTAX = 'KIND:PROCESS@T with KIND one of ' + ', '.join(KINDS) + ' and T >= 0 [s of sim time]'


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: ``kind`` done to the process ``label`` at sim time ``at`` [s]."""

    kind: str
    label: str
    at: float

    def text(self):
        return f'{self.kind}:{self.label}@{self.at:g}'


def normalize_label(name):
    """Turn ``merlin2/follower`` (leading slash or not) into the log name ``merlin2_follower``."""
    return name.strip().strip('/').replace('/', '_')


def parse_fault(text):
    """
    Parse ``KIND:PROCESS@T`` into a :class:`Fault`.

    Raises
    ------
    ValueError
        Naming the value and the expected form.

    """
    head, at_sign, t_text = str(text).rpartition('@')
    kind, colon, label = head.partition(':')
    kind = kind.strip()
    if not at_sign or not colon or not label.strip():
        raise ValueError(f"--fault '{text}' must be {SYNTAX}")
    if kind not in KINDS:
        raise ValueError(f"--fault '{text}': kind '{kind}' must be one of {', '.join(KINDS)}")
    try:
        at = float(t_text)
    except ValueError:
        raise ValueError(f"--fault '{text}': time '{t_text}' is not a number of seconds") \
            from None
    if not math.isfinite(at) or at < 0.0:
        raise ValueError(f"--fault '{text}': time {t_text} s must be finite and >= 0")
    return Fault(kind, normalize_label(label), at)


def parse_faults(texts):
    """Parse every ``--fault`` value; return the faults ordered by time (stable)."""
    return sorted((parse_fault(t) for t in texts), key=lambda f: f.at)


def check_faults(faults, labels, station=('sim', 'compose0'), duration=None, hosts=None):
    """
    Refuse a schedule that cannot run; return ``faults`` unchanged.

    Every label must be a process of this run (the error lists them), not
    the station, each fault must fit the state the earlier ones leave the
    process in (``restart`` only after ``kill``, ``thaw`` only after
    ``freeze``) and fire before the end (``duration`` [s]).  A link fault
    names one of the robot ``hosts`` (``None``: the run has no hosts).

    Raises
    ------
    ValueError
        Naming the fault and what is wrong with it.

    """
    labels = list(labels)
    state = {}
    for f in faults:
        if f.kind in LINK_KINDS:
            if hosts is None:
                raise ValueError(f'--fault {f.text()}: {f.kind} needs --hosts (each robot on '
                                 'a host of its own)')
            if f.label not in hosts:
                raise ValueError(f"--fault {f.text()}: '{f.label}' is not a robot host of "
                                 f"this run; the robot hosts are {', '.join(hosts)}")
        elif f.label not in labels:
            raise ValueError(f"--fault {f.text()}: '{f.label}' is not a process of this run; "
                             f"the processes are {', '.join(labels)}")
        if f.label in station:
            raise ValueError(f'--fault {f.text()}: {f.label} is the station (it drives the '
                             'clock); pick another process')
        if duration is not None and f.at >= duration:
            raise ValueError(f'--fault {f.text()}: t = {f.at:g} s must be < the duration '
                             f'{duration:g} s')
        key = (f.kind in LINK_KINDS, f.label)
        now = state.get(key, 'up' if key[0] else 'running')
        if now not in _NEEDS[f.kind]:
            raise ValueError(f'--fault {f.text()}: {f.label} is {now} at t = {f.at:g} s; '
                             f'{f.kind} needs it {" or ".join(_NEEDS[f.kind])}')
        state[key] = _LEAVES[f.kind]
    return faults


class FaultSchedule:
    """The faults still to fire, and a record of those fired."""

    def __init__(self, faults):
        self.pending = list(faults)
        self.fired = []

    def due(self, t):
        """Pop and return the faults due at sim time ``t`` [s], oldest first."""
        out = []
        while self.pending and self.pending[0].at <= t + 1e-9:
            out.append(self.pending.pop(0))
        return out

    def record(self, fault, t, wall, pid=None, code=None):
        """Note that ``fault`` fired at sim time ``t`` and ``wall`` s after the start."""
        entry = {'fault': fault.text(), 'kind': fault.kind, 'process': fault.label,
                 'at': fault.at, 't': float(t), 'wall': float(wall)}
        if pid is not None:
            entry['pid'] = int(pid)
        if code is not None:
            entry['exit_code'] = int(code)
        self.fired.append(entry)
        return entry

    def killed(self):
        """Labels whose newest fired fault is a ``kill`` (not restarted)."""
        last = {}
        for e in self.fired:
            last[e['process']] = e['kind']
        return sorted(k for k, v in last.items() if v == 'kill')


# -- figures of a fault run (numpy arrays from the recording) -----------------
def settled_since(t, ok, start):
    """
    First sample time ``>= start`` from which ``ok`` holds to the end.

    Parameters
    ----------
    t : array of float
        Sample times [s], increasing.
    ok : array of bool
        Whether sample ``i`` is within the bounds.
    start : float
        The time the bound is checked from [s] (a restart, say).

    Returns
    -------
    float or None
        The time [s]; ``None`` when the last sample is out of bounds or no
        sample lies at or after ``start``.

    """
    t = np.asarray(t, dtype=float)
    ok = np.asarray(ok, dtype=bool)
    after = np.nonzero(t >= start - 1e-9)[0]
    if not after.size or not ok[-1]:
        return None
    bad = after[~ok[after]]
    return float(t[after[0]] if not bad.size else t[bad[-1] + 1])


def first_stop(t, v, start, eps=1e-9):
    """First sample time ``>= start`` with ``|v| <= eps`` (a stop command), or ``None``."""
    t = np.asarray(t, dtype=float)
    idx = np.nonzero((t >= start - 1e-9) & (np.abs(np.asarray(v, dtype=float)) <= eps))[0]
    return float(t[idx[0]]) if idx.size else None


def first_moving(t, v, start, eps=1e-9):
    """First sample time ``>= start`` with ``|v| > eps`` (moving again), or ``None``."""
    t = np.asarray(t, dtype=float)
    idx = np.nonzero((t >= start - 1e-9) & (np.abs(np.asarray(v, dtype=float)) > eps))[0]
    return float(t[idx[0]]) if idx.size else None


def wrap(angle):
    """Angle difference wrapped to ``[-pi, pi)`` [rad]."""
    return (np.asarray(angle, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def read_counts(text):
    """
    ``{counter: int}`` of the last ``counts: k=v, ...`` line of a node's log.

    Every node logs its counters at exit this way; ``{}`` when ``text`` has
    none (the process was killed).
    """
    import re
    lines = [ln for ln in text.splitlines() if 'counts:' in ln]
    if not lines:
        return {}
    return {k: int(v) for k, v in re.findall(r'(\w+)=(-?\d+)', lines[-1].split('counts:', 1)[1])}
