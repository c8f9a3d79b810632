"""Writing binary FBX: read back by ufbx (an independent loader, ``ufbx`` on PyPI) and, where
installed, Blender's FBX importer; every joint within 0.1 mm of the clip on every frame."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from compare import TOLERANCE_M
from physcap.exporters import fbx
from physcap.exporters.timing import frame_timing
from scipy.spatial.transform import Rotation
from shared_paths import CMU, DATA

from physcap import exporters
from physcap.errors import ConfigError, FormatError
from physcap.records import Clip, Skeleton

# What the issue asks of each preset: Unity Y up in metres, Unreal Z up in centimetres.
# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

TARGETS = {"unity": ("y", 1.0), "unreal": ("z", 0.01)}


# ufbx 0.0.5's Python wrappers corrupt its scene when one is freed (a later node reads the wrong
# parent, a later garbage collection crashes), so the reader runs in a process of its own that
# frees nothing: every wrapper is kept, the cyclic collector is off, and it leaves by os._exit
# once its answer is written.
UFBX_SCRIPT = r"""
import gc, json, os, sys
gc.disable()
import numpy as np, ufbx
from scipy.spatial.transform import Rotation

AXES = {0: (0, 1.0), 1: (0, -1.0), 2: (1, 1.0), 3: (1, -1.0), 4: (2, 1.0), 5: (2, -1.0)}
# Where our Z-up world puts a file's right, up and front (FBX's front faces the viewer: our -Y).
WORLD = {"right": (1.0, 0.0, 0.0), "up": (0.0, 0.0, 1.0), "front": (0.0, -1.0, 0.0)}
kept = []


def keep(wrapper):
    kept.append(wrapper)
    return wrapper


scene = keep(ufbx.load_file(sys.argv[1]))
settings = keep(scene.settings)
world_from_file = np.zeros((3, 3))
for role in ("right", "up", "front"):
    axis, sign = AXES[int(getattr(keep(settings.axes), role))]
    world_from_file[:, axis] = sign * np.array(WORLD[role])
world_from_file *= settings.unit_meters
fps = settings.frames_per_second
stack = keep(keep(scene.anim_stacks)[0])
anim = keep(scene.anim)
nodes = [keep(node) for node in keep(scene.nodes)]
nodes = [node for node in nodes if not node.is_root and keep(node.mesh) is None]
names = [node.name for node in nodes]
parents = [keep(node.parent) for node in nodes]
parents = [None if parent.is_root else parent.name for parent in parents]
index = {name: k for k, name in enumerate(names)}
n_frames = int(round((stack.time_end - stack.time_begin) * fps)) + 1
positions = np.zeros((n_frames, len(nodes), 3))
worlds = []
for frame in range(n_frames):
    world = [None] * len(nodes)
    for k, node in enumerate(nodes):
        transform = keep(ufbx.evaluate_transform(anim, node, stack.time_begin + frame / fps))
        local = np.eye(4)
        local[:3, :3] = Rotation.from_quat(tuple(transform.rotation)).as_matrix() * tuple(transform.scale)
        local[:3, 3] = tuple(transform.translation)
        world[k] = local if parents[k] is None else world[index[parents[k]]] @ local
        positions[frame, k] = world[k][:3, 3]
    worlds.append(world)

def matrix(m):
    T = np.eye(4)
    T[:3] = np.array([tuple(m.c0), tuple(m.c1), tuple(m.c2), tuple(m.c3)]).T
    return T


# Skinned meshes: every vertex, on every frame, where its clusters' bones move it (the sum of
# weight x bone pose x cluster bind), all meshes in file order; what each mesh holds.
skinned, weights, mesh_info, per_mesh = [], [], [], []
for mesh in [keep(m) for m in keep(scene.meshes)]:
    vertices = np.array([tuple(v) for v in keep(mesh.vertices)])
    vertices = np.concatenate([vertices, np.ones((len(vertices), 1))], axis=1)
    influences = []
    for cluster in keep(keep(keep(mesh.skin_deformers)[0]).clusters):
        cluster = keep(cluster)
        cluster_weights = list(keep(cluster.weights))
        weights += cluster_weights
        influences.append((index[keep(cluster.bone_node).name], matrix(keep(cluster.geometry_to_bone)),
                           np.array(list(keep(cluster.vertices)), dtype=int), np.array(cluster_weights)))
    info = {"vertices": len(vertices), "faces": mesh.num_faces, "clusters": len(influences)}
    materials = keep(mesh.materials)
    if len(materials):
        diffuse = keep(keep(keep(materials[0]).fbx).diffuse_color)
        info["diffuse"] = list(tuple(keep(diffuse.value_vec4)))[:3]
        texture = keep(diffuse.texture)
        info["texture"] = None if texture is None else bytes(keep(texture.content)).hex()
    mesh_info.append(info)
    per_mesh.append((vertices, influences))
