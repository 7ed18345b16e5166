"""
README "One follower by hand": the four shell commands, exactly as written, work.

The commands are the ones in the header of ``config/one_follower.yaml``
(and in the README section): sim, leader, delay_buffer with its remaps,
follower.  The sim runs its lockstep at real-time pace (``rate:=1.0``); the
other nodes run free on sim time.  The follower must then track with the
delays of the buffer (never the 0.1 s of a buffer on wall time, item 5).
"""
from pathlib import Path
import re
import shlex
import time

from merlin_formation import scenario as S
from rosutil import node_process, ros_node, spin_until  # noqa: F401 - fixtures

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config' / 'one_follower.yaml'

COMMANDS = [
    'merlin sim --ros-args --params-file config/one_follower.yaml -p rate:=1.0',
    'merlin leader --ros-args --params-file config/one_follower.yaml -r __ns:=/merlin1 '
    '-p use_sim_time:=true',
    'merlin delay_buffer --ros-args --params-file config/one_follower.yaml -r __ns:=/merlin2 '
    '-r input:=/merlin1/odom -r output:=/merlin2/leader/odom -p use_sim_time:=true',
    'merlin follower --ros-args --params-file config/one_follower.yaml -r __ns:=/merlin2 '
    '-p use_sim_time:=true',
]


def test_the_file_header_shows_exactly_these_commands():
    text = CONFIG.read_text()
    block = text[text.index('# or by hand'):text.index('# (on a ROS install')]
    shown = [line[1:].strip() for line in block.splitlines() if re.match(r'#\s+merlin ', line)]
    assert shown == COMMANDS


def test_one_follower_is_a_scenario_with_exactly_the_robots_the_commands_start():
    scn = S.load(CONFIG)
    assert scn.robots == ['merlin1', 'merlin2']
    assert [(lk.leader, lk.follower) for lk in scn.links] == [('merlin1', 'merlin2')]
    assert scn.link_of('merlin2').delay.delay_min == 0.4


def test_the_four_commands_track_with_the_buffer_s_delays(node_process, ros_node):  # noqa: F811
    from diagnostic_msgs.msg import DiagnosticArray
    from merlin.ros_util import diag_values
    delays = []

    def on_formation(msg):
        v = diag_values(msg.status[0])
        if v['status'] == 'ok':
            delays.append(v['delay'])
    ros_node.create_subscription(DiagnosticArray, '/merlin2/formation', on_formation, 50)
    procs = []
    sim = node_process(*shlex.split(COMMANDS[0])[1:])
    # the sim says what it waits for (every 5 s) before the other nodes exist
    lines = []
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        line = sim.proc.stdout.readline()
        lines.append(line)
        if 'waiting for' in line or not line:
            break
    assert "waiting for ['merlin1', 'merlin2']" in lines[-1], lines
    for cmd in COMMANDS[1:]:
        procs.append(node_process(*shlex.split(cmd)[1:]))
    spin_until(ros_node, lambda: len(delays) >= 20, timeout=60.0)
    outputs = [p.stop() for p in procs] + [''.join(lines) + sim.stop()]
    # a buffer on sim time never releases early: 0.4 s is the smallest drawn delay
    assert min(delays) >= 0.4 - 1e-9, delays
    log = '\n'.join(outputs)
    assert "starting the clock; lockstep answers from ['merlin1', 'merlin2']" in log
    assert 'does not declare' not in log and 'ignores parameters' not in log
    assert 'use_sim_time is false' not in log
    assert all(p.proc.returncode is not None for p in procs)
