"""Exact files: frame rates as whole or NTSC rates with keys on whole frames, End Sites on every
BVH leaf, USD prim names that keep the clip's name, no NaN in JSON; each read back by the
independent readers."""

from __future__ import annotations

import json
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import bvhio
import jsonschema
import numpy as np
import pygltflib
import pytest
from compare import assert_same_motion
from physcap.exporters import bvh, gltf, json_, load, save, usd
from physcap.exporters.axes import R_WORLD_FILE, json_text
from physcap.exporters.timing import GRID_TOLERANCE, RATE_TOLERANCE, frame_timing, nice_rate
from physcap.retarget.batch import read_clip
from physcap.retarget.mapping import preset, suggest_mapping
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import rig_from_skeleton
from physcap.retarget.solve import Retargeter
from pxr import Sdf, Usd
from shared_paths import CMU
from test_bvh_read import SINGLE_BONE
from test_gltf import khronos_reports

from physcap.errors import FormatError
from physcap.mocap import CMU_METRES_PER_UNIT
from physcap.records import Clip, Skeleton

NTSC = Fraction(30000, 1001)
SCHEMA = jsonschema.Draft202012Validator(json.loads(json_.SCHEMA_PATH.read_text()))
FORMATS = ("usda", "usdc", "bvh", "json", "gltf", "glb")


def summed(interval: float, n: int, start: float = 0.0) -> np.ndarray:
    """Times accumulated interval by interval, as a live loop stamps them: float noise grows."""
    return start + np.concatenate([[0.0], np.cumsum(np.full(n - 1, interval))])


# -- the rule ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "times, exact",
    [
        (np.arange(600) / 60, Fraction(60)),  # Clip.fps: 60.000000000000014
        (summed(1 / 60, 600), Fraction(60)),  # 59.999999999999964
        (np.arange(343) * 0.0083333, Fraction(120)),  # CMU's Frame Time: 120.00048
        (np.arange(20_000) * 0.008333, Fraction(120)),  # six decimals (Blender's BVH writer), 2.8 min long
        (np.arange(900) * 1001 / 30000, NTSC),
        (summed(1 / 29.97002997, 900), NTSC),
        (np.arange(900) / 29.97, NTSC),  # 29.97 typed for 30000/1001: 1e-6 off
        (np.arange(900) / 30, Fraction(30)),
        (np.arange(240) / 23.976, Fraction(24000, 1001)),
        (np.arange(100) / 25, Fraction(25)),
        (np.rint(np.arange(900) * 1001 / 30) / 1000, NTSC),  # millisecond timestamps (Matroska)
    ],
)
def test_nice_rates_with_keys_on_whole_frames(times: np.ndarray, exact: Fraction) -> None:
    timing = frame_timing(times)
    assert timing.exact == exact and timing.fps == float(exact)
    assert np.array_equal(timing.frames, np.arange(len(times)))
    assert np.array_equal(timing.seconds, np.arange(len(times)) * exact.denominator / exact.numerator)
    assert np.array_equal(timing.elapsed(), timing.seconds)


def test_the_noise_the_rule_removes_is_there() -> None:
    """Measured, these clips' rates are the ones the issue found in files."""
    assert (
        Clip(
            Skeleton(("root",), (-1,), np.zeros((1, 3))),
            np.arange(10) / 60,
            np.zeros((10, 3)),
            np.tile([0, 0, 0, 1.0], (10, 1, 1)),
        ).fps
        == 60.000000000000014
    )
    assert 1 / 0.0083333 == pytest.approx(120.00048, abs=1e-5)


def test_a_dropped_frame_is_a_gap_of_two_frames() -> None:
    times = np.delete(np.arange(100) / 60, [40, 70, 71])
    timing = frame_timing(times)
    assert timing.exact == 60
    assert np.array_equal(timing.frames, np.delete(np.arange(100), [40, 70, 71]))


def test_the_start_is_kept() -> None:
    on_grid = frame_timing(0.5 + np.arange(30) / 30)
    assert on_grid.exact == 30 and np.array_equal(on_grid.frames, 15 + np.arange(30))
    between = frame_timing(0.01 + np.arange(30) / 30)  # 0.3 frames after a whole one
    assert between.exact == 30
    np.testing.assert_allclose(between.frames, 0.3 + np.arange(30), rtol=0, atol=1e-12)
    np.testing.assert_allclose(between.seconds, 0.01 + np.arange(30) / 30, rtol=0, atol=1e-15)
    assert not between.on_whole_frames