for frame in range(n_frames if per_mesh else 0):
    placed = []
    for vertices, influences in per_mesh:
        moved = np.zeros((len(vertices), 3))
        for bone, to_bone, rows, cluster_weights in influences:
            posed = vertices[rows] @ (worlds[frame][bone] @ to_bone).T
            moved[rows] += cluster_weights[:, None] * posed[:, :3]
        placed.append(moved)
    skinned.append((np.concatenate(placed) @ world_from_file.T).tolist())
with open(sys.argv[2], "w") as out:
    json.dump({"fps": fps, "time_mode": settings.time_mode.name,
               "axes": [int(a) for a in keep(settings.axes)],
               "unit_meters": settings.unit_meters, "names": names, "parents": parents,
               "bones": len(keep(scene.bones)), "skinned": skinned, "weights": weights, "meshes": mesh_info,
               "positions": (positions @ world_from_file.T).tolist()}, out)
os._exit(0)
"""


def ufbx_read(path: Path) -> dict:
    """What ufbx makes of ``path``: its settings, its nodes and their world positions (F, J, 3) in
    our Z-up metre world, on each frame of its time span at its frame rate."""
    script, out = path.with_suffix(".ufbx.py"), path.with_suffix(".ufbx.json")
    script.write_text(UFBX_SCRIPT)
    command = [sys.executable, str(script), str(path), str(out)]
    subprocess.run(command, check=True, capture_output=True, timeout=300)
    read = json.loads(out.read_text())
    read["positions"] = np.array(read["positions"])
    return read


def assert_reads_back(path: Path, clip: Clip, fps: float, time_mode: str) -> dict:
    read = ufbx_read(path)
    assert read["fps"] == pytest.approx(fps, rel=2e-6)  # ufbx has NTSC as float32(29.97), 1e-6 off
    assert read["time_mode"] == time_mode
    names = clip.skeleton.names
    assert sorted(read["names"]) == sorted(names)
    order = [read["names"].index(name) for name in names]  # ufbx lists nodes breadth-first
    assert [read["parents"][k] for k in order] == [None if p < 0 else names[p] for p in clip.skeleton.parents]
    assert read["bones"] == len(names)
    assert read["positions"].shape[0] == clip.n_frames
    error = np.abs(read["positions"][:, order] - clip.world_positions()).max()
    assert error <= TOLERANCE_M, f"joint positions differ by {error * 1e3:.4f} mm"
    return read


@pytest.fixture(scope="module")
def cmu_walk() -> Clip:
    return exporters.load(CMU / "02_01.bvh", metres_per_unit=0.056444)


@pytest.mark.parametrize("target", TARGETS)
def test_cmu_clip_reads_back_in_either_preset(cmu_walk: Clip, target: str, tmp_path: Path) -> None:
    path = tmp_path / "walk.fbx"
    exporters.save(cmu_walk, path, target=target)
    assert path.read_bytes()[:23] == b"Kaydara FBX Binary  \x00\x1a\x00"
    assert int.from_bytes(path.read_bytes()[23:27], "little") == 7400
    # CMU's 120.00048 fps is 120: eFrames120, keys on its whole frames.
    read = assert_reads_back(path, cmu_walk, 120.0, "E120_FPS")
    up, metres_per_unit = TARGETS[target]
    assert read["unit_meters"] == pytest.approx(metres_per_unit)
    assert read["axes"] == {"y": [0, 2, 4], "z": [0, 4, 3]}[up]  # +X right; +Y up, +Z front; +Z up, -Y front


def test_ntsc_clip_and_rest_rotations(cmu_walk: Clip, tmp_path: Path) -> None:
    """A 29.97 fps take of a rig whose joints have their own rest orientations (PreRotation)."""
    rest = Rotation.random(len(cmu_walk.skeleton.names), random_state=5).as_quat()
    rig = Clip(
        skeleton=Skeleton(
            cmu_walk.skeleton.names, cmu_walk.skeleton.parents, cmu_walk.skeleton.offsets, rest
        ),
        times=np.arange(120) * 1001 / 30000 + 2.0,
        root_positions=cmu_walk.root_positions[:120],
        rotations=cmu_walk.rotations[:120],
    )
    path = tmp_path / "ntsc.fbx"
    exporters.save(rig, path, rotation_order="ZXY")
    assert frame_timing(rig.times).exact == Fraction(30000, 1001)
    assert_reads_back(path, rig, 30000 / 1001, "NTSC_FULL_FRAME")


def test_custom_rate(cmu_walk: Clip, tmp_path: Path) -> None:
    clip = Clip(
        cmu_walk.skeleton, np.arange(50) / 37.5, cmu_walk.root_positions[:50], cmu_walk.rotations[:50]
    )
    path = tmp_path / "custom.fbx"
    exporters.save(clip, path, target="unreal")
    assert_reads_back(path, clip, 37.5, "CUSTOM")


def test_euler_curves_are_continuous_through_gimbal_and_turns(tmp_path: Path) -> None:
    """A joint turning three times about Y (XYZ order: the middle angle passes 90 degrees) and a
    root spinning: no key jumps by more than the motion between frames."""
    n = 240
    offsets = np.array([[0, 0, 1.0], [0.3, 0, 0], [0.3, 0, 0]])
    skeleton = Skeleton(("root", "arm", "hand"), (-1, 0, 1), offsets)
    turn = np.linspace(0.0, 6 * np.pi, n)
    rotations = np.stack(
        [
            Rotation.from_rotvec(np.outer(turn, [0, 0, 1])).as_quat(),
            Rotation.from_rotvec(np.outer(turn, [0, 1, 0])).as_quat(),
            Rotation.from_euler("xyz", np.stack([turn, 0.5 * turn, 0.2 * turn], axis=1)).as_quat(),
        ],
        axis=1,
    )
    clip = Clip(skeleton, np.arange(n) / 60.0, np.zeros((n, 3)), rotations)
    angles = fbx.continuous_euler(rotations, "XYZ")
    step = np.degrees(np.abs(np.diff(turn)).max())
    assert np.abs(np.diff(angles, axis=0)).max() <= 3 * step + 1e-9
    again = Rotation.from_euler("xyz", angles.reshape(-1, 3), degrees=True).as_quat().reshape(rotations.shape)
    assert np.abs(np.abs(np.sum(again * rotations, axis=-1)) - 1.0).max() < 1e-12
    path = tmp_path / "turns.fbx"
    exporters.save(clip, path)
    assert_reads_back(path, clip, 60.0, "E60_FPS")


def test_bad_input_writes_nothing(cmu_walk: Clip, tmp_path: Path) -> None:
    existing = tmp_path / "keep.fbx"
    existing.write_bytes(b"old")
    rotations = np.array(cmu_walk.rotations)
    rotations[3, 2] = np.nan
    broken = Clip.__new__(Clip)
    for field in ("skeleton", "times", "root_positions", "contacts"):
        object.__setattr__(broken, field, getattr(cmu_walk, field))
    object.__setattr__(broken, "rotations", rotations)
    with pytest.raises(FormatError, match="NaN"):
        exporters.save(broken, existing)
    assert existing.read_bytes() == b"old"
    for unwritable in (tmp_path / "missing" / "walk.fbx", tmp_path / "a_folder.fbx"):
        (tmp_path / "a_folder.fbx").mkdir(exist_ok=True)
        with pytest.raises(ConfigError, match="cannot write"):
            exporters.save(cmu_walk, unwritable)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_folder.fbx", "keep.fbx"]
    assert not any((tmp_path / "a_folder.fbx").iterdir())


def test_reading_refuses_what_is_not_a_whole_fbx(cmu_walk: Clip, tmp_path: Path) -> None:
    data = fbx.dumps(cmu_walk)
    with pytest.raises(FormatError, match="not a binary FBX"):
        fbx.loads(b"; FBX 7.4.0 project file\n")
    with pytest.raises(FormatError, match="truncated or corrupt"):
        fbx.loads(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cannot read"):
        exporters.load(tmp_path / "missing.fbx")


@pytest.mark.parametrize(
    "options, message",
    [
        ({"target": "godot"}, "target"),
        ({"up": "x"}, "up axis"),
        ({"metres_per_unit": 0.0}, "metres_per_unit"),
        ({"rotation_order": "XYX"}, "rotation order"),
    ],
)
def test_bad_options(cmu_walk: Clip, options: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        fbx.dumps(cmu_walk, **options)


@pytest.mark.slow
def test_capture_of_real_footage_reads_back(tmp_path: Path) -> None:
    """The issue's must-show: a capture of the lab take's cam01, exported to FBX, read back."""
    from physcap.capture import CaptureOptions, capture

    path = tmp_path / "balancing.fbx"
    result = capture(
        str(DATA / "footage" / "pose2sim_balancing" / "videos" / "cam01.mp4"),
        CaptureOptions(exports=(path,), max_frames=60),
    )
    assert result.written == [path]
    clip = result.calibration.character.clip(result.motion.times, result.motion.q_final)
    timing = frame_timing(clip.times)
    assert timing.exact == 60  # the lab's cameras run at 60 fps
    assert_reads_back(path, clip, 60.0, "E60_FPS")
    if shutil.which("blender") is not None:  # and through Blender's importer where it is installed
        result = blender_import(path)
        assert result["fps"] == pytest.approx(timing.fps) and len(result["frames"]) == clip.n_frames
        got = np.array([[frame[n] for n in clip.skeleton.names] for frame in result["frames"]])
        assert np.abs(got - clip.world_positions()).max() <= TOLERANCE_M


def test_a_capture_writes_either_preset(tmp_path: Path) -> None:
    from physcap.capture import CaptureOptions, capture

    sample = Path(__file__).resolve().parents[2] / "assets" / "samples" / "cmu_09_12_keypoints.npz"
    for target in TARGETS:
        path = tmp_path / f"{target}.fbx"
        result = capture(str(sample), CaptureOptions(exports=(path,), max_frames=20, fbx_target=target))
        clip = result.calibration.character.clip(result.motion.times, result.motion.q_final)
        read = assert_reads_back(path, clip, 30.0, "E30_FPS")
        assert read["unit_meters"] == pytest.approx(TARGETS[target][1])
    with pytest.raises(ConfigError, match="--fbx-target must be one of unity, unreal, got 'maya'"):
        capture(str(sample), CaptureOptions(exports=(tmp_path / "x.fbx",), fbx_target="maya"))
    assert not (tmp_path / "x.fbx").exists()


BLENDER_SCRIPT = r"""
import json, sys
import bpy
fbx_path, out_path = sys.argv[sys.argv.index("--") + 1 :]
bpy.ops.wm.read_factory_settings(use_empty=True)  # no default cube
bpy.ops.import_scene.fbx(filepath=fbx_path, anim_offset=0.0)
scene = bpy.context.scene
armature = next(o for o in scene.objects if o.type == "ARMATURE")
action = armature.animation_data.action
first, last = (round(f) for f in action.frame_range)
meshes = [o for o in scene.objects if o.type == "MESH"]
frames, skinned = [], []
for frame in range(first, last + 1):
    scene.frame_set(frame)
    frames.append({b.name: list(armature.matrix_world @ b.head) for b in armature.pose.bones})
    for mesh in meshes:  # the body, deformed by its armature modifier
        evaluated = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
        skinned.append([list(evaluated.matrix_world @ v.co) for v in evaluated.to_mesh().vertices])
        evaluated.to_mesh_clear()
