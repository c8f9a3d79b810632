"""Measures of a retargeted clip: foot skating, floor penetration, bone directions."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .mapping import LINKS, NEXT_LINK
from .solve import Binding

FloatArray = NDArray[np.float64]
PENETRATION_TOLERANCE = 1e-3  # metres below the floor that still counts as on it


def foot_skating(points: FloatArray, contacts: NDArray[np.bool_], fps: float) -> float:
    """Mean horizontal speed (m/s) of foot points (F, 4, 3) over the frame pairs where the
    point is in contact (F, 4) at both ends; 0 when nothing is in contact."""
    both = contacts[1:] & contacts[:-1]
    if not np.any(both):
        return 0.0
    step = np.linalg.norm(np.diff(points[..., :2], axis=0), axis=-1)
    return float(step[both].mean() * fps)


def non_penetration(points: FloatArray, floor: float = 0.0) -> float:
    """PNP: the share of frames where no foot point (F, 4, 3) is below ``floor`` (beyond
    ``PENETRATION_TOLERANCE``)."""
    return float(np.mean(np.all(points[..., 2] >= floor - PENETRATION_TOLERANCE, axis=1)))


def bone_directions(binding: Binding, world_p: FloatArray) -> tuple[tuple[str, ...], FloatArray]:
    """Unit directions (F, B, 3) of the bones between a rig's mapped joints (a link's joint to
    its next link's), for the links mapped on both ends; and their link names."""
    links = tuple(link for link in LINKS if link in binding.index and NEXT_LINK[link] in binding.index)
    start = [binding.index[link] for link in links]
    end = [binding.index[NEXT_LINK[link]] for link in links]
    vectors = world_p[:, end] - world_p[:, start]
    return links, vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def angles_deg(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angles in degrees between unit vectors (..., 3)."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))
