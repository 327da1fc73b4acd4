"""How long a SIGKILLed and restarted node takes to be heard again (discovery timing).

    python bench/bench_restart.py [NODE] [ROUNDS]      # default rpm_observer 10

Starts rpm_sim, rpm_observer and umd_localizer, then ROUNDS times: SIGKILL NODE, wait 1 s,
restart it, and print, from the restart (process spawn):

* ``seen``: this probe first lists a publisher of ``rpm/disturbance_torque`` it had not seen
  before (only meaningful for rpm_observer): the restarted participant and this one have
  discovered each other;
* ``torque`` / ``est``: the first torque and estimate received after the restart.

Run it in a private network namespace with the DDS settings to compare, e.g.::

    unshare -n sh -c 'ip link set lo up; export ROS_DOMAIN_ID=73 \\
      ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST UMD_DDS_PROFILE=none; \\
      nice -n 10 .venv/bin/python bench/bench_restart.py'

(``UMD_DDS_PROFILE=none``: Fast DDS defaults; unset: the project's ``config/fastdds.xml``.)
Figures depend on the machine's load. Not a test.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped, WrenchStamped

from msg_defs.dds import use_dds_profile
from msg_defs.ros_io import SUB_QOS

BIN = Path(sys.executable).parent
NODES = ('rpm_sim', 'rpm_observer', 'umd_localizer')


def main(argv: list[str]) -> int:
    victim = argv[0] if argv else 'rpm_observer'
    rounds = int(argv[1]) if len(argv) > 1 else 10
    use_dds_profile()
    rclpy.init()
    node = rclpy.create_node('bench_restart')
    last = {'torque': 0.0, 'est': 0.0}

    def stamp(key: str):  # noqa: ANN202
        return lambda m: last.__setitem__(key, time.monotonic())
    node.create_subscription(WrenchStamped, 'rpm/disturbance_torque', stamp('torque'), SUB_QOS)
    node.create_subscription(PoseWithCovarianceStamped, 'umd/pose_estimate', stamp('est'),
                             SUB_QOS)
    quiet = subprocess.DEVNULL
    procs = {k: subprocess.Popen([str(BIN / k)], stdout=quiet, stderr=quiet) for k in NODES}

    def spin(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)

    def gids() -> set[bytes]:
        return {bytes(i.endpoint_gid) for i in
                node.get_publishers_info_by_topic('rpm/disturbance_torque')}
    try:
        spin(8.0)
        for k in range(rounds):
            p = procs[victim]
            p.send_signal(signal.SIGKILL)
            p.wait()
            spin(1.0)
            old = gids()
            t0 = time.monotonic()
            procs[victim] = subprocess.Popen([str(BIN / victim)], stdout=quiet, stderr=quiet)
            seen = None
            while time.monotonic() - t0 < 15.0:
                rclpy.spin_once(node, timeout_sec=0.01)
                if seen is None and gids() - old:
                    seen = time.monotonic() - t0
                if last['torque'] > t0 and last['est'] > t0:
                    break
            print(f'{victim} {k}: seen {seen if seen is not None else -1:.2f} s, torque '
                  f'{last["torque"] - t0:.2f} s, est {last["est"] - t0:.2f} s', flush=True)
            spin(1.5)
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
