"""Fault schedules of ``merlin scenario --fault`` and the recovery figures (no ROS)."""
import math
import subprocess
import sys

from merlin.sim import faults as F
from merlin.sim.runner import fault_schedule, parse_args, spec_label
from merlin_formation import scenario as FS
import numpy as np
import pytest

LABELS = ['sim', 'merlin1_leader', 'merlin2_delay_buffer', 'merlin2_follower', 'monitor']


@pytest.mark.parametrize('text, want', [
    ('kill:merlin2/follower@10', F.Fault('kill', 'merlin2_follower', 10.0)),
    ('restart:/merlin2/follower@12.5', F.Fault('restart', 'merlin2_follower', 12.5)),
    ('freeze:merlin2_delay_buffer@0', F.Fault('freeze', 'merlin2_delay_buffer', 0.0)),
    ('thaw:monitor@3e1', F.Fault('thaw', 'monitor', 30.0)),
])
def test_a_fault_is_kind_process_at_time(text, want):
    assert F.parse_fault(text) == want
    assert F.parse_fault(want.text()) == want


@pytest.mark.parametrize('text, words', [
    ('kill:merlin2/follower', ['kill:merlin2/follower', 'KIND:PROCESS@T']),
    ('merlin2_follower@3', ['merlin2_follower@3', 'KIND:PROCESS@T']),
    ('kill:@3', ['kill:@3', 'KIND:PROCESS@T']),
    ('kil:merlin2_follower@3', ["kind 'kil'", 'kill, restart, freeze, thaw']),
    ('kill:merlin2_follower@soon', ["time 'soon'", 'seconds']),
    ('kill:merlin2_follower@-1', ['-1', '>= 0']),
    ('kill:merlin2_follower@nan', ['nan', 'finite']),
])
def test_a_malformed_fault_is_refused_naming_the_value(text, words):
    with pytest.raises(ValueError) as exc:
        F.parse_fault(text)
    for w in words:
        assert w in str(exc.value)


def test_the_schedule_is_ordered_by_time_and_fires_each_fault_once():
    texts = ['restart:merlin2_follower@12', 'kill:merlin2_follower@10', 'kill:merlin1_leader@10']
    faults = F.check_faults(F.parse_faults(texts), LABELS)
    assert [f.text() for f in faults] == [texts[1], texts[2], texts[0]]
    s = F.FaultSchedule(faults)
    assert s.due(9.9) == []
    assert [f.label for f in s.due(10.0)] == ['merlin2_follower', 'merlin1_leader']
    assert s.due(11.0) == []
    for f in faults[:2]:
        s.record(f, 10.05, 3.0, pid=42, code=-9)
    assert s.killed() == ['merlin1_leader', 'merlin2_follower']
    (f,) = s.due(100.0)
    e = s.record(f, 12.1, 5.0, pid=43)
    assert e == {'fault': 'restart:merlin2_follower@12', 'kind': 'restart',
                 'process': 'merlin2_follower', 'at': 12.0, 't': 12.1, 'wall': 5.0, 'pid': 43}
    assert s.killed() == ['merlin1_leader'] and s.pending == []


@pytest.mark.parametrize('texts, words', [
    (['kill:merlin9_follower@3'], ["'merlin9_follower' is not a process of this run",
                                   'the processes are ' + ', '.join(LABELS)]),
    (['kill:sim@3'], ['sim is the station']),
    (['restart:merlin2_follower@3'], ['merlin2_follower is running at t = 3 s',
                                      'restart needs it killed']),
    (['kill:merlin2_follower@3', 'kill:merlin2_follower@4'], ['is killed at t = 4 s']),
    (['thaw:monitor@3'], ['thaw needs it frozen']),
    (['freeze:monitor@3', 'freeze:monitor@4'], ['monitor is frozen', 'freeze needs it running']),
    (['kill:monitor@30'], ['t = 30 s must be < the duration 30 s']),
])
def test_a_schedule_that_cannot_run_is_refused_at_start(texts, words):
    with pytest.raises(ValueError) as exc:
        F.check_faults(F.parse_faults(texts), LABELS, duration=30.0)
    for w in words:
        assert w in str(exc.value)


