"""The camera (pinhole intrinsics) and the floor, which together fix the world frame.

The world frame is right-handed, Z up, metres, with the floor at z = 0. The camera frame is
OpenCV's (x right, y down, z forward). ``T_world_camera`` (4, 4) maps camera coordinates to
world coordinates. How the floor is known, in order of preference:

- given by the user: a plane ``n . x + d = 0`` in camera coordinates (``world_from_floor``)
  or a whole 4x4 transform (``world_from_transform``);
- estimated from the feet in frames where they rest (``estimate_floor``: RANSAC, then least
  squares on the inliers; the result says how many points agreed and how well);
- unknown (``floor_under_lowest_foot``): the camera is assumed level (its x axis
  horizontal, its y axis pointing down) and the floor flat, under the lowest foot.

In every case the world x axis is the camera's viewing direction projected onto the floor and
the world origin is the floor point below the camera centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

FloatArray = NDArray[np.float64]

# Default focal length: the longer image side in pixels, i.e. a 53.1 degree field of view
# across it, typical of phone and webcam video.
DEFAULT_FOCAL_PER_LONG_SIDE = 1.0
# Sanity limits on an estimated floor (monocular depth is noisy along the camera rays, and a
# plane through those rays fits noisy points too): tilt from a level camera's floor, camera
# height above it, and the inliers' spread across their narrower in-plane direction.
MAX_FLOOR_TILT_DEG = 30.0
MIN_CAMERA_HEIGHT = 0.1
MIN_FLOOR_SPREAD = 0.03
_UP_LEVEL_CAMERA = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics: focal lengths and principal point in pixels, image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in values) or self.fx <= 0.0 or self.fy <= 0.0:
            raise ConfigError(f"intrinsics: focal lengths must be positive and finite, got fx={self.fx}, fy={self.fy}")
        if int(self.width) != self.width or int(self.height) != self.height or self.width <= 0 or self.height <= 0:
            raise ConfigError(f"intrinsics: image size must be positive integers, got {self.width}x{self.height}")
        if not (0.0 <= self.cx <= self.width and 0.0 <= self.cy <= self.height):
            raise ConfigError(f"intrinsics: principal point ({self.cx}, {self.cy}) lies outside the "
                              f"{self.width}x{self.height} image")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float, axis: str = "horizontal") -> Intrinsics:
        """Square pixels, centred principal point, ``fov_deg`` across the image ``axis``."""
        if not (np.isfinite(fov_deg) and 1.0 <= fov_deg <= 170.0):
            raise ConfigError(f"field of view must be between 1 and 170 degrees, got {fov_deg}")
        if axis not in ("horizontal", "vertical"):
            raise ConfigError(f"field of view axis must be 'horizontal' or 'vertical', got {axis!r}")
        span = width if axis == "horizontal" else height
        f = 0.5 * span / np.tan(np.radians(fov_deg) / 2.0)
        return cls(f, f, width / 2.0, height / 2.0, width, height)

    @classmethod
    def default(cls, width: int, height: int) -> Intrinsics:
        """The documented guess when the user gives nothing: focal = the longer side in pixels."""
        f = DEFAULT_FOCAL_PER_LONG_SIDE * max(width, height)
        return cls(f, f, width / 2.0, height / 2.0, width, height)

    @property
    def matrix(self) -> FloatArray:
        """K (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points: FloatArray) -> FloatArray:
        """Pixels (N, 2) of camera-frame points (N, 3) in front of the camera (z > 0)."""
        points = np.asarray(points, dtype=np.float64)
        z = points[..., 2]
        return np.stack((self.fx * points[..., 0] / z + self.cx, self.fy * points[..., 1] / z + self.cy), axis=-1)

    def unproject(self, pixels: FloatArray, depth: FloatArray | float) -> FloatArray:
        """Camera-frame points (N, 3) at ``depth`` (z, metres) along the rays of ``pixels`` (N, 2)."""
        pixels = np.asarray(pixels, dtype=np.float64)
        z = np.broadcast_to(np.asarray(depth, dtype=np.float64), pixels.shape[:-1])
        return np.stack(((pixels[..., 0] - self.cx) * z / self.fx, (pixels[..., 1] - self.cy) * z / self.fy, z), axis=-1)


