"""
The runner's DDS teardown is bounded (``merlin.sim.runner.teardown_dds``).

Fast DDS 2.14 can deadlock while deleting a writer, with the GIL held.  A
teardown that blocks the same way (a C call under the GIL) must end the
process with exit code 1 and a ``Timeout`` stack on stderr, after the
results already printed are out; a teardown that finishes changes nothing.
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
