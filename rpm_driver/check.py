"""``umd_driver_check``: a conformance checker a user points at a live motor driver.

It listens to the driver's joint states for ``--duration`` seconds (10 by default), reads the
QoS of the topic's publishers and subscribers from the ROS graph, and prints a pass/fail report
with the measured figures (see :mod:`rpm_driver.conformance`). Exit code 0 on a pass, 1 on a fail,
so scripts and CI can use it::

    umd_driver_check                                   # rpm/joint_states, 10 s, 500 Hz
    umd_driver_check --topic /odrive/joint_states --rate 1000 --duration 5
    umd_driver_check --command-velocity 6.0            # spins the motor at 6 rad/s meanwhile
    umd_driver_check --json report.json -- --ros-args -r __ns:=/left

The checker subscribes best effort, so it also hears a best-effort driver (and then fails its
QoS). ``--command-velocity`` publishes a constant ``rpm/velocity_command`` during the run so the
velocity and unit checks have motion to work with; it moves the motor, so only use it with the
magnet free to turn, and it sends 0 at the end.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rpm_driver.conformance import CheckConfig, CommandSample, EndpointQos, RawSample, Report, \
    analyse
from msg_defs.convert import stamp_to_ns, velocity_command_msg
from msg_defs.dds import use_dds_profile
from msg_defs.ros_io import PUB_QOS
from msg_defs.topics import JOINT_NAME, JOINT_STATES, VELOCITY_COMMAND

__all__ = ['DriverChecker', 'endpoint_facts', 'parse_args', 'main']

_LISTEN_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=2000)


def _policy(p: Any) -> str:
    name = getattr(p, 'name', str(p)).lower()
    return name if name in ('reliable', 'best_effort', 'volatile', 'transient_local',
                            'keep_last', 'keep_all') else 'unknown'


def endpoint_facts(infos: Sequence[Any], *, exclude: str = '') -> list[EndpointQos]:
    """rclpy TopicEndpointInfo list -> plain :class:`EndpointQos` facts."""
    out = []
    for i in infos:
        ns = i.node_namespace.rstrip('/')
        node = f'{ns}/{i.node_name}'
        if exclude and node == exclude:
            continue
        q = i.qos_profile
        out.append(EndpointQos(node=node, topic_type=i.topic_type,
                               reliability=_policy(q.reliability),
                               durability=_policy(q.durability), history=_policy(q.history),
                               depth=int(q.depth)))
    return out


class DriverChecker(Node):
    """Records joint states and velocity commands; optionally publishes a constant command."""

    def __init__(self, topic: str, command_topic: str, command_velocity: float | None,
                 **kwargs: Any) -> None:
        super().__init__('umd_driver_check', **kwargs)
        self.topic = topic
        self.samples: list[RawSample] = []
        self.commands: list[CommandSample] = []
        self.recording = False
        self.command_velocity = command_velocity
        self.create_subscription(JointState, topic, self._on_js, _LISTEN_QOS)
        self.create_subscription(Float64MultiArray, command_topic, self._on_cmd, _LISTEN_QOS)
        self._cmd_pub = (self.create_publisher(Float64MultiArray, command_topic, PUB_QOS)
                         if command_velocity is not None else None)
        if self._cmd_pub is not None:
            self.create_timer(0.02, self._send)

    def _now(self) -> int:
        return time.time_ns()

    def _on_js(self, msg: JointState) -> None:
        if not self.recording:
            return
        self.samples.append(RawSample(
            recv_ns=self._now(), stamp_ns=stamp_to_ns(msg.header.stamp), names=tuple(msg.name),
            position=tuple(msg.position), velocity=tuple(msg.velocity),
            effort=tuple(msg.effort)))

    def _on_cmd(self, msg: Float64MultiArray) -> None:
        if self.recording and len(msg.data) == 1:
            self.commands.append(CommandSample(self._now(), float(msg.data[0])))

    def _send(self) -> None:
        if self._cmd_pub is not None and self.recording and self.command_velocity is not None:
            self._cmd_pub.publish(velocity_command_msg(self.command_velocity))

    def stop_motor(self) -> None:
        if self._cmd_pub is not None:
            for _ in range(5):
                self._cmd_pub.publish(velocity_command_msg(0.0))

    def qos_facts(self) -> tuple[list[EndpointQos], list[EndpointQos]]:
        me = f'{self.get_namespace().rstrip("/")}/{self.get_name()}'
        pubs = endpoint_facts(self.get_publishers_info_by_topic(self.topic), exclude=me)
        subs = endpoint_facts(self.get_subscriptions_info_by_topic(self.topic), exclude=me)
        return pubs, subs


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='umd_driver_check', description=__doc__.split('\n')[0])
    ap.add_argument('--topic', default=JOINT_STATES, help='joint-state topic (%(default)s)')
    ap.add_argument('--duration', type=float, default=10.0, help='seconds to listen')
    ap.add_argument('--wait', type=float, default=10.0,
                    help='seconds to wait for a publisher before listening')
    ap.add_argument('--rate', type=float, default=500.0,
                    help="expected sample rate, the driver's sample_rate (Hz)")
    ap.add_argument('--rate-tolerance', type=float, default=0.1, help='relative')
    ap.add_argument('--max-jitter', type=float, default=0.5,
                    help='allowed std of the stamp intervals, as a fraction of the period')
    ap.add_argument('--max-effort', type=float, default=2.0, help='plausible |effort| (N*m)')
    ap.add_argument('--joint-name', default=JOINT_NAME)
    ap.add_argument('--command-topic', default=VELOCITY_COMMAND)
    ap.add_argument('--command-velocity', type=float, default=None,
                    help='publish this constant velocity command (rad/s) while listening; '
                    'MOVES THE MOTOR')
    ap.add_argument('--settle', type=float, default=0.0,
                    help='seconds to run the command before recording starts')
    ap.add_argument('--strict', action='store_true', help='warnings fail too')
    ap.add_argument('--json', default=None, help='also write the report as JSON to this path')
    a = ap.parse_args(list(argv))
    if a.duration <= 0 or a.rate <= 0:
        ap.error('--duration and --rate must be > 0')
    return a


def report_json(rep: Report, strict: bool) -> dict[str, Any]:
    return {'topic': rep.topic, 'duration': rep.duration, 'passed': rep.passed(strict=strict),
            'checks': [{'name': c.name, 'status': c.status, 'detail': c.detail,
                        'figures': c.figures} for c in rep.checks]}


def run_check(args: argparse.Namespace, ros_args: list[str] | None) -> Report:
    """Start rclpy, listen, analyse; returns the report."""
    ctx = rclpy.Context()
    use_dds_profile()
    rclpy.init(args=ros_args, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    node = None
    try:
        node = DriverChecker(args.topic, args.command_topic, args.command_velocity, context=ctx)
        ex.add_node(node)
        end = time.monotonic() + args.wait
        while time.monotonic() < end and node.count_publishers(args.topic) == 0:
            ex.spin_once(timeout_sec=0.05)
        pubs_start, _ = node.qos_facts()
        node.recording = args.command_velocity is not None   # the command runs while settling
        settle_end = time.monotonic() + args.settle
        while time.monotonic() < settle_end:
            ex.spin_once(timeout_sec=0.01)
        node.samples.clear()
        node.commands.clear()
        if args.command_velocity is not None:
            node.commands.append(CommandSample(time.time_ns(), args.command_velocity))
        node.recording = True
        t0 = time.monotonic()
        end = t0 + args.duration
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        node.recording = False
        listened = time.monotonic() - t0
        pubs, subs = node.qos_facts()
        node.stop_motor()
        if not pubs:
            pubs = pubs_start
        cfg = CheckConfig(joint_name=args.joint_name, expected_rate=args.rate,
                          rate_tolerance=args.rate_tolerance, max_jitter=args.max_jitter,
                          max_effort=args.max_effort)
        return analyse(node.samples, topic=node.resolve_topic_name(args.topic),
                       duration=listened, config=cfg, commands=node.commands,
                       publishers=pubs, subscribers=subs)
    finally:
        ex.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    args = parse_args(remove_ros_args(argv)[1:])
    try:
        rep = run_check(args, argv)
    except (KeyboardInterrupt, ExternalShutdownException):
        sys.exit(130)
    print(rep.format(strict=args.strict), flush=True)
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(report_json(rep, args.strict), fh, indent=2)
    sys.exit(0 if rep.passed(strict=args.strict) else 1)