def world_from_floor(normal: FloatArray, offset: float) -> FloatArray:
    """``T_world_camera`` for the floor plane ``normal . x + offset = 0`` (camera frame).

    The normal may point either way; it is turned to point up, towards the image's top (the
    camera is upright and tilted less than 90 degrees). The camera may lie below the plane: a
    subject standing on a box or a stage above it.
    """
    n = np.asarray(normal, dtype=np.float64)
    length = float(np.linalg.norm(n))
    if n.shape != (3,) or not np.isfinite(length) or length < 1e-9 or not np.isfinite(offset):
        raise ConfigError(f"floor plane: expected a non-zero normal (3,) and a finite offset, got {normal}, {offset}")
    n, d = n / length, float(offset) / length
    facing = float(n @ _UP_LEVEL_CAMERA)
    if facing < 0.0 or (facing == 0.0 and d < 0.0):  # looking straight down: the camera is above
        n, d = -n, -d
    if abs(d) < 1e-6:
        raise ConfigError("floor plane passes through the camera centre")
    forward = np.array([0.0, 0.0, 1.0]) - n[2] * n
    if np.linalg.norm(forward) < 1e-6:  # looking straight down: use the image's up direction
        forward = _UP_LEVEL_CAMERA - (_UP_LEVEL_CAMERA @ n) * n
    x = forward / np.linalg.norm(forward)
    R_camera_world = np.column_stack((x, np.cross(n, x), n))
    T_camera_world = np.eye(4)
    T_camera_world[:3, :3] = R_camera_world
    T_camera_world[:3, 3] = -d * n  # the floor point below the camera
    return invert_transform(T_camera_world)


