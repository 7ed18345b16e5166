"""Pure logic of the bridge and the emulator: Station, RobotModel, parameter checks."""
import math

from merlin_bridge import params
from merlin_bridge.emulator import RobotModel
from merlin_bridge.protocol import CommandFlags, StateFlags
from merlin_bridge.station import ESTOP, HEARTBEAT, Station, STOP
from merlin_formation.model import Limits, State, step

import pytest

LIMITS = Limits(wheelbase=0.25, v_max=1.0, beta_max=0.5)


def station(**kw):
    args = {'limits': LIMITS, 'cmd_timeout': 0.5, 'max_cmd_age': 0.2, 'heartbeat_period': 0.1}
    args.update(kw)
    return Station(**args)


# -- Station: cmd_vel -> COMMAND ----------------------------------------------------------

def test_steering_is_the_inverse_of_the_yaw_rate():
    s = station()
    v, beta = 0.5, 0.3
    omega = v * math.tan(beta) / 0.25
    cmd = s.on_cmd(10.0, 10.0, v, omega)
    assert cmd.v == v and cmd.beta == pytest.approx(beta, abs=1e-12) and cmd.flags == 0
    cmd = s.on_cmd(10.0, 10.0, -v, -omega)                 # reversing: same steering
    assert cmd.beta == pytest.approx(beta, abs=1e-12)


def test_steering_is_kept_at_standstill_boundary():
    s = station(v_eps=1e-3)
    s.on_cmd(0.0, 0.0, 0.5, 0.5 * math.tan(0.2) / 0.25)
    assert s.on_cmd(0.0, 0.0, 0.0, 3.0).beta == pytest.approx(0.2)
    assert s.on_cmd(0.0, 0.0, 0.000999, 3.0).beta == pytest.approx(0.2)
    assert s.on_cmd(0.0, 0.0, 0.001, 0.0).beta == 0.0   # |v| = v_eps: observable again


@pytest.mark.parametrize('v,omega,v_out,beta_out,clamped', [
    (1.0, 0.0, 1.0, 0.0, False), (1.0000001, 0.0, 1.0, 0.0, True),
    (-1.0, 0.0, -1.0, 0.0, False), (-3.0, 0.0, -1.0, 0.0, True),
    (0.5, 0.5 * math.tan(0.49) / 0.25, 0.5, 0.49, False),
    (0.5, 0.5 * math.tan(0.51) / 0.25, 0.5, 0.5, True),
    (0.5, -100.0, 0.5, -0.5, True),
])
def test_commands_are_clamped_to_3_5(v, omega, v_out, beta_out, clamped):
    s = station()
    cmd = s.on_cmd(1.0, 1.0, v, omega)
    assert cmd.v == v_out and cmd.beta == pytest.approx(beta_out, abs=1e-12)
    assert bool(cmd.flags & CommandFlags.CLAMPED) == clamped
    assert s.counts['cmd_clamped'] == int(clamped)


def test_stamp_age_boundary_both_directions():
    s = station(max_cmd_age=0.2)
    assert s.on_cmd(10.0, 9.8, 0.1, 0.0) is not None     # exactly max_cmd_age old
    assert s.on_cmd(10.0, 9.79, 0.1, 0.0) is None
    assert 'max_cmd_age = 0.2' in s.notice and '9.790000' in s.notice
    assert s.on_cmd(10.0, 10.2, 0.1, 0.0) is not None    # clock skew, within bound
    assert s.on_cmd(10.0, 10.21, 0.1, 0.0) is None
    assert s.on_cmd(10.0, 0.0, 0.1, 0.0) is None         # unstamped
    assert s.counts['cmd_stale'] == 3 and s.counts['cmd_received'] == 5


@pytest.mark.parametrize('v,omega', [(math.nan, 0.0), (0.5, math.inf), (-math.inf, 1.0)])
def test_non_finite_cmd_vel_gives_a_stop(v, omega):
    s = station()
    s.on_cmd(0.0, 0.0, 0.5, 0.5 * math.tan(0.1) / 0.25)
    cmd = s.on_cmd(0.0, 0.0, v, omega)
    assert cmd.v == 0.0 and cmd.beta == pytest.approx(0.1)
    assert s.counts['cmd_non_finite'] == 1 and 'not finite' in s.notice


# -- Station: watchdog and heartbeats --------------------------------------------------------

