"""The Foxglove bridge's rules, without ROS: which topics are forwarded, on which channels, what a
viewer may publish, and the values the scene is drawn from.

* Every contract topic and ``/diagnostics`` is advertised and forwarded unchanged: raw CDR on a
  channel with the type's ``ros2msg`` schema and, in the channel metadata, the offered QoS
  profiles and the RIHS01 type hash, as rosbag2 Jazzy writes them into a bag.
* A viewer can only look: the server advertises no capability unless ``allow_client_publish``
  is true, and then takes client messages only on ``umd/goal`` and ``rpm/velocity_command``
  (CDR). Services and parameters are never offered.
"""
from __future__ import annotations

import importlib
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable

from msg_defs import convert
from msg_defs.params import check_fields, param
from msg_defs.topics import (GOAL, JOINT_NAME, JOINT_STATES, POSE_ESTIMATE, POSE_TRUE, QOS_DEPTH,
                             TOPIC_TYPES, VELOCITY_COMMAND)
from msg_defs.typedesc import msg_definition, type_hash
from msg_defs.validate import select_joint
from umd_viz.markers import MARKERS

__all__ = ['FORWARDED', 'CLIENT_PUBLISH_TOPICS', 'SCENE_INPUTS', 'SUBSCRIBE_PERIOD',
           'VizConfig', 'Bridge', 'offered_qos_yaml', 'msg_class', 'scene_values']

#: Topic -> type forwarded to the viewer: the contract (with /clock and /diagnostics) and
#: the scene.
FORWARDED: dict[str, str] = {**TOPIC_TYPES, MARKERS: 'visualization_msgs/msg/MarkerArray'}
#: The only topics a client may publish on, when ``allow_client_publish`` is true.
CLIENT_PUBLISH_TOPICS = (GOAL, VELOCITY_COMMAND)
#: The topics the scene is drawn from.
SCENE_INPUTS = (JOINT_STATES, POSE_ESTIMATE, POSE_TRUE, GOAL)
#: How often (s) the node checks which topics are being looked at.
SUBSCRIBE_PERIOD = 0.2
_MAX_SEC = 9223372036
_MAX_NSEC = 854775807


@dataclass(frozen=True)
class VizConfig:
    """The bridge's own parameters (the drawn scene's sizes, the server)."""

    host: str = param('127.0.0.1', '', 'address the WebSocket server binds to (read-only)')
    port: int = param(8765, '', 'WebSocket port, 0 = any free port (read-only)', 0, 65535)
    allow_client_publish: bool = param(False, '', 'let viewers publish on umd/goal and '
                                       'rpm/velocity_command (read-only)')
    joint_name: str = param(JOINT_NAME, '', 'joint whose angle is drawn as the magnet')
    marker_rate: float = param(25.0, 'Hz', 'rate of umd/markers (read-only)', 1.0, 60.0,
                               lo_open=True)
    tube_radius: float = param(7.5e-3, 'm', 'inner radius of the drawn tube', 0.0, 1.0,
                               lo_open=True)
    tube_length: float = param(0.30, 'm', 'length of the drawn tube', 0.0, 10.0, lo_open=True)
    magnet_radius: float = param(0.016, 'm', 'radius of the drawn magnet', 0.0, 1.0,
                                 lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


def offered_qos_yaml(depth: int = QOS_DEPTH) -> str:
    """The contract publishers' QoS (reliable, volatile, keep-last ``depth``) as rosbag2
    writes ``offered_qos_profiles``."""
    inf = f'{{sec: {_MAX_SEC}, nsec: {_MAX_NSEC}}}'
    return ('- history: keep_last\n'
            f'  depth: {depth}\n'
            '  reliability: reliable\n'
            '  durability: volatile\n'
            f'  deadline: {inf}\n'
            f'  lifespan: {inf}\n'
            '  liveliness: automatic\n'
            f'  liveliness_lease_duration: {inf}\n'
            '  avoid_ros_namespace_conventions: false')


def msg_class(msgtype: str) -> type:
    """The Python message class of ``pkg/msg/Type``."""
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)  # type: ignore[no-any-return]


