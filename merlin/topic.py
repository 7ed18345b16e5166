r"""
``merlin topic list|pub|echo``: the venv's stand-in for ``ros2 topic``.

    merlin topic list                       # topic names, like ros2 topic list
    merlin topic list -t                    # with types: /merlin2/odom [nav_msgs/msg/Odometry]
    merlin topic pub /merlin1/cmd_vel geometry_msgs/msg/TwistStamped \
        "{header: {stamp: now}, twist: {linear: {x: 0.3}}}" --once
    merlin topic echo /merlin2/formation    # the same program as ``merlin echo``

``pub`` takes the message as YAML, as ``ros2 topic pub`` does: fields left out
keep their defaults, ``stamp: now`` (any ``builtin_interfaces/Time`` field)
is the node's current time, and an unknown field or a value of the wrong
type is refused with one line naming it.  Default rate 1 Hz until Ctrl-C;
``--once`` publishes one message (after waiting up to ``--wait`` s for a
subscriber), ``--times N`` N messages.  Exit codes: 0 done, 2 bad input.
"""
import argparse
import sys
import time

from merlin import echo
from merlin.param import split_ros_args

import yaml

PROG = 'merlin topic'


def fill(msg, values, path='', now=None):
    """
    Set the fields of ROS message ``msg`` from the plain ``values`` (dict); return ``msg``.

    ``ValueError`` names the field (``twist.linear.q``) and what was wrong.
    ``now`` is a ``builtin_interfaces/Time`` used for the string ``'now'``.
    """
    if not isinstance(values, dict):
        raise ValueError(f"{path or 'the message'} must be a mapping of fields, got {values!r}")
    fields = msg.get_fields_and_field_types()
    for name, value in values.items():
        where = f'{path}.{name}' if path else str(name)
        if name not in fields:
            raise ValueError(f"no field '{where}' in {_type_of(msg)} "
                             f"(fields: {', '.join(fields)})")
        current = getattr(msg, name)
        if hasattr(current, 'get_fields_and_field_types'):
            if value == 'now' and _type_of(current) == 'builtin_interfaces/msg/Time':
                if now is None:
                    raise ValueError(f"'{where}: now' needs a node clock")
                current.sec, current.nanosec = now.sec, now.nanosec
            else:
                fill(current, value, where, now)
            continue
        kind = fields[name]
        if '<' in kind or '[' in kind:                       # sequences and arrays
            if not isinstance(value, list):
                raise ValueError(f'{where} is {kind}: give a list, got {value!r}')
            element = _element_class(msg, name)
            if element is not None:                          # a sequence of messages
                value = [fill(element(), v, f'{where}[{i}]', now) for i, v in enumerate(value)]
            else:
                base = kind.split('<')[-1].split('[')[0].split(',')[0].rstrip('>').strip()
                value = [_scalar(base, v, f'{where}[{i}]') for i, v in enumerate(value)]
                if base in ('octet', 'byte'):
                    value = [bytes([v]) for v in value]
        else:
            value = _scalar(kind, value, where)
            if kind in ('octet', 'byte'):
                value = bytes([value])
        try:
            setattr(msg, name, value)
        except (AssertionError, TypeError, ValueError) as exc:
            raise ValueError(f'{where} is {kind}, got {value!r}: {exc}'.split('\n')[0]) from None
    return msg


_INT_BITS = {'int8': (True, 8), 'uint8': (False, 8), 'int16': (True, 16), 'uint16': (False, 16),
             'int32': (True, 32), 'uint32': (False, 32), 'int64': (True, 64),
             'uint64': (False, 64), 'octet': (False, 8), 'byte': (False, 8), 'char': (False, 8)}


def _scalar(kind, value, where):
    """
    ``value`` checked against the ROS field type ``kind``; ValueError names the field.

    (rclpy only checks field types when ``ROS_PYTHON_CHECK_FIELDS`` is set.)
    """
    if kind in ('double', 'float', 'float32', 'float64'):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{where} is {kind}, got {value!r}')
        return float(value)
    if kind in _INT_BITS:
        if isinstance(value, (bytes, bytearray)) and len(value) == 1:
            value = value[0]
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f'{where} is {kind}, got {value!r}')
        signed, bits = _INT_BITS[kind]
        low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        if not low <= value <= high:
            raise ValueError(f'{where} is {kind}: need {low} <= value <= {high}, got {value}')
        return value
    if kind == 'boolean':
        if not isinstance(value, bool):
            raise ValueError(f'{where} is boolean, got {value!r}')
        return value
    if kind.startswith('string') or kind.startswith('wstring'):
        if not isinstance(value, str):
            raise ValueError(f"{where} is {kind}, got {value!r} (quote it: '{value}')")
        return value
    return value


def _type_of(msg):
    module = type(msg).__module__.split('.')
    return f'{module[0]}/msg/{type(msg).__name__}'