@pytest.mark.parametrize('texts, hosts, words', [
    (['link_down:merlin5@3'], None, ['link_down needs --hosts']),
    (['link_down:merlin9@3'], ['merlin2', 'merlin5'],
     ["'merlin9' is not a robot host of this run", 'the robot hosts are merlin2, merlin5']),
    (['link_down:station@3'], ['merlin2', 'merlin5'], ["'station' is not a robot host"]),
    (['link_up:merlin5@3'], ['merlin5'], ['merlin5 is up at t = 3 s', 'link_up needs it down']),
    (['link_down:merlin5@3', 'link_down:merlin5@4'], ['merlin5'], ['merlin5 is down at t = 4 s']),
])
def test_a_link_fault_names_a_robot_host_and_alternates(texts, hosts, words):
    with pytest.raises(ValueError) as exc:
        F.check_faults(F.parse_faults(texts), LABELS, duration=30.0, hosts=hosts)
    for w in words:
        assert w in str(exc.value)


def test_link_faults_and_process_faults_of_one_robot_are_independent():
    faults = F.parse_faults(['link_down:merlin2@1', 'kill:merlin2_follower@2',
                             'link_up:merlin2@3', 'restart:merlin2_follower@4'])
    assert F.check_faults(faults, LABELS, hosts=['merlin2']) == faults
    assert [f.kind for f in faults] == ['link_down', 'kill', 'link_up', 'restart']


def test_a_frozen_process_can_be_killed_and_restarted():
    F.check_faults(F.parse_faults(['freeze:monitor@1', 'kill:monitor@2', 'restart:monitor@3',
                                   'freeze:monitor@4', 'thaw:monitor@5']), LABELS)


def test_the_labels_are_the_processes_log_names():
    scn = FS.load('v_formation')
    specs = FS.node_specs(scn, lockstep=False)
    labels = [spec_label(s) for s in specs]
    assert labels[:2] == ['sim', 'merlin1_leader']
    assert {'merlin2_follower', 'merlin2_delay_buffer', 'merlin5_follower', 'monitor'} <= \
        set(labels)
    args = parse_args(['v_formation', '--fault', 'kill:merlin2/follower@5'])
    assert fault_schedule(args, specs, 60.0).pending == [F.Fault('kill', 'merlin2_follower', 5.0)]
    grouped = FS.node_specs(scn, lockstep=False, group_buffers=2)
    args = parse_args(['v_formation', '--fault', 'kill:merlin2_delay_buffer@5'])
    with pytest.raises(RuntimeError, match='delay_buffers1, delay_buffers0, merlin2_follower'):
        fault_schedule(args, grouped, 60.0)


def test_a_restarted_process_gets_udp_on_localhost_and_no_shared_memory(tmp_path, monkeypatch):
    """The runner's two profiles (``dds_environment``) and what a restart adds on top."""
    import xml.etree.ElementTree as ET
    from merlin.sim.runner import dds_environment, UDP_PROFILE, udp_environment
    from rosutil import runner_environment
    profile = runner_environment(monkeypatch, tmp_path, 20)    # 2 * 20 + 8 = 48 peer ports
    ns = {'d': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}

    def transports(path):
        root = ET.parse(path).getroot()
        return {t.findtext('d:type', namespaces=ns): t
                for t in root.iterfind('.//d:transport_descriptor', ns)}, root
    first, _ = transports(profile)
    assert set(first) == {'SHM', 'UDPv4'}
    again, root = transports(tmp_path / UDP_PROFILE)
    assert set(again) == {'UDPv4'}
    udp = again['UDPv4']
    assert udp.findtext('d:maxInitialPeersRange', namespaces=ns) == '48'
    assert [a.text for a in udp.iterfind('d:interfaceWhiteList/d:address', ns)] == ['127.0.0.1']
    assert [a.text for a in root.iterfind('.//d:initialPeersList//d:address', ns)] == \
        ['127.0.0.1']
    assert root.findtext('.//d:useBuiltinTransports', namespaces=ns) == 'false'
    # LOCALHOST would make rmw_fastrtps add shared memory to the profile's transports
    assert udp_environment(profile) == {
        'FASTRTPS_DEFAULT_PROFILES_FILE': str(tmp_path.resolve() / UDP_PROFILE),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}
    assert udp_environment(None) == {}          # --hosts, another RMW, the user's profile
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', str(profile))
    assert dds_environment(tmp_path / 'other', 20) is None


