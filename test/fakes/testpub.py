"""``python test/fakes/testpub.py``: a paced contract JointState publisher for tests and benches.

Publishes ``--count`` samples at ``--rate`` Hz on ``rpm/joint_states`` (reliable, keep-last
100, the contract QoS), with stamps ``--t0 + k/rate`` and a deterministic signal, after waiting
up to ``--wait`` s for ``--subscribers`` matched subscriptions. Prints ``published N`` at the
end. Not an entry point; the recorder tests and ``test/bench_bag_record.py`` use it.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException

from msg_defs.convert import joint_state
from msg_defs.ros_io import PUB_QOS
from msg_defs.topics import JOINT_STATES

from sensor_msgs.msg import JointState

__all__ = ['main', 'sample']


def sample(k: int, rate: float) -> tuple[float, float, float]:
    """Deterministic (theta rad, omega rad/s, effort N*m) of sample ``k``."""
    t = k / rate
    return 2.0 * t + 0.1 * math.sin(3.0 * t), 2.0 + 0.3 * math.cos(3.0 * t), 1e-3 * math.sin(t)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog='node_testpub')
    ap.add_argument('--rate', type=float, default=500.0)
    ap.add_argument('--count', type=int, default=1000)
    ap.add_argument('--t0', type=float, default=1000.0, help='stamp of sample 0, s')
    ap.add_argument('--subscribers', type=int, default=1)
    ap.add_argument('--wait', type=float, default=10.0)
    ap.add_argument('--wait-for-node', default=None,
                    help='also wait until a node of this name subscribes to the topic')
    args = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('umd_testpub')
    pub = node.create_publisher(JointState, JOINT_STATES, PUB_QOS)
    n = 0
    try:
        end = time.monotonic() + args.wait
        def ready() -> bool:
            if pub.get_subscription_count() < args.subscribers:
                return False
            if args.wait_for_node is None:
                return True
            infos = node.get_subscriptions_info_by_topic(pub.topic_name)
            return any(i.node_name == args.wait_for_node for i in infos)

        while not ready() and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.2)
        start = time.monotonic()
        t0_ns = int(args.t0 * 1e9)
        for k in range(args.count):
            target = start + k / args.rate
            delay = target - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            th, w, tau = sample(k, args.rate)
            pub.publish(joint_state(t0_ns + round(k * 1e9 / args.rate), th, w, tau))
            n += 1
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
        lag = time.monotonic() - start - (args.count - 1) / args.rate
        print(f'published {n} late_by_s {lag:.3f}', flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        print(f'published {n} (interrupted)', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv[1:])
