"""``umd_foxglove``: the graph on a Foxglove WebSocket, and its scene on ``umd/markers``.

* A Foxglove WebSocket server (foxglove-sdk, subprotocol ``foxglove.sdk.v1``), bound to
  ``host``:``port`` (default 127.0.0.1:8765, loopback only).
* Every contract topic and ``/diagnostics`` is advertised and forwarded unchanged: the
  subscription takes the raw CDR bytes (no deserialisation) and logs them on a channel with
  the type's ``ros2msg`` schema and, in the channel metadata, the offered QoS profiles and the
  RIHS01 type hash (as rosbag2 Jazzy writes them into a bag). A topic is subscribed to once a
  viewer subscribes to its channel (or, for the scene's inputs, once the scene has a viewer or
  a ROS subscriber), within :data:`SUBSCRIBE_PERIOD`, and then stays subscribed; until then
  the node costs the graph nothing.
* At ``marker_rate`` Hz (default 25; 1-60) the node decodes the latest joint state, pose
  estimate, true pose and goal, builds the scene (:func:`umd_viz.scene.build_scene`) and
  publishes it on ``umd/markers`` (visualization_msgs/MarkerArray, ``rpm_base``), which it
  forwards too.
* A viewer can only look: the server advertises no capability unless
  ``allow_client_publish`` is true, and then takes client messages only on ``umd/goal`` and
  ``rpm/velocity_command`` (CDR), published into the graph as they are. Services and
  parameters are never offered.

The node never decodes a 500 Hz message per sample: only the newest one, at ``marker_rate``.
A message that cannot be decoded is counted as a rejection and skipped.
"""
from __future__ import annotations

import math
import threading
from typing import Any

from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from msg_defs import convert
from msg_defs.errors import ParameterError
from msg_defs.params import PHYSICAL_SPECS, ParamSpec
from msg_defs.ros_io import PUB_QOS, SUB_QOS, NodeHelper, declare_specs, declare_value, main_for
from msg_defs.topics import (GOAL, JOINT_NAME, JOINT_STATES, POSE_ESTIMATE, POSE_TRUE,
                             QOS_DEPTH, TOPIC_TYPES, VELOCITY_COMMAND)
from msg_defs.typedesc import msg_definition, type_hash
from msg_defs.validate import select_joint
from umd_viz.markers import MARKERS, marker_array
from umd_viz.scene import SceneConfig, build_scene

__all__ = ['FoxgloveNode', 'main', 'FORWARDED', 'CLIENT_PUBLISH_TOPICS', 'VIZ_SPECS',
           'SCENE_INPUTS', 'SUBSCRIBE_PERIOD', 'offered_qos_yaml']

#: Topic -> type forwarded to the viewer: the contract (with /clock and /diagnostics) and
#: the scene.
FORWARDED: dict[str, str] = {**TOPIC_TYPES, MARKERS: 'visualization_msgs/msg/MarkerArray'}
#: The only topics a client may publish on, when ``allow_client_publish`` is true.
CLIENT_PUBLISH_TOPICS = (GOAL, VELOCITY_COMMAND)

#: The topics the scene is drawn from.
SCENE_INPUTS = (JOINT_STATES, POSE_ESTIMATE, POSE_TRUE, GOAL)
#: How often (s) the node checks which topics are being looked at.
SUBSCRIBE_PERIOD = 0.2

_SHARED = ('gap', 'umd_radius')
VIZ_SPECS: tuple[ParamSpec, ...] = (
    *(s for s in PHYSICAL_SPECS if s.name in _SHARED),
    ParamSpec('marker_rate', 25.0, 'Hz', 'rate of umd/markers', 1.0, 60.0, True),
    ParamSpec('tube_radius', 7.5e-3, 'm', 'inner radius of the drawn tube', 0.0, 1.0, True),
    ParamSpec('tube_length', 0.30, 'm', 'length of the drawn tube', 0.0, 10.0, True),
    ParamSpec('magnet_radius', 0.016, 'm', 'radius of the drawn magnet', 0.0, 1.0, True),
)
_MAX_SEC = 9223372036
_MAX_NSEC = 854775807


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


