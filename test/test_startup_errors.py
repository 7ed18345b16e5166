"""
Bad start-up input gives one line and exit code 2; Ctrl-C / SIGTERM shut down quietly.

Issue 11, items 3 and 4: rclpy's parameter exceptions, a missing or broken
params file and the signal shutdown are all handled in
:func:`merlin.ros_util.run`, so every node gets the same behaviour.
"""
import os
import signal
import subprocess
import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from merlin import ros_util  # noqa: E402,I100
from rosutil import merlin_cmd  # noqa: E402

NOISE = ('Traceback', 'RCLError', 'Failed to publish log message', 'context is invalid')


def _refused(*argv):
    """Run a merlin executable that must refuse to start; return its stderr (one line)."""
    out = subprocess.run(merlin_cmd(*argv), capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert not any(n in out.stderr for n in NOISE), out.stderr
    return lines[0]


@pytest.mark.ros
@pytest.mark.parametrize('argv, words', [
    (('delay_buffer', '--ros-args', '-p', 'delay_min:=-0.4'),
     ['delay_min', '-0.4', '[0.0, 60.0]']),
    (('follower', '--ros-args', '-p', 'k_rho:=150.0'), ['k_rho', '150.0', '[0.0, 100.0]']),
    (('follower', '--ros-args', '-p', 'k_rho:=5'), ['k_rho', 'expected double', 'write 5.0']),
])
def test_parameter_outside_its_declared_range_is_one_line(argv, words):
    line = _refused(*argv)
    assert line.startswith('[merlin] refused to start: parameter ')
    for w in words:
        assert w in line, line


@pytest.mark.ros
def test_missing_params_file_is_one_line(tmp_path):
    missing = tmp_path / 'nope.yaml'
    line = _refused('follower', '--ros-args', '--params-file', str(missing))
    assert f"params file '{missing}' does not exist" in line


@pytest.mark.ros
def test_broken_params_file_is_one_line(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters: [1\n')
    line = _refused('follower', '--ros-args', '--params-file', str(bad))
    assert f"params file '{bad}' is not valid YAML at line 3" in line


# -- the same checks in-process, on the boundary of a declared range ------------------------

def _declare_with_override(value, low=0.0, high=100.0):
    """Declare ``k`` in [low, high] on a node whose override is ``value``; return the value."""
    from rclpy.parameter import Parameter
    rclpy.init(args=[])
    try:
        node = rclpy.create_node('range_probe', parameter_overrides=[Parameter('k', value=value)])
        try:
            return ros_util.declare(node, 'k', 1.0, 'a gain', low=low, high=high)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()


@pytest.mark.ros
@pytest.mark.parametrize('value', [0.0, 100.0])
def test_range_bounds_are_accepted(value):
    assert _declare_with_override(value) == value


@pytest.mark.ros
# rclpy accepts values within a relative 1e-6 of a bound (Node.PARAM_REL_TOL): at 0.0 that
# is 0.0 itself, at 100.0 it is 100.0001
@pytest.mark.parametrize('value', [-1e-9, 100.001])
def test_just_outside_the_range_is_refused_with_the_bound(value):
    with pytest.raises(rclpy.exceptions.ParameterException) as err:
        _declare_with_override(value)
    line = ros_util.parameter_error_line(err.value)
    assert line.startswith(f'parameter k = {value!r} is outside its range [0.0, 100.0]'), line


@pytest.mark.parametrize('argv, problem', [
    (['x', '--params-file', '/nonexistent.yaml'], None),     # not a ROS argument: rcl ignores it
    (['x', '--ros-args', '--params-file'], '--params-file needs a file name'),
    (['x', '--ros-args', '--params-file', '/nonexistent.yaml'],
     "params file '/nonexistent.yaml' does not exist"),
    (['x', '--ros-args', '--', '--params-file', '/nonexistent.yaml'], None),
])
def test_params_file_error(argv, problem):
    assert ros_util.params_file_error(argv) == problem


def test_params_file_that_is_a_plain_value_is_refused(tmp_path):
    f = tmp_path / 'scalar.yaml'
    f.write_text('42\n')
    assert 'top level must map node names' in ros_util.params_file_error(
        ['x', '--ros-args', '--params-file', str(f)])


# -- item 4: quiet shutdown -----------------------------------------------------------------

def _start_and_stop(sig):
    proc = subprocess.Popen(merlin_cmd('follower', '--ros-args', '-r', '__ns:=/merlin2'),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            stdin=subprocess.DEVNULL, env=dict(os.environ))
    lines = []
    # a thread reads the pipe: select() on it would miss lines already in Python's buffer
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        end = time.monotonic() + 60
        while not any('certified for delays' in ln for ln in list(lines)):  # last start line
            assert time.monotonic() < end and proc.poll() is None, ''.join(lines)
            time.sleep(0.05)
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(10)
    return proc.returncode, ''.join(lines)


@pytest.mark.ros
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_logs_counts_and_exits_quietly(sig):
    code, out = _start_and_stop(sig)
    assert code == 0, out
    assert 'counts: leader_received=0' in out, out
    assert not any(n in out for n in NOISE), out


# -- issue 11, item 21: the README's refusal examples are what the code prints ----------------

def _readme_refusal_examples():
    """
    Return the refusal examples of README.md's code blocks: ``[(argv, expected line)]``.

    Each is a ``$ merlin ...`` line followed by its
    ``[merlin] refused to start: ...`` output line.
    """
    from pathlib import Path
    lines = (Path(__file__).resolve().parent.parent / 'README.md').read_text().splitlines()
    out = []
    for cmd, result in zip(lines, lines[1:]):
        cmd, result = cmd.strip(), result.strip()
        if cmd.startswith('$ ') and result.startswith('[merlin] refused to start:'):
            argv = cmd[2:].split()
            assert argv[0] in ('merlin', '.venv/bin/merlin'), cmd
            out.append((argv[1:], result))
    return out


@pytest.mark.ros
def test_readme_refusal_examples_match_the_code():
    examples = _readme_refusal_examples()
    assert examples, 'README.md shows no "$ merlin ..." refusal example with its output line'
    for argv, expected in examples:
        assert _refused(*argv) == expected


@pytest.mark.ros
@pytest.mark.parametrize('argv, words', [
    (('convoy_agent', '--ros-args', '-r', '__ns:=/merlin1', '-p', 'ahead:=merlin1',
      '-p', 'behind:=merlin3'), ["ahead = 'merlin1' is this robot itself"]),
    (('convoy_agent', '--ros-args', '-r', '__ns:=/merlin1', '-p', 'ahead:=merlin2',
      '-p', 'behind:=merlin3', '-p', 'gamma0:=[0.4,0.31]'),
     ['gamma0 beta = 0.31 is outside +-beta_max = +-0.3 rad']),
    (('convoy_agent', '--ros-args', '-r', '__ns:=/merlin1', '-p', 'ahead:=merlin2',
      '-p', 'behind:=merlin3', '-p', 't_f:=0.0'), ['t_f', '0.0', '[0.0001, 100.0]']),
    (('target', '--ros-args', '-p', 'phase_t0:=[0.0,5.0]'),
     ['phase_vx = [0.0] must hold 2 numbers']),
])
def test_convoy_nodes_refuse_bad_parameters_naming_the_bound(argv, words):
    line = _refused(*argv)
    for w in words:
        assert w in line, line