def test_udp_goes_to_the_named_and_the_frozen_processes_and_refuses_others():
    """``--udp`` names (either spelling) and every freeze fault's process; nothing else."""
    from merlin.sim.runner import udp_labels
    labels = ['sim', 'merlin1_leader', 'merlin2_delay_buffer', 'merlin2_follower']
    schedule = F.FaultSchedule(F.check_faults(F.parse_faults(
        ['freeze:merlin2/delay_buffer@5', 'thaw:merlin2/delay_buffer@8',
         'kill:merlin1/leader@3', 'restart:merlin1/leader@4']), labels))
    assert udp_labels([], schedule, labels) == {'merlin2_delay_buffer'}
    assert udp_labels(['/merlin2/follower', 'sim'], schedule, labels) == \
        {'merlin2_delay_buffer', 'merlin2_follower', 'sim'}
    assert udp_labels(['merlin2_follower'], F.FaultSchedule([]), labels) == {'merlin2_follower'}
    with pytest.raises(RuntimeError, match=r"--udp merlin9_follower: 'merlin9_follower' is not a "
                                           r'process of this run; the processes are sim, '):
        udp_labels(['merlin9/follower'], schedule, labels)


@pytest.mark.parametrize('argv, words', [
    (['--fault', 'kill:merlin2/follower@5'], ['--fault needs --free-run']),
    (['--free-run', '--rate', '1', '--offline', '--fault', 'kill:merlin2/follower@5'],
     ['not --offline']),
    (['--free-run', '--rate', '1', '--fault', 'kill:merlin2/follower'], ['KIND:PROCESS@T']),
    (['--offline', '--udp', 'merlin2/follower'], ['--udp', 'not --offline']),
])
def test_the_runner_refuses_bad_faults_before_starting_anything(tmp_path, argv, words):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', 'one_follower',
                          '--out', str(tmp_path / 'run'), *argv],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    for w in words:
        assert w in out.stderr
    assert not (tmp_path / 'run').exists()


def test_settled_since_is_the_start_of_the_last_run_within_bounds():
    t = np.arange(0.0, 10.0, 1.0)
    ok = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1, 1], dtype=bool)
    assert F.settled_since(t, ok, 0.0) == 6.0
    assert F.settled_since(t, ok, 7.0) == 7.0         # in bounds from the start on
    assert F.settled_since(t, ok, 10.5) is None       # no sample after start
    ok[-1] = False
    assert F.settled_since(t, ok, 0.0) is None        # out of bounds at the end


def test_first_stop_and_first_moving():
    t = np.arange(0.0, 1.0, 0.1)
    v = np.array([1.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.2, 0.3, 0.0, 0.1])
    assert F.first_stop(t, v, 0.0) == pytest.approx(0.3)
    assert F.first_moving(t, v, 0.3) == pytest.approx(0.6)
    assert F.first_stop(t, v, 0.85) is None
    assert F.wrap(2 * math.pi + 0.1) == pytest.approx(0.1)


def test_read_counts_takes_the_last_counts_line():
    text = ('[INFO] [1.0] [merlin2.delay_buffer]: counts: received=3, lost=1\n'
            '[INFO] [2.0] [merlin2.delay_buffer]: counts: received=301, released=207, lost=88, '
            'overflow=0, pending=6\n')
    assert F.read_counts(text) == {'received': 301, 'released': 207, 'lost': 88, 'overflow': 0,
                                   'pending': 6}
    assert F.read_counts('[WARN] stopped: no leader data yet\n') == {}


def test_the_runner_refuses_a_process_not_of_the_run_listing_them(tmp_path):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', 'one_follower', '--free-run',
                          '--rate', '1', '--fault', 'kill:merlin9/follower@3', '--out',
                          str(tmp_path / 'run')], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1, out.stderr
    assert ("'merlin9_follower' is not a process of this run; the processes are sim, "
            'merlin1_leader, merlin2_delay_buffer, merlin2_follower, monitor') in out.stderr
    assert list((tmp_path / 'run' / 'logs').glob('*.log')) == []      # nothing started