@pytest.mark.parametrize("fps", [29.985, 30 * (1 + 2 * RATE_TOLERANCE), 47.3, 0.2])
def test_other_regular_rates_are_measured(fps: float) -> None:
    times = np.arange(50) / fps
    timing = frame_timing(times)
    assert timing.exact is None and timing.fps == pytest.approx(fps, rel=1e-12)
    np.testing.assert_allclose(timing.seconds, times, rtol=1e-12)


def test_irregular_times_keep_their_own_keys() -> None:
    """A webcam's arrival times: 30 fps on average, a few milliseconds either way."""
    times = np.arange(300) / 30 + np.random.default_rng(3).normal(0.0, 0.004, 300)
    timing = frame_timing(times)
    assert timing.exact is None and timing.fps == pytest.approx(30, rel=3e-3)
    assert np.array_equal(timing.seconds, times)


def test_one_frame() -> None:
    timing = frame_timing(np.array([2.0]))
    assert timing.exact == 30 and timing.frames.tolist() == [60.0]


def test_nice_rate_tolerance() -> None:
    assert nice_rate(120.00048) == 120 and nice_rate(59.94005994) == Fraction(60000, 1001)
    assert nice_rate(30 * (1 + 0.9 * RATE_TOLERANCE)) == 30
    assert nice_rate(30 * (1 + 1.1 * RATE_TOLERANCE)) is None
    assert nice_rate(0.3) is None and nice_rate(1.0) == 1
    assert RATE_TOLERANCE < abs(float(NTSC) / 30 - 1) / 4  # 30 and 29.97 are never confused
    assert GRID_TOLERANCE * 2 < 1 / 2  # two frames never share a key


# -- what each format holds ---------------------------------------------------------------------


def written(clip: Clip, folder: Path, name: str = "take") -> dict[str, Path]:
    return {extension: save(clip, folder / f"{name}.{extension}")[0] for extension in FORMATS}


def gltf_key_times(path: Path) -> np.ndarray:
    """The animation's time accessor as pygltflib finds it (float32)."""
    document = pygltflib.GLTF2().load(str(path))
    accessor = document.accessors[document.animations[0].samplers[0].input]
    view = document.bufferViews[accessor.bufferView]
    uri = document.buffers[0].uri
    blob = document.binary_blob() if uri is None else (path.parent / uri).read_bytes()
    return np.frombuffer(blob, "<f4", accessor.count, (view.byteOffset or 0) + (accessor.byteOffset or 0))


def gltf_stated_rate(path: Path) -> dict:
    """The rate and start time the animation states in its ``extras.physcap``, as pygltflib finds them."""
    return pygltflib.GLTF2().load(str(path)).animations[0].extras["physcap"]


def assert_rate_in_every_file(paths: dict[str, Path], rate: Fraction, n_frames: int) -> None:
    frames = np.arange(n_frames)
    seconds = frames * rate.denominator / rate.numerator
    for extension in ("usda", "usdc"):
        stage = Usd.Stage.Open(str(paths[extension]))
        assert stage.GetTimeCodesPerSecond() == stage.GetFramesPerSecond() == float(rate)
        anim = next(p for p in stage.Traverse() if p.GetTypeName() == "SkelAnimation")
        assert anim.GetAttribute("rotations").GetTimeSamples() == frames.tolist()  # whole time codes
    container = bvhio.readAsBvh(str(paths["bvh"]), loadKeyFrames=False)
    assert container.FrameTime == rate.denominator / rate.numerator and container.FrameCount == n_frames
    document = json.loads(paths["json"].read_text())
    SCHEMA.validate(document)
    settings, keys = document["globalSettings"], document["animStack"]["keyTimes"]
    assert settings["frameRate"] == float(rate)
    assert settings["frameRateExact"] == {"numerator": rate.numerator, "denominator": rate.denominator}
    assert keys["frames"] == frames.tolist() and keys["seconds"] == seconds.tolist()
    assert keys["fbxTime"] == [round(Fraction(46_186_158_000 * k) / rate) for k in frames]
    for report in khronos_reports([paths["gltf"], paths["glb"]]):
        assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"]
    for extension in ("gltf", "glb"):
        assert np.array_equal(gltf_key_times(paths[extension]), seconds.astype(np.float32))
        assert gltf_stated_rate(paths[extension]) == {
            "frameRate": float(rate),
            "frameRateExact": {"numerator": rate.numerator, "denominator": rate.denominator},
            "startTime": 0.0,
        }
        assert np.array_equal(gltf.read(paths[extension]).times, seconds)  # the exact times, not float32's


