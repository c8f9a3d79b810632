"""Measures specific to retargeting: bone directions between rigs (foot skating and floor
penetration: ``physcap.metrics``)."""

from __future__ import annotations

import numpy as np

from physcap.arrays import FloatArray

from .mapping import LINKS, NEXT_LINK
from .solve import Binding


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