with open(out_path, "w") as f:
    json.dump({"fps": scene.render.fps / scene.render.fps_base, "frames": frames, "skinned": skinned}, f)
"""


def blender_import(path: Path) -> dict:
    """What Blender's FBX importer makes of ``path``: its scene's rate, every frame's bone heads
    and any mesh's deformed vertices, in Blender's world (Z up, metres, as ours)."""
    script, out = path.with_suffix(".blender.py"), path.with_suffix(".blender.json")
    script.write_text(BLENDER_SCRIPT)
    command = ["blender", "-b", "--factory-startup", "--python", str(script), "--", str(path), str(out)]
    subprocess.run(command, check=True, capture_output=True, timeout=300)
    return json.loads(out.read_text())


@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender is not installed (optional)")
@pytest.mark.parametrize("target", TARGETS)
def test_blender_imports_the_same_motion(cmu_walk: Clip, target: str, tmp_path: Path) -> None:
    path = tmp_path / "walk.fbx"
    exporters.save(cmu_walk, path, target=target)
    result = blender_import(path)
    assert result["fps"] == pytest.approx(120.0)
    frames = result["frames"]
    names = list(cmu_walk.skeleton.names)
    assert len(frames) == cmu_walk.n_frames and sorted(frames[0]) == sorted(names)
    got = np.array([[frame[n] for n in names] for frame in frames])
    assert np.abs(got - cmu_walk.world_positions()).max() <= TOLERANCE_M


@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender is not installed (optional)")
def test_blender_imports_the_body(character_clip: Clip, character, tmp_path: Path) -> None:
    path = tmp_path / "body.fbx"
    proxies = character.proxies()
    exporters.save(character_clip, path, proxies=proxies)
    result = blender_import(path)
    assert result["fps"] == pytest.approx(30.0) and len(result["frames"]) == character_clip.n_frames
    want = carried(character_clip, proxies)
    got = np.array(result["skinned"])
    assert got.shape == want.shape
    assert np.abs(got - want).max() <= TOLERANCE_M


def test_convert_and_retarget_commands_write_fbx(cmu_walk: Clip, tmp_path: Path) -> None:
    from physcap.retarget.reference import reference_rig
    from physcap.retarget.rig import description_from_rig
    from typer.testing import CliRunner

    from physcap.cli import app

    runner = CliRunner()
    converted = tmp_path / "walk.fbx"
    result = runner.invoke(
        app,
        [
            "convert",
            str(CMU / "02_01.bvh"),
            str(converted),
            "--source-unit",
            "0.056444",
            "--fbx-target",
            "unreal",
        ],
    )
    assert result.exit_code == 0, result.output
    read = assert_reads_back(converted, cmu_walk, 120.0, "E120_FPS")
    assert read["unit_meters"] == pytest.approx(0.01)
    refused = runner.invoke(
        app, ["convert", str(CMU / "02_01.bvh"), str(tmp_path / "walk.bvh"), "--fbx-target", "unreal"]
    )
    assert refused.exit_code == 2 and "is not an .fbx file" in refused.output
    assert not (tmp_path / "walk.bvh").exists()

    rig = tmp_path / "mixamo_rig.json"
    rig.write_text(json.dumps(description_from_rig(reference_rig("mixamo"), up="y", metres_per_unit=0.01)))
    for fmt in ("fbx", "json"):
        result = runner.invoke(
            app,
            [
                "retarget",
                str(CMU / "02_01.bvh"),
                "--rig",
                str(rig),
                "--map",
                "mixamo",
                "--out",
                str(tmp_path / fmt),
                "--format",
                fmt,
            ],
        )
        assert result.exit_code == 0, result.output
    retargeted = exporters.load(tmp_path / "json" / "02_01.json")
    assert_reads_back(tmp_path / "fbx" / "02_01.fbx", retargeted, 120.0, "E120_FPS")


def carried(clip: Clip, proxies: dict) -> np.ndarray:
    """Every proxy's vertices (F, V, 3), world, where its link carries them on each frame."""
    positions, rotations = clip.world_transforms()
    names = clip.skeleton.names
    return np.concatenate(
        [
            positions[:, names.index(joint), None]
            + np.asarray(mesh.vertices) @ rotations[:, names.index(joint)].swapaxes(-1, -2)
            for joint, mesh in proxies.items()
        ],
        axis=1,
    )


