"""
``merlin echo TOPIC``: print a topic's messages as YAML, like ``ros2 topic echo``.

PyPI has no ros2cli, so in a venv this is how users watch ``/merlin2/formation``
or ``/merlin2/odom``.  On a ROS install, ``ros2 topic echo`` does the same.

    merlin echo /merlin2/formation              # every message, YAML, '---' between
    merlin echo /merlin2/odom --once --no-arr   # one message, arrays elided
    merlin echo /merlin2/formation --field status[0].values --count 3

``--field`` is looked up in the whole message, then ``--no-arr`` elides the
arrays inside what it selected; a ``byte`` field such as a diagnostic
``level`` prints as a number.

The message type is discovered from the graph (or given with ``--type
pkg/msg/Name``); the subscription is reliable with depth 10, which matches
every merlin publisher.
"""
import argparse
import array
import importlib
import re
import sys
import time

import yaml

_FIELD = re.compile(r'([A-Za-z_]\w*)((?:\[\d+\])*)')


def to_plain(msg, no_arr=False):
    """
    Convert a ROS message to nested dicts/lists/scalars, in field order (``ros2 topic echo``).

    A single ``byte`` field (``DiagnosticStatus.level``) is a number, not a
    one-element list: rclpy hands it over as ``bytes`` of length 1.
    """
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: (_byte(getattr(msg, name)) if kind in _SCALAR_BYTE
                       else to_plain(getattr(msg, name), no_arr))
                for name, kind in msg.get_fields_and_field_types().items()}
    if isinstance(msg, (bytes, bytearray)):
        msg = list(msg)
    if isinstance(msg, (list, tuple, array.array)) or type(msg).__name__ == 'ndarray':
        if no_arr:
            return f'<sequence type: {len(msg)} elements>'
        return [to_plain(x, no_arr) for x in msg]
    if hasattr(msg, 'item'):                            # numpy scalar
        return msg.item()
    return msg


_SCALAR_BYTE = ('octet', 'byte')


def _byte(value):
    """Return a scalar ``byte`` field as an int (rclpy: ``bytes`` of length 1)."""
    if isinstance(value, (bytes, bytearray)) and len(value) == 1:
        return value[0]
    return value


def elide(plain):
    """``plain`` with every array replaced by ``<sequence type: N elements>`` (``--no-arr``)."""
    if isinstance(plain, dict):
        return {k: elide(v) for k, v in plain.items()}
    if isinstance(plain, list):
        return f'<sequence type: {len(plain)} elements>'
    return plain


def view(msg, field=None, no_arr=False):
    """
    Return what ``merlin echo`` prints for ``msg``.

    That is the ``field`` (selected from the whole message, so ``--field
    status[0].values --no-arr`` works) with the arrays *inside* it elided by
    ``no_arr``; a selected array itself is kept, its elements elided.
    """
    if not field:
        return to_plain(msg, no_arr)
    part = select(to_plain(msg), field)
    if no_arr:
        part = [elide(x) for x in part] if isinstance(part, list) else elide(part)
    return part


def select(plain, path):
    """
    Return the part of ``plain`` named by ``path`` (``status[0].values``).

    A KeyError names the step.
    """
    for part in path.split('.'):
        m = _FIELD.fullmatch(part)
        if m is None or not isinstance(plain, dict) or m.group(1) not in plain:
            raise KeyError(f"no field '{part}' in --field {path}")
        plain = plain[m.group(1)]
        for index in re.findall(r'\[(\d+)\]', m.group(2)):
            if not isinstance(plain, list) or int(index) >= len(plain):
                raise KeyError(f'index [{index}] out of range in --field {path}')
            plain = plain[int(index)]
    return plain


def format_message(plain):
    """YAML text of one message followed by the ``---`` separator."""
    if isinstance(plain, (dict, list)):
        text = yaml.safe_dump(plain, sort_keys=False, default_flow_style=False, width=1000)
    else:
        text = f'{plain}\n'
    return text + '---\n'


def message_class(type_name):
    """``'nav_msgs/msg/Odometry'`` -> the class; ValueError names a bad type."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"--type must look like pkg/msg/Name, got '{type_name}'")
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f"unknown message type '{type_name}'") from None


def build_parser():
    p = argparse.ArgumentParser(prog='merlin echo', description=__doc__.strip().split('\n\n')[0])
    p.add_argument('topic', help='topic name, e.g. /merlin2/formation')
    p.add_argument('--type', help='message type pkg/msg/Name (default: from the graph)')
    p.add_argument('--once', action='store_true', help='print one message and exit')
    p.add_argument('--count', type=int, default=0, help='exit after this many messages')
    p.add_argument('--field', help='print only this field, e.g. status[0].values')
    p.add_argument('--no-arr', action='store_true',
                   help='elide arrays (with --field: the arrays inside the selected field)')
    p.add_argument('--timeout', type=float, default=0.0,
                   help='give up after this many seconds without a message (0: never) [s]')
    return p


def main(args=None):
    import rclpy
    from rclpy.executors import ExternalShutdownException
    argv = list(sys.argv if args is None else args)
    ros_args = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i:]
    parser = build_parser()
    ns = parser.parse_args(argv[1:])
    if ns.count < 0:
        parser.error(f'--count must be >= 0, got {ns.count}')
    if ns.timeout < 0 or ns.timeout != ns.timeout:
        parser.error(f'--timeout must be >= 0 s, got {ns.timeout}')
    limit = 1 if ns.once else ns.count
    rclpy.init(args=['echo'] + ros_args)
    node = rclpy.create_node('merlin_echo')
    code = 0
    try:
        topic = node.resolve_topic_name(ns.topic)
        cls = message_class(ns.type) if ns.type else None
        start = time.monotonic()
        while cls is None:                              # discovery can take a few seconds
            types = dict(node.get_topic_names_and_types()).get(topic)
            if types:
                cls = message_class(types[0])
                break
            if ns.timeout and time.monotonic() - start > ns.timeout:
                raise TimeoutError(f'no publisher of {topic} within --timeout {ns.timeout} s')
            rclpy.spin_once(node, timeout_sec=0.1)
        seen = [0, time.monotonic()]

        def on_msg(msg):
            sys.stdout.write(format_message(view(msg, ns.field, ns.no_arr)))
            sys.stdout.flush()
            seen[0] += 1
            seen[1] = time.monotonic()

        node.create_subscription(cls, topic, on_msg, 10)
        while not limit or seen[0] < limit:
            rclpy.spin_once(node, timeout_sec=0.1)
            if ns.timeout and time.monotonic() - seen[1] > ns.timeout:
                raise TimeoutError(f'no message on {topic} within --timeout {ns.timeout} s')
    except (ValueError, KeyError, TimeoutError) as exc:
        sys.stderr.write(f'merlin echo: {exc.args[0] if exc.args else exc}\n')
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
