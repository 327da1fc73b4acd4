"""Type descriptions of the contract's message types, without rclpy: the ``ros2msg`` text and
the RIHS01 type hash that rosbag2 (Jazzy) and Foxglove put next to each topic.

Both come from rosbags' ROS 2 Jazzy type store. The hash is computed there from the type
description (RIHS01: SHA-256 over the canonical JSON of the type and every type it refers to),
not stored; ``test/test_bag_jazzy.py`` checks it against the hash the installed Jazzy wheels
report for a live publisher.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any

from msg_defs.errors import UmdError

__all__ = ['msg_definition', 'type_hash', 'ROS_DISTRO']

#: The ROS 2 distribution this package speaks (written as ``ros_distro`` in bags).
ROS_DISTRO = 'jazzy'


@lru_cache(maxsize=1)
def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _known(msgtype: str) -> Any:
    ts = _store()
    if msgtype not in ts.fielddefs:
        msg = f'{msgtype!r} is not a ROS 2 Jazzy standard message type'
        raise UmdError(msg)
    return ts


@lru_cache(maxsize=64)
def msg_definition(msgtype: str) -> str:
    """The concatenated ``.msg`` text of ``msgtype`` and its dependencies (``ros2msg``).

    Parameters
    ----------
    msgtype : str
        ``pkg/msg/Type``, e.g. ``sensor_msgs/msg/JointState``.
    """
    return str(_known(msgtype).generate_msgdef(msgtype, ros_version=2)[0])


@lru_cache(maxsize=64)
def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash of ``msgtype`` (``RIHS01_`` + 64 hex digits)."""
    return str(_known(msgtype).hash_rihs01(msgtype))
