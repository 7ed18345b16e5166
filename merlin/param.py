"""
``merlin param get|set|list|describe``: the venv's stand-in for ``ros2 param``.

PyPI has no ros2cli, so in a venv this is how users read and change a running
node's parameters.  On a ROS install ``ros2 param`` does the same; the verbs,
arguments, output lines and refusal messages follow it:

    merlin param list /merlin2/follower                 # names, two-space indented
    merlin param list                                   # every node, '/node:' headers
    merlin param get /merlin2/follower k_rho            # Double value is: 0.6766...
    merlin param set /merlin2/follower k_rho 0.5        # Set parameter successful
    merlin param describe /merlin2/follower k_rho       # type, description, range

``set`` parses the value as YAML (``0.5`` is a double, ``5`` an integer,
``[1.0, 2.0]`` a double array), exactly like ``ros2 param set``: a double
parameter refuses ``5``, write ``5.0``.  Exit codes: 0 done, 1 refused
(``Node not found``, ``Parameter not set``, ``Setting parameter failed: ...``),
2 bad command line.
"""
import argparse
import sys
import time

PROG = 'merlin param'

#: rcl_interfaces/msg/ParameterType -> (label of ``get``, field, name of ``describe``)
_TYPES = {
    1: ('Boolean value is:', 'bool_value', 'boolean'),
    2: ('Integer value is:', 'integer_value', 'integer'),
    3: ('Double value is:', 'double_value', 'double'),
    4: ('String value is:', 'string_value', 'string'),
    5: ('Byte values are:', 'byte_array_value', 'byte array'),
    6: ('Boolean values are:', 'bool_array_value', 'boolean array'),
    7: ('Integer values are:', 'integer_array_value', 'integer array'),
    8: ('Double values are:', 'double_array_value', 'double array'),
    9: ('String values are:', 'string_array_value', 'string array'),
}


class Refused(Exception):
    """The verb cannot be carried out; the message is ``ros2 param``'s (exit code 1)."""


def absolute_name(name):
    """``follower`` -> ``/follower`` (ros2cli's ``get_absolute_node_name``)."""
    return name if name.startswith('/') else '/' + name


def node_names(node):
    """Fully qualified names of the nodes on the graph, without hidden ones (``_x``)."""
    out = []
    for name, ns in node.get_node_names_and_namespaces():
        if name.startswith('_'):
            continue
        out.append(ns.rstrip('/') + '/' + name)
    return sorted(set(out))


def wait_for_node(node, name, timeout):
    """Wait until ``name`` is on the graph (True), spinning discovery for at most ``timeout`` s."""
    import rclpy
    end = time.monotonic() + timeout
    while True:
        if name in node_names(node):
            return True
        if time.monotonic() > end:
            return False
        rclpy.spin_once(node, timeout_sec=0.05)


#: Seconds without a response after which :class:`PatientCall` sends its request again.
RESEND = 1.0


class PatientCall:
    """
    A service request that is sent again until a response arrives.

    A Fast DDS service drops its response when it has not yet matched the
    client's response reader 100 ms after the request came in
    (``failed to send response (timeout): client will not receive response``;
    ros2/ros2#1253).  ``service_is_ready()`` cannot see that match, so on a
    loaded machine the first request of a new client can go unanswered
    forever.  This sends ``request`` again every ``resend`` s until any of
    the sends is answered; use it only for requests that may be carried out
    twice with the same outcome (the parameter services: get, list,
    describe, and a set of the same values).

    Spin the node and poll :meth:`done`; then :meth:`result` is the first
    response.  ``sends`` counts the requests sent.
    """

    def __init__(self, client, request, resend=RESEND, clock=time.monotonic):
        if not resend > 0.0:
            raise ValueError(f'resend = {resend!r} s must be > 0')
        self.client, self.request, self.resend, self.clock = client, request, resend, clock
        self.futures = []
        self.sends = 0
        self._send()

    def _send(self):
        self.futures.append(self.client.call_async(self.request))
        self.sends += 1
        self.sent = self.clock()

    def done(self):
        """Return whether a response arrived; sends again after ``resend`` s without one."""
        if any(f.done() for f in self.futures):
            return True
        if self.clock() - self.sent >= self.resend:
            self._send()
        return False

    def result(self):
        """Return the first response (call once :meth:`done` returned True)."""
        return next(f.result() for f in self.futures if f.done())


def call(node, srv_type, service, request, timeout):
    """Call ``service`` (a :class:`PatientCall`); the response, :class:`Refused` on a timeout."""
    import rclpy
    client = node.create_client(srv_type, service)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise Refused(f'service {service} not available within {timeout} s')
        end = time.monotonic() + timeout
        pending = PatientCall(client, request)
        while not pending.done():
            if time.monotonic() > end:
                raise Refused(f'no response from {service} within {timeout} s')
            rclpy.spin_once(node, timeout_sec=0.05)
        return pending.result()
    finally:
        node.destroy_client(client)


def value_text(pvalue):
    """``(label, value)`` as ``ros2 param get`` prints them; value ``None`` when not set."""
    if pvalue.type == 0:
        return 'Parameter not set.', None
    if pvalue.type not in _TYPES:
        raise Refused(f"Unknown parameter type '{pvalue.type}'")
    label, field, _ = _TYPES[pvalue.type]
    return label, getattr(pvalue, field)


