"""USD: what UsdValidation and UsdSkel itself make of the written files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from compare import TOLERANCE_M, assert_same_motion
from physcap.exporters import save, usd
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdValidation

from physcap.character import Character
from physcap.errors import FormatError
from physcap.geometry import R_ZUP_YUP
from physcap.records import Clip

R_WORLD_FILE = {"Y": R_ZUP_YUP, "Z": np.eye(3)}


def validation_issues(stage: Usd.Stage) -> list[str]:
    """Every error and warning of every registered UsdValidation validator."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    issues = UsdValidation.ValidationContext(validators).Validate(stage)
    serious = (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in issues if e.GetType() in serious]


def usdskel_world_positions(stage: Usd.Stage) -> np.ndarray:
    """Joint world positions (F, J, 3) in our Z-up metres, as UsdSkel computes them at each time code."""
    skeleton = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    query = UsdSkel.Cache().GetSkelQuery(skeleton)
    codes = sorted(query.GetAnimQuery().GetJointTransformTimeSamples())
    frames = []
    for code in codes:
        matrices = query.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode(code)))
        frames.append(np.array(matrices).reshape(-1, 4, 4)[:, 3, :3])  # row-vector: translation row
    R_world_file = R_WORLD_FILE[UsdGeom.GetStageUpAxis(stage)]
    return np.array(frames) * UsdGeom.GetStageMetersPerUnit(stage) @ R_world_file.T


def open_text(text: str) -> Usd.Stage:
    layer = Sdf.Layer.CreateAnonymous(".usda")
    assert layer.ImportFromString(text)
    return Usd.Stage.Open(layer)


@pytest.mark.parametrize("up, metres_per_unit", [("y", 1.0), ("z", 0.01)])
@pytest.mark.parametrize("clip_name", ["cmu_clip", "character_clip", "rig_clip"])
def test_usdskel_poses_match_the_clip_on_every_frame(
    clip_name: str, up: str, metres_per_unit: float, request: pytest.FixtureRequest
) -> None:
    clip: Clip = request.getfixturevalue(clip_name)
    stage = open_text(usd.dumps_usda(clip, up=up, metres_per_unit=metres_per_unit))
    assert validation_issues(stage) == []
    assert UsdGeom.GetStageUpAxis(stage) == up.upper()
    assert UsdGeom.GetStageMetersPerUnit(stage) == metres_per_unit
    assert (
        stage.GetTimeCodesPerSecond()
        == stage.GetFramesPerSecond()
        == {"cmu_clip": 120, "rig_clip": 120, "character_clip": 30}[clip_name]
    )
    positions = usdskel_world_positions(stage)
    assert positions.shape == (clip.n_frames, len(clip.skeleton.names), 3)
    assert np.abs(positions - clip.world_positions()).max() <= TOLERANCE_M


def test_skeleton_layout(character_clip: Clip) -> None:
    stage = open_text(usd.dumps_usda(character_clip, name="walk 01"))
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path("/walk_01") and root.IsA(UsdSkel.Root)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath("/walk_01/Skeleton"))
    joints = list(skeleton.GetJointsAttr().Get())
    assert joints[:3] == ["pelvis", "pelvis/abdomen", "pelvis/abdomen/thorax"]
    assert list(skeleton.GetJointNamesAttr().Get()) == list(character_clip.skeleton.names)
    rest = np.array(skeleton.GetRestTransformsAttr().Get()).reshape(-1, 4, 4)
    np.testing.assert_allclose(rest[:, 3, :3], character_clip.skeleton.offsets @ R_ZUP_YUP, atol=1e-12)
    animation = UsdSkel.BindingAPI(skeleton).GetAnimationSourceRel().GetTargets()
    assert animation == [Sdf.Path("/walk_01/Animation")]
    assert len(UsdSkel.Animation(stage.GetPrimAtPath(animation[0])).GetRotationsAttr().GetTimeSamples()) == 60


