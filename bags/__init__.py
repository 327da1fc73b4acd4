"""bags: record, replay, inspect and re-estimate rosbag2 (MCAP) bags of the umd_rpm graph.

Entry points: ``umd_bag_record`` (:mod:`bags.recorder`), ``umd_bag_play`` (:mod:`bags.player`),
``umd_reestimate`` (:mod:`bags.reestimate`), ``umd_bag_info`` (:mod:`bags.info`). Only the
recorder and the player import rclpy; the reader, writer, scanner and
re-estimation need rosbags and numpy only. Import submodules explicitly.
"""
from __future__ import annotations

__all__ = ['reader', 'writer', 'mcapscan', 'messages', 'reestimate', 'info', 'recorder',
           'player']