class _Listener:
    """Takes client messages on the allowed topics only (``allow_client_publish``)."""

    def __init__(self, node: FoxgloveNode) -> None:
        self.node = node
        self.channels: dict[tuple[int, int], Any] = {}
        self.lock = threading.Lock()

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        pub = self.node.client_publisher(str(channel.topic), str(channel.encoding))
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
            self.node.helper.reject('client message on a channel not allowed to publish')
            return
        pub.publish(bytes(data))


class FoxgloveNode(Node):
    """Contract topics -> Foxglove WebSocket; latest values -> ``umd/markers``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('umd_foxglove', **kwargs)
        import foxglove
        from foxglove import Capability, Channel, Schema

        self.helper = NodeHelper(self, hardware_id='umd_foxglove')
        # ---- parameters: all declared here
        vals = declare_specs(self, VIZ_SPECS)
        host = str(declare_value(self, 'host', '127.0.0.1',
                                 'address the WebSocket server binds to (read-only)'))
        port = declare_value(self, 'port', 8765, 'WebSocket port, 0 = any free port (read-only)')
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            msg = f'parameter port must be an integer in [0, 65535], got {port!r}'
            raise ParameterError(msg)
        allow = declare_value(self, 'allow_client_publish', False,
                              'let viewers publish on umd/goal and rpm/velocity_command '
                              '(read-only)')
        if not isinstance(allow, bool):
            msg = f'parameter allow_client_publish must be a bool, got {allow!r}'
            raise ParameterError(msg)
        self.joint_name = str(declare_value(self, 'joint_name', JOINT_NAME,
                                            'joint whose angle is drawn as the magnet'))
        self.allow_client_publish = allow
        self.scene_cfg = SceneConfig(gap=vals['gap'], umd_radius=vals['umd_radius'],
                                     tube_radius=vals['tube_radius'],
                                     tube_length=vals['tube_length'],
                                     magnet_radius=vals['magnet_radius'])
        self.marker_rate = vals['marker_rate']
        self.helper.add_validator(self._validate)
        # ---- the server and one channel per forwarded topic
        self._fox_ctx = foxglove.Context()
        self.channels: dict[str, Any] = {}
        qos = offered_qos_yaml()
        for topic, msgtype in FORWARDED.items():
            name = self.resolve_topic_name(topic)
            self.channels[topic] = Channel(
                name, message_encoding='cdr', context=self._fox_ctx,
                schema=Schema(name=msgtype, encoding='ros2msg',
                              data=msg_definition(msgtype).encode()),
                metadata={'offered_qos_profiles': qos, 'topic_type_hash': type_hash(msgtype)})
        self._client_pubs: dict[str, Any] = {}
        caps = [Capability.ClientPublish] if allow else []
        self.server = foxglove.start_server(
            name='umd_rpm', host=host, port=port, capabilities=caps, context=self._fox_ctx,
            server_listener=_Listener(self) if allow else None,
            supported_encodings=['cdr'] if allow else None)
        self.port = int(self.server.port)
        self.get_logger().info(f'Foxglove WebSocket on ws://{host}:{self.port} '
                               f'(client publish {"on" if allow else "off"})')
        # ---- forwarding: raw bytes, no deserialisation; a topic is subscribed to once a
        # viewer subscribed to its channel, or (for the scene's inputs) once anyone listens
        # to the scene, and stays subscribed: until then the node costs the graph nothing
        self._latest: dict[str, bytes] = {}
        self.subscribed: set[str] = set()
        self._markers_pub = self.create_publisher(MarkerArray, MARKERS, PUB_QOS)
        self.scenes = 0
        self.create_timer(SUBSCRIBE_PERIOD, self._subscribe_wanted)
        self.create_timer(1.0 / self.marker_rate, self._publish_scene)
        self.create_timer(1.0, self._report)

    # ------------------------------------------------------------------ parameters
    def _validate(self, changes: dict[str, Any]) -> str | None:
        for k in ('host', 'port', 'allow_client_publish', 'marker_rate'):
            if k in changes:
                return f'parameter {k} is read-only at run time'
        spec = {s.name: s for s in VIZ_SPECS}
        for k, v in changes.items():
            if k in spec:
                spec[k].check(v)
        return None

    # ------------------------------------------------------------------ I/O
    def wanted(self) -> set[str]:
        """The contract topics someone is looking at now (a viewer's subscription to their
        channel; the scene's inputs while the scene has a viewer or a ROS subscriber)."""
        want = {t for t in TOPIC_TYPES if self.channels[t].has_sinks()}
        if self.channels[MARKERS].has_sinks() or self._markers_pub.get_subscription_count():
            want |= set(SCENE_INPUTS)
        return want

    def _subscribe_wanted(self) -> None:
        for topic in sorted(self.wanted() - self.subscribed):
            self.create_subscription(_msg_class(TOPIC_TYPES[topic]), topic,
                                     self._forwarder(topic), SUB_QOS, raw=True)
            self.subscribed.add(topic)
            self.get_logger().info(f'forwarding {self.resolve_topic_name(topic)}')

    def _forwarder(self, topic: str) -> Any:
        """The raw callback of ``topic``: log the bytes (the server stamps them on receipt);
        keep the newest of the topics the scene is drawn from."""
        log = self.channels[topic].base.log       # Channel.log without its type dispatch
        latest = self._latest

        if topic in SCENE_INPUTS:
            def forward(raw: bytes) -> None:
                latest[topic] = raw
                log(raw)
        else:
            def forward(raw: bytes) -> None:
                log(raw)
        return forward

    def client_publisher(self, topic: str, encoding: str) -> Any:
        """A raw publisher for a client's channel, or None (counted) if it is not allowed."""
        allowed = {self.resolve_topic_name(t): t for t in CLIENT_PUBLISH_TOPICS}
        if topic not in allowed or encoding != 'cdr':
            self.helper.reject(f'client advertised {topic!r} ({encoding}): not allowed; '
                               f'only {sorted(allowed)} in cdr')
            return None
        t = allowed[topic]
        if t not in self._client_pubs:
            self._client_pubs[t] = self.create_publisher(_msg_class(TOPIC_TYPES[t]), t,
                                                         PUB_QOS)
        return self._client_pubs[t]

    def _decode(self, topic: str, cls: type) -> Any:
        raw = self._latest.get(topic)
        if raw is None:
            return None
        try:
            return deserialize_message(raw, cls)
        except Exception as exc:  # noqa: BLE001 - rclpy raises several types here
            self._latest.pop(topic, None)
            self.helper.reject(f'undecodable {topic} message: {exc}')
            return None

    def scene_values(self) -> dict[str, Any]:
        """The latest values the scene is drawn from (None where unknown or invalid)."""
        out: dict[str, Any] = {'theta': None, 'p_est': None, 'cov_est': None,
                               'p_true': None, 'goal': None}
        js = self._decode(JOINT_STATES, JointState)
        if js is not None:
            sel = select_joint(names=js.name, position=js.position, velocity=js.velocity,
                               effort=js.effort, joint_name=self.joint_name)
            if not isinstance(sel, str) and math.isfinite(sel[0]):
                out['theta'] = sel[0]
        est = self._decode(POSE_ESTIMATE, PoseWithCovarianceStamped)
        if est is not None:
            _, p, cov = convert.pose_estimate_of(est)
            if all(math.isfinite(v) for v in p):
                out['p_est'] = p
                if all(math.isfinite(v) for v in cov.ravel()):
                    out['cov_est'] = cov
        true = self._decode(POSE_TRUE, PoseStamped)
        if true is not None:
            q = true.pose.position
            if all(math.isfinite(v) for v in (q.x, q.y, q.z)):
                out['p_true'] = (q.x, q.y, q.z)
        goal = self._decode(GOAL, PointStamped)
        if goal is not None:
            g = convert.goal_of(goal)
            if all(math.isfinite(v) for v in g):
                out['goal'] = g
        return out

    def _publish_scene(self) -> None:
        specs = build_scene(self.scene_cfg, **self.scene_values())
        msg = marker_array(specs, self.get_clock().now().nanoseconds)
        self._markers_pub.publish(msg)
        self.channels[MARKERS].log(serialize_message(msg),
                                   log_time=self.get_clock().now().nanoseconds)
        self.scenes += 1

    def _report(self) -> None:
        self.helper.publish_diagnostics(0, 'ok', {
            'port': self.port, 'scenes': self.scenes, 'forwarding': len(self.subscribed),
            'client_publish': self.allow_client_publish})

    def close(self) -> None:
        """Stop the WebSocket server (called by the node runner at shutdown)."""
        self.server.stop()


def _msg_class(msgtype: str) -> type:
    import importlib

    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)  # type: ignore[no-any-return]


main = main_for(FoxgloveNode)
