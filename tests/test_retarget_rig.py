"""Rigs: real BVH skeletons, rig descriptions in both up axes, and broken hierarchies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import description_from_rig, load_rig, rig_from_description, rig_from_joints
from shared_paths import DATA

from physcap.errors import RetargetError

OTHER = DATA / "mocap" / "other"


def _height(rig) -> float:
    positions, _ = rig.rest_transforms()
    return float(np.ptp(positions[:, 2]))


def test_real_bvh_rigs_load_upright(cmu_walk: Path) -> None:
    cmu = load_rig(cmu_walk, metres_per_unit=0.056444)
    assert len(cmu.names) == 38 and cmu.names[0] == "Hips"
    assert 1.5 < _height(cmu) < 1.9  # CMU's rest pose: a T-posed adult, in metres
    # AnimatedDrawings' fair1 files are Z-up: read as such, the head is above the hips.
    fair1 = load_rig(OTHER / "fair1_dab.bvh", up="z", metres_per_unit=0.04)
    positions, _ = fair1.rest_transforms()
    assert positions[fair1.names.index("Head"), 2] - positions[fair1.names.index("Hips"), 2] > 0.5
    three_ds = load_rig(OTHER / "cmu_3dsmax_jumping_jacks_30fps.bvh", metres_per_unit=0.056444)
    assert {"LeftHip", "Chest2", "lowerneck"} <= set(three_ds.names)
    rokoko = load_rig(OTHER / "rokoko_jesse_dance.bvh")
    assert sum(not n.endswith("_end") for n in rokoko.names) == 60  # with fingers; end sites extra
    assert rokoko.skeleton.offsets[0, 2] == pytest.approx(0.94)  # Y-up centimetres: hips 94 cm up


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_description_round_trip_y_up_centimetres(tmp_path: Path, suffix: str) -> None:
    rig = reference_rig("ue5", pose="a", axes="x", yaw_deg=30.0)
    data = description_from_rig(rig, up="y", metres_per_unit=0.01)
    path = tmp_path / f"ue5{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps(data))
    else:
        lines = [f'name = "{data["name"]}"', 'up = "y"', "metres_per_unit = 0.01"]
        for joint in data["joints"]:
            lines += [
                "[[joints]]",
                f'name = "{joint["name"]}"',
                f"offset = {joint['offset']}",
                f"rotation = {joint['rotation']}",
            ]
            if "parent" in joint:
                lines.append(f'parent = "{joint["parent"]}"')
        path.write_text("\n".join(lines) + "\n")
    back = load_rig(path)
    assert back.names == rig.names and back.skeleton.parents == rig.skeleton.parents
    np.testing.assert_allclose(back.skeleton.offsets, rig.skeleton.offsets, atol=1e-9)
    dots = np.abs(np.sum(back.skeleton.rest_rotations * rig.skeleton.rest_rotations, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    # The file is Y-up centimetres: a world-axis rig's hips stand about 90 on the file's Y.
    hips = description_from_rig(reference_rig("mixamo", axes="world"), up="y")["joints"][0]["offset"]
    assert 80 < hips[1] < 100 and abs(hips[2]) < 1e-6


def test_joints_in_any_order_are_sorted_parents_first() -> None:
    rig = rig_from_joints(
        [("b", "a", [0, 1, 0], None), ("a", None, [0, 0, 0], None), ("c", "b", [0, 1, 0], None)]
    )
    assert rig.names == ("a", "b", "c") and rig.skeleton.parents == (-1, 0, 1)


@pytest.mark.parametrize(
    ("joints", "message"),
    [
        ([("a", "c", [0, 0, 0]), ("b", "a", [0, 1, 0]), ("c", "b", [0, 1, 0])], "no root"),
        ([("root", None, [0, 0, 0]), ("a", "b", [0, 1, 0]), ("b", "a", [0, 1, 0])], "cyclic hierarchy: a, b"),
        ([("a", None, [0, 0, 0]), ("a", "a", [0, 1, 0])], "duplicate joint name 'a'"),
        ([("a", None, [0, 0, 0]), ("b", "ghost", [0, 1, 0])], "missing parent 'ghost'"),
        ([("a", None, [0, 0, 0]), ("b", None, [0, 1, 0])], "2 roots"),
        ([("a", None, [0, 0])], "offset of three numbers"),
    ],
)
def test_bad_hierarchies_are_named(joints: list, message: str) -> None:
    with pytest.raises(RetargetError, match=message):
        rig_from_description(
            {"joints": [{"name": n, "offset": o, **({"parent": p} if p else {})} for n, p, o in joints]},
            name="bad",
        )


def test_bad_rig_files(tmp_path: Path) -> None:
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")
    with pytest.raises(RetargetError, match="broken.bvh: not a usable rig"):
        load_rig(broken)
    with pytest.raises(RetargetError, match="unknown rig format '.c3d'"):
        load_rig(tmp_path / "rig.c3d")
    with pytest.raises(RetargetError, match="cannot read rig"):
        load_rig(tmp_path / "missing.toml")
