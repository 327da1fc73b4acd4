"""``umd_bag_play BAG``: republish a bag with its original timing (scaled by ``--rate``).

Messages are published raw (the stored CDR bytes, no re-serialisation) in log-time order, at
wall time ``start + (log_time - first_log_time) / rate``. With ``--clock`` a
``rosgraph_msgs/Clock`` carrying the message's log time is published on ``/clock`` immediately
before EVERY message (not at a fixed rate), so nodes with ``use_sim_time`` always see a time
consistent with the data they are handed; a recorded ``/clock`` is then not replayed.
Before the first message the player waits until every played contract data topic (every
topic named by ``--topics``, when given) has at least ``--min-subscribers`` matched
subscriptions (up to ``--wait-timeout`` s, then it warns and starts), and at the end it waits
for reliable subscribers to acknowledge everything.

Publishers use the recorded offered QoS (reliability, durability) with keep-last depth
``max(recorded, 1000)``. Topic names are the stored ones (usually absolute); ``--remap a:=b``
renames, ``--topics`` selects.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from msg_defs.dds import use_dds_profile
from msg_defs.errors import BagError
from msg_defs.topics import CLOCK, DIAGNOSTICS

from bags.reader import Bag, TopicInfo, check_contract, norm_topic, open_bag, parse_remaps

__all__ = ['Player', 'main', 'select_topics', 'wait_set']

PLAY_DEPTH = 1000


def select_topics(bag: Bag, topics: list[str] | None, *, clock: bool) -> list[TopicInfo]:
    """The bag topics to play: all, or those named (normalised match); /clock dropped with
    ``clock``. Raises :class:`BagError` naming a requested topic that is not in the bag."""
    by_norm = {norm_topic(t.name): t for t in bag.topics.values()}
    if topics:
        missing = [t for t in topics if norm_topic(t) not in by_norm]
        if missing:
            msg = (f'{bag.path}: requested topic(s) {missing} not in the bag (it has '
                   f'{sorted(bag.topics)})')
            raise BagError(msg)
        chosen = [by_norm[norm_topic(t)] for t in topics]
    else:
        chosen = list(bag.topics.values())
    if clock:
        chosen = [t for t in chosen if norm_topic(t.name) != norm_topic(CLOCK)]
    return chosen


def _qos(t: TopicInfo) -> QoSProfile:
    reliable = True
    latched = False
    depth = PLAY_DEPTH
    for q in t.qos:
        reliable = reliable and q.reliability.name != 'BEST_EFFORT'
        latched = latched or q.durability.name == 'TRANSIENT_LOCAL'
        depth = max(depth, int(q.depth))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def wait_set(found: dict[str, TopicInfo], topics: list[str] | None) -> set[str] | None:
    """The stored topic names ``--min-subscribers`` counts: every topic named by ``--topics``,
    else only the contract's data topics in the bag (not ``/rosout``, ``/diagnostics`` or
    other topics that nobody in the graph subscribes to)."""
    if topics:
        return None
    return {t.name for c, t in found.items() if c != DIAGNOSTICS}


def _msg_class(msgtype: str) -> Any:
    pkg, _, name = msgtype.rpartition('/')
    try:
        return getattr(importlib.import_module(pkg.replace('/', '.')), name)
    except (ImportError, AttributeError) as exc:
        msg = f'message type {msgtype} is not installed, cannot publish it: {exc}'
        raise BagError(msg) from exc


class Player(Node):
    """Publishers for the chosen topics (and /clock); :meth:`play` runs one pass."""

    def __init__(self, bag: Bag, topics: list[TopicInfo], *, remaps: dict[str, str],
                 clock: bool) -> None:
        super().__init__('umd_bag_player')
        self.bag = bag
        self.topics = topics
        self.pubs: dict[str, Any] = {}
        self.out_names: dict[str, str] = {}
        for t in topics:
            name = remaps.get(norm_topic(t.name), t.name)
            self.out_names[t.name] = name
            self.pubs[t.name] = self.create_publisher(_msg_class(t.msgtype), name, _qos(t))
        self.clock_pub = (self.create_publisher(
            Clock, CLOCK, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
            if clock else None)
        self.published = 0

    def wait_for_subscribers(self, minimum: int, timeout: float,
                             only: set[str] | None = None) -> list[str]:
        """Wait until each publisher has ``minimum`` matches; return the names still short.

        ``only`` (stored topic names) limits the wait to those topics' publishers.
        """
        end = time.monotonic() + timeout
        pubs = [(self.out_names[k], p) for k, p in self.pubs.items()
                if only is None or k in only]
        if self.clock_pub is not None:
            pubs.append((CLOCK, self.clock_pub))
        while True:
            if not rclpy.ok():
                return []
            try:
                short = [n for n, p in pubs if p.get_subscription_count() < minimum]
            except Exception:  # noqa: BLE001 - RCLError once Ctrl-C has shut rclpy down
                if rclpy.ok():
                    raise
                return []
            if not short or time.monotonic() >= end:
                return short
            time.sleep(0.02)

    def play(self, rate: float, start_offset: float = 0.0) -> int:
        """One pass over the bag, from ``start_offset`` s after its first message; returns the
        number of messages published."""
        names = [t.name for t in self.topics]
        start_wall: float | None = None
        first: int | None = None
        skip_before = self.bag.start_ns + round(start_offset * 1e9)
        n = 0
        clock_msg = Clock()
        for m in self.bag.messages(names):
            if not rclpy.ok():
                break
            if m.log_ns < skip_before:
                continue
            if first is None:
                first, start_wall = m.log_ns, time.monotonic()
            target = start_wall + (m.log_ns - first) * 1e-9 / rate  # type: ignore[operator]
            while True:
                delay = target - time.monotonic()
                if delay <= 0:
                    break
                time.sleep(min(delay, 0.05))
                if not rclpy.ok():
                    return n
            try:
                if self.clock_pub is not None:
                    clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(m.log_ns,
                                                                          1_000_000_000)
                    self.clock_pub.publish(clock_msg)
                self.pubs[m.topic].publish(m.data)
            except Exception:  # noqa: BLE001 - rclpy raises RCLError once Ctrl-C shut it down
                if rclpy.ok():
                    raise
                break
            n += 1
        self.published += n
        return n

    def drain(self, timeout: float = 5.0) -> bool:
        ok = True
        for p in [*self.pubs.values(), *([self.clock_pub] if self.clock_pub else [])]:
            ok = p.wait_for_all_acked(Duration(seconds=timeout)) and ok
        return ok


def _parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='umd_bag_play',
                                 description='Replay a bag with its original timing.')
    ap.add_argument('bag', help='bag directory, .mcap or .db3 file')
    ap.add_argument('--rate', type=float, default=1.0, help='playback speed factor (> 0)')
    ap.add_argument('--clock', action='store_true',
                    help='publish /clock (the log time) before every message')
    ap.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                    help='play only these topics')
    ap.add_argument('--loop', action='store_true', help='repeat until interrupted')
    ap.add_argument('--start-offset', type=float, default=0.0,
                    help='start this many seconds after the bag\'s first message')
    ap.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                    help='publish topic FROM as TO')
    ap.add_argument('--min-subscribers', type=int, default=1,
                    help='matched subscriptions each contract topic played (each of --topics, '
                         'when given) needs before playback starts')
    ap.add_argument('--wait-timeout', type=float, default=5.0,
                    help='longest wait for subscribers (s); then start anyway with a warning')
    ap.add_argument('--salvage', action='store_true',
                    help='play the intact chunks of a damaged MCAP bag')
    args = ap.parse_args(argv)
    if not args.rate > 0:
        ap.error('--rate must be > 0')
    return args


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    # Split at --ros-args by hand: rclpy's remove_ros_args would also strip our own
    # 'from:=to' items (it takes them for legacy remaps).
    cut = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    args = _parse(argv[1:cut])
    argv = [argv[0], *argv[cut:]]
    try:
        bag = open_bag(args.bag, salvage=args.salvage)
        found = check_contract(bag)
        topics = select_topics(bag, args.topics, clock=args.clock)
        waited = wait_set(found, args.topics)
        remaps = parse_remaps(args.remap)
    except BagError as exc:
        print(f'umd_bag_play: error: {exc}', file=sys.stderr)
        sys.exit(2)
    if bag.salvage is not None:
        print(f'umd_bag_play: warning: damaged bag, {bag.salvage.summary()}', file=sys.stderr)
    use_dds_profile()
    rclpy.init(args=argv)
    node: Player | None = None
    code = 0
    try:
        node = Player(bag, topics, remaps=remaps, clock=args.clock)
        t_wait = time.monotonic()
        short = node.wait_for_subscribers(args.min_subscribers, args.wait_timeout, waited)
        t_wait = time.monotonic() - t_wait
        if short:
            print(f'umd_bag_play: warning: starting although {short} have fewer than '
                  f'{args.min_subscribers} subscriber(s) after {args.wait_timeout:g} s',
                  file=sys.stderr, flush=True)
        time.sleep(0.1)   # let the subscribers' side of discovery settle
        print(f'umd_bag_play: playing {len(topics)} topics from {args.bag} at rate '
              f'{args.rate:g}{" with /clock" if args.clock else ""} (waited {t_wait:.2f} s for '
              f'subscribers)', file=sys.stderr,
              flush=True)
        t_play = time.monotonic()
        while rclpy.ok():  # (skipped when Ctrl-C arrived during the wait)
            node.play(args.rate, args.start_offset)
            if not args.loop:
                break
        t_play = time.monotonic() - t_play
        if rclpy.ok() and not node.drain():
            print('umd_bag_play: warning: not every reliable subscriber acknowledged the last '
                  'messages within 5 s', file=sys.stderr, flush=True)
        print(f'umd_bag_play: played for {t_play:.2f} s', file=sys.stderr, flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:
        print(f'umd_bag_play: error: {exc}', file=sys.stderr)
        code = 2
    except Exception:  # noqa: BLE001 - RCLError when Ctrl-C lands while rclpy starts up
        if rclpy.ok():
            raise
    finally:
        n = node.published if node is not None else 0
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        bag.close()
    print(f'umd_bag_play: published {n} messages', file=sys.stderr, flush=True)
    sys.exit(code)