def type_name(t):
    return _TYPES[t][2] if t in _TYPES else 'not set'


def describe_lines(descriptor):
    """Return the lines ``ros2 param describe`` prints for one ParameterDescriptor."""
    lines = [f'Parameter name: {descriptor.name}', f'  Type: {type_name(descriptor.type)}']
    if descriptor.description:
        lines.append(f'  Description: {descriptor.description}')
    lines.append('  Constraints:')
    if descriptor.read_only:
        lines.append('    Read only: true')
    ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
    if ranges:
        lines.append(f'    Min value: {ranges[0].from_value}')
        lines.append(f'    Max value: {ranges[0].to_value}')
        if ranges[0].step:
            lines.append(f'    Step: {ranges[0].step}')
    if descriptor.additional_constraints:
        lines.append(f'    Additional constraints: {descriptor.additional_constraints}')
    return lines


def list_names(node, target, timeout):
    from rcl_interfaces.srv import ListParameters
    return sorted(call(node, ListParameters, f'{target}/list_parameters',
                       ListParameters.Request(), timeout).result.names)


def run_verb(node, ns, out):
    """Carry out the verb of ``ns`` with the tool ``node``; write to ``out``; return 0."""
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
    from rclpy.parameter import get_parameter_value
    if ns.verb == 'list' and ns.node_name is None:
        wait_for_node(node, '', min(ns.timeout, 2.0))     # let discovery settle
        for target in node_names(node):
            try:
                names = list_names(node, target, ns.timeout)
            except Refused:
                continue                                   # a node without parameter services
            out.write(f'{target}:\n' + ''.join(f'  {n}\n' for n in names))
        return 0
    target = absolute_name(ns.node_name)
    if not wait_for_node(node, target, ns.timeout):
        raise Refused('Node not found')
    if ns.verb == 'list':
        out.write(''.join(f'  {n}\n' for n in list_names(node, target, ns.timeout)))
    elif ns.verb == 'get':
        res = call(node, GetParameters, f'{target}/get_parameters',
                   GetParameters.Request(names=[ns.parameter_name]), ns.timeout)
        if not res.values:
            raise Refused('Parameter not set')
        label, value = value_text(res.values[0])
        if ns.hide_type:
            out.write(f'{value}\n')
        else:
            out.write(f'{label} {value}\n' if value is not None else f'{label}\n')
    elif ns.verb == 'set':
        p = Parameter(name=ns.parameter_name, value=get_parameter_value(string_value=ns.value))
        res = call(node, SetParameters, f'{target}/set_parameters',
                   SetParameters.Request(parameters=[p]), ns.timeout)
        result = res.results[0]
        if not result.successful:
            raise Refused('Setting parameter failed' + (f': {result.reason}' if result.reason
                                                        else ''))
        out.write('Set parameter successful' + (f': {result.reason}' if result.reason else '')
                  + '\n')
    else:                                                   # describe
        res = call(node, DescribeParameters, f'{target}/describe_parameters',
                   DescribeParameters.Request(names=ns.parameter_names), ns.timeout)
        for descriptor in res.descriptors:
            out.write('\n'.join(describe_lines(descriptor)) + '\n')
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.strip().split('\n\n')[0])
    p.add_argument('--timeout', type=float, default=5.0,
                   help='wait this long for the node and each service answer [s]')
    verbs = p.add_subparsers(dest='verb', required=True, metavar='{get,set,list,describe}')
    v = verbs.add_parser('list', help='list the parameters of a node (or of every node)')
    v.add_argument('node_name', nargs='?', help='name of the ROS node (default: every node)')
    v = verbs.add_parser('get', help='print a parameter value')
    v.add_argument('node_name')
    v.add_argument('parameter_name')
    v.add_argument('--hide-type', action='store_true', help='print the value only')
    v = verbs.add_parser('set', help='set a parameter (value parsed as YAML)')
    v.add_argument('node_name')
    v.add_argument('parameter_name')
    v.add_argument('value')
    v = verbs.add_parser('describe', help='print type, description and range')
    v.add_argument('node_name')
    v.add_argument('parameter_names', nargs='+')
    return p


def split_ros_args(argv):
    """``(own arguments, ['--ros-args', ...])``."""
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        return argv[:i], argv[i:]
    return argv, []


def main(args=None):
    argv, ros_args = split_ros_args(list(sys.argv if args is None else args))
    parser = build_parser()
    try:
        ns = parser.parse_args(argv[1:])
    except SystemExit as exc:
        return int(exc.code or 0)
    if not ns.timeout > 0.0:
        sys.stderr.write(f'{PROG}: --timeout must be > 0 s, got {ns.timeout}\n')
        return 2
    import rclpy
    rclpy.init(args=[PROG] + ros_args)
    node = rclpy.create_node('_merlin_param')          # hidden, like ros2cli's own nodes
    try:
        return run_verb(node, ns, sys.stdout)
    except Refused as exc:
        sys.stderr.write(f'{exc}\n')
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
