"""``umd_bag_record``: record topics into a rosbag2 bag (MCAP, metadata v9).

Subscriptions are generic and raw: the serialized CDR bytes the middleware delivers are written
into the bag unchanged (no deserialisation, no re-serialisation). The log time of a message is
the wall time at which the executor hands it over (``ros2 bag record`` uses the receive time),
or the node's ROS time with ``--ros-args -p use_sim_time:=true``.

Guarantees: reliable, keep-last 10000 subscriptions (no loss at 1 kHz while the process keeps
up); the pending chunk is flushed every ``--chunk-seconds`` (0.5 s), so after a SIGKILL at most
that much plus what was still queued is lost and ``--salvage`` recovers the rest; SIGINT and
SIGTERM finalise the bag (summary, footer, ``metadata.yaml``).
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msg_defs.dds import use_dds_profile
from msg_defs.errors import BagError
from msg_defs.ros_io import DEFAULT_EXECUTOR, EXECUTORS, make_executor
from msg_defs.topics import TOPIC_TYPES

from bags.reader import norm_topic
from bags.writer import DEFAULT_CHUNK_SECONDS, BagWriter, make_qos

__all__ = ['Recorder', 'main', 'qos_to_rosbags']

#: Reader history depth: 10 s at 1 kHz.
RECORD_DEPTH = 10000


def qos_to_rosbags(q: Any) -> Any:
    """rclpy ``QoSProfile`` -> rosbags ``Qos`` (as stored in ``offered_qos_profiles``)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def t(d: Any) -> Any:
        ns = int(d.nanoseconds)
        if ns <= 0 or ns >= 2**62:
            return QosTime(2147483647, 4294967295)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    def enum(cls: Any, v: Any) -> Any:
        try:
            return cls[v.name]
        except (KeyError, AttributeError):
            return cls.UNKNOWN

    return Qos(history=enum(QosHistory, q.history), depth=int(q.depth),
               reliability=enum(QosReliability, q.reliability),
               durability=enum(QosDurability, q.durability), deadline=t(q.deadline),
               lifespan=t(q.lifespan), liveliness=enum(QosLiveliness, q.liveliness),
               liveliness_lease_duration=t(q.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def _msg_class(msgtype: str) -> Any:
    pkg, _, name = msgtype.rpartition('/')
    return getattr(importlib.import_module(pkg.replace('/', '.')), name)


class Recorder(Node):
    """Subscribes raw to the requested topics and writes every message to a :class:`BagWriter`.

    Parameters
    ----------
    writer : BagWriter
        Open output.
    topics : list of str
        Topic names (relative names resolve in the node's namespace). Contract topics are
        subscribed at once with their contract type; others as soon as discovery shows them.
    record_all : bool
        Also subscribe to every topic that appears in the graph.
    """

    def __init__(self, writer: BagWriter, topics: list[str], *, record_all: bool) -> None:
        super().__init__('umd_bag_recorder')
        self.writer = writer
        self.record_all = record_all
        self._pending = list(dict.fromkeys(topics))
        self._subs: dict[str, Any] = {}       # resolved name -> subscription
        self._types: dict[str, str] = {}
        self._handles: dict[str, Any] = {}
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self._flush, clock=steady)
        self.create_timer(0.5, self._discover, clock=steady)
        self._discover()

    # -- subscriptions ------------------------------------------------------------------------
    def _resolve(self, name: str) -> str:
        return self.resolve_topic_name(name)

    def _subscribe(self, name: str, msgtype: str, *, reliable: bool = True,
                   transient_local: bool = False) -> bool:
        resolved = self._resolve(name)
        if resolved in self._subs:
            return True
        try:
            cls = _msg_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f'not recording {resolved}: message type {msgtype} is '
                                      f'not installed')
            return False
        if msgtype not in self.writer.typestore.fielddefs:
            self.get_logger().warning(f'not recording {resolved}: no message definition for '
                                      f'{msgtype} in the Jazzy typestore')
            return False
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                         reliability=(ReliabilityPolicy.RELIABLE if reliable
                                      else ReliabilityPolicy.BEST_EFFORT),
                         durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                                     else DurabilityPolicy.VOLATILE))
        sub = self.create_subscription(cls, name, lambda data, r=resolved:
                                       self._on_msg(r, data), qos, raw=True)
        self._subs[resolved] = sub
        self._types[resolved] = msgtype
        return True

    def _discover(self) -> None:
        graph = dict(self.get_topic_names_and_types())
        still: list[str] = []
        for name in self._pending:
            contract = TOPIC_TYPES.get(name) or TOPIC_TYPES.get(norm_topic(name))
            resolved = self._resolve(name)
            if contract is not None:
                self._subscribe(name, contract)
            elif resolved in graph:
                self._subscribe_discovered(resolved, graph[resolved])
            else:
                still.append(name)
        self._pending = still
        if self.record_all:
            for name, types in graph.items():
                if name not in self._subs:
                    self._subscribe_discovered(name, types)

    def _subscribe_discovered(self, name: str, types: list[str]) -> None:
        if len(types) != 1:
            self.get_logger().warning(f'not recording {name}: it has several types {types}')
            self._subs[name] = None
            return
        infos = self.get_publishers_info_by_topic(name)
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                      for i in infos)
        if not self._subscribe(name, types[0], reliable=reliable, transient_local=latched):
            self._subs[name] = None

    # -- data ---------------------------------------------------------------------------------
    def _on_msg(self, topic: str, data: bytes) -> None:
        # (rclpy's EventsExecutor cannot pass MessageInfo with raw data, so the log time is
        # taken here, when the executor hands the message over.)
        t = self.get_clock().now().nanoseconds if self.sim_time else time.time_ns()
        h = self._handles.get(topic)
        if h is None:
            h = self._add_topic(topic)
        self.writer.write(h, t, data)

    def _add_topic(self, topic: str) -> Any:
        try:
            qos = [qos_to_rosbags(i.qos_profile)
                   for i in self.get_publishers_info_by_topic(topic)]
        except Exception:  # noqa: BLE001 - after shutdown the graph can no longer be queried
            qos = []
        if not qos:
            qos = [make_qos()]
        h = self.writer.add_topic(topic, self._types[topic], qos=qos)
        self._handles[topic] = h
        return h

    def _flush(self) -> None:
        self.writer.maybe_flush()

    def finish(self) -> None:
        """Register subscribed topics that got no messages, so the bag lists them too."""
        for topic, sub in self._subs.items():
            if sub is not None and topic not in self._handles:
                self._add_topic(topic)
        if self._pending:
            print(f'umd_bag_record: warning: requested topic(s) {self._pending} never appeared '
                  f'in the graph (type unknown), so they are not in the bag', file=sys.stderr)


