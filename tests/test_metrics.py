"""The metrics on hand-made arrays whose values can be worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physcap import metrics
from physcap.errors import FormatError


@pytest.fixture()
def walk() -> np.ndarray:
    """(F=40, J=5, 3) joints drifting and swinging: something that is not trivially zero."""
    t = np.arange(40)[:, None] / 25.0
    base = np.array([[0.0, 0.0, 1.0], [0.0, 0.1, 0.5], [0.0, -0.1, 0.5], [0.1, 0.2, 1.3], [0.0, 0.0, 1.7]])
    return base + np.stack([0.8 * t + 0.05 * np.sin(6 * t), 0.02 * np.cos(4 * t), 0.0 * t], axis=-1)


def test_mpjpe_global_root_relative_and_procrustes(walk: np.ndarray) -> None:
    shifted = walk + np.array([0.03, 0.04, 0.0])
    assert metrics.mpjpe(shifted, walk) == pytest.approx(0.05)
    assert metrics.mpjpe(shifted, walk, root=0) == pytest.approx(0.0, abs=1e-12)
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    similar = 1.3 * walk @ R.T + np.array([1.0, -2.0, 0.5])
    assert metrics.mpjpe(similar, walk) > 0.5
    assert metrics.mpjpe(similar, walk, procrustes=True) == pytest.approx(0.0, abs=1e-9)
    mirrored = walk * np.array([1.0, -1.0, 1.0])  # a reflection is not a rotation: stays wrong
    assert metrics.mpjpe(mirrored, walk, procrustes=True) > 0.01


def test_pck_and_auc_count_joints_under_thresholds(walk: np.ndarray) -> None:
    off = walk.copy()
    off[:, :2, 0] += 0.1  # two joints 100 mm off, two 200 mm off, one exact
    off[:, 2:4, 0] += 0.2
    assert metrics.pck(off, walk) == pytest.approx(3 / 5)
    assert metrics.pck(off, walk, threshold=0.05) == pytest.approx(1 / 5)
    assert metrics.auc(walk, walk) == pytest.approx(1.0)
    assert metrics.auc(walk + np.array([0.2, 0.0, 0.0]), walk) == pytest.approx(0.0)
    # 99 mm off: correct at thresholds 100..150 mm, i.e. 11 of 31 steps of 5 mm.
    assert metrics.auc(walk + np.array([0.099, 0.0, 0.0]), walk) == pytest.approx(11 / 31)


def test_root_error_is_the_mean_distance() -> None:
    gt = np.zeros((4, 3))
    pred = np.array([[0.3, 0.4, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert metrics.root_error(pred, gt) == pytest.approx((0.5 + 1.0) / 4)


def test_e_smooth_and_jitter() -> None:
    still = np.zeros((10, 2, 3))
    drifting = still + np.arange(10)[:, None, None] * np.array([0.01, 0.0, 0.0])
    assert metrics.e_smooth(drifting, still) == pytest.approx(0.01)
    assert metrics.e_smooth(drifting, drifting) == 0.0
    assert metrics.jitter(drifting) == pytest.approx(0.0, abs=1e-15)
    shaking = still + (-1.0) ** np.arange(10)[:, None, None] * np.array([0.0, 0.0, 0.002])
    assert metrics.jitter(shaking) == pytest.approx(0.008)  # x_t - 2 x_(t-1) + x_(t-2) = 4 a


def test_penetration_and_non_penetration() -> None:
    heights = np.array([[0.0, 0.02], [-0.01, 0.03], [-0.03, 0.1], [0.001, -0.0005]])
    contact = np.array([[True, False], [True, False], [False, False], [True, True]])
    assert metrics.penetration(heights, contact) == pytest.approx((0.0 + 0.01 + 0.0 + 0.0005) / 4)
    assert metrics.penetration(heights, np.zeros_like(contact)) == 0.0
    assert metrics.non_penetration(heights) == pytest.approx(2 / 4)  # 0.5 mm is within 1 mm
    assert metrics.non_penetration(heights, tolerance=0.0) == pytest.approx(1 / 4)


def test_foot_skating_counts_horizontal_speed_in_contact_only() -> None:
    points = np.zeros((5, 1, 3))
    points[:, 0, 0] = [0.0, 0.004, 0.008, 0.5, 0.5]  # 0.1 m/s at 25 fps, then a jump, then still
    points[:, 0, 2] = [0.0, 0.05, 0.0, 0.0, 0.0]  # vertical motion is not skating
    contact = np.array([[True], [True], [True], [False], [True]])
    assert metrics.foot_skating(points, contact, 25.0) == pytest.approx(0.1)
    assert metrics.foot_skating(points, np.zeros_like(contact), 25.0) == 0.0


def test_vertical_force_ratio() -> None:
    forces = np.zeros((2, 4, 3))
    forces[0, :, 2] = 171.675  # four points carrying 686.7 N in all
    forces[1, 0] = [50.0, 0.0, 343.35]
    np.testing.assert_allclose(metrics.vertical_force_ratio(forces, 686.7), [1.0, 0.5])


def test_lag_finds_the_delay(walk: np.ndarray) -> None:
    assert metrics.lag(walk, walk) == 0
    trailing = np.concatenate([walk[:3], walk[:-3]])  # pred[t] = gt[t - 3]
    assert metrics.lag(trailing, walk) == 3
    leading = np.concatenate([walk[2:], walk[-2:]])
    assert metrics.lag(leading, walk) == -2
    with pytest.raises(FormatError, match="more than 16 frames"):
        metrics.lag(walk[:10], walk[:10])


def test_mismatched_shapes_are_refused(walk: np.ndarray) -> None:
    with pytest.raises(FormatError, match="one shape"):
        metrics.mpjpe(walk[:, :4], walk)
    with pytest.raises(FormatError, match=r"\(F, J, 3\)"):
        metrics.e_smooth(walk[..., :2], walk[..., :2])


def test_step_peaks_take_each_long_enough_stance_run_maximum() -> None:
    force = np.array([0.0, 1.2, 0.9, 1.1, 0.0, 3.0, 0.0, 0.8, 1.4, 1.0, 0.7])
    stance = np.array([0, 1, 1, 1, 0, 1, 0, 1, 1, 1, 1], dtype=bool)
    np.testing.assert_allclose(metrics.step_peaks(force, stance), [1.2, 1.4])  # the 1-frame run is flicker
    assert metrics.step_peaks(force, np.zeros(11, bool)).size == 0
