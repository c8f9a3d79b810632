"""A rig's character carried into another format: retargeted onto the skinned rig of
test_user_rig (the CMU skeleton of 02_01, a cylinder per bone, an armature node, a texture),
here with every vertex blended between its bone's joint and that joint's parent (or over six
joints), as .gltf, .glb, an FBX rig or a USD rig, and written in another of glTF, USD and FBX,
the output skins the
rig's mesh with the new motion where glTF skinning of the same motion puts it (pygltflib's view
of the .glb the CLI writes for the glTF rig), its joints where the solve puts them, with the
rig's bind matrices, rest pose and texture. USD is read by UsdSkel and UsdValidation, FBX by
ufbx (in a process of its own, test_fbx) and, where installed, Blender's importer, glTF by the
Khronos validator and pygltflib.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from compare import TOLERANCE_M, assert_same_motion
from physcap.exporters import gltf
from physcap.exporters.axes import R_WORLD_FILE
from pxr import Usd, UsdGeom, UsdShade, UsdSkel
from scipy.spatial.transform import Rotation
from test_fbx import TARGETS, assert_reads_back, blender_import
from test_gltf import PygltflibFile, khronos_validation, pygltflib_positions
from test_usd import usdskel_world_positions, validation_issues
from test_user_rig import (  # noqa: F401  (fixtures)
    bones,
    gltf_rig,
    retarget_cli,
    skeleton_clip,
    texture_png,
    the_solve,
    usd_rig,
)

from physcap import exporters
from physcap.errors import FormatError
from physcap.records import Clip

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

PARENT_SHARE = 0.3  # each vertex's weight on its bone's parent joint


def accessor_span(document: dict, index: int) -> tuple[int, int]:
    """Where accessor ``index`` lies in the buffer: start and length in bytes (tightly packed)."""
    accessor = document["accessors"][index]
    view = document["bufferViews"][accessor["bufferView"]]
    start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    return start, view["byteLength"] - accessor.get("byteOffset", 0)


@pytest.fixture(scope="module")
def blended_rig(tmp_path_factory: pytest.TempPathFactory, gltf_rig: Path) -> Path:  # noqa: F811
    """test_user_rig's glTF rig with each vertex weighted 0.7 to its joint, 0.3 to that joint's parent."""
    folder = tmp_path_factory.mktemp("blended_rig")
    document = json.loads(gltf_rig.read_text())
    buffer = bytearray((gltf_rig.parent / "cmu_rig.bin").read_bytes())
    (primitive,) = document["meshes"][0]["primitives"]
    skin_joints = document["skins"][0]["joints"]
    parent_node = {c: i for i, node in enumerate(document["nodes"]) for c in node.get("children", [])}
    start, length = accessor_span(document, primitive["attributes"]["JOINTS_0"])
    joints = np.frombuffer(bytes(buffer[start : start + length]), "u1").reshape(-1, 4).copy()
    weights = np.zeros(joints.shape, "<f4")
    weights[:, 0] = 1.0
    for k, node in enumerate(skin_joints):
        parent = parent_node.get(node)
        if parent in skin_joints:
            rows = joints[:, 0] == k
            joints[rows, 1] = skin_joints.index(parent)
            weights[rows, :2] = [1.0 - PARENT_SHARE, PARENT_SHARE]
    buffer[start : start + length] = joints.tobytes()
    start, length = accessor_span(document, primitive["attributes"]["WEIGHTS_0"])
    buffer[start : start + length] = weights.tobytes()
    (folder / "cmu_rig.gltf").write_text(json.dumps(document))
    (folder / "cmu_rig.bin").write_bytes(bytes(buffer))
    (folder / "skin.png").write_bytes(texture_png())
    (report,) = khronos_validation([folder / "cmu_rig.gltf"])
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    return folder / "cmu_rig.gltf"


@pytest.fixture(scope="module")
def glb_rig(tmp_path_factory: pytest.TempPathFactory, blended_rig: Path) -> Path:
    """The blended rig as one .glb, its texture in the binary chunk."""
    document = json.loads(blended_rig.read_text())
    buffer = (blended_rig.parent / "cmu_rig.bin").read_bytes()
    image = texture_png()
    document["bufferViews"].append({"buffer": 0, "byteOffset": len(buffer), "byteLength": len(image)})
    document["images"] = [{"bufferView": len(document["bufferViews"]) - 1, "mimeType": "image/png"}]
    buffer += image + b"\0" * (-len(image) % 4)
    document["buffers"] = [{"byteLength": len(buffer)}]
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    path = tmp_path_factory.mktemp("glb_rig") / "cmu_rig.glb"
    path.write_bytes(
        struct.pack("<III", 0x46546C67, 2, 28 + len(text) + len(buffer))
        + struct.pack("<I", len(text))
        + b"JSON"
        + text
        + struct.pack("<I", len(buffer))
        + b"BIN\0"
        + buffer
    )
    (report,) = khronos_validation([path])
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    return path


@pytest.fixture(scope="module", params=["gltf", "glb"])
def rig(request: pytest.FixtureRequest) -> Path:
    return request.getfixturevalue(f"{request.param}_rig" if request.param == "glb" else "blended_rig")


def glb_skinning(rig: Path, out: Path) -> tuple[np.ndarray, np.ndarray]:
    """What glTF skinning makes of the motion on the rig: the .glb the CLI writes for it, skinned
    by pygltflib's view of it: vertices (F, V, 3) and the rig's inverse bind matrices (J, 4, 4),
    both in the glTF frame."""
    read = PygltflibFile(retarget_cli(rig, out, "gltf"))
    skinned, _ = read.skinned_body()
    inverse_bind = read.accessor(read.document.skins[0].inverseBindMatrices).reshape(-1, 4, 4)
    return skinned, np.swapaxes(inverse_bind, 1, 2)


@pytest.fixture(scope="module")
def glb_motion(rig: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[np.ndarray, np.ndarray]:
    return glb_skinning(rig, tmp_path_factory.mktemp("glb_out"))


@pytest.fixture(scope="module")
def blended_motion(blended_rig: Path, tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    """The blended rig's vertices under glTF skinning (F, V, 3), in our world."""
    skinned, _ = glb_skinning(blended_rig, tmp_path_factory.mktemp("glb_out"))
    return skinned @ R_WORLD_FILE["y"].T


