"""The user's character, animated: retargeting onto a skinned glTF or USD rig writes the rig's own
file back (meshes, skins, materials, textures, rest pose and bind matrices untouched) with the new
animation on its own joints.

The rigs are made here from real data: the CMU skeleton of 02_01 with a mesh of one cylinder per
bone, skinned by our writers, then dressed as a DCC leaves a rig (an armature node above the
skeleton, a texture in a file beside it, no animation; for USD centimetres, Z up, a placed
skeleton and a textured material).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from compare import TOLERANCE_M, assert_same_motion
from physcap.exporters import gltf, usd
from physcap.retarget.batch import SUFFIXES, Options, read_clip, retarget_files
from physcap.retarget.mapping import suggest_mapping
from physcap.retarget.rig import load_rig, rig_from_skeleton
from physcap.retarget.solve import Retargeter, bind
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdSkel
from scipy.spatial.transform import Rotation
from shared_paths import CMU
from test_body import SAMPLE, assert_body_follows_joints
from test_gltf import PygltflibFile, khronos_validation, pygltflib_positions
from test_usd import usdskel_world_positions, validation_issues
from typer.testing import CliRunner

from physcap import exporters
from physcap.capture import CaptureOptions, capture
from physcap.cli import app
from physcap.errors import FormatError
from physcap.mocap import CMU_METRES_PER_UNIT
from physcap.records import Clip

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

RUN = CMU / "16_35.bvh"  # another subject's run, retargeted onto the rig made of 02_01


@pytest.fixture(scope="module")
def skeleton_clip(cmu_clip: Clip) -> Clip:
    """One frame of the CMU skeleton of 02_01 at rest."""
    skeleton = cmu_clip.skeleton
    return Clip(skeleton, np.zeros(1), skeleton.offsets[:1].copy(), skeleton.rest_rotations[None].copy())


@pytest.fixture(scope="module")
def bones(skeleton_clip: Clip) -> dict[str, trimesh.Trimesh]:
    """A cylinder along each bone over 1 cm, in its parent joint's frame."""
    skeleton = skeleton_clip.skeleton
    meshes: dict[str, list[trimesh.Trimesh]] = {}
    for j, parent in enumerate(skeleton.parents):
        if parent >= 0 and np.linalg.norm(skeleton.offsets[j]) > 0.01:
            segment = np.array([np.zeros(3), skeleton.offsets[j]])
            meshes.setdefault(skeleton.names[parent], []).append(
                trimesh.creation.cylinder(radius=0.03, segment=segment, sections=12)
            )
    return {name: trimesh.util.concatenate(parts) for name, parts in meshes.items()}


def texture_png() -> bytes:
    """A small checker texture."""
    ok, data = cv2.imencode(".png", (np.indices((16, 16)).sum(axis=0) % 2 * 255).astype(np.uint8))
    assert ok
    return data.tobytes()


