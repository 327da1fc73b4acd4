"""The disturbance observer's Q-filter g/(s+g), discretised exactly for a held input.

    y_k = a y_{k-1} + (1 - a) u_k,   a = exp(-g h)

The observer applies it to its own input; a localizer applies the same filter to its model torque
so that it compares like with like.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['q_coefficient', 'q_filter']

Array = NDArray[np.float64]


def q_coefficient(g: float, h: float) -> float:
    """Pole a = exp(-g h) of the discrete Q-filter."""
    return math.exp(-g * h)


def q_filter(u: ArrayLike, *, g: float, h: float, y0: ArrayLike | None = None,
             axis: int = -1) -> Array:
    """Apply the DOB's discrete Q-filter to a sampled signal.

    Parameters
    ----------
    u : array_like, shape (..., k)
        Input samples along ``axis``.
    g : float, rad/s
        Cut-off frequency.
    h : float, s
        Sample period.
    y0 : array_like, optional
        Filter output before the first sample; default: the first input (steady state).
    """
    from scipy.signal import lfilter   # here, not at the top: scipy.signal takes ~0.7 s to import

    u = np.asarray(u, dtype=float)
    a = q_coefficient(g, h)
    first = np.take(u, [0], axis=axis) if y0 is None else np.expand_dims(
        np.asarray(y0, dtype=float), axis)
    zi = a * first
    y, _ = lfilter([1.0 - a], [1.0, -a], u, axis=axis, zi=zi)
    return y
