r"""
``compose``: several merlin nodes in one process and one executor.

The way a ROS 2 component container runs components, but for rclpy nodes:

    merlin compose --node follower --ros-args -r __ns:=/merlin2 --params-file f.yaml \
                   --node delay_buffer --ros-args -r __ns:=/merlin2 -r input:=/merlin1/odom ...

Each ``--node EXECUTABLE ARGS...`` is one node with its own arguments (its
``--ros-args`` apply to it alone), built by the executable's ``compose(argv)``
function.  All nodes share one executor: ``--executor events`` (the
default, before the first ``--node``) is rclpy's experimental
``EventsExecutor``, ``--executor single`` the ``SingleThreadedExecutor``.
The SingleThreadedExecutor rebuilds its wait set from every entity of every
node (publishers' and subscriptions' QoS event handlers, parameter services,
timers) before each callback, so its cost per callback grows with the number
of nodes; the EventsExecutor is driven by the middleware's events and does
not.  ``merlin scenario --compose N`` uses this to run a large formation on
few cores.
"""
import importlib
import sys

from merlin.cli import executables
from merlin.ros_util import run

#: ``--executor`` choices: the name :func:`merlin.ros_util.run` takes.
EXECUTORS = ('events', 'single')


def composable(name):
    """
    Return the module of executable ``name`` if it has ``compose(argv)``, else ``None``.

    Any installed executable (the ``merlin.executables`` entry points) whose
    module defines ``compose`` can be composed: sim, follower, delay_buffer,
    leader, monitor, convoy_agent, target, convoy_monitor.
    """
    ep = executables().get(name)
    if ep is None:
        return None
    module = ep.value.partition(':')[0]
    try:
        return module if callable(getattr(importlib.import_module(module), 'compose', None)) \
            else None
    except ImportError:
        return None


def parse(argv):
    """
    Split ``--node EXE ARGS... --node ...`` into ``[(executable, [args...]), ...]``.

    Raises ``ValueError`` naming the problem.  ``--executor`` options before
    the first ``--node`` are read by :func:`parse_executor`, not here.
    """
    argv = parse_executor(argv)[1]
    if not argv or argv[0] != '--node':
        raise ValueError('give one --node EXECUTABLE [ARGS...] per node')
    out = []
    for a in argv:
        if a == '--node':
            out.append(None)
        elif out[-1] is None:
            if composable(a) is None:
                raise ValueError(f'--node {a}: not composable (not a merlin executable whose '
                                 'module has compose(argv), such as follower or sim)')
            out[-1] = (a, [])
        else:
            out[-1][1].append(a)
    if out[-1] is None:
        raise ValueError('--node needs an EXECUTABLE')
    return out


def parse_executor(argv):
    """
    Split leading ``--executor NAME`` off ``argv``: ``(name, rest)``; default ``events``.

    Raises ``ValueError`` for a name not in :data:`EXECUTORS`.
    """
    argv = list(argv)
    name = EXECUTORS[0]
    while argv[:1] == ['--executor']:
        if len(argv) < 2 or argv[1] not in EXECUTORS:
            got = argv[1] if len(argv) > 1 else ''
            raise ValueError(f"--executor '{got}' must be one of {', '.join(EXECUTORS)}")
        name, argv = argv[1], argv[2:]
    return name, argv


def main(args=None):
    argv = list(sys.argv if args is None else args)[1:]
    try:
        executor = parse_executor(argv)[0]
        nodes = parse(argv)
    except ValueError as exc:
        sys.stderr.write(f'merlin compose: {exc}\n')
        return 2

    def factory():
        made = []
        for exe, node_argv in nodes:
            made += importlib.import_module(composable(exe)).compose(node_argv)
        return made
    return run(factory, ['compose'], executor=executor)


if __name__ == '__main__':
    raise SystemExit(main())