def usdskel_skinned(stage: Usd.Stage, frames: list[int]) -> dict[str, np.ndarray]:
    """Each mesh's points (len(frames), V, 3) in our world, as UsdSkel skins them at those frames."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(binding.GetSkeleton())
    codes = sorted(query.GetAnimQuery().GetJointTransformTimeSamples())
    R_world_file = R_WORLD_FILE[UsdGeom.GetStageUpAxis(stage).lower()]
    scale = UsdGeom.GetStageMetersPerUnit(stage)
    # Skinned points are in the skeleton's space: its prim's transform puts them in the world.
    T_world_skel = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(binding.GetSkeleton().GetPrim())).T
    out = {}
    for target in binding.GetSkinningTargets():
        posed = []
        for frame in frames:
            code = Usd.TimeCode(codes[frame])
            points = target.GetPrim().GetAttribute("points").Get()
            assert target.ComputeSkinnedPoints(query.ComputeSkinningTransforms(code), points, code)
            in_skel = np.array(points, dtype=np.float64)
            in_file = in_skel @ T_world_skel[:3, :3].T + T_world_skel[:3, 3]
            posed.append(in_file * scale @ R_world_file.T)
        out[target.GetPrim().GetName()] = np.array(posed)
    return out


def gltf_skinned_meshes(path: Path) -> dict[str, np.ndarray]:
    """Every skinned mesh's vertices (F, V, 3) in our world, skinned as glTF defines it from
    pygltflib's view of the file (its joints posed by test_gltf), by mesh node name."""
    read = PygltflibFile(path)
    _, world = read.joint_world_matrices()
    out = {}
    for node in read.document.nodes:
        if node.mesh is None:
            continue
        (primitive,) = read.document.meshes[node.mesh].primitives
        sets = [k for k in range(8) if getattr(primitive.attributes, f"JOINTS_{k}", None) is not None]
        joints = np.concatenate(
            [read.accessor(getattr(primitive.attributes, f"JOINTS_{k}")) for k in sets], 1
        )
        weights = np.concatenate(
            [read.accessor(getattr(primitive.attributes, f"WEIGHTS_{k}")) for k in sets], 1
        )
        inverse_bind = read.accessor(read.document.skins[node.skin].inverseBindMatrices).reshape(-1, 4, 4)
        skinning = world @ np.swapaxes(inverse_bind, 1, 2)
        points = read.accessor(primitive.attributes.POSITION)
        homogeneous = np.append(points, np.ones((len(points), 1)), axis=1)
        blended = np.einsum("vk,fvkij->fvij", weights, skinning[:, joints.astype(int)])
        out[node.name] = np.einsum("fvij,vj->fvi", blended, homogeneous)[..., :3] @ R_WORLD_FILE["y"].T
    return out


