"""glTF: the Khronos validator's verdict, and poses read back with pygltflib."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pygltflib
import pytest
from compare import REPO, TOLERANCE_M, assert_same_motion
from physcap.exporters import gltf, save
from physcap.exporters.axes import R_WORLD_FILE
from scipy.spatial.transform import Rotation

from physcap.errors import FormatError
from physcap.records import Clip

VALIDATOR = REPO / ".npm-tools" / "node_modules" / "gltf-validator"
SCRIPT = Path(__file__).with_name("validate_gltf.js")


def khronos_validation(paths: list[Path]) -> list[dict]:
    """The validator's report for each file: ``issues`` (counts and messages) and ``info``
    (``drawCallCount``, ``animationCount``, ...)."""
    if not VALIDATOR.is_dir() or shutil.which("node") is None:
        message = f"the Khronos glTF validator is not installed at {VALIDATOR} (make install puts it there)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    result = subprocess.run(
        ["node", str(SCRIPT), *map(str, paths)],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "GLTF_VALIDATOR": str(VALIDATOR)},
        timeout=120,
    )
    return [json.loads(line) for line in result.stdout.splitlines()]


def khronos_reports(paths: list[Path]) -> list[dict]:
    """The validator's issue summaries, one per file."""
    return [report["issues"] for report in khronos_validation(paths)]


_COMPONENTS = {5121: "u1", 5123: "<u2", 5125: "<u4", 5126: "<f4"}


class PygltflibFile:
    """A glTF file as pygltflib reads it, with its accessors as arrays."""

    def __init__(self, path: Path) -> None:
        self.document = pygltflib.GLTF2().load(str(path))
        uri = self.document.buffers[0].uri
        self.blob = self.document.binary_blob() if uri is None else (path.parent / unquote(uri)).read_bytes()

    def accessor(self, index: int) -> np.ndarray:
        acc = self.document.accessors[index]
        view = self.document.bufferViews[acc.bufferView]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        values = np.frombuffer(self.blob, _COMPONENTS[acc.componentType], acc.count * width, start)
        return values.reshape(acc.count, width).astype(float)

    def joint_world_matrices(self) -> tuple[list[str], np.ndarray]:
        """The skin's joint names and their world matrices (F, J, 4, 4) in the file's frame at
        every key of the first animation, posed from the nodes (those above the skeleton too)
        and the animation's channels."""
        nodes = self.document.nodes
        joints = self.document.skins[0].joints
        parent = {child: i for i, node in enumerate(nodes) for child in (node.children or [])}
        animation = self.document.animations[0]
        times = self.accessor(animation.samplers[0].input)[:, 0]
        translation = {
            i: np.tile(node.translation or [0, 0, 0], (len(times), 1)) for i, node in enumerate(nodes)
        }
        rotation = {
            i: np.tile(node.rotation or [0, 0, 0, 1], (len(times), 1)) for i, node in enumerate(nodes)
        }
        for channel in animation.channels:
            values = self.accessor(animation.samplers[channel.sampler].output)
            (translation if channel.target.path == "translation" else rotation)[channel.target.node] = values

        def world(i: int) -> np.ndarray:
            assert nodes[i].matrix is None and nodes[i].scale in (None, [1, 1, 1])
            T = np.tile(np.eye(4), (len(times), 1, 1))
            T[:, :3, :3] = Rotation.from_quat(rotation[i]).as_matrix()
            T[:, :3, 3] = translation[i]
            return world(parent[i]) @ T if i in parent else T

        return [nodes[i].name for i in joints], np.stack([world(i) for i in joints], axis=1)

    def skinned_body(self) -> tuple[np.ndarray, list[str]]:
        """The skinned mesh's vertices at every key (F, V, 3), skinned as glTF defines it
        (the sum over a vertex's joints of weight x joint world matrix x inverse bind matrix),
        in the file's frame, and the name of each vertex's joint of largest weight."""
        node = next(node for node in self.document.nodes if node.mesh is not None)
        primitive = self.document.meshes[node.mesh].primitives[0]
        positions = self.accessor(primitive.attributes.POSITION)
        # Every set of four influences (pygltflib keeps JOINTS_1 and on as extra attributes).
        sets = [k for k in range(8) if getattr(primitive.attributes, f"JOINTS_{k}", None) is not None]
        joints = np.concatenate(
            [self.accessor(getattr(primitive.attributes, f"JOINTS_{k}")) for k in sets], axis=1
        ).astype(int)
        weights = np.concatenate(
            [self.accessor(getattr(primitive.attributes, f"WEIGHTS_{k}")) for k in sets], axis=1
        )
        skin = self.document.skins[node.skin]
        inverse_bind = np.swapaxes(self.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4), -1, -2)
        names, world = self.joint_world_matrices()
        skinning = world @ inverse_bind  # (F, J, 4, 4)
        homogeneous = np.append(positions, np.ones((len(positions), 1)), axis=1)
        blended = np.einsum("vk,fvkij->fvij", weights, skinning[:, joints])
        skinned = np.einsum("fvij,vj->fvi", blended, homogeneous)[..., :3]
        return skinned, [names[j] for j in joints[np.arange(len(joints)), weights.argmax(axis=1)]]


def pygltflib_positions(path: Path) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions (F, J, 3) in our frame, posed from pygltflib's view of the file."""
    names, world = PygltflibFile(path).joint_world_matrices()
    return names, world[..., :3, 3] @ R_WORLD_FILE["y"].T


