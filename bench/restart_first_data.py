"""When does a restarted localizer get its first data, after a SIGKILLed or a cleanly stopped
predecessor? Measured inside the restarted process, so the probe's own discovery is out of it.

    python bench/restart_first_data.py [--rounds 8] [--exit kill|clean] [--wait S] [--placeholder]

Starts rpm_sim and rpm_observer, then ROUNDS times runs an instrumented ``umd_localizer`` (this
file with ``--child``) that prints, in seconds from its spawn: the end of its imports, the end
of its constructor, its first joint state, its first torque and its first estimate. It then
ends by ``--exit``: ``kill`` (SIGKILL itself, as a crashed node: its peers keep its
participant until the lease runs out) or ``clean`` (a normal shutdown, which announces the
participant's end). ``--placeholder``: after each round a bare participant starts (and lives
until the end) before the next round, so it, not the next localizer, takes the participant id
(and the ports) that the ended one freed. ``--wait``: seconds between the end of a round and
the next start (0.5 by default). Run it in a private network namespace, e.g.::

    unshare -n sh -c 'ip link set lo up; export ROS_DOMAIN_ID=73 \\
      ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; .venv/bin/python bench/restart_first_data.py'

``UMD_DDS_PROFILE=udp`` (no shared memory) or ``FASTRTPS_DEFAULT_PROFILES_FILE=...`` compare
other DDS settings. Figures depend on the machine's load. Not a test.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def child(t_spawn: float, how: str) -> None:
    import rclpy

    from msg_defs.dds import use_dds_profile
    from msg_defs.ros_io import make_executor
    from umd_localizer.node import LocalizerNode as Loc

    use_dds_profile()
    first: dict[str, float] = {}

    def mark(key: str) -> None:
        first.setdefault(key, time.time() - t_spawn)
    on_js, on_tq, handle = Loc._on_joint_state, Loc._on_torque, Loc._handle

    def js(self: Loc, m: object) -> None:
        mark('joint state')
        on_js(self, m)

    def tq(self: Loc, m: object) -> None:
        mark('torque')
        on_tq(self, m)

    def out(self: Loc, o: object) -> None:
        if getattr(o, 'p', None) is not None:
            mark('estimate')
        handle(self, o)
    Loc._on_joint_state, Loc._on_torque, Loc._handle = js, tq, out   # type: ignore[method-assign]
    t_import = time.time() - t_spawn
    rclpy.init()
    node = Loc()
    t_ctor = time.time() - t_spawn
    ex = make_executor('events')
    ex.add_node(node)
    end = time.time() + 10.0
    while time.time() < end and len(first) < 3:
        ex.spin_once(timeout_sec=0.05)
    print('imports {:.2f}  constructor {:.2f}  '.format(t_import, t_ctor) + '  '.join(
        f'{k} {first.get(k, float("nan")):.2f}' for k in ('joint state', 'torque', 'estimate')),
        flush=True)
    if how == 'kill':
        os.kill(os.getpid(), signal.SIGKILL)
    node.destroy_node()
    rclpy.try_shutdown()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--rounds', type=int, default=8)
    ap.add_argument('--exit', choices=('kill', 'clean'), default='kill')
    ap.add_argument('--wait', type=float, default=0.5,
                    help='seconds between the end of a round and the next start')
    ap.add_argument('--placeholder', action='store_true',
                    help='a bare participant takes each freed participant id')
    ap.add_argument('--child', type=float, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        child(a.child, a.exit)
        return 0
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    peers = [subprocess.Popen([str(BIN / n)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=env)
             for n in ('rpm_sim', 'rpm_observer')]
    holder = ('import time, rclpy\ntry:\n    rclpy.init(); n = rclpy.create_node("placeholder"); '
              'time.sleep(600)\nexcept KeyboardInterrupt:\n    pass')
    try:
        time.sleep(4.0)
        print(f'localizer restarts, predecessor ended by {a.exit}'
              f'{", a placeholder takes its id" if a.placeholder else ""}; seconds from spawn:')
        for _ in range(a.rounds):
            r = subprocess.run([sys.executable, __file__, '--exit', a.exit, '--child',
                                repr(time.time())], capture_output=True, text=True, env=env)
            lines = [ln for ln in r.stdout.splitlines() if ln.startswith('imports')]
            print('  ' + (lines[0] if lines else f'no report (exit {r.returncode})'))
            if a.placeholder:
                peers.append(subprocess.Popen([sys.executable, '-c', holder],
                                              stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL, env=env))
                time.sleep(0.8)
            time.sleep(a.wait)
    finally:
        for p in peers:
            p.send_signal(signal.SIGINT)
        for p in peers:
            p.wait(15)
    return 0


if __name__ == '__main__':
    sys.exit(main())
