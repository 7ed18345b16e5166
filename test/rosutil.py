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


def spin_until(node, cond, timeout=20.0, step=0.02):
    """Spin ``node`` until ``cond()`` is true; fail the test after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        node.executor_.spin_once(timeout_sec=step)
    raise AssertionError(f'condition not met within {timeout} s')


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
