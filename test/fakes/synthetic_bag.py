"""Synthetic bags for tests and benches: contract topics with known values, written fast."""
from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

__all__ = ['synthetic_bag']


def synthetic_bag(path: Path, seconds: float, graph: bool = False) -> None:
    """A 500 Hz bag of ``rpm/joint_states``; with ``graph``, what ``umd_bag_record`` keeps of a
    live run instead: also the velocity command, the live torques and pose estimates and the
    true pose (all at 500 Hz), and one sample with a repeated stamp (refused by the observer,
    so the per-sample validation path runs)."""
    from bags.messages import FastEncoders, joint_state_cdr
    from bags.reader import jazzy_typestore
    from bags.writer import BagWriter

    n = int(seconds * 500)
    stamps = [10**12 + k * 2_000_000 for k in range(n)]
    with BagWriter(path, chunk_seconds=0.0) as w:
        h = w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState')
        js = [joint_state_cdr(w.typestore, st, 4 * math.pi * k / 500.0, 4 * math.pi,
                              2e-3 + 1e-4 * math.sin(3 * k / 500.0))
              for k, st in enumerate(stamps)]
        if not graph:
            w.write_many(h, stamps, js)
            return
        js[n // 2] = js[n // 2 - 1]                  # a repeated stamp
        ts = jazzy_typestore(fresh=False)
        enc = FastEncoders(ts)
        t = ts.types
        cmd0 = bytes(ts.serialize_cdr(t['std_msgs/msg/Float64MultiArray'](
            layout=t['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
            data=np.array([1.25e-300])), 'std_msgs/msg/Float64MultiArray'))
        at = cmd0.find(struct.pack('<d', 1.25e-300))
        hdr = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                                       frame_id='rpm_base')
        pose = t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=0.0, y=1.25e-300, z=-0.1),
            orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
        true0 = bytes(ts.serialize_cdr(t['geometry_msgs/msg/PoseStamped'](header=hdr, pose=pose),
                                       'geometry_msgs/msg/PoseStamped'))
        at_y = true0.find(struct.pack('<d', 1.25e-300))
        cmds, trues = [], []
        for k, st in enumerate(stamps):
            b = bytearray(cmd0)
            struct.pack_into('<d', b, at, 4 * math.pi)
            cmds.append(bytes(b))
            b = bytearray(true0)
            struct.pack_into('<iI', b, 4, st // 10**9, st % 10**9)
            struct.pack_into('<d', b, at_y, 0.02 * k / n)
            trues.append(bytes(b))
        p = np.zeros((n, 3))
        p[:, 1] = 0.02 * np.arange(n) / n
        p[:, 2] = -0.1
        tq = enc.torque_many(stamps, 2e-3 + 1e-4 * np.sin(3 * np.arange(n) / 500.0))
        ps = enc.pose_many(stamps, p, np.broadcast_to(np.eye(3) * 1e-8, (n, 3, 3)))
        topics = [('/rpm/joint_states', 'sensor_msgs/msg/JointState', js),
                  ('/rpm/velocity_command', 'std_msgs/msg/Float64MultiArray', cmds),
                  ('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped', tq),
                  ('/umd/pose_estimate', 'geometry_msgs/msg/PoseWithCovarianceStamped', ps),
                  ('/umd/pose_true', 'geometry_msgs/msg/PoseStamped', trues)]
        hs = [h if i == 0 else w.add_topic(name, typ) for i, (name, typ, _) in enumerate(topics)]
        for k, st in enumerate(stamps):      # interleaved, as a recorder writes them
            w.write_many(hs, [st + i * 1000 for i in range(len(hs))],
                         [d[k] for _, _, d in topics])
