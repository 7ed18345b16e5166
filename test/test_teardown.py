"""
The runner's DDS teardown is bounded, and a Ctrl-C exits with 130 whatever it surfaces as.

``merlin.sim.runner.teardown_dds``:

Fast DDS 2.14 can deadlock while deleting a writer, with the GIL held.  A
teardown that blocks the same way (a C call under the GIL) must end the
process within the bound, with a ``Timeout`` stack on stderr, after the
results already printed are out, and with the run's own exit code (a C
timer, ``merlin.sim.exit_timer.ExitTimer``); where no such timer can be
armed, with exit code 1.  A teardown that finishes changes nothing.

``merlin.sim.runner.guarded``: rclpy's SIGINT handler shuts the context down
from another thread, so the rclpy call the runner is in can fail with an
error of its own before Python raises ``KeyboardInterrupt`` (CI: a Ctrl-C of
``merlin scenario --hosts`` exited 1 with pybind11's ``Unable to convert call
argument '0' to Python object``).  That error must still count as the Ctrl-C.
"""
import re
import subprocess
import sys

import pytest

SCRIPT = """
import ctypes, sys, time
from merlin.sim import exit_timer, runner
runner.TEARDOWN_TIMEOUT = 1.0
if {no_timer}:
    def refuse(self):
        raise OSError('no POSIX timers here')
    exit_timer.ExitTimer.arm = refuse
print('RESULT', flush=False)                 # printed, not yet flushed
runner.DDS_TEARDOWN.append({teardown})
t0 = time.monotonic()
runner.teardown_dds({code})
print('after teardown', round(time.monotonic() - t0))
"""
HANG = 'lambda: ctypes.PyDLL(None).sleep(120)'   # libc sleep through PyDLL keeps the GIL


@pytest.mark.parametrize('teardown, code, no_timer, exit_code, stdout', [
    ('lambda: None', 0, False, 0, 'RESULT\nafter teardown 0\n'),
    ('lambda: None', 3, False, 0, 'RESULT\nafter teardown 0\n'),
    # no Python thread could time these out
    (HANG, 0, False, 0, 'RESULT\n'),
    (HANG, 3, False, 3, 'RESULT\n'),
    (HANG, 0, True, 1, 'RESULT\n'),
], ids=['finishes', 'finishes-after-a-failed-run', 'hangs-with-the-gil',
        'hangs-after-a-failed-run', 'hangs-without-posix-timers'])
def test_a_hung_teardown_ends_the_process_after_the_results_are_out(
        teardown, code, no_timer, exit_code, stdout):
    # the subprocess timeout (60 s) is below the hang (120 s): the bound must end it
    r = subprocess.run([sys.executable, '-c', SCRIPT.format(teardown=teardown, code=code,
                                                            no_timer=no_timer)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == exit_code, r.stderr
    assert r.stdout == stdout
    if teardown == HANG:
        assert r.stderr.startswith('Timeout (0:00:01)!') and 'teardown_dds' in r.stderr, r.stderr
    else:
        assert r.stderr == ''


@pytest.mark.parametrize('seconds, code, error', [
    (1e-3, 0, None), (0.0, 0, 'seconds = 0.0 must be > 0'),
    (1.0, 255, None), (1.0, 256, 'code = 256 must lie in [0, 255]'),
    (1.0, 0, None), (1.0, -1, 'code = -1 must lie in [0, 255]'),
])
def test_the_exit_timer_checks_its_deadline_and_code(seconds, code, error):
    from merlin.sim.exit_timer import ExitTimer
    if error is None:
        assert (ExitTimer(seconds, code).seconds, ExitTimer(seconds, code).code) == (seconds, code)
        # armed, then deleted long before its deadline: this process goes on
        ExitTimer(600.0, code).arm().cancel()
    else:
        with pytest.raises(ValueError, match=re.escape(error)):
            ExitTimer(seconds, code)


INTERRUPT = """
import os, signal, sys, time
import rclpy
from std_msgs.msg import Header
from merlin.sim import runner


def run(kill):
    rclpy.init(args=[])                 # as run_ros: rclpy's handler chains to the runner's
    node = rclpy.create_node('interrupted')
    pub = node.create_publisher(Header, 'x', 1)
    if kill:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:       # swallowed, as inside a C++ call
            pass
        end = time.monotonic() + 10
        while rclpy.ok() and time.monotonic() < end:
            time.sleep(0.01)            # rclpy's thread shuts the context down
    else:
        rclpy.shutdown()
    pub.publish(Header())               # fails: the context is shut down


sys.exit(runner.guarded('merlin scenario', run, {kill})[1])
"""


@pytest.mark.ros
@pytest.mark.parametrize('kill, code, says', [
    (True, 130, 'merlin scenario: interrupted (RCLError: '),
    (False, 1, 'merlin scenario: Failed to publish'),
], ids=['ctrl-c', 'no-signal'])
def test_an_rclpy_error_after_a_ctrl_c_exits_as_interrupted(kill, code, says):
    r = subprocess.run([sys.executable, '-c', INTERRUPT.format(kill=kill)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == code, r.stderr
    assert r.stderr.startswith(says), r.stderr


@pytest.mark.parametrize('argv, code', [
    (['--list'], 0),
    (['no_such_scenario'], 2),
    (['--no-such-option'], 2),                 # argparse: SystemExit(2)
], ids=['listed', 'refused', 'bad-option'])
def test_the_runner_hands_its_exit_code_to_the_teardown(monkeypatch, capsys, argv, code):
    from merlin.sim import runner
    seen = []
    monkeypatch.setattr(runner, 'teardown_dds', seen.append)
    try:
        got = runner.main(['merlin scenario'] + argv)
    except SystemExit as exc:
        got = exc.code
    assert (got, seen) == (code, [code])
