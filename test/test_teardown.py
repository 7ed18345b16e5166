"""
The runner's DDS teardown is bounded, and a Ctrl-C exits with 130 whatever it surfaces as.

``merlin.sim.runner.teardown_dds``:

Fast DDS 2.14 can deadlock while deleting a writer, with the GIL held.  A
teardown that blocks the same way (a C call under the GIL) must end the
process with exit code 1 and a ``Timeout`` stack on stderr, after the
results already printed are out; a teardown that finishes changes nothing.

``merlin.sim.runner.guarded``: rclpy's SIGINT handler shuts the context down
from another thread, so the rclpy call the runner is in can fail with an
error of its own before Python raises ``KeyboardInterrupt`` (CI: a Ctrl-C of
``merlin scenario --hosts`` exited 1 with pybind11's ``Unable to convert call
argument '0' to Python object``).  That error must still count as the Ctrl-C.
"""
import subprocess
import sys

import pytest

SCRIPT = """
import ctypes, sys
from merlin.sim import runner
runner.TEARDOWN_TIMEOUT = 1.0
print('RESULT', flush=False)                 # printed, not yet flushed
runner.DDS_TEARDOWN.append({teardown})
runner.teardown_dds()
print('after teardown')
"""


@pytest.mark.parametrize('teardown, code, stdout', [
    ('lambda: None', 0, 'RESULT\nafter teardown\n'),
    # libc sleep through PyDLL keeps the GIL: no Python thread could time it out
    ('lambda: ctypes.PyDLL(None).sleep(120)', 1, 'RESULT\n'),
], ids=['finishes', 'hangs-with-the-gil'])
def test_a_hung_teardown_ends_the_process_after_the_results_are_out(teardown, code, stdout):
    r = subprocess.run([sys.executable, '-c', SCRIPT.format(teardown=teardown)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == code, r.stderr
    assert r.stdout == stdout
    if code:
        assert r.stderr.startswith('Timeout (0:00:01)!') and 'teardown_dds' in r.stderr, r.stderr
    else:
        assert r.stderr == ''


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
