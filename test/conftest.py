"""Shared fixtures: an isolated ROS environment and helpers that start real node processes.

Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID that parallel
test runs do not share (derived from the pytest process id unless UMD_TEST_DOMAIN_ID is set).
``make test`` additionally runs the whole suite inside a private network namespace.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

from msg_defs.dds import use_dds_profile

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: Every test is in exactly one layer (pytest -m unit / physics / graph).
LAYERS = ('unit', 'physics', 'graph')


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    wrong = [i.nodeid for i in items
             if sum(i.get_closest_marker(m) is not None for m in LAYERS) != 1]
    if wrong:
        msg = f'tests must carry exactly one of the markers {LAYERS}: {wrong[:5]}'
        raise pytest.UsageError(msg)


def _domain_id() -> int:
    if 'UMD_TEST_DOMAIN_ID' in os.environ:
        return int(os.environ['UMD_TEST_DOMAIN_ID'])
    return 1 + os.getpid() % 100   # 1..100; domains > 101 collide with ports on Linux


DOMAIN_ID = _domain_id()
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(DOMAIN_ID)
os.environ.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '1')
use_dds_profile()      # the project's Fast DDS profile, as every entry point uses it


def _set_child_subreaper() -> None:
    """Make this process the reaper of its orphaned descendants (Linux prctl
    PR_SET_CHILD_SUBREAPER), so that a grandchild whose parent died is still found by
    :func:`descendants` instead of escaping to init."""
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)
    except (OSError, AttributeError):   # not Linux: descendants() sees what it can
        pass


_set_child_subreaper()


def descendants() -> dict[tuple[int, str], str]:
    """This process's live descendants, {(pid, start time): command line}, from /proc
    (zombies are dead and left out)."""
    kids: dict[int, list[tuple[int, str]]] = {}
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            with open(f'/proc/{d}/stat') as f:
                rest = f.read().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        if rest[0] != 'Z':
            kids.setdefault(int(rest[1]), []).append((int(d), rest[19]))
    out: dict[tuple[int, str], str] = {}
    todo = [os.getpid()]
    while todo:
        for pid, start in kids.get(todo.pop(), []):
            try:
                with open(f'/proc/{pid}/cmdline', 'rb') as f:
                    cmd = f.read().replace(b'\0', b' ').decode(errors='replace').strip()
            except OSError:
                continue
            out[(pid, start)] = cmd
            todo.append(pid)
    return out


@pytest.fixture(autouse=True)
def no_process_outlives_its_test() -> Iterator[None]:
    """A test that leaves a process running fails, and the process is killed: a node left
    over from one graph test would publish into the next one's graph (one domain per run)."""
    before = set(descendants())
    yield
    left = {k: v for k, v in descendants().items() if k not in before}
    end = time.monotonic() + 3.0            # processes that are on their way out
    while left and time.monotonic() < end:
        time.sleep(0.1)
        now = descendants()
        left = {k: v for k, v in left.items() if k in now}
    for (pid, _), _cmd in left.items():
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    if left:
        pytest.fail(f'processes outlived the test (killed now): {sorted(left.values())}')


def require_tool(reason: str) -> None:
    """A tool the test needs is missing: fail with the reason. ``make test`` installs every
    tool the suite needs (``make venv``, requirements-dev.txt, test/npm), so a missing one is a
    broken set-up, never a reason for the test to stop running silently."""
    pytest.fail(f'{reason} (make test installs every tool the suite needs)')


def ros_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(DOMAIN_ID)
    env['PYTHONUNBUFFERED'] = '1'
    env.update(extra)
    return env


class Procs:
    """Starts entry points as OS processes and stops them all at teardown (SIGINT, then kill)."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(self, exe: str, *args: str, name: str | None = None,
              env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        name = name or exe
        log = open(self.logdir / f'{name}.log', 'wb')  # noqa: SIM115
        path = BIN / exe
        cmd = [str(path)] if path.exists() else [exe]
        p = subprocess.Popen([*cmd, *args], stdout=log, stderr=subprocess.STDOUT,
                             env=env or ros_env(), cwd=str(REPO))
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        return (self.logdir / f'{name}.log').read_text(errors='replace')

    def stop(self, p: subprocess.Popen[bytes], sig: int = signal.SIGINT,
             timeout: float = 10.0) -> int:
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def stop_all(self) -> None:
        for _, p in reversed(self.procs):
            self.stop(p)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    pr = Procs(tmp_path)
    yield pr
    pr.stop_all()


@pytest.fixture
def rclpy_node(request: pytest.FixtureRequest) -> Iterator[object]:
    """A node on a private rclpy Context, for tests that listen or inject messages."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f'test_probe_{os.getpid()}', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    node.executor_for_test = ex  # type: ignore[attr-defined]
    try:
        yield node
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def spin_for(node: object, seconds: float, until: object = None) -> bool:
    """Spin the probe node's executor for ``seconds`` or until ``until()`` is true."""
    ex = node.executor_for_test  # type: ignore[attr-defined]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
        if until is not None and until():  # type: ignore[operator]
            return True
    return until is None


def call_service(node: object, srv_type: type, name: str, req: object,
                 timeout: float = 20.0, attempts: int = 4) -> object:
    """Call service ``name`` from the probe node and return its response.

    A request sent as soon as the server is discovered can be lost: the client's request writer
    can match before the server's response writer has matched the client's reader, and
    ``wait_for_service`` only sees the first. So wait for the service, let discovery settle
    briefly, and re-send a request (every call here is idempotent) that got no answer in
    ``timeout / attempts`` s."""
    cli = node.create_client(srv_type, name)  # type: ignore[attr-defined]
    try:
        assert spin_for(node, timeout, until=cli.service_is_ready), f'{name}: no service'
        spin_for(node, 0.3)
        for _ in range(attempts):
            fut = cli.call_async(req)
            if spin_for(node, timeout / attempts, until=fut.done):
                return fut.result()
            cli.remove_pending_request(fut)
        raise AssertionError(f'{name}: no response to {attempts} requests in {timeout} s')
    finally:
        node.destroy_client(cli)  # type: ignore[attr-defined]


def resolved_speed(stamps_s: object, theta: object, window_s: float = 0.05) -> float:
    """The largest |mean speed| over any ``window_s`` of a joint's (stamp, position) samples.

    A driver's velocity is the difference of two encoder counts over one sample, so a magnet at
    rest that dithers by one count (2 pi / 2000 rad at 500 Hz) reports 1.57 rad/s on that
    sample. Whether the magnet stopped is read from the position over a window instead.
    """
    import numpy as np
    t, th = np.asarray(stamps_s, float), np.asarray(theta, float)
    if t.size < 2:
        raise ValueError('need at least two samples')
    j = np.searchsorted(t, t + window_s)
    ok = j < t.size
    if not ok.any():
        raise ValueError(f'the samples span less than {window_s} s')
    i = np.nonzero(ok)[0]
    return float(np.max(np.abs(th[j[ok]] - th[i]) / (t[j[ok]] - t[i])))
