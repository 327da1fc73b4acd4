"""``msg_defs.ros_io.run_nodes``: an exception that races the stop is a normal stop; one while
the context is up is a failure.

Seen in the four-process graph (1 of 16 runs): on SIGINT the observer's EventsExecutor raised
``RuntimeError: Unable to convert call argument '0' to Python object`` from ``spin_once`` while
``rclpy.ok()`` was still True (rclpy's signal handler ends the context from its own thread), so
the node exited 1. Each case runs in its own process (rclpy.init once per process).
"""
from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import REPO, ros_env

pytestmark = pytest.mark.graph

SCRIPT = r'''
import sys, threading
import rclpy
from rclpy.node import Node
from msg_defs.ros_io import run_nodes

MODE = sys.argv[1]

class Raiser(Node):
    def __init__(self):
        super().__init__('raiser')
        self.create_timer(0.2, self.tick)

    def tick(self):
        if MODE == 'race':
            # the context ends a moment after the exception, as after a SIGINT
            threading.Timer(0.2, rclpy.try_shutdown).start()
        raise RuntimeError('Unable to convert call argument to Python object (simulated)')

sys.exit(run_nodes([Raiser], ['raiser'], executor=sys.argv[2]))
'''


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_exception_racing_the_stop_is_a_normal_stop(executor: str) -> None:
    r = subprocess.run([sys.executable, '-c', SCRIPT, 'race', executor], capture_output=True,
                       text=True, timeout=60, env=ros_env(), cwd=str(REPO))
    assert r.returncode == 0, r.stderr[-2000:]
    assert 'treated as a normal stop' in r.stderr        # and it is not hidden


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_exception_with_the_context_up_fails_the_node(executor: str) -> None:
    r = subprocess.run([sys.executable, '-c', SCRIPT, 'fail', executor], capture_output=True,
                       text=True, timeout=60, env=ros_env(), cwd=str(REPO))
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert 'RuntimeError' in r.stderr
