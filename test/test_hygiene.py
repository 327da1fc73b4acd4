"""The suite's own process hygiene: a process left over by a test is found, even an orphan."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from conftest import descendants

pytestmark = pytest.mark.unit


def test_an_orphaned_grandchild_is_still_found() -> None:
    # the shell exits at once and leaves its background sleep an orphan; the suite's process
    # is its subreaper, so the sleep stays a descendant of it
    marker = '31.4159'
    subprocess.run(['sh', '-c', f'sleep {marker} & exit 0'], check=True)
    found = [pid for (pid, _), cmd in descendants().items() if marker in cmd]
    try:
        assert len(found) == 1, descendants()
    finally:
        for pid in found:
            os.kill(pid, signal.SIGKILL)
    end = time.monotonic() + 5.0
    while time.monotonic() < end and any(marker in c for c in descendants().values()):
        time.sleep(0.05)
    assert not any(marker in c for c in descendants().values())
