"""Left/right swaps of the detector undone (``physcap.detect.ConsistentSides``), on the shipped
sample's keypoints (real CMU mocap seen by a virtual camera) with swaps put in."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from physcap import keypoint_file
from physcap.conventions import keypoint_set, mirror_indices
from physcap.detect import ConsistentSides
from physcap.errors import ConfigError
from physcap.records import Keypoints

SAMPLE = Path(__file__).resolve().parents[1] / "assets" / "samples" / "cmu_09_12_keypoints.npz"


@pytest.fixture(scope="module")
def frames() -> list[Keypoints]:
    return list(keypoint_file.load(SAMPLE))


def swapped(keypoints: Keypoints) -> Keypoints:
    """What a detector gives when it exchanges the person's left and right limbs: the labels of
    its 2D and of its 3D (as MediaPipe did on the calibrated lab take's cam02)."""
    mirror = mirror_indices(keypoints.convention)
    return replace(
        keypoints,
        image_xy=keypoints.image_xy[mirror],
        confidence=keypoints.confidence[mirror],
        positions=keypoints.positions[mirror],
    )


def corrected(frames: list[Keypoints], sides: ConsistentSides) -> list[Keypoints]:
    return [sides.correct(k) for k in frames]


def same(a: Keypoints, b: Keypoints) -> bool:
    return (
        np.allclose(a.image_xy, b.image_xy)
        and np.allclose(a.positions, b.positions)
        and np.allclose(a.confidence, b.confidence)
    )


def test_a_clip_without_swaps_is_left_alone(frames: list[Keypoints]) -> None:
    sides = ConsistentSides()
    out = corrected(frames, sides)
    assert sides.corrected == 0
    assert all(o is k for o, k in zip(out, frames))


def test_a_short_swap_is_undone(frames: list[Keypoints]) -> None:
    given = [swapped(k) if 100 <= i < 106 else k for i, k in enumerate(frames)]
    sides = ConsistentSides()
    out = corrected(given, sides)
    assert sides.corrected == 6
    assert all(same(o, k) for o, k in zip(out, frames))


def test_a_frame_that_fits_neither_labelling_does_not_end_the_swap(frames: list[Keypoints]) -> None:
    # The detector changing its mind: in frame 103 only the legs are exchanged, so neither
    # labelling fits the frame before (as lab cam02's frames 60 and 74 fit neither); the swap
    # goes on after it and must still be undone.
    mirror = mirror_indices(frames[0].convention)
    names = keypoint_set(frames[0].convention).names
    legs = [
        i
        for i, name in enumerate(names)
        if any(part in name for part in ("hip", "knee", "ankle", "heel", "foot"))
    ]
    half = np.arange(len(mirror))
    half[legs] = mirror[legs]

    def partly(keypoints: Keypoints) -> Keypoints:
        return replace(
            keypoints,
            image_xy=keypoints.image_xy[half],
            confidence=keypoints.confidence[half],
            positions=keypoints.positions[half],
        )

    given = [swapped(k) if 100 <= i < 108 and i != 103 else k for i, k in enumerate(frames)]
    given[103] = partly(frames[103])
    sides = ConsistentSides()
    out = corrected(given, sides)
    assert sides.corrected == 7
    assert out[103] is given[103]
    assert all(same(o, k) for i, (o, k) in enumerate(zip(out, frames)) if i != 103)


def test_a_swap_seen_in_one_view_only_is_left_alone(frames: list[Keypoints]) -> None:
    # A detector whose 2D labels and 3D disagree gives no ground to prefer either.
    mirror = mirror_indices(frames[0].convention)
    given = [replace(k, positions=k.positions[mirror]) if 200 <= i < 203 else k for i, k in enumerate(frames)]
    sides = ConsistentSides()
    out = corrected(given, sides)
    assert sides.corrected == 0 and all(o is k for o, k in zip(out, given))


def test_swapped_first_frames_are_not_followed(frames: list[Keypoints]) -> None:
    # The very first detection swapped: the frames after it must not be swapped to match it.
    given = [swapped(frames[0]), *frames[1:]]
    out = corrected(given, ConsistentSides())
    assert all(o is k for o, k in zip(out[1:], frames[1:]))


def test_a_swap_held_past_accept_after_is_taken_as_given(frames: list[Keypoints]) -> None:
    given = [swapped(k) if i >= 100 else k for i, k in enumerate(frames)]
    sides = ConsistentSides(accept_after=0.5)
    out = corrected(given, sides)
    fps = 30.0
    assert sides.corrected == pytest.approx(0.5 * fps, abs=1)
    assert all(o is k for o, k in zip(out[120:], given[120:]))


def test_after_a_gap_the_next_frame_starts_afresh(frames: list[Keypoints]) -> None:
    later = [replace(swapped(k), t=k.t + 1.0) for k in frames[101:110]]
    out = corrected([*frames[:101], *later], ConsistentSides())
    assert all(o is k for o, k in zip(out[101:], later))


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="ratio"):
        ConsistentSides(ratio=1.5)
    with pytest.raises(ConfigError, match="settle"):
        ConsistentSides(settle=2.0, accept_after=1.0)
