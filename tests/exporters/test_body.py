"""The body in the exports: the subject's proxies, skinned to the skeleton, in glTF/GLB and USD.

Checked on captures of real data (the shipped sample and a stretch of a real video) by the
Khronos validator, by skinning the mesh from pygltflib's view of the file, and by UsdValidation
and UsdSkel's own skinning.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from compare import REPO, TOLERANCE_M, assert_same_motion
from physcap.exporters import gltf, usd
from physcap.exporters.axes import R_WORLD_FILE
from pxr import Usd, UsdGeom, UsdSkel
from scipy.spatial import cKDTree
from shared_paths import DATA
from test_gltf import PygltflibFile, khronos_validation
from test_usd import validation_issues

from physcap import exporters
from physcap.capture import CaptureOptions, CaptureResult, capture
from physcap.character import Character
from physcap.errors import FormatError
from physcap.records import Clip

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

SAMPLE = REPO / "assets" / "samples" / "cmu_09_12_keypoints.npz"
VIDEO = DATA / "footage" / "pose2sim_balancing" / "videos" / "cam01.mp4"
EXPORTS = ("take.glb", "take.gltf", "take.usda", "take.usdc", "take.bvh", "take.json")
# The skinned body is computed from float32 data (vertices, inverse bind matrices, keys) a few
# metres from the origin, where a float32 is good to about 0.2 um.
FLOAT32_M = 2e-6


def physcap(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "physcap", *args], capture_output=True, text=True, timeout=300, cwd=REPO
    )


def captured(spec: Path, folder: Path, **options: object) -> tuple[CaptureResult, Clip]:
    result = capture(str(spec), CaptureOptions(exports=tuple(folder / name for name in EXPORTS), **options))
    motion = result.motion
    return result, result.calibration.character.clip(motion.times, motion.q_final)


@pytest.fixture(scope="module", params=["sample", "video"])
def take(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, CaptureResult, Clip]:
    """A capture of the shipped sample (480 frames) or of the first 40 frames of a real video,
    exported to every format."""
    if request.param == "video" and not VIDEO.exists():
        pytest.fail(f"real footage is missing: {VIDEO} (the tests need ../shared beside the repo)")
    folder = tmp_path_factory.mktemp(request.param)
    spec, options = (SAMPLE, {}) if request.param == "sample" else (VIDEO, {"max_frames": 40})
    return (folder, *captured(spec, folder, **options))


def assert_body_follows_joints(path: Path, clip: Clip, proxies: dict) -> None:
    """Skinned by the file's joints, every vertex stays put in the frame of its proxy's joint
    as the clip moves it, where that proxy puts it; every proxy is there whole."""
    skinned, vertex_joints = PygltflibFile(path).skinned_body()
    assert skinned.shape[0] == clip.n_frames
    world_p, world_R = clip.world_transforms()
    skinned_world = skinned @ R_WORLD_FILE["y"].T
    assert sorted(set(vertex_joints)) == sorted(proxies)
    for name, mesh in proxies.items():
        j = clip.skeleton.index(name)
        mine = np.array(vertex_joints) == name
        # Each vertex in its joint's frame on every frame: (F, V_j, 3).
        local = np.einsum("fji,fvj->fvi", world_R[:, j], skinned_world[:, mine] - world_p[:, j, None])
        expected = np.asarray(mesh.vertices)
        distance, _ = cKDTree(expected).query(local.reshape(-1, 3))
        assert distance.max() < FLOAT32_M, f"{name}: {distance.max() * 1e6:.2f} um off its proxy"
        missing, _ = cKDTree(local[0]).query(expected)
        assert missing.max() < FLOAT32_M, f"{name}: proxy vertices missing from the mesh"


def test_the_glb_and_gltf_render_the_subjects_body(take: tuple[Path, CaptureResult, Clip]) -> None:
    folder, result, clip = take
    paths = [folder / "take.glb", folder / "take.gltf"]
    for report in khronos_validation(paths):
        issues = report["issues"]
        counts = (issues["numErrors"], issues["numWarnings"], issues["numInfos"], issues["numHints"])
        assert counts == (0, 0, 0, 0), issues["messages"]
        assert report["info"]["drawCallCount"] == 1 and report["info"]["animationCount"] == 1
    proxies = result.calibration.character.proxies()
    # The body is the calibrated subject's, not the default character's.
    default_thigh = Character().proxies()["l_thigh"].extents
    assert not np.allclose(proxies["l_thigh"].extents, default_thigh, atol=1e-3)
    for path in paths:
        assert_body_follows_joints(path, clip, proxies)
        assert_same_motion(gltf.read(path), clip)


def test_the_usd_body_passes_validation_and_usdskel_skins_it(take: tuple[Path, CaptureResult, Clip]) -> None:
    folder, result, clip = take
    proxies = result.calibration.character.proxies()
    world_p, world_R = clip.world_transforms()
    for path in (folder / "take.usda", folder / "take.usdc"):
        stage = Usd.Stage.Open(str(path))
        assert validation_issues(stage) == []
        cache = UsdSkel.Cache()
        root = UsdSkel.Root(stage.GetDefaultPrim())
        cache.Populate(root, Usd.PrimDefaultPredicate)
        (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
        targets = {q.GetPrim().GetName(): q for q in binding.GetSkinningTargets()}
        assert sorted(targets) == sorted(usd.prim_name(name) for name in proxies)
        query = cache.GetSkelQuery(binding.GetSkeleton())
        fps = stage.GetTimeCodesPerSecond()
        R_file = R_WORLD_FILE[UsdGeom.GetStageUpAxis(stage).lower()]
        for frame in (0, clip.n_frames // 2, clip.n_frames - 1):
            code = Usd.TimeCode(round((clip.times[frame] - clip.times[0]) * fps) + round(clip.times[0] * fps))
            skinning = query.ComputeSkinningTransforms(code)
            for name, mesh in proxies.items():
                points = targets[name].GetPrim().GetAttribute("points").Get()
                assert targets[name].ComputeSkinnedPoints(skinning, points, code)
                posed = np.array(points, dtype=np.float64) @ R_file.T
                j = clip.skeleton.index(name)
                expected = np.asarray(mesh.vertices) @ world_R[frame, j].T + world_p[frame, j]
                assert np.abs(posed - expected).max() < TOLERANCE_M, (path.name, name, frame)


def test_formats_without_meshes_are_written_without_the_body(take: tuple[Path, CaptureResult, Clip]) -> None:
    folder, _, clip = take
    assert [exporters.holds_mesh(folder / name) for name in EXPORTS] == [True, True, True, True, False, False]
    for name in ("take.bvh", "take.json"):
        assert exporters.load(folder / name).n_frames == clip.n_frames


def test_no_body_leaves_the_mesh_out(tmp_path: Path) -> None:
    args = ["capture", str(SAMPLE), "--frames", "60", "--no-body"]
    for name in EXPORTS:
        args += ["--export", str(tmp_path / name)]
    result = physcap(*args)
    assert result.returncode == 0, result.stderr
    for report in khronos_validation([tmp_path / "take.glb", tmp_path / "take.gltf"]):
        assert report["issues"]["numErrors"] == 0 and report["info"]["drawCallCount"] == 0
    document = json.loads((tmp_path / "take.gltf").read_text())
    assert "meshes" not in document and len(document["nodes"]) == 20
    for name in ("take.usda", "take.usdc"):
        stage = Usd.Stage.Open(str(tmp_path / name))
        assert not [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]


def test_a_capture_onto_a_rig_has_no_body(tmp_path: Path) -> None:
    rig = tmp_path / "rig.glb"
    exporters.save(Character.from_height(1.9).clip(np.zeros(1), Character().neutral_q()), rig)
    capture(
        str(SAMPLE),
        CaptureOptions(exports=(tmp_path / "take.glb", tmp_path / "take.usda"), rig=rig, max_frames=40),
    )
    assert PygltflibFile(tmp_path / "take.glb").document.meshes == []
    stage = Usd.Stage.Open(str(tmp_path / "take.usda"))
    assert not [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]


def test_the_default_characters_body_on_its_own_clip(
    character_clip: Clip, character: Character, tmp_path: Path
) -> None:
    """The writer alone: a clip of random poses in every joint's range, the root walking and turning."""
    proxies = character.proxies()
    for suffix in (".glb", ".gltf"):
        exporters.save(character_clip, tmp_path / f"walk{suffix}", proxies=proxies)
        assert_body_follows_joints(tmp_path / f"walk{suffix}", character_clip, proxies)
    for report in khronos_validation([tmp_path / "walk.glb", tmp_path / "walk.gltf"]):
        issues = report["issues"]
        assert issues["numErrors"] + issues["numWarnings"] == 0, issues["messages"]


@pytest.mark.parametrize("encode", [gltf.dumps_glb, gltf.dumps_gltf])  # USD: test_usd
def test_proxies_for_joints_the_skeleton_lacks(cmu_clip: Clip, character: Character, encode) -> None:
    with pytest.raises(FormatError, match="proxy meshes for joints the skeleton lacks: abdomen"):
        encode(cmu_clip, proxies={"abdomen": character.proxies()["abdomen"]})


def test_convert_body_refuses_a_format_without_meshes(tmp_path: Path, character_clip: Clip) -> None:
    exporters.save(character_clip, tmp_path / "walk.glb")
    result = physcap("convert", str(tmp_path / "walk.glb"), str(tmp_path / "walk.bvh"), "--body")
    assert result.returncode != 0 and "--body: .bvh files hold no mesh" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "walk.bvh").exists()
