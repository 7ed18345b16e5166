"""Argument helpers shared by the non-node commands (``merlin tune``, ``merlin readiness``)."""


def join_negative_values(argv, parser):
    """
    ``--d -1e-3`` -> ``--d=-1e-3``.

    argparse takes only ``-1`` / ``-0.5``-like tokens for negative numbers;
    ``-1e-3``, ``-inf`` or ``-nan`` after an option would be read as an
    unknown option ("expected one argument").
    """
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in parser.value_options and i + 1 < len(argv) and argv[i + 1].startswith('-'):
            try:
                float(argv[i + 1])
            except ValueError:
                pass
            else:
                out.append(f'{a}={argv[i + 1]}')
                i += 2
                continue
        out.append(a)
        i += 1
    return out


def strip_ros_args(argv):
    """Drop ``--ros-args ... [--]`` (``ros2 run`` may pass them; this is not a node)."""
    out, skip = [], False
    for a in argv:
        if a == '--ros-args':
            skip = True
        elif skip and a == '--':
            skip = False
        elif not skip:
            out.append(a)
    return out
