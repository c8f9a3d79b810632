"""Comparisons the exporter tests share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from physcap.exporters.timing import frame_timing
from scipy.spatial.transform import Rotation

from physcap.records import Clip

REPO = Path(__file__).resolve().parents[2]
TOLERANCE_M = 1e-4  # 0.1 mm, the bar for every reader


def assert_same_motion(got: Clip, want: Clip, tolerance_m: float = TOLERANCE_M) -> None:
    """Same joints, frame count and key times (``want``'s as the writers put them: on whole frames
    of a nice rate), joint world positions within ``tolerance_m`` on every frame."""
    assert got.skeleton.names == want.skeleton.names
    assert got.skeleton.parents == want.skeleton.parents
    assert got.n_frames == want.n_frames
    np.testing.assert_allclose(got.times, frame_timing(want.times).seconds, rtol=0, atol=1e-5)
    error = np.abs(got.world_positions() - want.world_positions()).max()
    assert error <= tolerance_m, f"joint positions differ by {error * 1e3:.4f} mm"


def same_rotations(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (radians) between quaternion sets (..., 4), blind to the q / -q sign."""
    relative = Rotation.from_quat(a.reshape(-1, 4)).inv() * Rotation.from_quat(b.reshape(-1, 4))
    return relative.magnitude().reshape(a.shape[:-1])
