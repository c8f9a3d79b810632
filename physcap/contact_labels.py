"""Foot-contact labels from 3D foot points (TEMPORARY version on the retarget branch).

The Stage II work writes the real module at this path with this same signature; at merge its
version replaces this one. This stand-in follows the rule in DESIGN.md loosely: a heel or
forefoot point is in contact when its smoothed speed is low and it is near the clip's floor.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

SPEED_LIMIT = 0.25  # m/s, of the smoothed speed; CMU stance feet stay well below it
HEIGHT_LIMIT = 0.06  # m above the clip's floor
SMOOTHING_S = 0.05  # width of the moving average on positions, seconds


def label_contacts(points: NDArray[np.float64], fps: float) -> NDArray[np.bool_]:
    """(F, 4) contact flags from heel/forefoot world positions (F, 4, 3) at ``fps``.

    The floor is the 5th percentile of the points' heights (robust to a few low outliers).
    """
    points = np.asarray(points, dtype=np.float64)
    width = max(1, int(round(SMOOTHING_S * fps)))
    smooth = uniform_filter1d(points, size=width, axis=0, mode="nearest")
    if points.shape[0] > 1:
        speed = np.linalg.norm(np.gradient(smooth, axis=0), axis=-1) * fps
    else:
        speed = np.zeros(points.shape[:2])
    floor = np.percentile(points[..., 2], 5.0)
    return (speed < SPEED_LIMIT) & (points[..., 2] - floor < HEIGHT_LIMIT)
