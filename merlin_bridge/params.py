"""
Parameters of the ``bridge`` and ``robot_emulator`` nodes, and their checks.

Pure functions: a node runs its check at start (and refuses to start, with a
message naming the value and the bound) and on every parameter change (and
refuses the change).  Each table row is ``name: (default, description,
unit, low, high)``; the nodes declare their parameters from these tables
through :func:`merlin.ros_util.declare`.
"""
import math

from merlin.sim.model import Limits
from merlin_bridge.protocol import check_robot_id
from merlin_bridge.transport import check_transport_params

_LINK = {
    'bind_address': ('0.0.0.0', 'local address to receive on (udp)', None, None, None),
    'serial_device': ('/dev/ttyUSB0', 'serial device or pyserial URL (serial)', None, None, None),
    'baud': (115200, 'serial baud rate (serial)', 'Bd', 50, 4_000_000),
    'robot_id': (1, 'robot id carried by every frame; frames for another id are refused',
                 None, 0, 65535),
    'key_file': ('', 'file with the HMAC-SHA256 key as hex; empty = no authentication',
                 None, None, None),
    'replay_window': (64, 'replay window size in sequence numbers', None, 1, 1024),
    'max_clock_offset': (1.0, 'refuse frames stamped further than this from the local clock '
                         '(the clocks must agree to well within it)', 's', 0.001, 3600.0),
    'rx_buffer': (1 << 20, 'UDP receive buffer asked for (SO_RCVBUF; the kernel caps it at '
                  'net.core.rmem_max), 0 = the system default', 'B', 0, 1 << 30),
    'link_timeout': (0.5, 'the link is down when no valid frame came for this long', 's',
                     0.01, 60.0),
    'wheelbase': (0.25, 'wheelbase l of Eq. (2.20)', 'm', 0.01, 10.0),
    'v_max': (2.0, 'speed limit |v| <= v_max, Eq. (3.5)', 'm/s', 0.001, 100.0),
    'beta_max': (0.5, 'steering limit |beta| <= beta_max < pi/2, Eq. (3.5)', 'rad',
                 0.001, 1.57),
    'diagnostics_period': (1.0, 'period of the diagnostics message', 's', 0.05, 60.0),
}

BRIDGE = {
    'transport': ('udp', 'link to the robot', None, None, None),
    'bind_port': (5600, 'local UDP port, 0 = any free port', None, 0, 65535),
    'peer_address': ('127.0.0.1', 'robot (or emulator) address (udp)', None, None, None),
    'peer_port': (5601, 'robot (or emulator) UDP port', None, 1, 65535),
    **_LINK,
    'cmd_timeout': (0.5, 'watchdog: stop the robot when cmd_vel is silent this long',
                    's', 0.01, 60.0),
    'max_cmd_age': (0.5, 'refuse cmd_vel whose stamp is further than this from the clock',
                    's', 0.001, 60.0),
    'heartbeat_rate': (10.0, 'rate of the watchdog check, heartbeats and repeated stops',
                       'Hz', 0.1, 1000.0),
    'v_eps': (1e-3, 'below this |v| the last steering angle is kept', 'm/s', 0.0, 1.0),
    'stamp_source': ('frame', 'odom stamp: frame = the robot timestamp, receive = the '
                     'clock on arrival', None, None, None),
    'frame_id': ('odom', 'odom header.frame_id', None, None, None),
    'child_frame_id': ('base_link', 'odom child_frame_id', None, None, None),
}
BRIDGE_CHOICES = {'transport': ('udp', 'serial'), 'stamp_source': ('frame', 'receive')}
#: parameters a running bridge takes without reopening its link
BRIDGE_RUNTIME = ('wheelbase', 'v_max', 'beta_max', 'cmd_timeout', 'max_cmd_age',
                  'link_timeout', 'v_eps')

EMULATOR = {
    'transport': ('udp', 'link to the station: udp, serial (a device) or pty (a new '
                  'pseudo-terminal, its path logged and in diagnostics)', None, None, None),
    'bind_port': (5601, 'local UDP port, 0 = any free port', None, 0, 65535),
    'peer_address': ('127.0.0.1', 'station address (udp)', None, None, None),
    'peer_port': (5600, 'station UDP port; 0 only with learn_peer', None, 0, 65535),
    'learn_peer': (False, 'accept frames from any port of peer_address (peer_port 0) and '
                   'answer the sender of the last accepted frame', None, None, None),
    **_LINK,
    'rate': (10.0, 'sampling rate: one STATE frame per period (MOS: 10 Hz)', 'Hz',
             0.1, 1000.0),
    'x0': (0.0, 'initial x', 'm', -1e6, 1e6),
    'y0': (0.0, 'initial y', 'm', -1e6, 1e6),
    'theta0': (0.0, 'initial heading', 'rad', -10.0, 10.0),
}
EMULATOR_CHOICES = {'transport': ('udp', 'serial', 'pty')}
EMULATOR_RUNTIME = ('link_timeout',)


def check_ranges(p, table, choices):
    """First error among ``table``'s ranges and ``choices`` for the values in ``p``."""
    for name, value in p.items():
        if name in choices and value not in choices[name]:
            return f'{name} = {value!r} is not one of: {", ".join(choices[name])}'
        _, _, unit, low, high = table[name]
        if low is None:
            continue
        if isinstance(value, float) and not math.isfinite(value):
            return f'{name} = {value!r} is not finite'
        if not low <= value <= high:
            return f'{name} = {value!r} outside [{low}, {high}]' + (f' {unit}' if unit else '')
    return None


def limits_from(p):
    """:class:`~merlin_formation.model.Limits` from ``wheelbase``, ``v_max``, ``beta_max``."""
    return Limits(wheelbase=p['wheelbase'], v_max=p['v_max'], beta_max=p['beta_max'])


def _check_link(p, table, choices, peer_port_min):
    error = (check_ranges(p, table, choices)
             or check_transport_params(p, kinds=choices['transport'],
                                       peer_port_min=peer_port_min)
             or check_robot_id(p['robot_id']))
    if error:
        return error
    try:
        limits_from(p)
    except ValueError as exc:
        return str(exc)
    return None


def check_bridge(p):
    """
    Error message naming the bad value and its bound, or ``None`` if ``p`` is valid.

    ``p`` maps every name of :data:`BRIDGE` to its value.
    """
    error = _check_link(p, BRIDGE, BRIDGE_CHOICES, peer_port_min=1)
    if error:
        return error
    period = 1.0 / p['heartbeat_rate']
    if period > p['cmd_timeout']:
        return (f'heartbeat_rate = {p["heartbeat_rate"]} Hz checks the watchdog every '
                f'{period:g} s, longer than cmd_timeout = {p["cmd_timeout"]} s: '
                f'heartbeat_rate must be >= {1.0 / p["cmd_timeout"]:g} Hz')
    return None


def check_emulator(p):
    """
    Error message naming the bad value and its bound, or ``None`` if ``p`` is valid.

    ``p`` maps every name of :data:`EMULATOR` to its value.
    """
    return _check_link(p, EMULATOR, EMULATOR_CHOICES, peer_port_min=0)