def test_watchdog_timeline():
    s = station(cmd_timeout=0.5, heartbeat_period=0.1)
    assert s.tick(0.0) == STOP                 # nothing commanded yet: hold stopped
    assert s.counts['watchdog_stops'] == 0
    s.on_cmd(1.0, 1.0, 0.5, 0.0)
    s.sent(1.0)
    assert s.tick(1.05) is None                # just sent
    assert s.tick(1.1) == HEARTBEAT            # nothing sent for a heartbeat period
    s.sent(1.1)
    assert s.tick(1.5) == HEARTBEAT            # cmd age 0.5 = cmd_timeout: still fresh
    assert s.tick(1.5000001) == STOP           # silent for longer: stop
    assert s.counts['watchdog_stops'] == 1 and 'no cmd_vel' in s.notice
    assert s.tick(1.6) == STOP and s.counts['watchdog_stops'] == 1   # repeated, counted once
    stop = s.stop_command()
    assert stop.v == 0.0 and stop.flags == CommandFlags.WATCHDOG
    s.on_cmd(2.0, 2.0, 0.5, 0.0)
    assert not s.watchdog_active and s.tick(2.0) != STOP


def test_estop_overrides_everything():
    s = station()
    s.on_cmd(1.0, 1.0, 0.5, 0.0)
    s.estop = True
    assert s.tick(1.0) == ESTOP
    assert s.on_cmd(1.05, 1.05, 0.5, 0.0) is None
    assert s.counts['cmd_during_estop'] == 1
    s.estop = False
    assert s.on_cmd(1.1, 1.1, 0.5, 0.0).v == 0.5


# -- RobotModel -----------------------------------------------------------------------------

def model(**kw):
    args = {'limits': LIMITS, 'link_timeout': 0.5, 't0': 0.0}
    args.update(kw)
    return RobotModel(**args)


def test_robot_integrates_2_20_with_commands_applied_on_arrival():
    m = model(x=1.0, y=2.0, theta=0.3)
    m.command(0.0, 0.5, 0.2)
    m.heartbeat(0.3)
    sample = m.sample(0.4)
    expect = step(State(0.0, 1.0, 2.0, 0.3), 0.5, 0.2, 0.4, 0.25)
    assert sample.state.t == pytest.approx(0.4)
    assert (sample.state.x, sample.state.y, sample.state.theta) == \
        pytest.approx((expect.x, expect.y, expect.theta), abs=1e-12)
    assert sample.state.v == 0.5 and sample.beta == 0.2
    assert sample.state.omega == pytest.approx(0.5 * math.tan(0.2) / 0.25)
    assert sample.flags == 0


def test_robot_clamps_commands_and_says_so():
    m = model()
    m.command(0.0, 5.0, -2.0)
    sample = m.sample(0.1)
    assert (m.v, m.beta) == (1.0, -0.5)
    assert sample.flags == StateFlags.SATURATED
    m.command(0.1, 1.0, 0.5)                                 # at the limits: not clamped
    assert m.sample(0.2).flags == 0
    assert m.counts['commands_clamped'] == 1


def test_robot_stops_at_the_instant_the_link_times_out():
    m = model(link_timeout=0.5)
    m.command(0.0, 1.0, 0.0)
    assert m.sample(0.5).flags == 0                          # age 0.5: still up
    sample = m.sample(2.0)
    assert sample.state.x == pytest.approx(0.5)              # drove 0.5 s at 1 m/s, then stopped
    assert sample.state.v == 0.0
    assert sample.flags == StateFlags.LINK_LOSS
    assert m.counts['link_losses'] == 1
    m.heartbeat(2.1)                                         # link back: stays stopped
    assert m.sample(3.0).state.x == pytest.approx(0.5)
    assert m.sample(3.0).flags == StateFlags.LINK_LOSS       # 0.9 s since the heartbeat


def test_robot_reports_link_loss_before_any_station_frame():
    assert model().sample(0.1).flags == StateFlags.LINK_LOSS


def test_robot_emergency_stop():
    m = model()
    m.command(0.0, 1.0, 0.1)
    m.emergency_stop(0.2, 1)
    m.command(0.3, 1.0, 0.1)                                 # ignored
    sample = m.sample(0.4)
    expect = step(State(0.0, 0.0, 0.0, 0.0), 1.0, 0.1, 0.2, 0.25)      # drove until the e-stop
    assert (sample.state.x, sample.state.y) == pytest.approx((expect.x, expect.y), abs=1e-12)
    assert sample.state.v == 0.0 and sample.flags & StateFlags.ESTOP
    assert m.counts['commands_ignored_estop'] == 1
    m.emergency_stop(0.45, 0)
    assert m.sample(0.6).state.v == 0.0                      # released, waits for a command
    m.command(0.6, 0.5, 0.0)
    assert m.sample(0.7).state.v == 0.5


# -- parameter checks ---------------------------------------------------------------------

def defaults(table):
    return {name: row[0] for name, row in table.items()}


def test_defaults_are_valid():
    assert params.check_bridge(defaults(params.BRIDGE)) is None
    assert params.check_emulator(defaults(params.EMULATOR)) is None


