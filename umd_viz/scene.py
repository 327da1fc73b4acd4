"""The scene of the graph, as plain numbers: the magnet with its angle, the tube, the roller's
estimate with its 2-sigma ellipsoid, the truth, the goal.

Pure numpy: :func:`build_scene` turns the latest values into :class:`MarkerSpec` items, which
:func:`umd_viz.markers.marker_array` turns into a ``visualization_msgs/MarkerArray``. Every
item has a fixed id, so a viewer updates the same marker from one scene to the next.
Geometry in ``rpm_base`` (x the rotation axis, y along the tube, z up), metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['MarkerSpec', 'SceneConfig', 'build_scene', 'ellipsoid', 'MARKER_IDS', 'ARROW',
           'SPHERE', 'CYLINDER', 'NAMESPACE']

# visualization_msgs/Marker types (a test checks them against the message's constants)
ARROW = 0
SPHERE = 2
CYLINDER = 3

NAMESPACE = 'umd'
#: The fixed id of every item of the scene.
MARKER_IDS = {'magnet': 0, 'magnet_dipole': 1, 'tube': 2, 'estimate': 3,
              'estimate_2sigma': 4, 'truth': 5, 'goal': 6}

_Q_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_S = math.sqrt(0.5)
_Q_Z_TO_X = (0.0, _S, 0.0, _S)        # a cylinder's axis (z) along x: +90 deg about y
_Q_Z_TO_Y = (-_S, 0.0, 0.0, _S)       # ... along y: -90 deg about x


@dataclass(frozen=True)
class MarkerSpec:
    """One visualization_msgs/Marker, as numbers.

    position (3,) m; orientation (4,) quaternion x, y, z, w; scale (3,) m (for an arrow:
    shaft diameter, head diameter, head length); color (4,) r, g, b, a in [0, 1]; points: the
    arrow's start and end (m) when it is given by points.
    """

    name: str
    id: int
    type: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    scale: tuple[float, float, float]
    color: tuple[float, float, float, float]
    points: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class SceneConfig:
    """Sizes of the drawn objects (m) and the ellipsoid's width in standard deviations.

    ``gap`` and ``umd_radius`` are the shared physical parameters; the tube's radius default
    is the 15 mm inner diameter of the thesis's tube, the magnet is a 32 mm cylinder.
    """

    gap: float = 0.12
    umd_radius: float = 6.0e-3
    tube_radius: float = 7.5e-3
    tube_length: float = 0.30
    magnet_radius: float = 0.016
    magnet_length: float = 0.025
    n_sigma: float = 2.0
    #: smallest drawn ellipsoid axis (m): an axis the estimator holds fixed has variance ~0
    min_axis: float = 2e-4
    colors: dict[str, tuple[float, float, float, float]] = field(default_factory=lambda: {
        'magnet': (0.55, 0.55, 0.6, 1.0), 'magnet_dipole': (0.85, 0.1, 0.1, 1.0),
        'tube': (0.6, 0.8, 1.0, 0.25), 'estimate': (0.1, 0.35, 0.95, 0.9),
        'estimate_2sigma': (0.1, 0.35, 0.95, 0.3), 'truth': (0.1, 0.75, 0.2, 0.9),
        'goal': (0.95, 0.6, 0.0, 0.8)})


def _quat_from_matrix(r: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a proper rotation matrix (3, 3)."""
    tr = float(np.trace(r))
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x = 0.25 * s, (r[2, 1] - r[1, 2]) / s
        y, z = (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
        q = [0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
        w = (r[k, j] - r[j, k]) / s
        x, y, z = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (float(x / n), float(y / n), float(z / n), float(w / n))


def ellipsoid(cov: ArrayLike, *, n_sigma: float = 2.0, min_axis: float = 0.0
              ) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """The n-sigma ellipsoid of a position covariance, as a SPHERE marker's pose and scale.

    Parameters
    ----------
    cov : array_like, shape (3, 3), m^2
        Position covariance (symmetric; tiny negative eigenvalues are taken as 0).
    n_sigma : float
        Half-width of each axis in standard deviations.
    min_axis : float, m
        Smallest full axis length drawn.

    Returns
    -------
    orientation : tuple, shape (4,)
        Quaternion (x, y, z, w) turning the marker's x, y, z axes onto the eigenvectors.
    scale : tuple, shape (3,), m
        Full axis lengths ``2 * n_sigma * sqrt(eigenvalue)`` (at least ``min_axis``).
    """
    c = np.asarray(cov, dtype=float)
    if c.shape != (3, 3) or not np.isfinite(c).all():
        msg = f'covariance must be a finite (3, 3) array, got shape {c.shape}'
        raise ValueError(msg)
    vals, vecs = np.linalg.eigh(0.5 * (c + c.T))
    if np.linalg.det(vecs) < 0.0:
        vecs[:, 2] = -vecs[:, 2]
    axes = 2.0 * n_sigma * np.sqrt(np.clip(vals, 0.0, None))
    axes = np.maximum(axes, min_axis)
    return _quat_from_matrix(vecs), (float(axes[0]), float(axes[1]), float(axes[2]))


def _v3(p: ArrayLike) -> tuple[float, float, float]:
    a = np.asarray(p, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def build_scene(cfg: SceneConfig, *, theta: float | None, p_est: ArrayLike | None = None,
                cov_est: ArrayLike | None = None, p_true: ArrayLike | None = None,
                goal: ArrayLike | None = None) -> list[MarkerSpec]:
    """The scene for the latest values; an item whose value is unknown (None) is left out.

    Parameters
    ----------
    theta : float or None, rad
        The magnet's angle; its dipole is drawn along (0, cos theta, sin theta).
    p_est : array_like, shape (3,), m, optional
        The roller's estimated position.
    cov_est : array_like, shape (3, 3), m^2, optional
        Its covariance (drawn as the ``cfg.n_sigma`` ellipsoid; needs ``p_est``).
    p_true : array_like, shape (3,), m, optional
        The true position (simulator only).
    goal : array_like, shape (3,), m, optional
        The controller's set point.
    """
    col = cfg.colors
    d = 2.0 * cfg.magnet_radius
    out = [MarkerSpec('magnet', MARKER_IDS['magnet'], CYLINDER, (0.0, 0.0, 0.0), _Q_Z_TO_X,
                      (d, d, cfg.magnet_length), col['magnet'])]
    if theta is not None and math.isfinite(theta):
        tip = 1.4 * cfg.magnet_radius
        end = (0.0, tip * math.cos(theta), tip * math.sin(theta))
        start = (0.0, -end[1], -end[2])
        out.append(MarkerSpec('magnet_dipole', MARKER_IDS['magnet_dipole'], ARROW,
                              (0.0, 0.0, 0.0), _Q_IDENTITY, (0.004, 0.008, 0.008),
                              col['magnet_dipole'], (start, end)))
    dt = 2.0 * cfg.tube_radius
    out.append(MarkerSpec('tube', MARKER_IDS['tube'], CYLINDER, (0.0, 0.0, -cfg.gap), _Q_Z_TO_Y,
                          (dt, dt, cfg.tube_length), col['tube']))
    dr = 2.0 * cfg.umd_radius
    if p_est is not None:
        pe = _v3(p_est)
        out.append(MarkerSpec('estimate', MARKER_IDS['estimate'], SPHERE, pe, _Q_IDENTITY,
                              (dr, dr, dr), col['estimate']))
        if cov_est is not None:
            q, sc = ellipsoid(cov_est, n_sigma=cfg.n_sigma, min_axis=cfg.min_axis)
            out.append(MarkerSpec('estimate_2sigma', MARKER_IDS['estimate_2sigma'], SPHERE, pe,
                                  q, sc, col['estimate_2sigma']))
    if p_true is not None:
        out.append(MarkerSpec('truth', MARKER_IDS['truth'], SPHERE, _v3(p_true), _Q_IDENTITY,
                              (dr, dr, dr), col['truth']))
    if goal is not None:
        dg = 2.6 * cfg.tube_radius
        out.append(MarkerSpec('goal', MARKER_IDS['goal'], CYLINDER, _v3(goal), _Q_Z_TO_Y,
                              (dg, dg, 0.001), col['goal']))
    return out