def world_from_transform(T_world_camera: FloatArray) -> FloatArray:
    """A user-given ``T_world_camera`` (4, 4), checked to be a rigid transform."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError(f"T_world_camera: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ConfigError("T_world_camera: the top-left 3x3 block must be a rotation and the last row 0 0 0 1")
    return T.copy()


def invert_transform(T: FloatArray) -> FloatArray:
    """The inverse of a rigid transform (4, 4)."""
    inverse = np.eye(4)
    inverse[:3, :3] = T[:3, :3].T
    inverse[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inverse


@dataclass(frozen=True, slots=True)
class FloorEstimate:
    """A floor found from foot points: the plane ``normal . x + offset = 0`` (camera frame),
    the share of points that agreed with it, their RMS distance (m) and ``T_world_camera``."""

    normal: FloatArray
    offset: float
    inlier_fraction: float
    rms: float
    n_points: int
    method: str
    T_world_camera: FloatArray

    def describe(self) -> str:
        """One line for the user: what was found and how confident."""
        tilt = np.degrees(np.arccos(np.clip(self.normal @ _UP_LEVEL_CAMERA, -1.0, 1.0)))
        side = "above" if self.offset >= 0.0 else "below"
        return (f"floor ({self.method}): camera {abs(self.offset):.2f} m {side} it, tilted {tilt:.1f} deg from level; "
                f"{self.inlier_fraction:.0%} of {self.n_points} foot points within tolerance, rms {1000 * self.rms:.0f} mm")


def estimate_floor(
    foot_points: FloatArray,
    inlier_distance: float = 0.03,
    iterations: int = 200,
    seed: int = 0,
) -> FloorEstimate:
    """Robust plane through resting foot points (N, 3), camera frame: RANSAC then least squares.

    Raises ``ConfigError`` when the points cannot support a plane: too few, spread along a
    line (narrower than ``MIN_FLOOR_SPREAD``), tilted more than ``MAX_FLOOR_TILT_DEG`` from a
    level camera's floor, or passing within ``MIN_CAMERA_HEIGHT`` of the camera.
    """
    points = np.asarray(foot_points, dtype=np.float64).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < 6:
        raise ConfigError(f"floor estimation needs at least 6 resting foot points, got {len(points)}")
    rng = np.random.default_rng(seed)
    samples = np.array([rng.choice(len(points), 3, replace=False) for _ in range(iterations)])
    a, b, c = points[samples[:, 0]], points[samples[:, 1]], points[samples[:, 2]]
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    ok = lengths > 1e-6
    normals = normals[ok] / lengths[ok, None]
    normals *= np.where(normals @ _UP_LEVEL_CAMERA < 0.0, -1.0, 1.0)[:, None]
    anchors = a[ok]
    offsets = -np.einsum("ij,ij->i", normals, anchors)
    plausible = (normals @ _UP_LEVEL_CAMERA > np.cos(np.radians(MAX_FLOOR_TILT_DEG))) & (offsets > MIN_CAMERA_HEIGHT)
    if not np.any(plausible):
        raise ConfigError("floor estimation: the foot points do not span a plausible floor plane")
    normals, offsets = normals[plausible], offsets[plausible]
    counts = (np.abs(points @ normals.T + offsets) < inlier_distance).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = np.abs(points @ normals[best] + offsets[best]) < inlier_distance
    normal, offset = _fit_plane(points[inliers])
    if normal @ _UP_LEVEL_CAMERA < 0.0:
        normal, offset = -normal, -offset
    if normal @ _UP_LEVEL_CAMERA < np.cos(np.radians(MAX_FLOOR_TILT_DEG)) or offset < MIN_CAMERA_HEIGHT:
        raise ConfigError("floor estimation: the fitted plane is implausible (too tilted, or through the camera)")
    distances = points @ normal + offset
    inliers = np.abs(distances) < inlier_distance
    return FloorEstimate(normal, offset, float(inliers.mean()), float(np.sqrt(np.mean(distances[inliers] ** 2))),
                         len(points), "estimated from resting feet", world_from_floor(normal, offset))


def _fit_plane(points: FloatArray) -> tuple[FloatArray, float]:
    """Least-squares plane (unit normal, offset) through points (N >= 3, 3)."""
    centre = points.mean(axis=0)
    _, singular, vt = np.linalg.svd(points - centre, full_matrices=False)
    if len(points) < 3 or singular[1] / np.sqrt(len(points)) < MIN_FLOOR_SPREAD:
        raise ConfigError("floor estimation: the resting foot points lie along a line, not over an area")
    normal = vt[2]
    return normal, float(-normal @ centre)


def floor_with_normal(up: FloatArray, feet: FloatArray, method: str, tolerance: float = 0.03) -> FloorEstimate:
    """The floor with the up direction ``up`` (camera frame) under feet (F, C, 3, camera frame):
    at the median over frames of each frame's lowest contact point, so neither a bad detection
    nor a frame in the air moves it. Its fit counts frames whose lowest point is within ``tolerance``."""
    n = np.asarray(up, dtype=np.float64)
    n = n / np.linalg.norm(n)
    feet = np.asarray(feet, dtype=np.float64)
    lowest = np.min(feet @ n, axis=1)
    lowest = lowest[np.isfinite(lowest)]
    if lowest.size == 0:
        raise ConfigError("floor: no foot points to put the floor under")
    offset = -float(np.median(lowest))
    distances = lowest + offset
    near = np.abs(distances) < tolerance
    return FloorEstimate(n, offset, float(near.mean()), float(np.sqrt(np.mean(distances[near] ** 2))) if near.any() else 0.0,
                         int(lowest.size), method, world_from_floor(n, offset))


def floor_under_lowest_foot(foot_points: FloatArray, percentile: float = 2.0) -> FloorEstimate:
    """The "unknown floor" guess: a level camera and a flat floor under the lowest foot points.

    ``percentile`` of the foot heights (not the minimum) so one bad detection cannot sink it.
    """
    points = np.asarray(foot_points, dtype=np.float64).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        raise ConfigError("floor: no foot points to put the floor under")
    heights = points @ _UP_LEVEL_CAMERA
    offset = -float(np.percentile(heights, percentile))
    return FloorEstimate(_UP_LEVEL_CAMERA.copy(), offset, 1.0, 0.0, len(points),
                         "assumed: level camera, flat floor under the lowest foot",
                         world_from_floor(_UP_LEVEL_CAMERA, offset))


def level_camera_world(camera_height: float = 1.5) -> FloatArray:
    """``T_world_camera`` of a level camera ``camera_height`` metres above the floor."""
    return world_from_floor(_UP_LEVEL_CAMERA, camera_height)


def look_at(eye: FloatArray, target: FloatArray) -> FloatArray:
    """``T_world_camera`` of an upright camera at world point ``eye`` looking at ``target``."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    forward = target - eye
    if np.linalg.norm(forward) < 1e-9 or np.linalg.norm(np.cross(forward, [0.0, 0.0, 1.0])) < 1e-9:
        raise ConfigError("look_at: the camera must look at a distinct point, not straight up or down")
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack((x, np.cross(z, x), z))
    T[:3, 3] = eye
    return T