def test_a_gltf_rig_written_as_usd_is_the_users_character_moving(
    rig: Path, glb_motion: tuple[np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    out = retarget_cli(rig, tmp_path / "out", "usd")
    solve = the_solve(rig)
    stage = Usd.Stage.Open(str(out))
    assert validation_issues(stage) == []
    assert np.abs(usdskel_world_positions(stage) - solve.world_positions()).max() <= TOLERANCE_M
    # The rig's mesh, with its influences and its bind matrices.
    rig_file = PygltflibFile(rig)
    (primitive,) = rig_file.document.meshes[0].primitives
    (mesh,) = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert np.array_equal(
        np.array(mesh.GetPointsAttr().Get()), rig_file.accessor(primitive.attributes.POSITION)
    )
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    assert binding.GetJointIndicesPrimvar().GetElementSize() == 4
    weights = np.array(binding.GetJointWeightsPrimvar().Get()).reshape(-1, 4)
    assert np.array_equal(weights, rig_file.accessor(primitive.attributes.WEIGHTS_0))
    skinned, inverse_bind = glb_motion
    (skeleton_path,) = binding.GetSkeletonRel().GetTargets()
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(skeleton_path))
    names = list(skeleton.GetJointNamesAttr().Get())
    skin_names = [rig_file.document.nodes[j].name for j in rig_file.document.skins[0].joints]
    bind = np.swapaxes(np.array(skeleton.GetBindTransformsAttr().Get()), 1, 2)[
        [names.index(n) for n in skin_names]
    ]
    assert np.abs(bind @ inverse_bind - np.eye(4)).max() < 1e-6
    # Its rest pose: every joint below the root where the rig's node puts it.
    rest = np.swapaxes(np.array(skeleton.GetRestTransformsAttr().Get()), 1, 2)
    for j in rig_file.document.skins[0].joints[1:]:
        node = rig_file.document.nodes[j]
        local = rest[names.index(node.name)]
        assert np.allclose(local[:3, 3], node.translation, atol=1e-9), node.name
        assert np.allclose(local[:3, :3], Rotation.from_quat(node.rotation).as_matrix(), atol=1e-9), node.name
    # Its texture beside the file, bound through a UsdPreviewSurface.
    material, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    texture = surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source
    file = UsdShade.Shader(texture.GetPrim()).GetInput("file").Get()
    assert (
        Path(file.resolvedPath).parent == out.parent and Path(file.resolvedPath).read_bytes() == texture_png()
    )
    # UsdSkel skins it where glTF skinning of the same motion puts it.
    frames = [0, solve.n_frames // 2, solve.n_frames - 1]
    (posed,) = usdskel_skinned(stage, frames).values()
    want = skinned[frames] @ R_WORLD_FILE["y"].T
    error = np.abs(posed - want).max()
    assert error <= TOLERANCE_M, f"skinned vertices differ by {error * 1e3:.4f} mm"


def test_usd_axes_and_units_of_a_gltf_rig(
    blended_rig: Path, blended_motion: np.ndarray, tmp_path: Path
) -> None:
    solve = the_solve(blended_rig)
    frames = [0, solve.n_frames - 1]
    for up, metres_per_unit in (("z", 0.01), ("y", 1.0)):
        path = tmp_path / f"take-{up}.usdc"
        written = exporters.save(solve, path, rig=blended_rig, up=up, metres_per_unit=metres_per_unit)
        assert [p.name for p in written] == [path.name, f"take-{up}_skin.png"]
        stage = Usd.Stage.Open(str(path))
        assert validation_issues(stage) == []
        assert UsdGeom.GetStageMetersPerUnit(stage) == metres_per_unit
        (posed,) = usdskel_skinned(stage, frames).values()
        assert np.abs(posed - blended_motion[frames]).max() <= TOLERANCE_M


def test_a_gltf_rig_written_as_fbx_is_the_users_character_moving(
    rig: Path, glb_motion: tuple[np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    out = retarget_cli(rig, tmp_path / "out", "fbx")
    solve = the_solve(rig)
    read = assert_reads_back(out, solve, 120.0, "E120_FPS")  # joints within 0.1 mm on every frame
    rig_file = PygltflibFile(rig)
    (primitive,) = rig_file.document.meshes[0].primitives
    joints = rig_file.accessor(primitive.attributes.JOINTS_0)[
        rig_file.accessor(primitive.attributes.WEIGHTS_0) > 0
    ]
    (mesh,) = read["meshes"]
    assert mesh == {
        "vertices": rig_file.document.accessors[primitive.attributes.POSITION].count,
        "faces": rig_file.document.accessors[primitive.indices].count // 3,
        "clusters": len(np.unique(joints)),
        "diffuse": pytest.approx(rig_file.document.materials[0].pbrMetallicRoughness.baseColorFactor[:3]),
        "texture": texture_png().hex(),
    }
    skinned = np.array(read["skinned"])
    want = glb_motion[0] @ R_WORLD_FILE["y"].T
    assert skinned.shape == want.shape
    error = np.abs(skinned - want).max()
    assert error <= TOLERANCE_M, f"skinned vertices differ by {error * 1e3:.4f} mm"


def test_fbx_presets_of_a_gltf_rig(blended_rig: Path, blended_motion: np.ndarray, tmp_path: Path) -> None:
    solve = the_solve(blended_rig)
    want = blended_motion
    for target in TARGETS:
        path = tmp_path / f"take-{target}.fbx"
        exporters.save(solve, path, rig=blended_rig, target=target)
        read = assert_reads_back(path, solve, 120.0, "E120_FPS")
        assert read["unit_meters"] == pytest.approx(TARGETS[target][1])
        assert np.abs(np.array(read["skinned"]) - want).max() <= TOLERANCE_M


@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender is not installed (optional)")
def test_blender_imports_the_users_character(
    glb_rig: Path, blended_motion: np.ndarray, tmp_path: Path
) -> None:
    out = retarget_cli(glb_rig, tmp_path / "out", "fbx")
    result = blender_import(out)
    solve = the_solve(glb_rig)
    assert result["fps"] == pytest.approx(120.0) and len(result["frames"]) == solve.n_frames
    skinned = np.array(result["skinned"])
    want = blended_motion  # the .glb rig is the blended one in one file
    assert skinned.shape == want.shape
    error = np.abs(skinned - want).max()
    assert error <= TOLERANCE_M, f"Blender's skinned vertices differ by {error * 1e3:.4f} mm"


@pytest.fixture(scope="module")
def fbx_rig(tmp_path_factory: pytest.TempPathFactory, blended_rig: Path) -> Path:
    """The blended rig as an FBX rig (the unreal preset: Z up, centimetres), written at rest by
    our FBX writer: its mesh, clusters, bind pose and embedded texture."""
    skeleton = gltf.read(blended_rig).skeleton
    rest = Clip(skeleton, np.zeros(1), skeleton.offsets[:1].copy(), skeleton.rest_rotations[None].copy())
    path = tmp_path_factory.mktemp("fbx_rig") / "cmu_rig.fbx"
    exporters.save(rest, path, rig=blended_rig, target="unreal")
    return path


def test_an_fbx_rig_keeps_its_character_in_every_format(
    fbx_rig: Path, blended_motion: np.ndarray, tmp_path: Path
) -> None:
    solve = the_solve(fbx_rig)
    # FBX: read back by ufbx, the mesh skinned where glTF skinning puts the glTF rig's.
    read = assert_reads_back(retarget_cli(fbx_rig, tmp_path / "fbx", "fbx"), solve, 120.0, "E120_FPS")
    assert read["meshes"][0]["texture"] == texture_png().hex()
    assert np.abs(np.array(read["skinned"]) - blended_motion).max() <= TOLERANCE_M
    # glTF: valid, drawn, its texture in the buffer, skinned by pygltflib the same.
    glb = retarget_cli(fbx_rig, tmp_path / "gltf", "gltf")
    (report,) = khronos_validation([glb])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"]
    assert report["info"]["drawCallCount"] == 1
    moved = PygltflibFile(glb)
    (image,) = moved.document.images
    view = moved.document.bufferViews[image.bufferView]
    assert moved.blob[view.byteOffset : view.byteOffset + view.byteLength] == texture_png()
    skinned, _ = moved.skinned_body()
    assert np.abs(skinned @ R_WORLD_FILE["y"].T - blended_motion).max() <= TOLERANCE_M
    names, positions = pygltflib_positions(glb)
    expected = solve.world_positions()[:, [solve.skeleton.index(name) for name in names]]
    assert np.abs(positions - expected).max() <= TOLERANCE_M
    # USD: valid, skinned by UsdSkel the same.
    stage = Usd.Stage.Open(str(retarget_cli(fbx_rig, tmp_path / "usd", "usd")))
    assert validation_issues(stage) == []
    frames = [0, solve.n_frames // 2, solve.n_frames - 1]
    (posed,) = usdskel_skinned(stage, frames).values()
    assert np.abs(posed - blended_motion[frames]).max() <= TOLERANCE_M


def test_an_fbx_rig_whose_image_cannot_be_carried_is_refused(fbx_rig: Path, tmp_path: Path) -> None:
    data = fbx_rig.read_bytes()
    assert data.count(b"skin.png") == 5  # its file name: three times in the Video, twice in the Texture
    bad = tmp_path / "cmu_rig.fbx"
    bad.write_bytes(data.replace(b"skin.png", b"skin.tga"))  # the same length: offsets stay
    solve = the_solve(fbx_rig)
    for suffix in (".glb", ".usda", ".fbx"):
        with pytest.raises(FormatError, match="texture 'skin.tga': only PNG and JPEG images are carried"):
            exporters.save(solve, tmp_path / f"take{suffix}", rig=bad)
    assert [p.name for p in tmp_path.iterdir()] == ["cmu_rig.fbx"]


def test_an_fbx_rig_whose_image_is_a_file_beside_it(fbx_rig: Path, tmp_path: Path) -> None:
    data = fbx_rig.read_bytes()
    assert data.count(b"\x07Content") == 1  # the Video's embedded image, renamed: not read as one
    rig = tmp_path / "rig" / "cmu_rig.fbx"
    rig.parent.mkdir()
    rig.write_bytes(data.replace(b"\x07Content", b"\x07Unknown"))
    solve = the_solve(fbx_rig)
    with pytest.raises(FormatError, match="cannot read the texture 'skin.png'"):
        exporters.save(solve, tmp_path / "take.glb", rig=rig)
    (rig.parent / "skin.png").write_bytes(texture_png())
    exporters.save(solve, tmp_path / "take.glb", rig=rig)
    moved = PygltflibFile(tmp_path / "take.glb")
    (image,) = moved.document.images
    view = moved.document.bufferViews[image.bufferView]
    assert moved.blob[view.byteOffset : view.byteOffset + view.byteLength] == texture_png()


def test_a_rig_without_meshes_gives_its_skeleton(cmu_clip: Clip, tmp_path: Path) -> None:
    rig = tmp_path / "skeleton.glb"
    exporters.save(cmu_clip, rig)  # a skin and its joints, nothing drawn
    for path in (tmp_path / "take.usda", tmp_path / "take.fbx", tmp_path / "take.glb"):
        exporters.save(cmu_clip, path, rig=rig if path.suffix != ".glb" else tmp_path / "take.fbx")
        assert_same_motion(exporters.load(path), cmu_clip)
    stage = Usd.Stage.Open(str(tmp_path / "take.usda"))
    assert validation_issues(stage) == [] and not [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    (report,) = khronos_validation([tmp_path / "take.glb"])
    assert report["issues"]["numErrors"] == 0 and "meshes" not in json.loads(
        PygltflibFile(tmp_path / "take.glb").document.to_json()
    )


WIDE_WEIGHTS = np.array([0.4, 0.2, 0.15, 0.1, 0.1, 0.05])  # on a vertex's joint and its ancestors


@pytest.fixture(scope="module")
def wide_rig(tmp_path_factory: pytest.TempPathFactory, blended_rig: Path) -> Path:
    """The blended rig with each vertex on its joint and up to five of its ancestors: six
    influences, in JOINTS_0/WEIGHTS_0 and JOINTS_1/WEIGHTS_1."""
    folder = tmp_path_factory.mktemp("wide_rig")
    document = json.loads(blended_rig.read_text())
    buffer = bytearray((blended_rig.parent / "cmu_rig.bin").read_bytes())
    attributes = document["meshes"][0]["primitives"][0]["attributes"]
    skin_joints = document["skins"][0]["joints"]
    parent_node = {c: i for i, node in enumerate(document["nodes"]) for c in node.get("children", [])}
    start, length = accessor_span(document, attributes["JOINTS_0"])
    own = np.frombuffer(bytes(buffer[start : start + length]), "u1").reshape(-1, 4)[:, 0]
    joints = np.zeros((len(own), 8), "u1")
    weights = np.zeros((len(own), 8), "<f4")
    for v, joint in enumerate(own):
        chain = [int(joint)]
        while len(chain) < len(WIDE_WEIGHTS) and parent_node.get(skin_joints[chain[-1]]) in skin_joints:
            chain.append(skin_joints.index(parent_node[skin_joints[chain[-1]]]))
        joints[v, : len(chain)] = chain
        weights[v, : len(chain)] = WIDE_WEIGHTS[: len(chain)] / WIDE_WEIGHTS[: len(chain)].sum()
    buffer[start : start + length] = joints[:, :4].tobytes()
    start, length = accessor_span(document, attributes["WEIGHTS_0"])
    buffer[start : start + length] = weights[:, :4].tobytes()
    for name, values, component in (("JOINTS_1", joints[:, 4:], 5121), ("WEIGHTS_1", weights[:, 4:], 5126)):
        view = {"buffer": 0, "byteOffset": len(buffer), "byteLength": values.nbytes, "target": 34962}
        document["bufferViews"].append(view)
        buffer += values.tobytes()
        accessor = {"bufferView": len(document["bufferViews"]) - 1, "componentType": component}
        document["accessors"].append({**accessor, "count": len(values), "type": "VEC4"})
        attributes[name] = len(document["accessors"]) - 1
    document["buffers"][0]["byteLength"] = len(buffer)
    (folder / "cmu_rig.gltf").write_text(json.dumps(document))
    (folder / "cmu_rig.bin").write_bytes(bytes(buffer))
    (folder / "skin.png").write_bytes(texture_png())
    (report,) = khronos_validation([folder / "cmu_rig.gltf"])
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    return folder / "cmu_rig.gltf"


def test_more_than_four_influences_are_carried(wide_rig: Path, tmp_path: Path) -> None:
    skinned, _ = glb_skinning(wide_rig, tmp_path / "glb")
    want = skinned @ R_WORLD_FILE["y"].T
    stage = Usd.Stage.Open(str(retarget_cli(wide_rig, tmp_path / "usd", "usd")))
    assert validation_issues(stage) == []
    (mesh,) = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert UsdSkel.BindingAPI(mesh).GetJointWeightsPrimvar().GetElementSize() == 8
    frames = [0, len(want) - 1]
    (posed,) = usdskel_skinned(stage, frames).values()
    assert np.abs(posed - want[frames]).max() <= TOLERANCE_M
    fbx_out = retarget_cli(wide_rig, tmp_path / "fbx", "fbx")
    read = assert_reads_back(fbx_out, the_solve(wide_rig), 120.0, "E120_FPS")
    assert np.abs(np.array(read["skinned"]) - want).max() <= TOLERANCE_M
    # That FBX as a rig, to glTF: the influences in two sets of four again.
    glb = retarget_cli(fbx_out, tmp_path / "from_fbx", "gltf")
    (report,) = khronos_validation([glb])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"]
    again, _ = PygltflibFile(glb).skinned_body()
    assert np.abs(again @ R_WORLD_FILE["y"].T - want).max() <= TOLERANCE_M
    # Every non-zero weight of the rig's, in its cluster: up to six a vertex.
    rig_file = PygltflibFile(wide_rig)
    attributes = rig_file.document.meshes[0].primitives[0].attributes
    rig_weights = np.concatenate(
        [rig_file.accessor(attributes.WEIGHTS_0), rig_file.accessor(attributes.WEIGHTS_1)], axis=1
    )
    assert (rig_weights > 0).sum(axis=1).max() == len(WIDE_WEIGHTS)
    assert len(read["weights"]) == np.count_nonzero(rig_weights)


@pytest.fixture(scope="module")
def usd_carried_rig(tmp_path_factory: pytest.TempPathFactory, blended_rig: Path) -> Path:
    """The blended rig as a USD rig (Z up, centimetres), written at rest by our USD writer: its
    mesh bound by vertex influences, a UsdPreviewSurface and its texture beside the file."""
    skeleton = gltf.read(blended_rig).skeleton
    rest = Clip(skeleton, np.zeros(1), skeleton.offsets[:1].copy(), skeleton.rest_rotations[None].copy())
    path = tmp_path_factory.mktemp("usd_rig") / "cmu_rig.usda"
    exporters.save(rest, path, rig=blended_rig, up="z", metres_per_unit=0.01)
    return path


def test_a_usd_rig_keeps_its_character_in_glb_and_fbx(
    usd_carried_rig: Path, blended_motion: np.ndarray, tmp_path: Path
) -> None:
    solve = the_solve(usd_carried_rig)
    glb = retarget_cli(usd_carried_rig, tmp_path / "gltf", "gltf")
    (report,) = khronos_validation([glb])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"]
    assert report["info"]["drawCallCount"] == 1
    (skinned,) = gltf_skinned_meshes(glb).values()
    assert np.abs(skinned - blended_motion).max() <= TOLERANCE_M
    moved = PygltflibFile(glb)
    (image,) = moved.document.images
    view = moved.document.bufferViews[image.bufferView]
    assert moved.blob[view.byteOffset : view.byteOffset + view.byteLength] == texture_png()
    read = assert_reads_back(retarget_cli(usd_carried_rig, tmp_path / "fbx", "fbx"), solve, 120.0, "E120_FPS")
    assert read["meshes"][0]["texture"] == texture_png().hex()
    assert np.abs(np.array(read["skinned"]) - blended_motion).max() <= TOLERANCE_M


def test_a_left_handed_usd_mesh_keeps_its_front_faces(usd_carried_rig: Path, tmp_path: Path) -> None:
    """The same mesh authored left-handed (each face's corners reversed) gives the same triangles."""
    stage = Usd.Stage.Open(str(usd_carried_rig))
    (mesh,) = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    corners = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    mesh.GetFaceVertexIndicesAttr().Set(corners[:, ::-1].ravel().tolist())
    mesh.GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.vertex  # per point: unchanged by the reversal
    flipped = tmp_path / "left_handed.usda"
    stage.GetRootLayer().Export(str(flipped))
    texture = usd_carried_rig.parent / "cmu_rig_skin.png"
    (tmp_path / texture.name).write_bytes(texture.read_bytes())  # where its asset path points
    solve = the_solve(usd_carried_rig)
    for rig, name in ((usd_carried_rig, "right.glb"), (flipped, "left.glb")):
        exporters.save(solve, tmp_path / name, rig=rig)
    right, left = PygltflibFile(tmp_path / "right.glb"), PygltflibFile(tmp_path / "left.glb")
    indices = right.document.meshes[0].primitives[0].indices
    assert np.array_equal(left.accessor(indices), right.accessor(indices))
    assert np.array_equal(left.accessor(indices).reshape(-1, 3), corners)


def test_a_placed_usd_rig_with_rigid_meshes_to_glb(usd_rig: Path, bones: dict, tmp_path: Path) -> None:  # noqa: F811
    """test_user_rig's USD rig (its skeleton prim moved, each mesh bound wholly to one joint by a
    constant primvar): the .glb's skinning puts every mesh where UsdSkel skins the rig's own."""
    glb = retarget_cli(usd_rig, tmp_path / "gltf", "gltf")
    (report,) = khronos_validation([glb])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"]
    stage = Usd.Stage.Open(str(retarget_cli(usd_rig, tmp_path / "usd", "usd")))
    got = gltf_skinned_meshes(glb)
    frames = [0, len(next(iter(got.values()))) - 1]
    want = usdskel_skinned(stage, frames)
    assert sorted(got) == sorted(want) == sorted(bones)  # a mesh per bone group, named after its joint
    for name, posed in want.items():
        assert np.abs(got[name][frames] - posed).max() <= TOLERANCE_M, name


def rewritten(rig: Path, folder: Path, change) -> Path:
    """A copy of ``rig`` (a .gltf beside its .bin and image) with its document changed by ``change``."""
    folder.mkdir()
    document = json.loads(rig.read_text())
    change(document)
    for name in ("cmu_rig.bin", "skin.png"):
        (folder / name).write_bytes((rig.parent / name).read_bytes())
    (folder / rig.name).write_text(json.dumps(document))
    return folder / rig.name


def test_a_rig_mesh_that_cannot_be_carried_is_refused_and_nothing_written(
    blended_rig: Path, tmp_path: Path
) -> None:
    def morph(document: dict) -> None:
        primitive = document["meshes"][0]["primitives"][0]
        primitive["targets"] = [{"POSITION": primitive["attributes"]["POSITION"]}]

    def unskinned(document: dict) -> None:
        document["nodes"].append({"name": "prop", "mesh": 0})

    def lines(document: dict) -> None:
        document["meshes"][0]["primitives"][0]["mode"] = 1

    def webp(document: dict) -> None:
        document["images"] = [{"uri": "data:image/webp;base64,UklGRg=="}]

    solve = the_solve(blended_rig)
    cases = [
        (morph, "mesh 'body' has morph targets, which only glTF output carries"),
        (unskinned, "mesh 'body' is not skinned to the rig's skin"),
        (lines, "primitive mode 1 is not triangles"),
        (webp, "image 'image_0' is image/webp: only PNG and JPEG are carried"),
    ]
    for k, (change, message) in enumerate(cases):
        bad = rewritten(blended_rig, tmp_path / f"rig{k}", change)
        for suffix in (".usda", ".fbx"):
            path = tmp_path / f"take{k}{suffix}"
            with pytest.raises(FormatError, match=message) as raised:
                exporters.save(solve, path, rig=bad)
            assert "\n" not in str(raised.value) and str(bad) in str(raised.value)
        assert list(tmp_path.glob(f"take{k}*")) == []
