"""The scene (:mod:`umd_viz.scene`) as a ``visualization_msgs/MarkerArray`` (ROS message
classes, no rclpy)."""
from __future__ import annotations

from typing import Sequence

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from msg_defs.convert import ns_to_stamp
from msg_defs.topics import FRAME_BASE
from umd_viz.scene import NAMESPACE, MarkerSpec

__all__ = ['marker_array', 'MARKERS']

#: Topic of the scene (relative, like every contract topic).
MARKERS = 'umd/markers'


def marker_array(specs: Sequence[MarkerSpec], stamp_ns: int, frame_id: str = FRAME_BASE
                 ) -> MarkerArray:
    """One ADD marker per item, in ``frame_id``, stamped ``stamp_ns`` (ns), never expiring."""
    arr = MarkerArray()
    for s in specs:
        m = Marker()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = frame_id
        m.ns = NAMESPACE
        m.id = s.id
        m.type = s.type
        m.action = Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = s.position
        (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
         m.pose.orientation.w) = s.orientation
        m.scale.x, m.scale.y, m.scale.z = s.scale
        m.color.r, m.color.g, m.color.b, m.color.a = s.color
        m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in s.points]
        m.frame_locked = False
        arr.markers.append(m)
    return arr
