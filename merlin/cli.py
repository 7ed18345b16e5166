"""
``merlin <name> [args]``: run a merlin executable without ros2cli.

On a ROS install users type ``ros2 run merlin <name> --ros-args ...``.  PyPI
has no ros2cli, so in a venv ``merlin <name> --ros-args ...`` runs the very
same ``main(args)``: the list of programs is the package's private
entry-point group :data:`GROUP`, declared once in ``setup.py``.  (Console
scripts with bare names exist only under ``lib/merlin`` of a ROS install,
never in a venv's ``bin/``, where ``echo`` or ``test`` would shadow system
commands.)
"""
from importlib import metadata
import os
import signal
import sys

DIST = 'merlin'
#: Entry-point group that lists every merlin executable (see ``setup.py``).
GROUP = 'merlin.executables'

#: Set by ``merlin scenario`` / ``merlin hil`` for the node processes they start.
PARENT_ENV = 'MERLIN_PARENT_PID'


def executables():
    """Return ``{name: EntryPoint}`` for every merlin executable."""
    try:
        dist = metadata.distribution(DIST)
    except metadata.PackageNotFoundError:
        return {}
    return {ep.name: ep for ep in dist.entry_points if ep.group == GROUP}


def _usage(progs):
    names = '\n'.join(f'  {n}' for n in sorted(progs)) or '  (none: is merlin installed?)'
    return ('usage: merlin <executable> [args] [--ros-args ...]\n\n'
            f'executables:\n{names}\n\n'
            'On a ROS install, `ros2 run merlin <executable> ...` is the same program.\n')


def die_with_parent():
    """
    Stop (SIGINT: a clean shutdown) when the starting runner dies, even by SIGKILL.

    Only for processes started with :data:`PARENT_ENV` set, and only on
    Linux (``prctl(PR_SET_PDEATHSIG)``); elsewhere this does nothing.  A
    runner killed mid-run then leaves no nodes behind on the DDS domain.
    """
    ppid = os.environ.get(PARENT_ENV)
    if not ppid or not sys.platform.startswith('linux'):
        return
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGINT), 0, 0, 0)    # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != ppid:                      # the runner died before prctl
        os.kill(os.getpid(), signal.SIGINT)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    die_with_parent()
    progs = executables()
    if not argv or argv[0] in ('-h', '--help', 'help'):
        sys.stdout.write(_usage(progs))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in progs:
        sys.stderr.write(f"merlin: no executable named '{name}'\n\n" + _usage(progs))
        return 2
    func = progs[name].load()
    # main(args) receives argv the way ros2 run passes it: program name first.
    sys.argv = [name] + rest
    return func(args=sys.argv) or 0