BRIDGE_CASES = [
    ('wheelbase', 0.01, 0.0099, 'wheelbase = 0.0099 outside [0.01, 10.0] m'),
    ('beta_max', 1.57, 1.5701, 'beta_max = 1.5701 outside'),
    ('v_max', 100.0, math.nan, 'v_max = nan is not finite'),
    ('cmd_timeout', 0.1, 0.0, 'cmd_timeout = 0.0 outside [0.01, 60.0] s'),
    ('max_cmd_age', 0.001, 0.0, 'max_cmd_age = 0.0 outside'),
    ('robot_id', 65535, 65536, 'robot_id = 65536 outside [0, 65535]'),
    ('peer_port', 1, 0, 'peer_port = 0 outside [1, 65535]'),
    ('replay_window', 1024, 1025, 'replay_window = 1025 outside [1, 1024]'),
    ('transport', 'serial', 'pty', "transport = 'pty' is not one of: udp, serial"),
    ('stamp_source', 'receive', 'robot', "stamp_source = 'robot' is not one of"),
    ('heartbeat_rate', 2.0, 1.99, 'heartbeat_rate must be >= 2 Hz'),
    ('max_clock_offset', 0.001, 0.0009, 'max_clock_offset = 0.0009 outside [0.001, 3600.0] s'),
    ('max_clock_offset', 3600.0, 3600.1, 'max_clock_offset = 3600.1 outside'),
    ('rx_buffer', 0, -1, 'rx_buffer = -1 outside [0, 1073741824] B'),
]
EMULATOR_CASES = [
    ('rate', 1000.0, 1000.1, 'rate = 1000.1 outside [0.1, 1000.0] Hz'),
    ('peer_port', 1, 0, 'peer_port = 0 outside [1, 65535]: set the station'),
    ('peer_port', 65535, 65536, 'peer_port = 65536 outside'),
    ('transport', 'pty', 'tcp', "transport = 'tcp' is not one of: udp, serial, pty"),
    ('link_timeout', 0.01, 0.009, 'link_timeout = 0.009 outside'),
]


@pytest.mark.parametrize('table,check,name,good,bad,message',
                         [(params.BRIDGE, params.check_bridge, *c) for c in BRIDGE_CASES]
                         + [(params.EMULATOR, params.check_emulator, *c)
                            for c in EMULATOR_CASES])
def test_parameter_boundaries(table, check, name, good, bad, message):
    p = defaults(table)
    assert check({**p, name: good}) is None
    assert message in check({**p, name: bad})


def test_emulator_answers_a_fixed_port_and_learning_is_opt_in():
    """Issue 10, item 7: the default is the bridge's port; learning needs peer_port 0."""
    p = defaults(params.EMULATOR)
    assert (p['peer_port'], p['learn_peer']) == (params.BRIDGE['bind_port'][0], False)
    assert params.check_emulator({**p, 'peer_port': 0, 'learn_peer': True}) is None
    assert 'learn_peer = true needs peer_port = 0' in params.check_emulator(
        {**p, 'learn_peer': True})
    assert params.check_emulator({**p, 'transport': 'pty', 'peer_port': 0}) is None


def test_every_table_row_is_declarable():
    for table in (params.BRIDGE, params.EMULATOR):
        for name, (default, description, unit, low, high) in table.items():
            assert description and isinstance(default, (bool, int, float, str)), name
            assert (low is None) == (high is None), name
            if low is not None:
                assert type(low) is type(default) or isinstance(default, float), name
                assert low <= default <= high, name
    assert set(params.BRIDGE_RUNTIME) <= set(params.BRIDGE)
    assert set(params.EMULATOR_RUNTIME) <= set(params.EMULATOR)


# -- the hardware-in-the-loop runner's plan (merlin_bridge.hil, no processes) --------------------

def _hil_plan(transport, robots=('merlin2',)):
    from merlin_bridge import hil
    from merlin_formation import scenario as S
    scn = S.load('v_formation')
    return scn, hil.plan(scn, list(robots), transport, 1.0, '/tmp/summary.json')