class _Listener:
    """Takes client messages on the allowed topics only."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge
        self.channels: dict[tuple[int, int], Any] = {}
        self.lock = threading.Lock()

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        pub = self.bridge.client_publisher(str(channel.topic), str(channel.encoding))
        if pub is not None:
            with self.lock:
                self.channels[(int(client.id), int(channel.id))] = pub

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        with self.lock:
            self.channels.pop((int(client.id), int(client_channel_id)), None)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        with self.lock:
            pub = self.channels.get((int(client.id), int(client_channel_id)))
        if pub is None:
            self.bridge.reject('client message on a channel not allowed to publish')
            return
        pub.publish(bytes(data))


class Bridge:
    """The WebSocket server with one channel per forwarded topic.

    Parameters
    ----------
    cfg : VizConfig
    resolve : callable
        Topic name -> its resolved name in the graph (the node's namespace and remaps).
    publisher : callable
        Contract topic -> a raw publisher into the graph (for allowed client messages).
    reject : callable
        Counts and logs a refused client message (a reason).
    """

    def __init__(self, cfg: VizConfig, *, resolve: Callable[[str], str],
                 publisher: Callable[[str], Any], reject: Callable[[str], None]) -> None:
        import foxglove
        from foxglove import Capability, Channel, Schema

        self.cfg, self.resolve, self.reject = cfg, resolve, reject
        self._make_publisher = publisher
        self._client_pubs: dict[str, Any] = {}
        self.context = foxglove.Context()
        qos = offered_qos_yaml()
        self.channels: dict[str, Any] = {
            topic: Channel(resolve(topic), message_encoding='cdr', context=self.context,
                           schema=Schema(name=msgtype, encoding='ros2msg',
                                         data=msg_definition(msgtype).encode()),
                           metadata={'offered_qos_profiles': qos,
                                     'topic_type_hash': type_hash(msgtype)})
            for topic, msgtype in FORWARDED.items()}
        allow = cfg.allow_client_publish
        self.server = foxglove.start_server(
            name='umd_rpm', host=cfg.host, port=cfg.port,
            capabilities=[Capability.ClientPublish] if allow else [], context=self.context,
            server_listener=_Listener(self) if allow else None,
            supported_encodings=['cdr'] if allow else None)
        self.port = int(self.server.port)

    def wanted(self, scene_subscribers: int) -> set[str]:
        """The contract topics someone is looking at now: a viewer's subscription to their
        channel; the scene's inputs while the scene has a viewer or a ROS subscriber."""
        want = {t for t in TOPIC_TYPES if self.channels[t].has_sinks()}
        if self.channels[MARKERS].has_sinks() or scene_subscribers:
            want |= set(SCENE_INPUTS)
        return want

    def forwarder(self, topic: str, latest: dict[str, bytes]) -> Callable[[bytes], None]:
        """The raw callback of ``topic``: log the bytes (the server stamps them on receipt);
        keep the newest of the topics the scene is drawn from in ``latest``."""
        log = self.channels[topic].base.log       # Channel.log without its type dispatch
        if topic in SCENE_INPUTS:
            def forward(raw: bytes) -> None:
                latest[topic] = raw
                log(raw)
            return forward
        return log

    def client_publisher(self, topic: str, encoding: str) -> Any:
        """A raw publisher for a client's channel, or None (refused) if it is not allowed."""
        allowed = {self.resolve(t): t for t in CLIENT_PUBLISH_TOPICS}
        if topic not in allowed or encoding != 'cdr':
            self.reject(f'client advertised {topic!r} ({encoding}): not allowed; only '
                        f'{sorted(allowed)} in cdr')
            return None
        t = allowed[topic]
        if t not in self._client_pubs:
            self._client_pubs[t] = self._make_publisher(t)
        return self._client_pubs[t]

    def stop(self) -> None:
        self.server.stop()


def _finite(values: Any) -> bool:
    return all(math.isfinite(v) for v in values)


def scene_values(msgs: dict[str, Any], joint_name: str) -> dict[str, Any]:
    """The values the scene is drawn from, from the newest decoded message of each of
    :data:`SCENE_INPUTS` (None where a message is missing or not finite)."""
    out: dict[str, Any] = {'theta': None, 'p_est': None, 'cov_est': None, 'p_true': None,
                           'goal': None}
    js = msgs.get(JOINT_STATES)
    if js is not None:
        sel = select_joint(names=js.name, position=js.position, velocity=js.velocity,
                           effort=js.effort, joint_name=joint_name)
        if not isinstance(sel, str) and math.isfinite(sel[0]):
            out['theta'] = sel[0]
    est = msgs.get(POSE_ESTIMATE)
    if est is not None:
        _, p, cov = convert.pose_estimate_of(est)
        if _finite(p):
            out['p_est'] = p
            if _finite(cov.ravel()):
                out['cov_est'] = cov
    true = msgs.get(POSE_TRUE)
    if true is not None:
        q = true.pose.position
        if _finite((q.x, q.y, q.z)):
            out['p_true'] = (q.x, q.y, q.z)
    goal = msgs.get(GOAL)
    if goal is not None and _finite(g := convert.goal_of(goal)):
        out['goal'] = g
    return out