def _parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog='umd_bag_record',
        description='Record topics into a rosbag2 bag directory with MCAP storage. By default '
                    'all contract topics are recorded. Stop with Ctrl-C or SIGTERM.')
    ap.add_argument('out', help='bag directory to create')
    ap.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                    help='topics to record (default: every contract topic)')
    ap.add_argument('--all', action='store_true', help='also record every discovered topic')
    ap.add_argument('--overwrite', '--force', action='store_true',
                    help='replace an existing bag directory')
    ap.add_argument('--chunk-seconds', type=float, default=DEFAULT_CHUNK_SECONDS,
                    help='flush a chunk at least this often (s); bounds the loss on a crash')
    ap.add_argument('--compress', action='store_true', help='zstd-compress chunks')
    ap.add_argument('--duration', type=float, default=None,
                    help='stop and finalise after this many seconds')
    # rclpy's EventsExecutor costs ~3x less CPU per message than the SingleThreadedExecutor; a
    # recorder that falls behind by more than the publishers' history (100 samples = 0.2 s at
    # 500 Hz) loses messages even over reliable QoS.
    ap.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                    help='rclpy executor (default: %(default)s)')
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    # Split at --ros-args by hand: rclpy's remove_ros_args would also strip our own
    # 'from:=to' items (it takes them for legacy remaps).
    cut = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    args = _parse(argv[1:cut])
    argv = [argv[0], *argv[cut:]]
    topics = args.topics if args.topics is not None else list(TOPIC_TYPES)
    try:
        writer = BagWriter(args.out, overwrite=args.overwrite, chunk_seconds=args.chunk_seconds,
                           compress=args.compress)
    except BagError as exc:
        print(f'umd_bag_record: error: {exc}', file=sys.stderr)
        sys.exit(2)
    use_dds_profile()
    rclpy.init(args=argv)
    node: Recorder | None = None
    code = 0
    try:
        node = Recorder(writer, topics, record_all=args.all)
        ex = make_executor(args.executor)
        ex.add_node(node)
        print(f'umd_bag_record: recording {len(node._subs)} topics to {args.out} '
              f'(chunks every {args.chunk_seconds} s); Ctrl-C to stop', file=sys.stderr,
              flush=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        while rclpy.ok() and (end is None or time.monotonic() < end):
            ex.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:
        print(f'umd_bag_record: error: {exc}', file=sys.stderr)
        code = 2
    except Exception:  # noqa: BLE001 - RCLError when a signal lands while rclpy starts up
        if rclpy.ok():
            raise
    finally:
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if node is not None:
                node.finish()
            writer.close()
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
            for s, h in old.items():
                signal.signal(s, h)
    counts = ', '.join(f'{k}: {v}' for k, v in writer.counts.items())
    print(f'umd_bag_record: wrote {writer.message_count} messages to {args.out} ({counts})',
          file=sys.stderr, flush=True)
    sys.exit(code)