def test_hil_plan_takes_the_robot_out_of_the_simulator():
    from merlin_bridge import hil
    from merlin_formation import scenario as S
    scn, (doc, emulators, bridge_spec, others, sim, expect) = _hil_plan('udp')
    simulated = ['merlin1', 'merlin3', 'merlin4', 'merlin5']
    for key in hil.sim_sections(doc):
        body = doc[key]['ros__parameters']
        assert body['robots'] == simulated
        assert body['expect_subscribers'] == [expect[r] for r in simulated]
        assert body['rate'] == 1.0 and body['lockstep'] is True
    assert dict(sim.parameters)['robots'] == simulated
    # merlin2's odom: the monitor and its own follower
    assert expect['merlin2'] == 2
    assert {s.executable for s in others} == {'leader', 'delay_buffer', 'follower', 'monitor'}
    assert '&id' not in yaml_dump(doc, hil)                # rcl refuses YAML aliases
    emu = dict(emulators['merlin2'].parameters)
    assert emu['robot_id'] == 2 and emu['transport'] == 'udp' and emu['bind_port'] == 0
    assert (emu['peer_port'], emu['learn_peer']) == (0, True)     # the bridge's port is the OS's
    assert (emu['x0'], emu['y0'], emu['theta0']) == scn.initial['merlin2']
    assert emu['rate'] == pytest.approx(10.0)
    assert (emu['wheelbase'], emu['v_max'], emu['beta_max']) == (0.5, 2.0, 0.5)
    bridge = bridge_spec('merlin2', '127.0.0.1:4242')
    b = dict(bridge.parameters)
    assert b['peer_port'] == 4242 and b['robot_id'] == 2 and b['wheelbase'] == 0.5
    assert bridge.namespace == '/merlin2'
    args = bridge.ros_args('hil.yaml')
    assert 'use_sim_time:=true' in args and 'peer_port:=4242' in args
    assert S.load('v_formation').robots == scn.robots      # the scenario itself is unchanged


def yaml_dump(doc, hil):
    import yaml
    return yaml.dump(doc, Dumper=hil._Dumper)


def test_hil_plan_over_a_pty():
    _, (_, emulators, bridge_spec, _, _, _) = _hil_plan('serial')
    assert dict(emulators['merlin2'].parameters)['transport'] == 'pty'
    b = dict(bridge_spec('merlin2', '/dev/pts/9').parameters)
    assert (b['transport'], b['serial_device']) == ('serial', '/dev/pts/9')


@pytest.mark.parametrize('robots,message', [
    (['merlin9'], '--robot merlin9: not a robot of v_formation.yaml'),
    (['merlin2', 'merlin2'], 'given twice'),
    (['merlin1', 'merlin2', 'merlin3', 'merlin4', 'merlin5'], 'at least one robot must stay'),
])
def test_hil_refuses_robots_it_cannot_emulate(robots, message):
    from merlin_bridge import hil
    from merlin_formation import scenario as S
    with pytest.raises(hil.HilError, match=message):
        hil.check_robots(S.load('v_formation'), robots)


def test_hil_default_robot_is_the_first_follower():
    from merlin_bridge import hil
    from merlin_formation import scenario as S
    assert hil.check_robots(S.load('v_formation'), []) == ['merlin2']


@pytest.mark.parametrize('argv,message', [
    (['v_formation', '--robot', 'merlin9'], 'merlin9'),
    (['v_formation', '--rate', '0'], '--rate 0.0 must be > 0'),
    (['v_formation', '--duration', '0.05'], '--duration 0.05 must be > ts = 0.1 s'),
    (['v_formation', '--key-file', '/nonexistent.key'], "key_file '/nonexistent.key'"),
    (['no_such_scenario'], "no scenario named 'no_such_scenario'"),
])
def test_hil_command_refuses_bad_arguments(capsys, argv, message):
    from merlin_bridge import hil
    assert hil.main(['hil', *argv, '--ros-args']) == 2
    assert message in capsys.readouterr().err


def test_hil_comparison_boundaries():
    from merlin_bridge import hil
    want = {'rho_mean': 2.0, 'alpha_mean': 0.5, 'rho_std': 0.001, 'samples': 100}
    tol = hil.TOLERANCE

    def got(**kw):
        return {'f': dict(want, **kw)}
    assert hil.compare(got(), {'f': want})['f']['ok']
    assert hil.compare(got(rho_mean=2.0 + 0.99 * tol['rho_mean']), {'f': want})['f']['ok']
    bad = hil.compare(got(rho_mean=2.0 + 1.01 * tol['rho_mean']), {'f': want})['f']
    assert not bad['ok'] and 'rho_mean differs by +0.0202' in bad['why']
    assert not hil.compare(got(alpha_mean=0.5 - 1.01 * tol['alpha_mean']), {'f': want})['f']['ok']
    assert not hil.compare(got(rho_std=0.001 + 1.01 * tol['rho_std']), {'f': want})['f']['ok']
    assert hil.compare(got(samples=80), {'f': want})['f']['ok']
    few = hil.compare(got(samples=79), {'f': want})['f']
    assert not few['ok'] and '79 samples' in few['why']
    assert not hil.compare({}, {'f': want})['f']['ok']
    table = hil.format_comparison(got(), {'f': want}, hil.compare(got(), {'f': want}))
    assert 'tolerance: |diff rho_mean| < 2 cm' in table
