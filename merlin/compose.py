r"""
``compose``: several merlin nodes in one process and one executor.

The way a ROS 2 component container runs components, but for rclpy nodes:

    merlin compose --node follower --ros-args -r __ns:=/merlin2 --params-file f.yaml \
                   --node delay_buffer --ros-args -r __ns:=/merlin2 -r input:=/merlin1/odom ...

Each ``--node EXECUTABLE ARGS...`` is one node with its own arguments (its
``--ros-args`` apply to it alone), built by the executable's ``compose(argv)``
function.  All nodes share one ``SingleThreadedExecutor``.  ``merlin
scenario --compose N`` uses it to run a large formation on few cores.
"""
import sys

from merlin.ros_util import run

COMPOSABLE = {
    'follower': 'merlin_formation.follower_node',
    'delay_buffer': 'merlin_formation.delay_buffer_node',
    'sim': 'merlin_formation.sim_node',
    'leader': 'merlin_formation.leader_node',
    'monitor': 'merlin_formation.monitor_node',
    'camera': 'merlin_formation.camera_node',
}


def parse(argv):
    """
    Split ``--node EXE ARGS... --node ...`` into ``[(executable, [args...]), ...]``.

    Raises ``ValueError`` naming the problem.
    """
    if not argv or argv[0] != '--node':
        raise ValueError('give one --node EXECUTABLE [ARGS...] per node')
    out = []
    for a in argv:
        if a == '--node':
            out.append(None)
        elif out[-1] is None:
            if a not in COMPOSABLE:
                raise ValueError(f"--node {a}: not composable (one of {', '.join(COMPOSABLE)})")
            out[-1] = (a, [])
        else:
            out[-1][1].append(a)
    if out[-1] is None:
        raise ValueError('--node needs an EXECUTABLE')
    return out


def main(args=None):
    argv = list(sys.argv if args is None else args)[1:]
    try:
        nodes = parse(argv)
    except ValueError as exc:
        sys.stderr.write(f'merlin compose: {exc}\n')
        return 2
    import importlib

    def factory():
        made = []
        for exe, node_argv in nodes:
            made += importlib.import_module(COMPOSABLE[exe]).compose(node_argv)
        return made
    return run(factory, ['compose'])


if __name__ == '__main__':
    raise SystemExit(main())
