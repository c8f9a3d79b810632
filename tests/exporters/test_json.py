"""FBX-compatible JSON: its schema, exact round trips, the FBX meaning of each field."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from compare import assert_same_motion, same_rotations
from physcap.exporters import json_
from physcap.exporters.axes import R_WORLD_FILE
from physcap.exporters.timing import frame_timing
from scipy.spatial.transform import Rotation

from physcap.errors import FormatError
from physcap.records import Clip

SCHEMA = json.loads(json_.SCHEMA_PATH.read_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)


def test_the_schema_is_a_valid_json_schema() -> None:
    jsonschema.Draft202012Validator.check_schema(SCHEMA)


@pytest.mark.parametrize("options", [{}, {"metres_per_unit": 1.0, "up": "z", "rotation_order": "ZXY"}])
@pytest.mark.parametrize("clip_name", ["cmu_clip", "character_clip", "rig_clip"])
def test_validates_and_round_trips_exactly(
    clip_name: str, options: dict, request: pytest.FixtureRequest
) -> None:
    clip: Clip = request.getfixturevalue(clip_name)
    text = json_.dumps(clip, **options)
    VALIDATOR.validate(json.loads(text))
    back = json_.loads(text)
    # Names, hierarchy and key times come back bit for bit; lengths and rotations to rounding (1e-12).
    assert back.skeleton.names == clip.skeleton.names and back.skeleton.parents == clip.skeleton.parents
    assert np.array_equal(back.times, frame_timing(clip.times).seconds)
    np.testing.assert_allclose(back.root_positions, clip.root_positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.skeleton.offsets, clip.skeleton.offsets, rtol=0, atol=1e-12)
    assert same_rotations(back.rotations, clip.rotations).max() < 1e-9
    assert same_rotations(back.skeleton.rest_rotations, clip.skeleton.rest_rotations).max() < 1e-9
    assert_same_motion(back, clip, tolerance_m=1e-9)
    # Encoding the decoded clip again gives the same document, number for number.
    again = json.loads(json_.dumps(back, **options))
    first = json.loads(text)
    assert _same_document(again, first)


def _same_document(a: object, b: object) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same_document(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same_document(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-9 * max(1.0, abs(b))
    return a == b


def test_fields_mean_what_fbx_means(rig_clip: Clip) -> None:
    """Rebuild frame 40 as the FBX SDK would: local = T(lclTranslation or curve) * PreRotation * R(order)."""
    document = json.loads(json_.dumps(rig_clip, rotation_order="YZX"))
    settings = document["globalSettings"]
    assert settings["unitScaleFactor"] == 1.0 and settings["axisSystem"]["up"] == "+Y"
    assert settings["frameRate"] == 120 and settings["timeMode"] == "eFrames120"  # the CMU clip's 120.00048
    assert settings["frameRateExact"] == {"numerator": 120, "denominator": 1}
    keys = document["animStack"]["keyTimes"]
    assert keys["frames"] == list(range(rig_clip.n_frames))
    assert keys["fbxTime"] == [k * 46_186_158_000 // 120 for k in range(rig_clip.n_frames)]
    nodes = document["nodes"]
    assert nodes[0]["skeletonType"] == "Root" and {n["rotationOrder"] for n in nodes} == {"eEulerYZX"}
    curves = {(c["node"], c["property"]): c["curves"] for c in document["animStack"]["curveNodes"]}
    frame = 40
    world = []
    for j, node in enumerate(nodes):
        translation = np.array(node["lclTranslation"], dtype=float)
        if (j, "Lcl Translation") in curves:
            translation = np.array([curves[j, "Lcl Translation"][a][frame] for a in "XYZ"])
        angles = [curves[j, "Lcl Rotation"][a][frame] for a in "XYZ"]
        # eEulerYZX: Y first, then Z, then X, about fixed axes: R = Rx Rz Ry.
        R = (
            Rotation.from_euler("xyz", node["preRotation"], degrees=True)
            * Rotation.from_euler("x", angles[0], degrees=True)
            * Rotation.from_euler("z", angles[2], degrees=True)
            * Rotation.from_euler("y", angles[1], degrees=True)
        ).as_matrix()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, translation
        world.append(T if node["parent"] is None else world[node["parent"]] @ T)
    positions_cm_yup = np.array([T[:3, 3] for T in world])
    expected = rig_clip.world_positions()[frame] @ R_WORLD_FILE["y"] * 100.0
    np.testing.assert_allclose(positions_cm_yup, expected, atol=1e-8)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(format="other"), "not a physcap-fbx-json document"),
        (lambda d: d.update(version=2), "version 2 is not supported"),
        (lambda d: d["nodes"][0].pop("lclTranslation"), "malformed document.*lclTranslation"),
        (lambda d: d["animStack"]["curveNodes"][1]["curves"]["X"].pop(), "expected 60 keys"),
        (lambda d: d["globalSettings"]["axisSystem"].update(up="+X"), "axis system"),
        (lambda d: d["nodes"][3].update(lclScaling=[2, 2, 2]), "scale other than one"),
    ],
)
def test_bad_documents(character_clip: Clip, edit, message: str) -> None:
    document = json.loads(json_.dumps(character_clip))
    edit(document)
    with pytest.raises(FormatError, match=message):
        json_.loads(json.dumps(document))


def test_not_json() -> None:
    with pytest.raises(FormatError, match="not JSON"):
        json_.loads("{nodes")
