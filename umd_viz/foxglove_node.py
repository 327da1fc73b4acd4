"""``umd_foxglove``: the graph on a Foxglove WebSocket (``umd_viz.bridge.Bridge``: subprotocol
``foxglove.sdk.v1``, default 127.0.0.1:8765, view only unless ``allow_client_publish``), and
its scene on ``umd/markers`` (visualization_msgs/MarkerArray in ``rpm_base``, ``marker_rate``).

A topic is subscribed to, raw (no deserialisation), once a viewer looks at its channel, or, for
the scene's inputs, once the scene has a viewer or a ROS subscriber, and then stays subscribed:
until then the node costs the graph nothing. The scene decodes only the newest message of each
input, at ``marker_rate``; a message that cannot be decoded is counted and skipped.
"""
from __future__ import annotations

from typing import Any

from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from msg_defs.params import PHYSICAL_SPECS, ParamSpec, specs_of
from msg_defs.ros_io import PUB_QOS, SUB_QOS, NodeHelper, declare_specs, main_for
from msg_defs.topics import TOPIC_TYPES
from umd_viz.bridge import (CLIENT_PUBLISH_TOPICS, FORWARDED, SCENE_INPUTS, SUBSCRIBE_PERIOD,
                            Bridge, VizConfig, msg_class, offered_qos_yaml, scene_values)
from umd_viz.markers import MARKERS, marker_array
from umd_viz.scene import SceneConfig, build_scene

__all__ = ['FoxgloveNode', 'main', 'FORWARDED', 'CLIENT_PUBLISH_TOPICS', 'VIZ_SPECS',
           'SCENE_INPUTS', 'SUBSCRIBE_PERIOD', 'offered_qos_yaml', '_msg_class']

_SHARED = ('gap', 'umd_radius')
_OWN = tuple(s.name for s in specs_of(VizConfig))
VIZ_SPECS: tuple[ParamSpec, ...] = (*(s for s in PHYSICAL_SPECS if s.name in _SHARED),
                                    *specs_of(VizConfig))
_READ_ONLY = ('host', 'port', 'allow_client_publish', 'marker_rate')
_msg_class = msg_class


class FoxgloveNode(Node):
    """Contract topics -> Foxglove WebSocket; latest values -> ``umd/markers``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('umd_foxglove', **kwargs)
        self.helper = NodeHelper(self, hardware_id='umd_foxglove')
        vals = declare_specs(self, VIZ_SPECS)
        self.cfg = VizConfig(**{k: vals[k] for k in _OWN})
        self.scene_cfg = SceneConfig(gap=vals['gap'], umd_radius=vals['umd_radius'],
                                     tube_radius=self.cfg.tube_radius,
                                     tube_length=self.cfg.tube_length,
                                     magnet_radius=self.cfg.magnet_radius)
        self.helper.add_validator(self._on_params)
        self.bridge = Bridge(self.cfg, resolve=self.resolve_topic_name,
                             publisher=lambda t: self.create_publisher(
                                 msg_class(TOPIC_TYPES[t]), t, PUB_QOS),
                             reject=self.helper.reject)
        self.port = self.bridge.port
        on = 'on' if self.cfg.allow_client_publish else 'off'
        self.get_logger().info(f'Foxglove WebSocket on ws://{self.cfg.host}:{self.port} '
                               f'(client publish {on})')
        self._latest: dict[str, bytes] = {}
        self.subscribed: set[str] = set()
        self._markers_pub = self.create_publisher(MarkerArray, MARKERS, PUB_QOS)
        self.scenes = 0
        self.create_timer(SUBSCRIBE_PERIOD, self._subscribe_wanted)
        self.create_timer(1.0 / self.cfg.marker_rate, self._publish_scene)
        self.create_timer(1.0, self._report)

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        for k in _READ_ONLY:
            if k in changes:
                return f'parameter {k} is read-only at run time'
        for s in VIZ_SPECS:
            if s.name in changes:
                s.check(changes[s.name])
        return None

    def _subscribe_wanted(self) -> None:
        want = self.bridge.wanted(self._markers_pub.get_subscription_count())
        for topic in sorted(want - self.subscribed):
            self.create_subscription(msg_class(TOPIC_TYPES[topic]), topic,
                                     self.bridge.forwarder(topic, self._latest), SUB_QOS,
                                     raw=True)
            self.subscribed.add(topic)
            self.get_logger().info(f'forwarding {self.resolve_topic_name(topic)}')

    def _decoded(self) -> dict[str, Any]:
        out = {}
        for topic in SCENE_INPUTS:
            raw = self._latest.get(topic)
            if raw is None:
                continue
            try:
                out[topic] = deserialize_message(raw, msg_class(TOPIC_TYPES[topic]))
            except Exception as exc:  # noqa: BLE001 - rclpy raises several types here
                self._latest.pop(topic, None)
                self.helper.reject(f'undecodable {topic} message: {exc}')
        return out

    def scene_values(self) -> dict[str, Any]:
        """The latest values the scene is drawn from (None where unknown or invalid)."""
        return scene_values(self._decoded(), self.cfg.joint_name)

    def _publish_scene(self) -> None:
        msg = marker_array(build_scene(self.scene_cfg, **self.scene_values()),
                           self.get_clock().now().nanoseconds)
        self._markers_pub.publish(msg)
        self.bridge.channels[MARKERS].log(serialize_message(msg),
                                          log_time=self.get_clock().now().nanoseconds)
        self.scenes += 1

    def _report(self) -> None:
        self.helper.publish_diagnostics(0, 'ok', {
            'port': self.port, 'scenes': self.scenes, 'forwarding': len(self.subscribed),
            'client_publish': self.cfg.allow_client_publish})

    def close(self) -> None:
        """Stop the WebSocket server (called by the node runner at shutdown)."""
        self.bridge.stop()


main = main_for(FoxgloveNode)
