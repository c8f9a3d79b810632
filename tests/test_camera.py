"""Intrinsics, projection, and the floor: given, estimated from feet with outliers, assumed."""

from __future__ import annotations

import numpy as np
import pytest

from physcap.camera import (
    Intrinsics,
    estimate_floor,
    floor_under_lowest_foot,
    invert_transform,
    look_at,
    world_from_floor,
    world_from_transform,
)
from physcap.errors import ConfigError


def test_project_unproject_round_trip() -> None:
    k = Intrinsics.from_fov(1280, 720, 60.0)
    assert k.fx == pytest.approx(640.0 / np.tan(np.radians(30.0)))
    points = np.random.default_rng(0).uniform([-1, -1, 2], [1, 1, 6], (20, 3))
    np.testing.assert_allclose(k.unproject(k.project(points), points[:, 2]), points, atol=1e-12)
    default = Intrinsics.default(1080, 1920)
    assert (default.fx, default.cx, default.cy) == (1920.0, 540.0, 960.0)


@pytest.mark.parametrize("kwargs, message", [
    (dict(fx=0.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480), "focal"),
    (dict(fx=500.0, fy=float("nan"), cx=320.0, cy=240.0, width=640, height=480), "focal"),
    (dict(fx=500.0, fy=500.0, cx=900.0, cy=240.0, width=640, height=480), "principal point"),
    (dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=0, height=480), "image size"),
])
def test_bad_intrinsics_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Intrinsics(**kwargs)
    with pytest.raises(ConfigError, match="field of view"):
        Intrinsics.from_fov(640, 480, 0.0)


def test_floor_plane_gives_a_z_up_world_with_the_camera_above_it() -> None:
    # A camera 1.4 m up, pitched 20 degrees down: the floor in camera coordinates.
    truth = look_at([0.0, 0.0, 1.4], [np.cos(np.radians(20.0)) * 3.0, 0.0, 1.4 - np.sin(np.radians(20.0)) * 3.0])
    T_cw = invert_transform(truth)
    normal, offset = T_cw[:3, 2], -T_cw[:3, 2] @ T_cw[:3, 3]  # world z axis and the floor, camera frame
    T = world_from_floor(-2.0 * normal, -2.0 * offset)  # scale and sign do not matter
    np.testing.assert_allclose(T, truth, atol=1e-12)
    with pytest.raises(ConfigError, match="rotation"):
        world_from_transform(np.diag([1.0, 1.0, -1.0, 1.0]))


def test_floor_estimated_from_feet_with_outliers_recovers_the_plane() -> None:
    rng = np.random.default_rng(4)
    truth = look_at([0.0, 0.0, 1.2], [4.0, 1.0, 0.5])
    floor_world = np.column_stack((rng.uniform(2.5, 5.5, 300), rng.uniform(-1.0, 1.0, 300), rng.normal(0.0, 0.008, 300)))
    lifted = np.column_stack((rng.uniform(2.5, 5.5, 90), rng.uniform(-1.0, 1.0, 90), rng.uniform(0.1, 0.6, 90)))
    world = np.vstack((floor_world, lifted))  # 23 % outliers: feet in the air, bad detections
    T_cw = invert_transform(truth)
    points = world @ T_cw[:3, :3].T + T_cw[:3, 3]
    estimate = estimate_floor(points)
    up_true = T_cw[:3, 2]
    assert np.degrees(np.arccos(estimate.normal @ up_true)) < 1.0
    assert estimate.offset == pytest.approx(1.2, abs=0.01)
    assert estimate.inlier_fraction == pytest.approx(300 / 390, abs=0.03)
    assert estimate.rms < 0.012
    heights = (points @ estimate.T_world_camera[:3, :3].T + estimate.T_world_camera[:3, 3])[:, 2]
    assert np.median(np.abs(heights[:300])) < 0.01
    assert "estimated" in estimate.describe()


def test_floor_estimation_refuses_what_cannot_be_a_floor() -> None:
    with pytest.raises(ConfigError, match="at least 6"):
        estimate_floor(np.zeros((3, 3)))
    rng = np.random.default_rng(2)
    line = np.column_stack((rng.normal(0.0, 0.005, 50), np.full(50, 1.5), np.linspace(2.0, 6.0, 50)))
    with pytest.raises(ConfigError, match="line"):
        estimate_floor(line)
    wall = rng.uniform([-1, -1, 3], [1, 1, 3], (50, 3))  # facing the camera
    with pytest.raises(ConfigError, match="plausible|implausible"):
        estimate_floor(wall)


def test_unknown_floor_lies_under_the_lowest_foot_of_a_level_camera() -> None:
    feet = np.array([[0.0, 1.50, 3.0], [0.2, 1.45, 3.5], [0.1, 1.0, 3.0]])  # camera y points down
    estimate = floor_under_lowest_foot(feet, percentile=0.0)
    assert estimate.offset == pytest.approx(1.5)
    world = feet @ estimate.T_world_camera[:3, :3].T + estimate.T_world_camera[:3, 3]
    np.testing.assert_allclose(world[:, 2], [0.0, 0.05, 0.5], atol=1e-12)
    np.testing.assert_allclose(world[0, :2], [3.0, 0.0], atol=1e-12)  # x = forward, y = left
