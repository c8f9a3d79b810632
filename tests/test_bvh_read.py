"""Reading BVH: real CMU mocap and broken files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physcap.exporters import bvh

from physcap.errors import FormatError
from physcap.mocap import CMU_METRES_PER_UNIT, load_points

SINGLE_BONE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Leg
  {
    OFFSET 0 -40 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 100 0 0 0 0 0 0 0
10 100 0 0 0 0 0 90 0
"""


def test_single_bone_by_hand() -> None:
    clip = bvh.loads(SINGLE_BONE)
    assert clip.skeleton.names == ("Hips", "Leg", "Leg_end")
    assert clip.fps == pytest.approx(25.0)
    positions = clip.world_positions()
    # Y-up centimetres become Z-up metres: the hips stand 1 m up, the leg hangs down.
    np.testing.assert_allclose(positions[0], [[0, 0, 1.0], [0, 0, 0.6], [0, 0, 0.2]], atol=1e-12)
    # Frame 1: +90 degrees about the file's X axis swings the shin from file -Y to file -Z (our +Y).
    np.testing.assert_allclose(positions[1, 0], [0.1, 0, 1.0], atol=1e-12)
    np.testing.assert_allclose(positions[1, 2], [0.1, 0.4, 0.6], atol=1e-12)


def test_real_cmu_clip(cmu_walk: Path) -> None:
    clip = bvh.loads(cmu_walk.read_text(), metres_per_unit=CMU_METRES_PER_UNIT)
    assert clip.n_frames == 343 and len(clip.skeleton.names) == 38
    assert clip.fps == pytest.approx(120.0, rel=1e-4)
    positions = clip.world_positions()
    height = positions[..., 2].max(axis=1) - positions[..., 2].min(axis=1)
    assert 1.4 < np.median(height) < 2.0  # a standing adult, in metres
    assert abs(np.median(positions[..., 2].min(axis=1))) < 0.1  # feet near the floor


def test_cmu_points_have_human_proportions(cmu_walk: Path) -> None:
    points = load_points(cmu_walk)
    thigh = np.linalg.norm(points.track("l_hip") - points.track("l_knee"), axis=1)
    assert np.ptp(thigh) < 1e-9 and 0.35 < thigh[0] < 0.5
    heel, toe = points.track("l_heel"), points.track("l_toe")
    assert np.median(np.abs(heel[:, 2] - toe[:, 2])) < 0.05


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "does not start with HIERARCHY"),
        (SINGLE_BONE.replace("Frames: 2", "Frames: 3"), "need 27 values, found 18"),
        (SINGLE_BONE.replace("OFFSET 0 -40 0\n    CHANNELS", "OFFSET 0 -40\n    CHANNELS"), "line"),
        (SINGLE_BONE.replace("  }\n}\nMOTION", "  }\nMOTION"), "not closed"),
        (SINGLE_BONE.replace("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation"), "CHANNELS"),
        (SINGLE_BONE.replace("10 100", "ten 100"), "not a number"),
        (SINGLE_BONE.split("MOTION")[0], "no MOTION"),
        (SINGLE_BONE.replace("0 -40 0\n    }", "0 -40 0\n    CHANNELS 0\n    }"), "expected '}'"),
    ],
)
def test_broken_files_raise_format_errors(text: str, message: str) -> None:
    with pytest.raises(FormatError, match=message):
        bvh.loads(text)


def test_missing_file_is_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot read"):
        load_points(tmp_path / "none.bvh")