@pytest.mark.parametrize("clip_name", ["cmu_clip", "character_clip", "rig_clip"])
def test_validator_finds_no_errors_and_pygltflib_reads_the_motion(
    clip_name: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    clip: Clip = request.getfixturevalue(clip_name)
    paths = [tmp_path / "walk.gltf", tmp_path / "walk.glb"]
    for path in paths:
        save(clip, path)
    for report in khronos_reports(paths):
        assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"]
    for path in paths:
        names, positions = pygltflib_positions(path)
        assert names == list(clip.skeleton.names)
        assert positions.shape == (clip.n_frames, len(names), 3)
        assert np.abs(positions - clip.world_positions()).max() <= TOLERANCE_M


def test_the_validator_does_catch_problems(character_clip: Clip, tmp_path: Path) -> None:
    """The check above is live: a rotation key that is no unit quaternion is an error."""
    document = json.loads(gltf.dumps_gltf(character_clip, name="bad")[".gltf"])
    buffer = bytearray(gltf.dumps_gltf(character_clip, name="bad")[".bin"])
    rotation_view = document["bufferViews"][
        document["accessors"][document["animations"][0]["samplers"][1]["output"]]["bufferView"]
    ]
    np.frombuffer(buffer, "<f4", 4, rotation_view["byteOffset"])[:] = 0.0
    (tmp_path / "bad.gltf").write_text(json.dumps(document))
    (tmp_path / "bad.bin").write_bytes(bytes(buffer))
    assert khronos_reports([tmp_path / "bad.gltf"])[0]["numErrors"] > 0


def test_reader_resamples_channels_and_folds_the_parent_node(cmu_clip: Clip, tmp_path: Path) -> None:
    """As a DCC exports a rig: an armature node above the skeleton, some channels with fewer keys."""
    files = gltf.dumps_gltf(cmu_clip, name="rig")
    document = json.loads(files[".gltf"])
    document["nodes"].append(
        {
            "name": "Armature",
            "children": [0],
            "translation": [0.0, 0.0, -1.0],
            "rotation": Rotation.from_euler("y", 90, degrees=True).as_quat().tolist(),
        }
    )
    document["scenes"][0]["nodes"] = [len(document["nodes"]) - 1]
    # The left thigh's rotation keyed on every fourth frame only, as a keyframe reducer leaves it.
    buffer = bytearray(files[".bin"])
    thigh = cmu_clip.skeleton.index("LeftUpLeg")
    sampler = next(
        document["animations"][0]["samplers"][c["sampler"]]
        for c in document["animations"][0]["channels"]
        if c["target"] == {"node": thigh, "path": "rotation"}
    )
    sparse = {}
    for key, kind in (("input", "SCALAR"), ("output", "VEC4")):
        old = document["accessors"][sampler[key]]
        view = document["bufferViews"][old["bufferView"]]
        width = {"SCALAR": 1, "VEC4": 4}[kind]
        values = np.frombuffer(files[".bin"], "<f4", old["count"] * width, view["byteOffset"]).reshape(
            -1, width
        )[::4]
        document["bufferViews"].append({"buffer": 0, "byteOffset": len(buffer), "byteLength": values.nbytes})
        buffer += values.tobytes()
        document["accessors"].append(
            {**old, "bufferView": len(document["bufferViews"]) - 1, "count": len(values)}
        )
        if kind == "SCALAR":
            document["accessors"][-1].update(min=[float(values.min())], max=[float(values.max())])
        sparse[key] = len(document["accessors"]) - 1
    sampler.update(sparse)
    document["buffers"][0]["byteLength"] = len(buffer)
    (tmp_path / "rig.gltf").write_text(json.dumps(document))
    (tmp_path / "rig.bin").write_bytes(bytes(buffer))
    assert khronos_reports([tmp_path / "rig.gltf"])[0]["numErrors"] == 0
    back = gltf.read(tmp_path / "rig.gltf")
    assert back.n_frames == cmu_clip.n_frames  # resampled onto the finest time line
    # The armature node turns and shifts everything: in our frame, glTF's -Z is our +Y.
    R = R_WORLD_FILE["y"] @ Rotation.from_euler("y", 90, degrees=True).as_matrix() @ R_WORLD_FILE["y"].T
    moved = cmu_clip.world_positions() @ R.T + [0.0, 1.0, 0.0]
    keys = slice(0, None, 4)  # between keys the thigh is interpolated, on them it is exact
    assert np.abs(back.world_positions()[keys] - moved[keys]).max() <= TOLERANCE_M


def test_reading_back_bytes(character_clip: Clip) -> None:
    assert_same_motion(gltf.loads(gltf.dumps_glb(character_clip)), character_clip)


@pytest.mark.parametrize(
    "data, message",
    [
        (b"glTF\x01\x00\x00\x00" + bytes(12), "not a glTF 2.0 binary"),
        (b'{"asset": {"version": "1.0"}}', "not a glTF 2.0 document"),
        (b'{"asset": {"version": "2.0"}, "nodes": []}', "no skin"),
        (b"\x00\x01", "not JSON"),
    ],
)
def test_bad_gltf(data: bytes, message: str) -> None:
    with pytest.raises(FormatError, match=message):
        gltf.loads(data)


def test_missing_buffer_file(character_clip: Clip, tmp_path: Path) -> None:
    save(character_clip, tmp_path / "walk.gltf")
    (tmp_path / "walk.bin").unlink()
    with pytest.raises(FormatError, match="cannot read 'walk.bin', which it refers to"):
        gltf.read(tmp_path / "walk.gltf")