def test_proxy_meshes_are_skinned_to_their_joints(character: Character, character_clip: Clip) -> None:
    proxies = character.proxies()
    stage = open_text(usd.dumps_usda(character_clip, proxies=proxies))
    assert validation_issues(stage) == []
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == len(proxies) == 20
    # Skin the thigh's mesh with UsdSkel at one frame: it must sit where the clip puts that link.
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache.Populate(root, Usd.PrimDefaultPredicate)
    binding = next(b for b in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate))
    query = cache.GetSkelQuery(binding.GetSkeleton())
    frame = 17
    code = Usd.TimeCode(character_clip.times[frame] * stage.GetTimeCodesPerSecond())
    skinning = query.ComputeSkinningTransforms(code)
    thigh = character_clip.skeleton.index("l_thigh")
    skinning_query = next(q for q in binding.GetSkinningTargets() if q.GetPrim().GetName() == "l_thigh")
    points = skinning_query.GetPrim().GetAttribute("points").Get()
    assert skinning_query.ComputeSkinnedPoints(skinning, points, code)
    posed = np.array(points, dtype=np.float64) @ R_ZUP_YUP.T
    world_p, world_R = character_clip.world_transforms()
    expected = np.asarray(proxies["l_thigh"].vertices) @ world_R[frame, thigh].T + world_p[frame, thigh]
    assert np.abs(posed - expected).max() < TOLERANCE_M


def test_usdc_is_a_crate_file_with_the_same_motion(cmu_clip: Clip, tmp_path: Path) -> None:
    path = tmp_path / "walk.usdc"
    save(cmu_clip, path)
    assert path.read_bytes()[:8] == b"PXR-USDC"
    stage = Usd.Stage.Open(str(path))
    assert validation_issues(stage) == []
    assert np.abs(usdskel_world_positions(stage) - cmu_clip.world_positions()).max() <= TOLERANCE_M


def test_reads_a_rig_authored_elsewhere(cmu_clip: Clip) -> None:
    """A user rig: a skeleton placed by its own transform; an animation of the root joint only."""
    text = usd.dumps_usda(cmu_clip, up="z", metres_per_unit=1.0)
    stage = open_text(text)
    skeleton_prim = stage.GetPrimAtPath("/animation/Skeleton")
    UsdGeom.Xformable(skeleton_prim).AddTranslateOp().Set((0.5, -0.25, 0.0))
    back = usd.read_stage(stage)
    moved = cmu_clip.world_positions() + [0.5, -0.25, 0.0]
    assert np.abs(back.world_positions() - moved).max() <= TOLERANCE_M
    # Drop every joint but the root from the animation: the rest pose fills the others in.
    animation = UsdSkel.Animation(stage.GetPrimAtPath("/animation/Animation"))
    root_only = UsdSkel.Animation.Define(stage, "/animation/RootOnly")
    root_only.CreateJointsAttr([animation.GetJointsAttr().Get()[0]])
    for code in animation.GetTranslationsAttr().GetTimeSamples():
        root_only.CreateTranslationsAttr().Set([animation.GetTranslationsAttr().Get(code)[0]], code)
        root_only.CreateRotationsAttr().Set([animation.GetRotationsAttr().Get(code)[0]], code)
    UsdSkel.BindingAPI(skeleton_prim).GetAnimationSourceRel().SetTargets([root_only.GetPath()])
    back = usd.read_stage(stage)
    assert np.all(np.abs(back.rotations[:, 1:, 3]) > 1 - 1e-6)  # identity rest rotations


def test_reading_back_text(cmu_clip: Clip) -> None:
    assert_same_motion(usd.loads(usd.dumps_usda(cmu_clip)), cmu_clip)


@pytest.mark.parametrize(
    "text, message", [('#usda 1.0\ndef Xform "a" {}\n', "no Skeleton"), ("not usd", "not valid .usda")]
)
def test_bad_usd(text: str, message: str) -> None:
    with pytest.raises(FormatError, match=message):
        usd.loads(text)


def test_the_validators_do_catch_problems(character_clip: Clip) -> None:
    """The check above is live: the same stage without the metadata we write fails it."""
    stage = open_text(usd.dumps_usda(character_clip))
    stage.GetRootLayer().ClearDefaultPrim()
    stage.GetRootLayer().pseudoRoot.ClearInfo("metersPerUnit")
    stage.GetRootLayer().pseudoRoot.ClearInfo("upAxis")
    names = {issue.split(":")[0] for issue in validation_issues(stage)}
    assert {"MissingDefaultPrim", "MissingMetersPerUnitMetadata", "MissingUpAxisMetadata"} <= names


def test_proxies_for_unknown_joints(cmu_clip: Clip, character: Character) -> None:
    with pytest.raises(FormatError, match="proxy meshes for joints the skeleton lacks: abdomen"):
        usd.dumps_usda(cmu_clip, proxies={"abdomen": character.proxies()["abdomen"]})
