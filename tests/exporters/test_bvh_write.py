"""Writing BVH: read back by bvhio (an independent reader) and, where installed, Blender."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import bvhio
import numpy as np
import pytest
from compare import TOLERANCE_M, assert_same_motion
from physcap.exporters import bvh
from physcap.exporters.axes import R_WORLD_FILE

from physcap.errors import ConfigError
from physcap.records import Clip

OPTIONS = [{}, {"metres_per_unit": 1.0, "up": "z", "rotation_order": "XYZ"}]


def bvhio_positions(path: Path, metres_per_unit: float, up: str) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions (F, J, 3) in our frame, as bvhio poses the file."""
    root = bvhio.readAsHierarchy(str(path))
    joints = [joint for joint, _, _ in root.layout()]
    n_frames = bvhio.readAsBvh(str(path), loadKeyFrames=False).FrameCount
    frames = []
    for frame in range(n_frames):
        root.loadPose(frame)
        frames.append([tuple(joint.PositionWorld) for joint in joints])
    return [j.Name for j in joints], np.array(frames) * metres_per_unit @ R_WORLD_FILE[up].T


@pytest.mark.parametrize("options", OPTIONS, ids=["cm-y", "m-z-xyz"])
@pytest.mark.parametrize("clip_name", ["cmu_clip", "character_clip"])
def test_bvhio_reads_the_same_motion(
    clip_name: str, options: dict, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    clip: Clip = request.getfixturevalue(clip_name)
    path = tmp_path / "clip.bvh"
    path.write_text(bvh.dumps(clip, **options))
    names, positions = bvhio_positions(path, options.get("metres_per_unit", 0.01), options.get("up", "y"))
    # bvhio keeps End Sites as offsets, not joints: every other joint, in file order.
    expected = [n for n in clip.skeleton.names if not n.endswith("_end")]
    assert names == expected
    assert positions.shape[0] == clip.n_frames
    want = clip.world_positions()[:, [clip.skeleton.index(n) for n in names]]
    assert np.abs(positions - want).max() <= TOLERANCE_M
    assert_same_motion(
        bvh.loads(
            path.read_text(), metres_per_unit=options.get("metres_per_unit", 0.01), up=options.get("up", "y")
        ),
        clip,
    )


def test_file_layout(cmu_clip: Clip) -> None:
    text = bvh.dumps(cmu_clip, rotation_order={"Hips": "YXZ"})
    lines = [line.strip() for line in text.splitlines()]
    assert lines[:5] == [
        "HIERARCHY",
        "ROOT Hips",
        "{",
        "OFFSET 0.000000 0.000000 0.000000",
        "CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation",
    ]
    assert "CHANNELS 3 Zrotation Xrotation Yrotation" in lines
    assert lines.count("End Site") == sum(n.endswith("_end") for n in cmu_clip.skeleton.names) == 7
    motion = lines.index("MOTION")
    assert lines[motion + 1] == "Frames: 343"
    # CMU's "Frame Time: 0.0083333" (120.00048 fps) is 120 fps: the double nearest 1/120, exactly.
    assert lines[motion + 2] == "Frame Time: 0.008333333333333333"
    assert float(lines[motion + 2].removeprefix("Frame Time: ")) == 1 / 120
    first_frame = np.array(lines[motion + 3].split(), dtype=float)
    assert first_frame.size == 6 + 3 * (38 - 7 - 1)
    # Root position channels in centimetres, Y up: the file's Y is our Z.
    np.testing.assert_allclose(
        first_frame[:3], 100.0 * cmu_clip.root_positions[0] @ R_WORLD_FILE["y"], atol=1e-6
    )


def test_per_joint_rotation_orders_round_trip(character_clip: Clip) -> None:
    orders = {name: order for name, order in zip(character_clip.skeleton.names, ["ZYX", "XZY", "YZX"] * 7)}
    assert_same_motion(bvh.loads(bvh.dumps(character_clip, rotation_order=orders)), character_clip)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"rotation_order": "XYX"}, "permutation of XYZ"),
        ({"rotation_order": {"nobody": "XYZ"}}, "lacks: nobody"),
        ({"up": "x"}, "up axis"),
        ({"metres_per_unit": -1.0}, "metres_per_unit"),
    ],
)
def test_bad_options(character_clip: Clip, options: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        bvh.dumps(character_clip, **options)


BLENDER_SCRIPT = r"""
import builtins, json, sys
import bpy
_open = builtins.open
builtins.open = lambda f, mode="r", *a, **k: _open(f, mode.replace("U", ""), *a, **k)  # 'rU' fails on 3.11
bvh_path, out_path, n_frames = sys.argv[sys.argv.index("--") + 1 :]
bpy.ops.import_anim.bvh(filepath=bvh_path, global_scale=1.0, axis_forward="-Z", axis_up="Y",
                        update_scene_fps=True, update_scene_duration=True)
armature = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
scene = bpy.context.scene
frames = []
for frame in range(scene.frame_start, scene.frame_start + int(n_frames)):
    scene.frame_set(frame)
    frames.append({b.name: list(armature.matrix_world @ b.head) for b in armature.pose.bones})
builtins.open = _open
with open(out_path, "w") as f:
    json.dump(frames, f)
"""


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender is not installed (optional)")
def test_blender_imports_the_same_motion(cmu_clip: Clip, tmp_path: Path) -> None:
    path, script, out = tmp_path / "walk.bvh", tmp_path / "read.py", tmp_path / "poses.json"
    path.write_text(bvh.dumps(cmu_clip, metres_per_unit=1.0))  # Y up, as Blender's importer is told
    script.write_text(BLENDER_SCRIPT)
    command = [
        "blender",
        "-b",
        "--factory-startup",
        "--python",
        str(script),
        "--",
        str(path),
        str(out),
        str(cmu_clip.n_frames),
    ]
    subprocess.run(command, check=True, capture_output=True, timeout=300)
    frames = json.loads(out.read_text())
    names = [n for n in cmu_clip.skeleton.names if not n.endswith("_end")]
    assert len(frames) == cmu_clip.n_frames and sorted(frames[0]) == sorted(names)
    got = np.array([[frame[n] for n in names] for frame in frames])
    want = cmu_clip.world_positions()[:, [cmu_clip.skeleton.index(n) for n in names]]
    assert np.abs(got - want).max() <= TOLERANCE_M
