"""Contact and stationary labelling rules: cases with known answers, then real CMU clips."""

from __future__ import annotations

import numpy as np
import pytest

from physcap import contact_labels as cl
from physcap.contact_data import LABEL_POINTS
from physcap.errors import FormatError
from physcap.mocap import load_points

from shared_paths import CMU


def standing_feet(n_frames: int, rng: np.random.Generator, jitter: float = 0.0015) -> np.ndarray:
    """(F, 4, 3) heel and forefoot points of two planted feet, with marker jitter (m)."""
    rest = np.array([[0.0, 0.1, 0.05], [0.15, 0.1, 0.03], [0.0, -0.1, 0.05], [0.15, -0.1, 0.03]])
    return rest + jitter * rng.standard_normal((n_frames, 4, 3))


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_planted_foot_with_millimetre_jitter_is_in_contact(fps: float) -> None:
    points = standing_feet(int(4 * fps), np.random.default_rng(0))
    assert cl.label_contacts(points, fps).all()


@pytest.mark.parametrize("fps", [25.0, 30.0, 60.0, 120.0])
def test_foot_sliding_at_10_cm_per_second_is_not_in_contact(fps: float) -> None:
    t = np.arange(int(4 * fps)) / fps
    for jitter, allowed in ((0.0, 0.0), (0.001, 0.02)):
        frames = 0
        for seed in range(10):
            points = standing_feet(len(t), np.random.default_rng(seed), jitter)
            points[:, 2:, 0] += 0.10 * t[:, None]  # the right foot slides forward on the floor
            labels = cl.label_contacts(points, fps)
            assert labels[:, :2].all()
            frames += labels[:, 2:].sum()
        # With 1 mm marker jitter a 3-sigma dip of the fitted speed is rare, not impossible.
        assert frames <= allowed * labels[:, 2:].size * 10, (jitter, frames)


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_foot_held_still_above_the_floor_is_not_in_contact(fps: float) -> None:
    points = standing_feet(int(4 * fps), np.random.default_rng(2))
    points[:, 2:, 2] += 0.25  # the right foot is held 25 cm up, still
    labels = cl.label_contacts(points, fps)
    assert labels[:, :2].all() and not labels[:, 2:].any()


def test_floor_reference_comes_from_the_clip_own_contacts_not_its_first_frames() -> None:
    fps = 120.0
    points = standing_feet(480, np.random.default_rng(3))
    points[:20, :, 2] += 0.3  # the clip starts mid-air (mid-stride, in the CMU data)
    reference = cl.floor_reference(points, fps)
    np.testing.assert_allclose(reference, [0.05, 0.03, 0.05, 0.03], atol=0.003)
    assert cl.label_contacts(points, fps)[40:].all()
    # The paper's rule takes the first ten (airborne) frames as the floor and its 5 cm/s
    # frame-to-frame speed flickers on the jitter.
    assert cl.paper_contact_labels(points, fps)[40:].mean() < 0.6


def test_short_runs_are_absorbed() -> None:
    flags = np.array([1, 1, 0, 1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], dtype=bool)
    kept = cl.keep_long_runs(flags, min_true=2, min_false=2)
    # Short contacts go (also at the ends); a short gap between contacts is filled.
    np.testing.assert_array_equal(kept, [1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])


def test_stationary_is_about_horizontal_root_motion() -> None:
    fps = 120.0
    t = np.arange(480) / fps
    root = np.zeros((480, 3)) + [0.0, 0.0, 0.9]
    root[:, :2] += 0.005 * np.sin(2 * np.pi * 1.5 * t)[:, None]  # sway
    assert cl.label_stationary(root, fps).all()
    # A hop in place (or a squat) moves the root up and down, not from place to place.
    hop = np.where((t > 1) & (t < 1.3), 1.5 * (t - 1) - 0.5 * 9.81 * (t - 1) ** 2, 0.0)
    root[:, 2] = 0.9 + np.maximum(hop, 0.0)
    assert cl.label_stationary(root, fps).all()
    # A slow walk (0.3 m/s) from 2 s on is not stationary; a step lasting 0.2 s is absorbed.
    walking = np.where(t > 2.0, 0.3 * (t - 2.0), 0.0)
    step = 0.06 * np.clip((t - 1.0) / 0.2, 0.0, 1.0)
    root[:, 0] = walking + step
    labels = cl.label_stationary(root, fps)
    assert labels[t < 1.7].all() and not labels[t > 2.4].any()


def test_bad_shapes_raise() -> None:
    with pytest.raises(FormatError, match=r"\(F, 4, 3\)"):
        cl.label_contacts(np.zeros((10, 3, 3)), 30.0)
    with pytest.raises(FormatError, match="fps"):
        cl.label_contacts(np.zeros((10, 4, 3)), 0.0)
    with pytest.raises(FormatError, match="root"):
        cl.label_stationary(np.zeros((10, 2)), 30.0)


@pytest.fixture(scope="module")
def walk_points() -> tuple[np.ndarray, np.ndarray, float]:
    mocap = load_points(CMU / "02_01.bvh")
    return np.stack([mocap.track(n) for n in LABEL_POINTS], axis=1), mocap.track("pelvis"), mocap.fps


def test_real_walk_labels_alternate_and_do_not_flicker(walk_points) -> None:
    points, pelvis, fps = walk_points
    labels = cl.label_contacts(points, fps)
    planted = cl.planted_mask(points, fps)
    assert labels[planted].mean() > 0.97
    assert 0.3 < labels.mean() < 0.7
    # Each foot lands and lifts (two or three steps per foot in this 2.9 s clip).
    switches = np.sum(labels[1:] != labels[:-1], axis=0)
    assert np.all((switches >= 2) & (switches <= 6)), switches
    assert cl.flicker_rate(labels, planted, fps) < 0.2 < 5.0 < cl.flicker_rate(cl.paper_contact_labels(points, fps), planted, fps)
    assert not cl.label_stationary(pelvis, fps).any()


def test_real_standing_clip_is_stationary_and_planted() -> None:
    mocap = load_points(CMU / "14_04.bvh")
    assert cl.label_stationary(mocap.track("pelvis"), mocap.fps).mean() > 0.95
    points = np.stack([mocap.track(n) for n in LABEL_POINTS], axis=1)
    assert cl.label_contacts(points, mocap.fps).mean() > 0.95