def test_a_noisy_60_fps_clip_is_exactly_60_in_every_format(character_clip: Clip, tmp_path: Path) -> None:
    clip = replace(character_clip, times=summed(1 / 60, character_clip.n_frames))
    paths = written(clip, tmp_path)
    assert_rate_in_every_file(paths, Fraction(60), clip.n_frames)
    assert "timeCodesPerSecond = 60\n" in paths["usda"].read_text()
    assert "Frame Time: 0.016666666666666666\n" in paths["bvh"].read_text()
    assert json.loads(paths["json"].read_text())["globalSettings"]["timeMode"] == "eFrames60"
    for path in paths.values():
        assert_same_motion(load(path), clip)


def test_a_29_97_clip_is_30000_over_1001(character_clip: Clip, tmp_path: Path) -> None:
    clip = replace(character_clip, times=summed(1 / 29.97002997, character_clip.n_frames))
    paths = written(clip, tmp_path)
    assert_rate_in_every_file(paths, NTSC, clip.n_frames)
    assert "timeCodesPerSecond = 29.97002997002997\n" in paths["usda"].read_text()  # USD holds doubles
    assert "Frame Time: 0.03336666666666667\n" in paths["bvh"].read_text()
    assert json.loads(paths["json"].read_text())["globalSettings"]["timeMode"] == "eNTSCFullFrame"
    for path in paths.values():
        assert_same_motion(load(path), clip)


@pytest.mark.slow
def test_a_retargeted_cmu_clip_is_120_fps(cmu_walk: Path, tmp_path: Path) -> None:
    walk = read_clip(cmu_walk, metres_per_unit=CMU_METRES_PER_UNIT)
    source = rig_from_skeleton(walk.skeleton, name="cmu_02")
    rig = reference_rig("ue5", pose="a", axes="x")
    out = Retargeter(rig, preset("ue5"), source, suggest_mapping(source)).retarget(walk)
    assert out.fps == pytest.approx(120.00048, abs=1e-5)  # as read: CMU's Frame Time 0.0083333
    assert_rate_in_every_file(written(out, tmp_path), Fraction(120), out.n_frames)


def test_a_measured_rate_says_so(character_clip: Clip, tmp_path: Path) -> None:
    n = character_clip.n_frames
    clip = replace(character_clip, times=np.arange(n) / 30 + np.random.default_rng(8).normal(0, 0.004, n))
    paths = written(clip, tmp_path)
    document = json.loads(paths["json"].read_text())
    SCHEMA.validate(document)
    settings = document["globalSettings"]
    assert settings["frameRateExact"] is None and settings["timeMode"] == "eCustom"
    assert document["animStack"]["keyTimes"]["seconds"] == clip.times.tolist()
    assert gltf_stated_rate(paths["glb"]) == {
        "frameRate": frame_timing(clip.times).fps,
        "frameRateExact": None,
        "startTime": clip.times[0],
    }
    for extension, path in paths.items():
        if extension != "bvh":  # BVH has one frame interval and no key times
            assert_same_motion(load(path), clip)


def test_a_gltf_without_a_stated_rate_reads_its_key_times(character_clip: Clip, tmp_path: Path) -> None:
    """A glTF from elsewhere states no rate: its float32 key times are read as they are."""
    clip = replace(character_clip, times=np.arange(character_clip.n_frames) / 60)
    document = json.loads(gltf.dumps_gltf(clip, name="walk")[".gltf"])
    del document["animations"][0]["extras"]
    (tmp_path / "walk.gltf").write_text(json.dumps(document))
    (tmp_path / "walk.bin").write_bytes(gltf.dumps_gltf(clip, name="walk")[".bin"])
    times = gltf.read(tmp_path / "walk.gltf").times
    assert np.array_equal(times, (clip.times).astype(np.float32).astype(np.float64))
    assert not np.array_equal(times, clip.times)  # float32's, which only the stated rate puts right