def test_body_is_skinned_rigidly_to_its_joints(character_clip: Clip, character, tmp_path: Path) -> None:
    """The character's proxies as one mesh, one skin, a cluster per link: ufbx's skinning of each
    vertex (its bone's pose times the cluster's bind) lies where the link carries it."""
    proxies = character.proxies()
    for target in TARGETS:
        path = tmp_path / f"body-{target}.fbx"
        exporters.save(character_clip, path, target=target, proxies=proxies)
        read = assert_reads_back(path, character_clip, 30.0, "E30_FPS")
        want = carried(character_clip, proxies)
        got = np.array(read["skinned"])
        assert got.shape == want.shape and set(read["weights"]) == {1.0}
        error = np.abs(got - want).max()
        assert error <= TOLERANCE_M, f"body vertices differ by {error * 1e3:.4f} mm"
        # Our reader too: the bones' links to their clusters are not parents.
        assert (
            np.abs(fbx.read(path).world_positions() - character_clip.world_positions()).max() <= TOLERANCE_M
        )


def test_proxies_for_unknown_joints_are_refused(character_clip: Clip, character) -> None:
    with pytest.raises(FormatError, match="lacks: nobody"):
        fbx.dumps(character_clip, proxies={"nobody": next(iter(character.proxies().values()))})