def _element_class(msg, name):
    """Message class of the elements of sequence field ``name`` (``None`` for scalars)."""
    slot_types = getattr(type(msg), 'SLOT_TYPES', ())
    index = list(msg.get_fields_and_field_types()).index(name)
    slot = slot_types[index] if index < len(slot_types) else None
    value_type = getattr(slot, 'value_type', None)
    namespaces = getattr(value_type, 'namespaces', None)
    if not namespaces:
        return None
    return echo.message_class(f'{namespaces[0]}/{namespaces[1]}/{value_type.name}')


def topic_list(node, show_types, spin_time):
    """``[(name, [types])]`` sorted, after ``spin_time`` s of discovery."""
    import rclpy
    end = time.monotonic() + spin_time
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    return sorted(node.get_topic_names_and_types())


def build_parser():
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.strip().split('\n\n')[0])
    verbs = p.add_subparsers(dest='verb', required=True, metavar='{list,pub,echo}')
    v = verbs.add_parser('list', help='print the topics on the graph')
    v.add_argument('-t', '--show-types', action='store_true', help='also print the types')
    v.add_argument('--spin-time', type=float, default=2.0,
                   help='discovery time before printing [s]')
    v = verbs.add_parser('pub', help='publish a message given as YAML')
    v.add_argument('topic_name')
    v.add_argument('message_type', help='pkg/msg/Name')
    v.add_argument('values', nargs='?', default='{}', help='the message as YAML')
    v.add_argument('-r', '--rate', type=float, default=1.0, help='messages per second [Hz]')
    v.add_argument('-1', '--once', action='store_true', help='publish one message and exit')
    v.add_argument('-t', '--times', type=int, default=0,
                   help='publish this many messages and exit (0: until Ctrl-C)')
    v.add_argument('-w', '--wait', type=float, default=None,
                   help='before the first message, wait this long for a subscriber '
                        '(default: 5 s with --once or --times, else 0) [s]')
    verbs.add_parser('echo', help='same as merlin echo', add_help=False)
    return p


def _check(ns):
    if ns.verb == 'list' and not ns.spin_time >= 0.0:
        return f'--spin-time must be >= 0 s, got {ns.spin_time}'
    if ns.verb == 'pub':
        if not 0.0 < ns.rate <= 1e4:
            return f'--rate must be in (0, 10000] Hz, got {ns.rate}'
        if ns.times < 0:
            return f'--times must be >= 0, got {ns.times}'
        if ns.wait is not None and not ns.wait >= 0.0:
            return f'--wait must be >= 0 s, got {ns.wait}'
    return None


def publish(node, ns, cls, values):
    """Publish ``values`` as ``cls`` on the topic of ``ns``; return the count."""
    import rclpy
    pub = node.create_publisher(cls, ns.topic_name, 10)
    count = 1 if ns.once else ns.times
    wait = ns.wait if ns.wait is not None else (5.0 if count else 0.0)
    end = time.monotonic() + wait
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    sent = 0
    next_t = time.monotonic()
    while not count or sent < count:
        msg = fill(cls(), values, now=node.get_clock().now().to_msg())
        pub.publish(msg)
        sent += 1
        sys.stdout.write(f'publishing #{sent}: {echo.to_plain(msg)}\n')
        sys.stdout.flush()
        next_t += 1.0 / ns.rate
        while True:
            left = next_t - time.monotonic()
            if left <= 0.0 or (count and sent >= count):
                break
            rclpy.spin_once(node, timeout_sec=min(left, 0.1))
    if count:                               # let a reliable reader take the last message
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    return sent


def main(args=None):
    argv, ros_args = split_ros_args(list(sys.argv if args is None else args))
    if len(argv) > 1 and argv[1] == 'echo':
        return echo.main(['echo'] + argv[2:] + ros_args)
    parser = build_parser()
    try:
        ns = parser.parse_args(argv[1:])
    except SystemExit as exc:
        return int(exc.code or 0)
    problem = _check(ns)
    cls = values = None
    if problem is None and ns.verb == 'pub':
        try:
            cls = echo.message_class(ns.message_type)
            values = yaml.safe_load(ns.values)
            values = {} if values is None else values
            fill(cls(), values, now=_zero_time())          # refuse bad fields before starting
        except yaml.YAMLError as exc:
            problem = f'the message is not valid YAML: {" ".join(str(exc).split())}'
        except ValueError as exc:
            problem = str(exc)
    if problem:
        sys.stderr.write(f'{PROG} {ns.verb}: {problem}\n')
        return 2
    import rclpy
    rclpy.init(args=[PROG] + ros_args)
    node = rclpy.create_node('_merlin_topic')
    try:
        if ns.verb == 'list':
            for name, types in topic_list(node, ns.show_types, ns.spin_time):
                sys.stdout.write(f"{name} [{', '.join(types)}]\n" if ns.show_types
                                 else f'{name}\n')
        else:
            publish(node, ns, cls, values)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _zero_time():
    from builtin_interfaces.msg import Time
    return Time()


if __name__ == '__main__':
    sys.exit(main())
