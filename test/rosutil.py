"""Helpers for the DDS integration tests: node processes and discovery waits."""
import os
import subprocess
import sys
import time

import pytest


def merlin_cmd(executable, *args):
    return [sys.executable, '-m', 'merlin', executable, *args]


class NodeProcess:
    """A merlin node in its own process; always killed at the end of the test."""

    def __init__(self, executable, *args):
        self.proc = subprocess.Popen(merlin_cmd(executable, *args), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ))

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.stdout.read()


@pytest.fixture
def node_process():
    procs = []

    def start(executable, *args):
        p = NodeProcess(executable, *args)
        procs.append(p)
        return p
    yield start
    for p in procs:
        p.stop()


@pytest.fixture
def ros_node():
    rclpy = pytest.importorskip('rclpy')
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init()
    node = rclpy.create_node('merlin_test')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    node.executor_ = ex
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def spin_for(node, cond, seconds, step=0.02):
    """Spin ``node`` until ``cond()`` or ``seconds`` pass; return ``cond()`` (no failure)."""
    end = time.monotonic() + seconds
    while not cond() and time.monotonic() < end:
        node.executor_.spin_once(timeout_sec=step)
    return bool(cond())


def spin_until(node, cond, timeout=20.0, step=0.02):
    """Spin ``node`` until ``cond()`` is true; fail the test after ``timeout`` s."""
    if not spin_for(node, cond, timeout, step):
        raise AssertionError(f'condition not met within {timeout} s')
    return True


def send_until_answered(node, send, answered, what, tries=20, period=1.0):
    """
    Call ``send()`` every ``period`` s until ``answered()``; fail after ``tries`` sends.

    Discovery can be one-sided: a node's readers can match this test's writers only
    after the first messages went out, and those are lost.  The sim resends an
    unanswered step the same way.  ``what`` names the message in the failure.
    """
    for _ in range(tries):
        send()
        if spin_for(node, answered, period):
            return
    raise AssertionError(f'{what} not answered in {tries * period:g} s')


def children(pid):
    """``{pid: cmdline}`` of the direct children of ``pid`` (Linux ``/proc``)."""
    out = {}
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            with open(f'/proc/{d}/stat') as f:
                ppid = int(f.read().rsplit(')', 1)[1].split()[1])
            if ppid == pid:
                with open(f'/proc/{d}/cmdline', 'rb') as f:
                    out[int(d)] = f.read().replace(b'\0', b' ').decode()
        except (OSError, IndexError, ValueError):
            continue
    return out


def alive(pid):
    """``pid`` exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def shm_ports(pid):
    """Return the Fast DDS shared-memory files that process ``pid`` maps (``/proc/PID/maps``)."""
    with open(f'/proc/{pid}/maps') as f:
        return {line.split()[-1] for line in f if '/dev/shm/fastrtps' in line}


def runner_environment(monkeypatch, out, processes):
    """
    Give the node processes the runner's Fast DDS profiles; restored after the test.

    Returns what :func:`merlin.sim.runner.dds_environment` returns: the path
    of the run's localhost profile.
    """
    from merlin.sim.runner import dds_environment
    # the set before the delete makes monkeypatch restore the variables as they were
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                'RMW_IMPLEMENTATION'):            # the runner writes none for another RMW
        monkeypatch.setenv(var, '')
        monkeypatch.delenv(var)
    (out / 'logs').mkdir(exist_ok=True)
    return dds_environment(out, processes)
