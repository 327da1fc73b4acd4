"""Does a publisher's own thread stall when a subscriber (re)starts? Isolates the shared-memory
health check in the send path (docs/deployment.md, section 3).

    python bench/publisher_stall.py [--rounds 10]

A publisher process sends a sensor_msgs/JointState at 500 Hz from a timer and records the
longest gap between its timer callbacks; a subscriber process is started, receives for 2 s,
and is SIGKILLed, ROUNDS times. Prints the publisher's longest timer gap per round, once with
``RMW_FASTRTPS_PUBLICATION_MODE=SYNCHRONOUS`` and once ``ASYNCHRONOUS``. Run it in a private
network namespace with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of
its own. Figures depend on the machine's load. Not a test.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

PUB = r'''
import sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from msg_defs.dds import use_dds_profile
use_dds_profile()
rclpy.init()
n = rclpy.create_node('stall_pub')
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
pub = n.create_publisher(JointState, 'stall_probe', qos)
last = [time.monotonic()]; worst = [0.0]
def tick():
    now = time.monotonic(); worst[0] = max(worst[0], now - last[0]); last[0] = now
    m = JointState(); m.name = ['rpm_joint']; m.position = [now]; pub.publish(m)
def report():
    print(f'{worst[0]:.3f}', flush=True); worst[0] = 0.0
n.create_timer(0.002, tick)
import threading
def reader():
    for line in sys.stdin:
        report()
threading.Thread(target=reader, daemon=True).start()
try:
    rclpy.spin(n)
except BaseException:
    pass
'''
SUB = r'''
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from msg_defs.dds import use_dds_profile
use_dds_profile()
rclpy.init()
n = rclpy.create_node('stall_sub')
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
n.create_subscription(JointState, 'stall_probe', lambda m: None, qos)
rclpy.spin(n)
'''


def run(mode: str, rounds: int) -> list[float]:
    env = dict(os.environ, RMW_FASTRTPS_PUBLICATION_MODE=mode, PYTHONUNBUFFERED='1')
    pub = subprocess.Popen([sys.executable, '-c', PUB], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, env=env)
    assert pub.stdin is not None and pub.stdout is not None
    time.sleep(3.0)
    pub.stdin.write('\n')
    pub.stdin.flush()
    pub.stdout.readline()                       # discard the start-up round
    worst: list[float] = []
    for _ in range(rounds):
        sub = subprocess.Popen([sys.executable, '-c', SUB], env=env)
        time.sleep(2.0)
        sub.kill()
        sub.wait()
        time.sleep(1.0)
        pub.stdin.write('\n')
        pub.stdin.flush()
        worst.append(float(pub.stdout.readline()))
    pub.send_signal(signal.SIGINT)
    pub.wait(10)
    return worst


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--rounds', type=int, default=10)
    a = ap.parse_args()
    for mode in ('SYNCHRONOUS', 'ASYNCHRONOUS'):
        w = run(mode, a.rounds)
        print(f'{mode:12s} longest timer gap per round [s]: ' + ' '.join(f'{x:.3f}' for x in w)
              + f'  (max {max(w):.3f})', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