@pytest.fixture(scope="module")
def gltf_rig(tmp_path_factory: pytest.TempPathFactory, skeleton_clip: Clip, bones: dict) -> Path:
    folder = tmp_path_factory.mktemp("gltf_rig")
    files = gltf.dumps_gltf(skeleton_clip, name="cmu_rig", proxies=bones)
    document, buffer = json.loads(files[".gltf"]), bytearray(files[".bin"])
    # An armature node above the skeleton, turned and moved, as a DCC exports one.
    document["nodes"].append(
        {
            "name": "Armature",
            "children": [0],
            "translation": [0.5, 0.0, -0.25],
            "rotation": Rotation.from_euler("y", 30, degrees=True).as_quat().tolist(),
        }
    )
    document["scenes"][0]["nodes"] = [len(document["nodes"]) - 1, document["scenes"][0]["nodes"][1]]
    del document["animations"]
    # Texture coordinates and a texture in a file beside the rig.
    primitive = document["meshes"][0]["primitives"][0]
    count = document["accessors"][primitive["attributes"]["POSITION"]]["count"]
    uv = np.random.default_rng(3).uniform(0, 1, (count, 2)).astype("<f4")
    document["bufferViews"].append(
        {"buffer": 0, "byteOffset": len(buffer), "byteLength": uv.nbytes, "target": 34962}
    )
    buffer += uv.tobytes()
    document["accessors"].append(
        {
            "bufferView": len(document["bufferViews"]) - 1,
            "componentType": 5126,
            "count": count,
            "type": "VEC2",
        }
    )
    primitive["attributes"]["TEXCOORD_0"] = len(document["accessors"]) - 1
    document["buffers"][0]["byteLength"] = len(buffer)
    document["images"] = [{"uri": "skin.png"}]
    document["samplers"] = [{"magFilter": 9728}]
    document["textures"] = [{"source": 0, "sampler": 0}]
    document["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    (folder / "cmu_rig.gltf").write_text(json.dumps(document))
    (folder / "cmu_rig.bin").write_bytes(bytes(buffer))
    (folder / "skin.png").write_bytes(texture_png())
    (report,) = khronos_validation([folder / "cmu_rig.gltf"])
    assert report["issues"]["numErrors"] == 0 and report["info"]["drawCallCount"] == 1, report["issues"]
    return folder / "cmu_rig.gltf"


@pytest.fixture(scope="module")
def usd_rig(tmp_path_factory: pytest.TempPathFactory, skeleton_clip: Clip, bones: dict) -> Path:
    folder = tmp_path_factory.mktemp("usd_rig")
    stage = Usd.Stage.Open(Sdf.Layer.CreateAnonymous(".usda"))
    stage.GetRootLayer().ImportFromString(
        usd.dumps_usda(skeleton_clip, up="z", metres_per_unit=0.01, proxies=bones, name="cmu_rig")
    )
    root = stage.GetDefaultPrim().GetPath()
    stage.RemovePrim(root.AppendChild("Animation"))  # a rig at rest, with no animation
    UsdSkel.BindingAPI(
        stage.GetPrimAtPath(root.AppendChild("Skeleton"))
    ).GetAnimationSourceRel().ClearTargets(True)
    UsdGeom.Xformable(stage.GetPrimAtPath(root.AppendChild("Skeleton"))).AddTranslateOp().Set(
        (20.0, -10.0, 0.0)
    )
    material = UsdShade.Material.Define(stage, root.AppendChild("Skin"))
    texture = UsdShade.Shader.Define(stage, material.GetPath().AppendChild("Texture"))
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./skin.png")
    for mesh in stage.GetPrimAtPath(root.AppendChild("Body")).GetChildren():
        UsdShade.MaterialBindingAPI.Apply(mesh).Bind(material)
    stage.GetRootLayer().Export(str(folder / "cmu_rig.usda"))
    (folder / "skin.png").write_bytes(texture_png())
    return folder / "cmu_rig.usda"


def retarget_cli(rig: Path, out: Path, fmt: str) -> Path:
    result = CliRunner().invoke(
        app,
        [
            "retarget",
            str(RUN),
            "--rig",
            str(rig),
            "--out",
            str(out),
            "--format",
            fmt,
            "--src-units",
            str(CMU_METRES_PER_UNIT),
            "-j",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "retargeted 1 of 1 clips" in result.output
    return out / f"16_35{SUFFIXES[fmt]}"


def the_solve(rig: Path) -> Clip:
    """What the batch solves for the run on ``rig``, built here from the same parts."""
    run = read_clip(RUN, metres_per_unit=CMU_METRES_PER_UNIT)
    target = load_rig(rig)
    source = rig_from_skeleton(run.skeleton, name="cmu_16")
    return Retargeter(
        bind(target, suggest_mapping(target)), None, source, suggest_mapping(source), fps=run.fps
    ).retarget(run)


def test_a_gltf_rig_comes_back_as_the_users_character_moving(
    gltf_rig: Path, bones: dict, tmp_path: Path
) -> None:
    out = retarget_cli(gltf_rig, tmp_path / "out", "gltf")
    solve = the_solve(gltf_rig)
    rig_report, report = khronos_validation([gltf_rig, out])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"][
        "messages"
    ]
    assert report["info"]["drawCallCount"] == 1 and report["info"]["animationCount"] == 1
    # Nothing more to say about it than about the rig itself (which holds the accessors of the
    # animation that was taken out of it, unused).
    assert report["issues"]["messages"] == rig_report["issues"]["messages"]
    rig, moved = PygltflibFile(gltf_rig), PygltflibFile(out)
    # The rig's meshes, skin, material, texture and image, as they were.
    before, after = json.loads(rig.document.to_json()), json.loads(moved.document.to_json())
    for kind in ("meshes", "skins", "materials", "textures", "samplers", "scenes"):
        assert after[kind] == before[kind], kind
    (primitive,) = before["meshes"][0]["primitives"]
    accessors = [
        *primitive["attributes"].values(),
        primitive["indices"],
        before["skins"][0]["inverseBindMatrices"],
    ]
    for index in accessors:
        assert np.array_equal(moved.accessor(index), rig.accessor(index))
    (image,) = moved.document.images
    view = moved.document.bufferViews[image.bufferView]
    assert image.uri is None and image.mimeType == "image/png"
    assert moved.blob[view.byteOffset : view.byteOffset + view.byteLength] == texture_png()
    # Its rest pose: every node's rest transform, the armature's too.
    for before, after in zip(rig.document.nodes, moved.document.nodes, strict=True):
        assert (after.name, after.translation, after.rotation, after.children) == (
            before.name,
            before.translation,
            before.rotation,
            before.children,
        )
    # Its joints where the solve puts them, read by pygltflib and by our reader; its mesh follows.
    names, positions = pygltflib_positions(out)
    expected = solve.world_positions()[:, [solve.skeleton.index(name) for name in names]]
    assert np.abs(positions - expected).max() <= TOLERANCE_M
    assert_same_motion(exporters.load(out), solve)
    assert_body_follows_joints(out, solve, bones)


def test_a_usd_rig_comes_back_as_the_users_character_moving(
    usd_rig: Path, bones: dict, tmp_path: Path
) -> None:
    out = retarget_cli(usd_rig, tmp_path / "out", "usd")
    solve = the_solve(usd_rig)
    rig, moved = Usd.Stage.Open(str(usd_rig)), Usd.Stage.Open(str(out))
    assert validation_issues(moved) == []
    assert (UsdGeom.GetStageUpAxis(moved), UsdGeom.GetStageMetersPerUnit(moved)) == ("Z", 0.01)
    assert moved.GetTimeCodesPerSecond() == 120
    meshes = {p.GetPath(): p for p in rig.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert sorted(p.GetPath() for p in moved.Traverse() if p.IsA(UsdGeom.Mesh)) == sorted(meshes) != []
    for path, mesh in meshes.items():
        assert moved.GetPrimAtPath(path).GetAttribute("points").Get() == mesh.GetAttribute("points").Get()
        bound = UsdShade.MaterialBindingAPI(moved.GetPrimAtPath(path)).ComputeBoundMaterial()[0]
        assert bound.GetPath().name == "Skin"
    texture = moved.GetPrimAtPath("/cmu_rig/Skin/Texture").GetAttribute("inputs:file").Get()
    assert Path(texture.resolvedPath) == usd_rig.parent / "skin.png"  # still found, from wherever
    skeleton = "/cmu_rig/Skeleton"
    for attribute in ("restTransforms", "bindTransforms", "joints", "xformOp:translate"):
        assert (
            moved.GetPrimAtPath(skeleton).GetAttribute(attribute).Get()
            == rig.GetPrimAtPath(skeleton).GetAttribute(attribute).Get()
        ), attribute
    source = UsdSkel.BindingAPI(moved.GetPrimAtPath(skeleton)).GetAnimationSourceRel().GetTargets()
    assert [str(p) for p in source] == ["/cmu_rig/_16_35"]
    assert np.abs(usdskel_world_positions(moved) - solve.world_positions()).max() <= TOLERANCE_M
    assert_same_motion(exporters.load(out), solve)
    # UsdSkel skins every mesh with the new animation.
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(moved.GetDefaultPrim())
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    assert len(binding.GetSkinningTargets()) == len(meshes)


def test_a_rig_whose_joints_are_not_the_clips_is_refused(
    gltf_rig: Path, usd_rig: Path, character_clip: Clip, tmp_path: Path
) -> None:
    for rig, path in ((gltf_rig, tmp_path / "take.glb"), (usd_rig, tmp_path / "take.usda")):
        with pytest.raises(FormatError, match="are not the clip's"):
            exporters.save(character_clip, path, rig=rig)
        assert not path.exists()


def test_keeps_rig_says_which_outputs_carry_a_rig() -> None:
    assert exporters.keeps_rig("a.glb", "rig.gltf") and exporters.keeps_rig("a.gltf", "rig.GLB")
    assert exporters.keeps_rig("a.usda", "rig.usdz") and exporters.keeps_rig("a.usdc", "rig.usd")
    assert exporters.keeps_rig("a.usda", "rig.glb") and exporters.keeps_rig("a.fbx", "rig.gltf")
    assert exporters.keeps_rig("a.glb", "rig.usda") and exporters.keeps_rig("a.fbx", "rig.fbx")
    assert not exporters.keeps_rig("a.json", "rig.glb") and not exporters.keeps_rig("a.fbx", "rig.bvh")
    assert not exporters.keeps_rig("a.bvh", "rig.bvh") and not exporters.keeps_rig("a.glb", "rig.toml")


def test_a_capture_onto_a_gltf_rig_exports_the_users_character(gltf_rig: Path, tmp_path: Path) -> None:
    exports = (tmp_path / "take.glb", tmp_path / "take.usda")
    result = capture(str(SAMPLE), CaptureOptions(exports=exports, rig=gltf_rig, max_frames=40))
    moved = PygltflibFile(exports[0])
    assert len(moved.document.meshes) == 1 and moved.document.images[0].mimeType == "image/png"
    (report,) = khronos_validation([exports[0]])
    assert report["issues"]["numErrors"] == 0 and report["info"]["drawCallCount"] == 1
    assert exporters.load(exports[0]).n_frames == result.report["input"]["frames"] == 40
    # A USD export of a glTF rig carries its mesh and texture too (test_rig_meshes).
    stage = Usd.Stage.Open(str(exports[1]))
    assert len([p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]) == 1 and validation_issues(stage) == []
    assert (tmp_path / "take_skin.png").read_bytes() == texture_png()


def test_a_rig_whose_texture_is_missing_fails_that_clip_and_writes_nothing(
    gltf_rig: Path, tmp_path: Path
) -> None:
    rig = tmp_path / "rig" / "cmu_rig.gltf"
    rig.parent.mkdir()
    for name in ("cmu_rig.gltf", "cmu_rig.bin"):  # no skin.png beside it
        (rig.parent / name).write_bytes((gltf_rig.parent / name).read_bytes())
    (result,) = retarget_files(
        [RUN], Options(rig, tmp_path / "out", "gltf", source_metres_per_unit=CMU_METRES_PER_UNIT)
    )
    assert result.output is None and "cannot read 'skin.png', which it refers to" in result.error
    assert list((tmp_path / "out").iterdir()) == []


def test_a_batch_onto_a_gltf_rig_writes_the_users_character(gltf_rig: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app, ["batch", str(RUN), "--rig", str(gltf_rig), "--format", "glb", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    moved = PygltflibFile(out / "16_35" / gltf_rig.stem / "16_35.glb")
    rig = PygltflibFile(gltf_rig)
    assert len(moved.document.meshes) == len(rig.document.meshes) == 1
    assert moved.document.images[0].mimeType == "image/png"
    (report,) = khronos_validation([out / "16_35" / gltf_rig.stem / "16_35.glb"])
    assert report["issues"]["numErrors"] == 0 and report["info"]["drawCallCount"] == 1
