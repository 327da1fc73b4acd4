"""Test hosts: network namespaces joined by a veth pair, in a private test subnet.

:class:`Hosts` creates ``ip netns`` namespaces named after the test process, joins the first
to each other one by a veth pair with addresses ``10.213.<k>.1/24`` and ``10.213.<k>.2/24``
(the subnet exists only inside those namespaces: nothing else is addressed), starts processes
inside them (``ip netns exec``) and removes everything in :meth:`Hosts.close`: every process it
started (SIGINT, then SIGKILL), then whatever else still runs in the namespaces
(``ip netns pids``), then the namespaces (which deletes the veth ends). Needs root and
``ip netns``; :func:`netns_unavailable` says why not, for a skip.

Processes inside get DDS settings for a real network: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``
plus ``ROS_STATIC_PEERS`` = the other host's address, and the project's UDPv4-only Fast DDS
profile (no shared memory, which the namespaces of one machine would otherwise use;
``UMD_HOSTS_PROFILE=default`` gives them the project's default profile instead). That is
allowed only because these namespaces exist for the test alone.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from msg_defs.dds import profile_path

__all__ = ['Hosts', 'netns_unavailable']

BIN = Path(sys.executable).parent


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check,
                          timeout=20)


def netns_unavailable() -> str | None:
    """None when ``ip netns`` works here; else the reason (for pytest.skip)."""
    if os.geteuid() != 0:
        return 'ip netns needs root'
    name = f'umdprobe{os.getpid()}'
    try:
        r = _ip('netns', 'add', name, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f'ip netns is not available: {exc}'
    if r.returncode != 0:
        return f'ip netns add failed: {r.stderr.strip()}'
    _ip('netns', 'del', name, check=False)
    return None


class Hosts:
    """Namespaces ``names[0]`` (hub) and ``names[1:]``, each joined to the hub by a veth."""

    def __init__(self, names: Sequence[str], logdir: Path, *, subnet: int = 213) -> None:
        tag = os.getpid() % 100000
        self.names = list(names)
        self.ns = {n: f'umd{n[:4]}{tag}' for n in names}
        self.logdir = logdir
        self.addr: dict[str, str] = {}
        self.links: dict[str, tuple[str, str]] = {}     #: host -> (its veth, hub's veth)
        self.procs: list[tuple[str, subprocess.Popen[bytes]]] = []
        self.subnet = subnet
        self._made: list[str] = []

    # ------------------------------------------------------------------ set-up
    def up(self) -> Hosts:
        hub = self.names[0]
        for n in self.names:
            _ip('netns', 'add', self.ns[n])
            self._made.append(self.ns[n])
            _ip('-n', self.ns[n], 'link', 'set', 'lo', 'up')
        for k, n in enumerate(self.names[1:]):
            a, b = f'vu{k}h{os.getpid() % 10000}', f'vu{k}p{os.getpid() % 10000}'
            _ip('link', 'add', a, 'type', 'veth', 'peer', 'name', b)
            _ip('link', 'set', a, 'netns', self.ns[hub])
            _ip('link', 'set', b, 'netns', self.ns[n])
            net = f'10.{self.subnet}.{k}'
            self.addr.setdefault(hub, f'{net}.1')
            self.addr[n] = f'{net}.2'
            for host, dev, ip in ((hub, a, f'{net}.1'), (n, b, f'{net}.2')):
                _ip('-n', self.ns[host], 'addr', 'add', f'{ip}/24', 'dev', dev)
                _ip('-n', self.ns[host], 'link', 'set', dev, 'up')
                # SPDP multicast (239.255.0.1) goes out on the veth, not nowhere
                _ip('-n', self.ns[host], 'route', 'add', '224.0.0.0/4', 'dev', dev)
            self.links[n] = (b, a)
        return self

    def env(self, host: str, **extra: str) -> dict[str, str]:
        """The environment of a process on ``host``: its DDS settings for a real network."""
        env = dict(os.environ)
        # UMD_HOSTS_PROFILE=default tries the project's default profile instead (its topics go
        # over UDP too, but discovery may use the shared memory the namespaces share)
        profile = str(profile_path(os.environ.get('UMD_HOSTS_PROFILE') or 'udp'))
        peers = [ip for h, ip in self.addr.items() if h != host]
        env.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                    'ROS_STATIC_PEERS': ';'.join(peers),
                    'FASTRTPS_DEFAULT_PROFILES_FILE': profile,
                    'FASTDDS_DEFAULT_PROFILES_FILE': profile,
                    'PYTHONUNBUFFERED': '1'})
        env.update(extra)
        return env

    def start(self, host: str, argv: Sequence[str], *, name: str,
              env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        """Start ``argv`` (an entry point name is looked up next to this Python) on ``host``."""
        exe = BIN / argv[0]
        cmd = [str(exe) if exe.exists() else argv[0], *argv[1:]]
        log = open(self.logdir / f'{name}.log', 'wb')  # noqa: SIM115
        p = subprocess.Popen(['ip', 'netns', 'exec', self.ns[host], *cmd], stdout=log,
                             stderr=subprocess.STDOUT, env=env or self.env(host))
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        return (self.logdir / f'{name}.log').read_text(errors='replace')

    # ------------------------------------------------------------------ the link
    def set_link(self, host: str, up: bool) -> None:
        """Take ``host``'s veth end down or up (the pair loses carrier on both ends)."""
        dev = self.links[host][0]
        _ip('-n', self.ns[host], 'link', 'set', dev, 'up' if up else 'down')
        if up:   # the route goes with the link
            _ip('-n', self.ns[host], 'route', 'replace', '224.0.0.0/4', 'dev', dev)

    def tx_bytes(self, host: str) -> int:
        dev = self.links[host][0]
        text = _ip('-n', self.ns[host], '-s', 'link', 'show', dev).stdout.split('\n')
        i = next(k for k, ln in enumerate(text) if ln.strip().startswith('TX:'))
        return int(text[i + 1].split()[0])

    # ------------------------------------------------------------------ tear-down
    def stop(self, p: subprocess.Popen[bytes], sig: int = signal.SIGINT,
             timeout: float = 10.0) -> int | None:
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def close(self) -> None:
        """Stop everything and delete the namespaces; safe to call twice, never raises."""
        for _, p in reversed(self.procs):
            try:
                self.stop(p)
            except Exception:  # noqa: BLE001 - tear-down goes on
                pass
        for ns in self._made:
            pids = _ip('netns', 'pids', ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (OSError, ValueError):
                    pass
            if pids:
                time.sleep(0.2)
            _ip('netns', 'del', ns, check=False)
        self._made.clear()
