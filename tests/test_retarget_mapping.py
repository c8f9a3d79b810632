"""Joint maps: presets, suggestions on real and reference rigs, custom files, bad maps."""

from __future__ import annotations

from pathlib import Path

import pytest
from physcap.retarget.mapping import LINKS, PRESETS, REQUIRED, JointMap, load_mapping, preset, suggest_mapping
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import load_rig, rig_from_joints
from shared_paths import DATA

from physcap.character import Character
from physcap.errors import RetargetError

OTHER = DATA / "mocap" / "other"


def test_links_are_the_physics_skeleton(character: Character) -> None:
    assert LINKS == character.skeleton.names


@pytest.mark.parametrize("name", PRESETS)
def test_presets_name_joints_of_their_own_hierarchy(name: str) -> None:
    joint_map = preset(name)
    assert set(joint_map.joints) == set(LINKS)
    assert set(joint_map.joints.values()) <= set(joint_map.hierarchy)
    # A rig built in the convention is recognised as that convention by name alone.
    assert suggest_mapping(reference_rig(name)).joints == joint_map.joints


def test_presets_follow_the_public_namings() -> None:
    assert preset("mixamo").joints["l_thigh"] == "mixamorig:LeftUpLeg"
    assert preset("ue5").joints["r_shank"] == "calf_r" and "spine_05" in preset("ue5").hierarchy
    assert preset("unity").joints["l_forearm"] == "LeftLowerArm"
    assert len(preset("smpl").hierarchy) == 24 and preset("smpl").joints["l_toes"] == "left_foot"
    assert preset("cmu_3dsmax").joints["thorax"] == "Chest2"


@pytest.mark.parametrize(
    ("path", "up", "expected"),
    [
        ("cmu/02_01.bvh", "y", "cmu"),
        ("other/cmu_3dsmax_jumping_jacks_30fps.bvh", "y", "cmu_3dsmax"),
        ("other/fair1_dab.bvh", "z", None),
        ("other/rokoko_jesse_dance.bvh", "y", None),
    ],
)
def test_suggestions_on_real_rigs(path: str, up: str, expected: str | None) -> None:
    rig = load_rig(DATA / "mocap" / path, up=up)
    joint_map = suggest_mapping(rig)
    assert all(link in joint_map.joints for link in REQUIRED)
    assert joint_map.joints["l_thigh"] in {"LeftUpLeg", "LeftHip"}
    assert joint_map.joints["r_forearm"] in {"RightForeArm", "RightElbow"}
    if expected is not None:
        assert joint_map.joints == preset(expected).joints


def test_suggestion_ignores_namespaces_and_falls_back_to_keywords() -> None:
    renamed = rig_from_joints(
        [
            (
                n.replace("mixamorig:", "mixamorig1:"),
                p.replace("mixamorig:", "mixamorig1:") or None,
                [0, 0.1 * (k > 0), 0],
                None,
            )
            for k, (n, p) in enumerate(preset("mixamo").hierarchy.items())
        ]
    )
    assert suggest_mapping(renamed).joints["l_hand"] == "mixamorig1:LeftHand"
    keywords = rig_from_joints(
        [
            ("pelvis", None, [0, 0, 1], None),
            ("spine", "pelvis", [0, 0, 0.1], None),
            ("neck", "spine", [0, 0, 0.4], None),
            *[
                (f"{s}_{part}", parent.format(s=s), [0, 0.1, -0.1], None)
                for s in ("l", "r")
                for part, parent in (
                    ("upperarm", "spine"),
                    ("forearm", "{s}_upperarm"),
                    ("hand", "{s}_forearm"),
                    ("thigh", "pelvis"),
                    ("calf", "{s}_thigh"),
                    ("foot", "{s}_calf"),
                )
            ],
        ]
    )
    joint_map = suggest_mapping(keywords)
    assert joint_map.joints["l_shank"] == "l_calf" and joint_map.joints["abdomen"] == "spine"


def test_custom_map_file_and_missing_joints(tmp_path: Path) -> None:
    rig = reference_rig("mixamo")
    lines = [f'{link} = "{joint}"' for link, joint in preset("mixamo").joints.items() if link != "l_toes"]
    path = tmp_path / "my_map.toml"
    path.write_text("[map]\n" + "\n".join(lines).replace("mixamorig:LeftHand", "mixamorig:LeftPalm") + "\n")
    joint_map = load_mapping(path)
    assert "l_toes" not in joint_map.joints  # optional links may be left out
    with pytest.raises(RetargetError, match=r"l_hand -> 'mixamorig:LeftPalm'"):
        joint_map.check(rig)


@pytest.mark.parametrize(
    ("joints", "message"),
    [
        ({"pelvis": "Hips"}, "lacks the required links abdomen, head"),
        ({**preset("cmu").joints, "tail": "Tail"}, "tail are not physics links"),
        ({**preset("cmu").joints, "l_toes": "LeftFoot"}, "'LeftFoot' is mapped to both"),
    ],
)
def test_bad_maps(joints: dict, message: str) -> None:
    with pytest.raises(RetargetError, match=message):
        JointMap("bad", joints)


def test_rig_missing_a_required_joint_is_named() -> None:
    names = [n for n in preset("unity").hierarchy if n != "LeftLowerLeg"]
    rig = rig_from_joints(
        [
            (
                n,
                preset("unity").hierarchy[n]
                if preset("unity").hierarchy[n] in names
                else (None if n == "Hips" else "Hips"),
                [0, 0.1 * (n != "Hips"), 0],
                None,
            )
            for n in names
        ]
    )
    with pytest.raises(RetargetError, match="l_shank"):
        suggest_mapping(rig)
    with pytest.raises(RetargetError, match=r"l_shank -> 'LeftLowerLeg'"):
        preset("unity").check(rig)
    with pytest.raises(RetargetError, match=r"cannot read map maya.*presets: cmu, cmu_3dsmax, mixamo"):
        load_mapping("maya")
