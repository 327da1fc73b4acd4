"""Live view of the graph: the scene for Foxglove's 3D panel and RViz (:mod:`umd_viz.scene`),
its ROS message form (:mod:`umd_viz.markers`) and the ``umd_foxglove`` node
(:mod:`umd_viz.foxglove_node`), which serves the graph on a Foxglove WebSocket."""
from __future__ import annotations

__all__: list[str] = []
