"""``python -m umd_viz.render BAG --out PNG``: the panels of ``docs/foxglove_layout.json``
drawn with matplotlib from a recorded bag (no ROS needed, the bag is read with rosbags).

Panels: p_y estimate +-2 sigma against the truth; the DOB torque; Omega against the command;
the coupled states from ``/diagnostics``; and the 3D scene of the last ``umd/markers``
message, seen along the rotation axis (the y-z plane of ``rpm_base``).
"""
from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from msg_defs.errors import BagError

__all__ = ['read_series', 'render', 'main']


def _t(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def read_series(bag: Path) -> dict[str, Any]:
    """The values the panels show, as arrays keyed by panel series (times in s, log time)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list[Any]] = defaultdict(list)
    last_markers: Any = None
    try:
        reader = Reader(bag)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types here
        msg = f'{bag}: cannot open the bag: {exc}'
        raise BagError(msg) from exc
    try:
        for conn, t_ns, raw in reader.messages():
            topic = conn.topic.lstrip('/')
            t = t_ns * 1e-9
            m = ts.deserialize_cdr(raw, conn.msgtype)
            if topic == 'umd/pose_estimate':
                cov = np.asarray(m.pose.covariance).reshape(6, 6)
                out['est'].append((t, m.pose.pose.position.y, math.sqrt(max(cov[1, 1], 0.0))))
            elif topic == 'umd/pose_true':
                out['true'].append((t, m.pose.position.y))
            elif topic == 'rpm/disturbance_torque':
                out['torque'].append((t, m.wrench.torque.x))
            elif topic == 'rpm/joint_states' and len(m.velocity):
                out['omega'].append((t, float(m.velocity[0])))
            elif topic == 'rpm/velocity_command' and len(m.data):
                out['command'].append((t, float(m.data[0])))
            elif topic == 'diagnostics':
                for st in m.status:
                    vals = {kv.key: kv.value for kv in st.values}
                    for key in ('coupled', 'localizer_coupled'):
                        if key in vals:
                            out[f'{st.name.lstrip("/")}:{key}'].append(
                                (t, vals[key] == 'True'))
            elif topic == 'umd/markers':
                last_markers = m
    finally:
        reader.close()
    res: dict[str, Any] = {k: np.asarray(v, dtype=float) for k, v in out.items()}
    res['markers'] = last_markers
    return res


def _scene(ax: Any, markers: Any) -> None:
    """The MarkerArray in the y-z plane (the view along the rotation axis x)."""
    from matplotlib.patches import Circle, Ellipse, FancyArrow, Rectangle

    ax.set_title('3D scene (umd/markers), seen along x')
    if markers is None:
        ax.text(0.5, 0.5, 'no umd/markers in the bag', ha='center', transform=ax.transAxes)
        return
    for m in markers.markers:
        p, s = m.pose.position, m.scale
        c = (m.color.r, m.color.g, m.color.b, max(m.color.a, 0.15))
        name = {0: 'magnet', 1: 'magnet dipole', 2: 'tube', 3: 'estimate',
                4: 'estimate 2 sigma', 5: 'truth', 6: 'goal'}.get(m.id, str(m.id))
        if m.type == 3 and m.id == 2:          # tube: axis along y
            ax.add_patch(Rectangle((p.y - s.z / 2, p.z - s.x / 2), s.z, s.x, color=c,
                                   label=name))
        elif m.type == 3 and m.id == 0:        # magnet: axis along x, seen end-on
            ax.add_patch(Circle((p.y, p.z), s.x / 2, color=c, label=name))
        elif m.type == 3:                      # goal: a thin disc across the tube
            ax.add_patch(Rectangle((p.y - 0.0008, p.z - s.x / 2), 0.0016, s.x, color=c,
                                   label=name))
        elif m.type == 0 and len(m.points) == 2:
            a, b = m.points
            ax.add_patch(FancyArrow(a.y, a.z, b.y - a.y, b.z - a.z, width=s.x,
                                    head_width=s.y, head_length=s.z,
                                    length_includes_head=True, color=c, label=name))
        elif m.type == 2:
            q = m.pose.orientation
            x, y, z, w = q.x, q.y, q.z, q.w
            rot = np.array([
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            cov = rot @ np.diag((np.array([s.x, s.y, s.z]) / 2) ** 2) @ rot.T
            yz = cov[1:, 1:]
            vals, vecs = np.linalg.eigh(yz)
            ang = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
            ax.add_patch(Ellipse((p.y, p.z), 2 * math.sqrt(vals[1]), 2 * math.sqrt(vals[0]),
                                 angle=ang, color=c, label=name))
    ax.set_aspect('equal')
    ax.set_xlim(-0.06, 0.06)
    ax.set_ylim(-0.15, 0.03)
    ax.set_xlabel('y [m]')
    ax.set_ylabel('z [m]')
    ax.legend(loc='upper right', fontsize=7)


def render(bag: Path, out: Path) -> Path:
    """Draw the layout's panels from ``bag`` into the PNG ``out``; return ``out``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    d = read_series(bag)
    t0 = min(float(v[0, 0]) for k, v in d.items() if k != 'markers' and len(v))
    fig = plt.figure(figsize=(14, 8.5))
    gs = fig.add_gridspec(3, 2, width_ratios=(1.2, 1), height_ratios=(1.3, 1, 1))
    ax = fig.add_subplot(gs[0, 0])
    if 'est' in d:
        e = d['est']
        ax.fill_between(e[:, 0] - t0, e[:, 1] - 2 * e[:, 2], e[:, 1] + 2 * e[:, 2],
                        color='#9db4f7', label='estimate +-2 sigma')
        ax.plot(e[:, 0] - t0, e[:, 1], color='#1f5af2', lw=1, label='estimate p_y')
    if 'true' in d:
        ax.plot(d['true'][:, 0] - t0, d['true'][:, 1], color='#1faa3a', lw=1,
                label='truth p_y')
    ax.set_title('p_y: estimate +-2 sigma against the truth')
    ax.set_ylabel('m')
    ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[1, 0])
    if 'torque' in d:
        ax.plot(d['torque'][:, 0] - t0, d['torque'][:, 1], lw=0.8, label='T_est')
    ax.set_title('DOB torque')
    ax.set_ylabel('N m')
    ax = fig.add_subplot(gs[2, 0])
    if 'omega' in d:
        ax.plot(d['omega'][:, 0] - t0, d['omega'][:, 1], lw=0.8, label='Omega')
    if 'command' in d:
        ax.step(d['command'][:, 0] - t0, d['command'][:, 1], where='post', lw=0.8,
                label='Omega_des')
    ax.set_title('Omega against the command')
    ax.set_ylabel('rad/s')
    ax.set_xlabel('t [s]')
    ax.legend(fontsize=8)
    _scene(fig.add_subplot(gs[0:2, 1]), d['markers'])
    ax = fig.add_subplot(gs[2, 1])
    states = [k for k in d if ':' in k]
    for i, k in enumerate(sorted(states)):
        v = d[k]
        ax.step(v[:, 0] - t0, i + 0.8 * v[:, 1], where='post', lw=1.2)
    ax.set_yticks([i + 0.4 for i in range(len(states))], sorted(states), fontsize=7)
    ax.set_ylim(-0.3, len(states))
    ax.set_title('coupled states (/diagnostics; high = coupled)')
    ax.set_xlabel('t [s]')
    fig.suptitle(f'umd_rpm: the Foxglove layout\'s panels, from {bag.name}')
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog='python -m umd_viz.render', description=__doc__.split(
        '\n')[0])
    ap.add_argument('bag', type=Path, help='rosbag2 directory (MCAP)')
    ap.add_argument('--out', type=Path, default=Path('docs/figures/foxglove_layout.png'))
    args = ap.parse_args(argv)
    try:
        print(render(args.bag, args.out))
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        sys.exit(2)


if __name__ == '__main__':
    main()