@pytest.mark.parametrize(
    "stated",
    [{"frameRateExact": {"numerator": 0, "denominator": 1}}, {"frameRate": "sixty"}, {"frameRate": -60.0}],
)
def test_a_gltf_stating_a_nonsense_rate_is_refused(character_clip: Clip, stated: dict) -> None:
    document = json.loads(gltf.dumps_gltf(character_clip, name="walk")[".gltf"])
    document["animations"][0]["extras"]["physcap"] = stated
    with pytest.raises(FormatError, match="stated frame rate"):
        gltf.loads(
            json.dumps(document).encode(), resource=lambda uri: gltf.dumps_gltf(character_clip)[".bin"]
        )


# -- BVH End Sites ------------------------------------------------------------------------------


def bvhio_end_sites(path: Path) -> dict[str, np.ndarray]:
    """Each leaf joint's End Site offset as bvhio reads it."""
    return {
        joint.Name: np.array(joint.EndSite)
        for joint, _, _ in bvhio.readAsBvh(str(path)).Root.layout()
        if not joint.Children
    }


@pytest.mark.parametrize("options", [{}, {"metres_per_unit": 1.0, "up": "z"}], ids=["cm-y", "m-z"])
def test_every_leaf_gets_an_end_site_a_quarter_of_its_bone_on(
    character_clip: Clip, options: dict, tmp_path: Path
) -> None:
    path = tmp_path / "take.bvh"
    save(character_clip, path, **options)
    scale = 1 / options.get("metres_per_unit", 0.01)
    # The character's leaves and their bones (world: Z up, metres): the head 17.5 cm above the
    # thorax, the hands 25.55 cm down the forearms, the toes 13.3 cm forward of the feet.
    bones = {
        "head": [0, 0, 0.175],
        "l_hand": [0, 0, -0.2555],
        "r_hand": [0, 0, -0.2555],
        "l_toes": [0.133, 0, -0.04725],
        "r_toes": [0.133, 0, -0.04725],
    }
    ends = bvhio_end_sites(path)
    assert sorted(ends) == sorted(bones)
    for leaf, bone in bones.items():
        expected = 0.25 * scale * np.array(bone) @ R_WORLD_FILE[options.get("up", "y")]
        np.testing.assert_allclose(ends[leaf], expected, rtol=0, atol=1e-5)
        assert np.linalg.norm(ends[leaf]) > 0  # a bone with a tail, not a zero-length one
    back = bvh.read(path, **options)
    assert back.skeleton.names == character_clip.skeleton.names  # no extra joints from those End Sites
    assert_same_motion(back, character_clip)


def test_cmu_end_sites_stay_joints(cmu_clip: Clip, tmp_path: Path) -> None:
    path = tmp_path / "walk.bvh"
    path.write_text(bvh.dumps(cmu_clip))
    ends = bvhio_end_sites(path)
    end_joints = [n for n in cmu_clip.skeleton.names if n.endswith("_end")]
    assert sorted(f"{name}_end" for name in ends) == sorted(end_joints)
    for name, offset in ends.items():  # the CMU End Sites, in centimetres, Y up
        j = cmu_clip.skeleton.index(f"{name}_end")
        expected = 100 * cmu_clip.skeleton.offsets[j] @ R_WORLD_FILE["y"]
        np.testing.assert_allclose(offset, expected, rtol=0, atol=1e-4)
    assert_same_motion(bvh.read(path), cmu_clip)


@pytest.mark.slow
def test_no_real_end_site_is_taken_for_an_added_one() -> None:
    """Every End Site of the shared mocap comes back as a joint."""
    files = sorted(CMU.parent.rglob("*.bvh"))
    assert len(files) > 100
    for path in files:
        text = path.read_text(errors="replace")
        clip = bvh.loads(text, metres_per_unit=CMU_METRES_PER_UNIT)
        assert sum(n.endswith("_end") for n in clip.skeleton.names) == text.count("End Site"), path.name


def test_an_end_site_the_writer_would_add_is_not_a_joint() -> None:
    """The rule as our reader applies it to any file: a quarter of the leaf's bone on is ours."""
    assert bvh.loads(SINGLE_BONE).skeleton.names == ("Hips", "Leg", "Leg_end")
    ours = SINGLE_BONE.replace("OFFSET 0 -40 0\n    }", "OFFSET 0 -10 0\n    }")
    assert bvh.loads(ours).skeleton.names == ("Hips", "Leg")


