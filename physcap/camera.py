"""The camera (pinhole intrinsics) and the floor, which together fix the world frame.

The world frame is right-handed, Z up, metres, with the floor at z = 0. The camera frame is
OpenCV's (x right, y down, z forward). ``T_world_camera`` (4, 4) maps camera coordinates to
world coordinates. How the floor is known, in order of preference:

- given by the user: a plane ``n . x + d = 0`` in camera coordinates (``world_from_floor``)
  or a whole 4x4 transform (``world_from_transform``);
- estimated (``physcap.calibration.estimate_scene_floor``): its tilt from the scene's
  vertical edges or the body's balance, laid under the resting feet (``floor_with_normal``);
- unknown (``floor_under_lowest_foot``): the camera is assumed level (its x axis
  horizontal, its y axis pointing down) and the floor flat, under the lowest foot.

In every case the world x axis is the camera's viewing direction projected onto the floor and
the world origin is the floor point below the camera centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import FloatArray
from .errors import ConfigError

# Default focal length: the longer image side in pixels, i.e. a 53.1 degree field of view
# across it, typical of phone and webcam video.
DEFAULT_FOCAL_PER_LONG_SIDE = 1.0
_UP_LEVEL_CAMERA = np.array([0.0, -1.0, 0.0])
# Where the floor lies among the frames' lowest contact points (percentile): Stage I's resting
# feet jitter about it, and a floor through their median leaves half of them under it, which
# Stage III then lifts, body and image with it; a floor far under them leaves flagged feet
# floating over the contact height, not held, skating. Measured on the calibrated lab take's
# four views (the scene's tilt, default options; Stage I -> final input-view e_2D) and the
# capture benchmark's clips (final foot skating as a share of Stage I's: pose2sim / sports2d
# 640x480 / sports2d), with Stage III's sight_angle 0.04 rad: the median +9.4 / +7.7 / +3.2 /
# +0.5 px, skating 0.18 / 0.20 / 0.18; the 25th percentile +1.7 / +5.1 / +3.4 / +1.6 px, 0.29 /
# 0.23 / 0.19; the 10th +1.7 / +4.1 / +2.8 / +2.0 px, 0.30 / 0.26 / 0.20 (docs/real-footage-card.md).
FLOOR_PERCENTILE = 25.0
# The fields of view (degrees, across and down the image) a pinhole camera can have: a focal
# length outside them is in other units or misread (fx = 1e12 put a subject 1000 km away). The
# principal point must lie on the image (no margin): only a crop moves it off, and then the
# intrinsics are the crop's to give.
FOV_RANGE_DEG = (1.0, 179.0)
# Pixels at most this much wider than tall, or taller than wide (anamorphic video: 1.33-2).
MAX_PIXEL_ASPECT = 2.0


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
            raise ConfigError(
                f"intrinsics: focal lengths must be positive and finite, got fx={self.fx}, fy={self.fy}"
            )
        if (
            int(self.width) != self.width
            or int(self.height) != self.height
            or self.width <= 0
            or self.height <= 0
        ):
            raise ConfigError(
                f"intrinsics: image size must be positive integers, got {self.width}x{self.height}"
            )
        if not (0.0 <= self.cx <= self.width and 0.0 <= self.cy <= self.height):
            raise ConfigError(
                f"intrinsics: principal point ({self.cx}, {self.cy}) lies outside the "
                f"{self.width}x{self.height} image"
            )
        for name, focal, span, axis in (
            ("fx", self.fx, self.width, "across"),
            ("fy", self.fy, self.height, "down"),
        ):
            fov = float(np.degrees(2.0 * np.arctan(0.5 * span / focal)))
            if not FOV_RANGE_DEG[0] <= fov <= FOV_RANGE_DEG[1]:
                low, high = FOV_RANGE_DEG
                raise ConfigError(
                    f"intrinsics: {name}={focal:g} px gives a {fov:.3g} degree field of view "
                    f"{axis} the {span}-pixel image, outside {low:g}-{high:g} (focal lengths "
                    "are in pixels of this image)"
                )
        if not 1.0 / MAX_PIXEL_ASPECT <= self.fx / self.fy <= MAX_PIXEL_ASPECT:
            raise ConfigError(
                f"intrinsics: fx={self.fx:g} and fy={self.fy:g} px make pixels "
                f"{self.fx / self.fy:.3g} times as wide as tall, beyond 1:{MAX_PIXEL_ASPECT:g}"
            )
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
        return np.stack(
            (self.fx * points[..., 0] / z + self.cx, self.fy * points[..., 1] / z + self.cy), axis=-1
        )

    def unproject(self, pixels: FloatArray, depth: FloatArray | float) -> FloatArray:
        """Camera-frame points (N, 3) at ``depth`` (z, metres) along the rays of ``pixels`` (N, 2)."""
        pixels = np.asarray(pixels, dtype=np.float64)
        z = np.broadcast_to(np.asarray(depth, dtype=np.float64), pixels.shape[:-1])
        return np.stack(
            ((pixels[..., 0] - self.cx) * z / self.fx, (pixels[..., 1] - self.cy) * z / self.fy, z), axis=-1
        )


def world_from_floor(normal: FloatArray, offset: float) -> FloatArray:
    """``T_world_camera`` for the floor plane ``normal . x + offset = 0`` (camera frame).

    The normal may point either way; it is turned to point up, towards the image's top (the
    camera is upright and tilted less than 90 degrees). The camera may lie below the plane: a
    subject standing on a box or a stage above it.
    """
    n = np.asarray(normal, dtype=np.float64)
    length = float(np.linalg.norm(n))
    if n.shape != (3,) or not np.isfinite(length) or length < 1e-9 or not np.isfinite(offset):
        raise ConfigError(
            f"floor plane: expected a non-zero normal (3,) and a finite offset, got {normal}, {offset}"
        )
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
    if (
        not np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0.0
        or not np.allclose(T[3], [0, 0, 0, 1])
    ):
        raise ConfigError(
            "T_world_camera: the top-left 3x3 block must be a rotation and the last row 0 0 0 1"
        )
    return T.copy()


def invert_transform(T: FloatArray) -> FloatArray:
    """The inverse of a rigid transform (4, 4)."""
    inverse = np.eye(4)
    inverse[:3, :3] = T[:3, :3].T
    inverse[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inverse


# Where a floor's tilt came from: given by the user, the scene's vertical edges, the body's
# balance, or assumed (a level camera). The last two are guesses.
FLOOR_SOURCES = ("given", "scene", "balance", "assumed")
GUESSED_SOURCES = ("balance", "assumed")


@dataclass(frozen=True, slots=True)
class FloorEstimate:
    """A floor: the plane ``normal . x + offset = 0`` (camera frame), the share of foot points
    that agreed with it, their RMS distance (m), ``T_world_camera``, where its tilt came from
    (``FLOOR_SOURCES``) and how far off that tilt typically is (degrees; None: unknown)."""

    def __post_init__(self) -> None:
        if self.source not in FLOOR_SOURCES:
            raise ConfigError(f"floor source must be one of {', '.join(FLOOR_SOURCES)}, got {self.source!r}")

    normal: FloatArray
    offset: float
    inlier_fraction: float
    rms: float
    n_points: int
    method: str
    T_world_camera: FloatArray
    source: str
    uncertainty_deg: float | None = None

    @property
    def guessed(self) -> bool:
        """Whether the tilt is a guess (from the body, or assumed) rather than measured."""
        return self.source in GUESSED_SOURCES

    def describe(self) -> str:
        """One line for the user: what was found and how confident."""
        tilt = np.degrees(np.arccos(np.clip(self.normal @ _UP_LEVEL_CAMERA, -1.0, 1.0)))
        side = "above" if self.offset >= 0.0 else "below"
        sure = "unknown" if self.uncertainty_deg is None else f"about {self.uncertainty_deg:g} deg"
        guess = "a guess, " if self.guessed else ""
        return (
            f"floor ({guess}{self.method}): camera {abs(self.offset):.2f} m {side} it, tilted {tilt:.1f} deg "
            f"from level (tilt error {sure}); {self.inlier_fraction:.0%} of {self.n_points} foot points "
            f"within tolerance, rms {1000 * self.rms:.0f} mm"
        )


def floor_with_normal(
    up: FloatArray,
    feet: FloatArray,
    method: str,
    source: str,
    uncertainty_deg: float | None = None,
    tolerance: float = 0.03,
) -> FloorEstimate:
    """The floor with the up direction ``up`` (camera frame) under feet (F, C, 3, camera frame):
    at ``FLOOR_PERCENTILE`` over frames of each frame's lowest contact point, so neither a bad
    detection nor a frame in the air moves it. Its fit counts frames whose lowest point is
    within ``tolerance``."""
    n = np.asarray(up, dtype=np.float64)
    n = n / np.linalg.norm(n)
    feet = np.asarray(feet, dtype=np.float64)
    lowest = np.min(feet @ n, axis=1)
    lowest = lowest[np.isfinite(lowest)]
    if lowest.size == 0:
        raise ConfigError("floor: no foot points to put the floor under")
    offset = -float(np.percentile(lowest, FLOOR_PERCENTILE))
    distances = lowest + offset
    near = np.abs(distances) < tolerance
    return FloorEstimate(
        n,
        offset,
        float(near.mean()),
        float(np.sqrt(np.mean(distances[near] ** 2))) if near.any() else 0.0,
        int(lowest.size),
        method,
        world_from_floor(n, offset),
        source,
        uncertainty_deg,
    )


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
    return FloorEstimate(
        _UP_LEVEL_CAMERA.copy(),
        offset,
        1.0,
        0.0,
        len(points),
        "assumed: level camera, flat floor under the lowest foot",
        world_from_floor(_UP_LEVEL_CAMERA, offset),
        "assumed",
    )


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
