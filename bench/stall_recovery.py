"""How fast does a node catch up after it stalls (a GC pause, a starved core, a debugger)?

    python bench/stall_recovery.py [--rounds 5] [--stall 1.5]

Starts rpm_sim, rpm_observer and umd_localizer as processes, and a probe (this process) that
takes every ``umd/pose_estimate``. ROUNDS times it freezes the localizer with SIGSTOP for
``--stall`` seconds and resumes it with SIGCONT, then reports per round:

* ``caught up``: seconds from the SIGCONT until the first estimate whose age at the probe
  (receipt minus its stamp) is below 20 ms again;
* ``lost``: the samples of the stall window that never got an estimate.

While a process is frozen, its UDP receive buffers overflow and datagrams are dropped; a
reliable reader then holds every later sample until the writer repairs the hole or declares
it gone (a 500 Hz writer piggybacks heartbeats on its data; the periodic one is every 3 s by
Fast DDS's default). Run it in a private network namespace, e.g.::

    unshare -n sh -c 'ip link set lo up; export ROS_DOMAIN_ID=74 \\
      ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; .venv/bin/python bench/stall_recovery.py'

``FASTRTPS_DEFAULT_PROFILES_FILE=...`` compares other DDS settings. The figures depend on the
machine's load. Not a test.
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
CAUGHT_UP_AGE = 0.020     #: s, an estimate this fresh means the backlog is gone


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--rounds', type=int, default=5)
    ap.add_argument('--stall', type=float, default=1.5, help='seconds the localizer is frozen')
    a = ap.parse_args()

    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.experimental.events_executor import EventsExecutor

    from msg_defs.dds import use_dds_profile
    from msg_defs.ros_io import SUB_QOS

    use_dds_profile()
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    procs = {n: subprocess.Popen([str(BIN / n)], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL, env=env)
             for n in ('rpm_sim', 'rpm_observer', 'umd_localizer')}
    rclpy.init()
    node = rclpy.create_node('stall_probe')
    got: list[tuple[float, float]] = []          # (receipt s, stamp s), both wall clock

    def on_est(m: PoseWithCovarianceStamped) -> None:
        got.append((time.time(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec))
    node.create_subscription(PoseWithCovarianceStamped, 'umd/pose_estimate', on_est, SUB_QOS)
    ex = EventsExecutor()
    ex.add_node(node)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    try:
        spin(8.0)
        if len(got) < 100:
            print(f'no estimates ({len(got)}) after 8 s')
            return 1
        rate = (len(got) - 1) / (got[-1][1] - got[0][1])
        print(f'estimates at {rate:.0f} Hz; the localizer frozen {a.stall:.1f} s per round '
              f'(profile {os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")})')
        for k in range(a.rounds):
            n0 = len(got)
            t_stop = time.time()
            procs['umd_localizer'].send_signal(signal.SIGSTOP)
            spin(a.stall)
            t_cont = time.time()
            procs['umd_localizer'].send_signal(signal.SIGCONT)
            spin(6.0)
            new = got[n0:]
            fresh = [r for r, s in new if r > t_cont and r - s < CAUGHT_UP_AGE]
            caught = fresh[0] - t_cont if fresh else float('inf')
            window = [s for _, s in new if t_stop <= s <= t_cont]
            lost = max(0, round((t_cont - t_stop) * rate) - len(window))
            print(f'  round {k + 1}: caught up {caught:.2f} s after the SIGCONT; '
                  f'{len(window)} estimates of the stall window, {lost} samples lost')
            spin(1.0)
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGCONT)
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