def test_leaves_without_a_bone_of_their_own(tmp_path: Path) -> None:
    """A leaf at its parent's place continues the parent's bone; a lone root points 10 cm up."""
    skeleton = Skeleton(("root", "spine", "tip"), (-1, 0, 1), [[0, 0, 1.0], [0, 0, 0.6], [0, 0, 0]])
    clip = Clip(skeleton, np.arange(3) / 30, np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 3, 1)))
    save(clip, tmp_path / "chain.bvh")
    np.testing.assert_allclose(bvhio_end_sites(tmp_path / "chain.bvh")["tip"], [0, 15, 0], atol=1e-5)
    assert_same_motion(load(tmp_path / "chain.bvh"), clip)
    lone = Clip(
        Skeleton(("root",), (-1,), np.zeros((1, 3))),
        np.arange(3) / 30,
        np.zeros((3, 3)),
        np.tile([0, 0, 0, 1.0], (3, 1, 1)),
    )
    save(lone, tmp_path / "lone.bvh")
    np.testing.assert_allclose(bvhio_end_sites(tmp_path / "lone.bvh")["root"], [0, 10, 0], atol=1e-5)
    assert load(tmp_path / "lone.bvh").skeleton.names == ("root",)


# -- USD prim names -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, prim",
    [
        ("02_01", "_02_01"),
        ("walk 01", "walk_01"),
        ("Take.001", "Take_001"),
        ("9", "_9"),
        ("", "_"),
        ("_x", "_x"),
        ("A1", "A1"),
        ("café", "caf_"),
        ("a-b+c", "a_b_c"),
    ],
)
def test_prim_names_keep_the_name(name: str, prim: str) -> None:
    assert usd.prim_name(name) == prim and Sdf.Path.IsValidIdentifier(prim) and prim.isascii()


def test_the_clip_02_01_is_the_prim_02_01(cmu_clip: Clip, tmp_path: Path) -> None:
    path = tmp_path / "02_01.usda"
    save(cmu_clip, path)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/_02_01")
    # Joint paths follow the same rule; the names themselves stay in jointNames.
    names = tuple("1st" if n == "Hips" else n for n in cmu_clip.skeleton.names)
    save(replace(cmu_clip, skeleton=replace(cmu_clip.skeleton, names=names)), tmp_path / "02_01b.usda")
    stage = Usd.Stage.Open(str(tmp_path / "02_01b.usda"))
    skeleton = stage.GetPrimAtPath("/_02_01b/Skeleton")
    assert list(skeleton.GetAttribute("joints").Get())[:2] == ["_1st", "_1st/LHipJoint"]
    assert skeleton.GetAttribute("jointNames").Get()[0] == "1st"


# -- no NaN in JSON -----------------------------------------------------------------------------


def test_json_text_refuses_nan() -> None:
    with pytest.raises(FormatError, match="glTF: a value is NaN or infinite, which JSON cannot hold"):
        json_text({"min": [float("nan")]}, "glTF")
    with pytest.raises(FormatError, match="NaN or infinite"):
        json_text({"frameRate": float("inf")}, "physcap-fbx-json")


@pytest.mark.parametrize("encode", [json_.dumps, lambda clip: gltf.dumps_gltf(clip)[".gltf"], gltf.dumps_glb])
def test_a_clip_with_nan_writes_no_json(character_clip: Clip, encode) -> None:
    offsets = character_clip.skeleton.offsets.copy()
    offsets[3, 1] = np.nan
    broken = replace(character_clip)
    object.__setattr__(broken, "skeleton", replace(character_clip.skeleton))
    object.__setattr__(broken.skeleton, "offsets", offsets)
    with pytest.raises(FormatError, match="NaN"):
        encode(broken)


def test_json_outputs_hold_no_nan_tokens(character_clip: Clip, tmp_path: Path) -> None:
    def refuse(token: str) -> None:
        raise AssertionError(f"{token} in a JSON file")

    for path in written(character_clip, tmp_path).values():
        if path.suffix in (".json", ".gltf"):
            json.loads(path.read_text(), parse_constant=refuse)
