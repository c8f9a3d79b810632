"""The solve: identity, rest-pose and axis invariance, round trips, feet, live frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physcap.retarget import metrics
from physcap.retarget.batch import read_clip
from physcap.retarget.mapping import preset, suggest_mapping
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import load_rig, rig_from_character, rig_from_skeleton
from physcap.retarget.solve import Retargeter, bind
from shared_paths import DATA

from physcap.character import Character
from physcap.contact_labels import label_contacts
from physcap.errors import RetargetError
from physcap.ik import fit_points
from physcap.metrics import foot_skating, non_penetration
from physcap.mocap import CMU_METRES_PER_UNIT, points_from_clip
from physcap.records import Clip

UPPER_BODY = (
    "abdomen",
    "thorax",
    "l_clavicle",
    "l_upper_arm",
    "l_forearm",
    "r_clavicle",
    "r_upper_arm",
    "r_forearm",
)


@pytest.fixture(scope="module")
def walk(cmu_walk: Path) -> Clip:
    return read_clip(cmu_walk, metres_per_unit=CMU_METRES_PER_UNIT)


@pytest.fixture(scope="module")
def walk_rig(walk: Clip):
    rig = rig_from_skeleton(walk.skeleton, name="cmu_02")
    return rig, suggest_mapping(rig)


def test_physics_skeleton_onto_itself_is_the_identity(character: Character, walk: Clip) -> None:
    points = points_from_clip(walk)
    qs, q = [], None
    for f in range(0, 40, 4):  # real motion: the character fitted to CMU 02_01
        q = fit_points(character, {n: points.positions[f, i] for i, n in enumerate(points.names)}, q)
        qs.append(q)
    clip = character.clip(walk.times[0:40:4], np.array(qs))
    out = Retargeter(rig_from_character(character), preset("physcap"), plant_feet=False).retarget(
        clip, floor=0.0
    )
    np.testing.assert_allclose(out.root_positions, clip.root_positions, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(out.rotations * clip.rotations, axis=-1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(out.world_positions(), clip.world_positions(), atol=1e-6)


def test_rest_pose_and_local_axes_do_not_change_the_result(walk: Clip, walk_rig) -> None:
    source, source_map = walk_rig
    directions = []
    for pose, axes, yaw in (("t", "y", 0.0), ("a", "x", 90.0), ("down", "world", -135.0)):
        retargeter = Retargeter(
            reference_rig("mixamo", pose=pose, axes=axes, yaw_deg=yaw), preset("mixamo"), source, source_map
        )
        out = retargeter.retarget(walk)
        links, target_dirs = metrics.bone_directions(retargeter.target, out.world_positions())
        source_links, source_dirs = metrics.bone_directions(retargeter.source, walk.world_positions())
        upper = [links.index(link) for link in UPPER_BODY]
        # Upper-body bones point exactly as the source's (the legs are changed by the planting).
        angles = metrics.angles_deg(
            target_dirs[:, upper], source_dirs[:, [source_links.index(link) for link in UPPER_BODY]]
        )
        assert np.max(angles) < 1e-4
        directions.append(target_dirs)
    np.testing.assert_allclose(directions[0], directions[1], atol=1e-9)
    np.testing.assert_allclose(directions[0], directions[2], atol=1e-9)


@pytest.mark.parametrize("name", ["mixamo", "ue5", "unity", "smpl", "cmu_3dsmax"])
def test_round_trip_through_preset_rigs_keeps_bone_directions(walk: Clip, walk_rig, name: str) -> None:
    source, source_map = walk_rig
    rig = reference_rig(name, pose="a" if name == "ue5" else "t", scale=1.15)
    there = Retargeter(rig, preset(name), source, source_map)
    out = there.retarget(walk)
    back = Retargeter(source, source_map, rig, preset(name)).retarget(out, floor=0.0)
    _, before = metrics.bone_directions(there.source, walk.world_positions())
    _, after = metrics.bone_directions(there.source, back.world_positions())
    assert np.median(metrics.angles_deg(before, after)) < 2.0
    # The root moves by the ratio of leg lengths: a rig 15 % larger walks 15 % further.
    travelled = np.linalg.norm(np.ptp(out.root_positions[:, :2], axis=0))
    assert travelled / np.linalg.norm(np.ptp(walk.root_positions[:, :2], axis=0)) == pytest.approx(
        there.target.leg_length / there.source.leg_length, rel=0.02
    )


def test_planted_feet_do_not_skate_or_sink(walk: Clip, walk_rig) -> None:
    source, source_map = walk_rig
    retargeter = Retargeter(reference_rig("ue5", pose="a", axes="x"), preset("ue5"), source, source_map)
    out = retargeter.retarget(walk)
    world_p, world_R = out.world_transforms()
    feet = retargeter.target.points(world_R, world_p)
    source_feet = retargeter.source_points(walk)
    assert 0.2 < out.contacts.mean() < 0.8  # a walk: each point is down part of the time
    skating = foot_skating(feet, out.contacts, walk.fps)
    assert skating < 0.5 * foot_skating(source_feet, out.contacts, walk.fps)
    assert feet[..., 2].min() > -1e-6 and non_penetration(feet[..., 2]) == 1.0
    # Settled contacts (past the 10-frame blend) hold their spot, on the floor, also while the
    # partner point on the same foot touches down, settles or lets go.
    settled = np.concatenate([np.zeros((1, 4), bool), out.contacts])
    for _ in range(10):
        settled[1:] &= settled[:-1]
    settled = settled[1:]
    moving = np.linalg.norm(np.diff(feet, axis=0), axis=-1)[settled[1:] & settled[:-1]]
    assert np.median(moving) < 1e-9 and np.percentile(moving, 95) < 1e-6 and moving.max() < 1e-5
    assert np.median(np.abs(feet[settled][:, 2])) < 1e-9


def test_live_frames_match_the_offline_clip(character: Character) -> None:
    frames = 45
    t = np.linspace(0.0, 1.5, frames)
    qs = np.tile(character.neutral_q(), (frames, 1))
    qs[:, 0] = 0.8 * t
    qs[:, character.dof_index("l_knee_flexion")] = 0.6 * np.sin(4 * t) ** 2
    qs[:, character.dof_index("r_shoulder_abduction")] = 1.2 * t
    contacts = np.zeros((frames, 4), bool)
    contacts[:20, :2] = True
    contacts[10:35, 2:] = True
    clip = character.clip(t, qs, contacts)
    retargeter = Retargeter(reference_rig("unity", pose="a"), preset("unity"), fps=clip.fps)
    offline = retargeter.retarget(clip, floor=0.0)
    for f in range(frames):
        root, rotations = retargeter.process_frame(clip.root_positions[f], clip.rotations[f], contacts[f])
        np.testing.assert_allclose(root, offline.root_positions[f], atol=1e-12)
        np.testing.assert_allclose(np.abs(np.sum(rotations * offline.rotations[f], axis=-1)), 1.0, atol=1e-12)


@pytest.mark.parametrize(
    ("path", "up", "units"), [("fair1_dab.bvh", "z", 0.04), ("rokoko_jesse_dance.bvh", "y", 0.01)]
)
def test_real_rigs_as_targets(walk: Clip, walk_rig, path: str, up: str, units: float) -> None:
    source, source_map = walk_rig
    rig = load_rig(DATA / "mocap" / "other" / path, up=up, metres_per_unit=units)
    retargeter = Retargeter(rig, suggest_mapping(rig), source, source_map)
    out = retargeter.retarget(walk)
    links, target_dirs = metrics.bone_directions(retargeter.target, out.world_positions())
    source_links, source_dirs = metrics.bone_directions(retargeter.source, walk.world_positions())
    common = [link for link in links if link in source_links]
    angles = metrics.angles_deg(
        target_dirs[:, [links.index(link) for link in common]],
        source_dirs[:, [source_links.index(link) for link in common]],
    )
    assert np.median(angles) < 1e-3  # whatever the rig's zero pose (Rokoko's is not a human one)
    world_p, world_R = out.world_transforms()
    assert non_penetration(retargeter.target.points(world_R, world_p)[..., 2]) == 1.0


def test_temporary_contact_labels_on_a_walk(walk: Clip, walk_rig) -> None:
    source, source_map = walk_rig
    points = Retargeter(reference_rig("smpl"), preset("smpl"), source, source_map).source_points(walk)
    labels = label_contacts(points, walk.fps)
    assert labels.shape == (walk.n_frames, 4)
    # Walking: each heel is down for part of the clip, and at most moments some point is down.
    assert np.all((labels.mean(axis=0) > 0.2) & (labels.mean(axis=0) < 0.8))
    assert labels.any(axis=1).mean() > 0.8


def test_a_target_bound_once_serves_many_sources(walk: Clip, walk_rig) -> None:
    source, source_map = walk_rig
    rig = reference_rig("mixamo")
    bound = bind(rig, preset("mixamo"))
    short = Clip(walk.skeleton, walk.times[:60], walk.root_positions[:60], walk.rotations[:60])
    expected = Retargeter(rig, preset("mixamo"), source, source_map).retarget(short)
    out = Retargeter(bound, None, source, source_map).retarget(short)
    np.testing.assert_array_equal(out.rotations, expected.rotations)
    with pytest.raises(RetargetError, match="already has its map"):
        Retargeter(bound, preset("mixamo"), source, source_map)
