"""The floor and camera estimate judged on mocap seen by random cameras (issue 20, item 2).

Every CMU clip is seen by a few random static cameras (``RANDOM_CAMERA``: height 0.5-2.5 m,
pitch 0-35 degrees down, roll +-15 degrees, placed so the subject is fully in the image in most
frames), through Stage-I-like detector output: MediaPipe-33 keypoint records whose 2D has
``contact_data.detector_noise``'s errors and whose root-relative 3D has MediaPipe's kinds of
3D error, each measured on real footage (``DetectorErrorModel``, ``measure_view``).
``physcap.calibration.calibrate`` gets the first second of each view, as the capture gives it,
and is judged against the true camera: the floor normal's error (degrees) and the camera
height's (m).

Angles of an up direction seen from a camera (``pitch_roll``): the pitch is how far the
optical axis looks below the horizon; the roll is the camera's turn about the optical axis,
positive when its x axis turns towards the world's down (``contact_data.rolled_camera_rotation``'s roll).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .arrays import FloatArray
from .calibration import calibrate
from .camera import Intrinsics
from .capture import MIN_CALIBRATION_FRAMES, CaptureOptions
from .contact_data import (
    CATEGORIES,
    FPS_CHOICES,
    IMAGE_SIZES,
    INPUT_POINTS,
    clip_category,
    detector_noise,
    read_descriptions,
    resample,
    rolled_camera_rotation,
    smooth_noise,
    valid_span,
)
from .conventions import MEDIAPIPE_33
from .errors import ConfigError, FormatError, PhyscapError
from .footage import Take
from .footage_eval import POINTS
from .keypoint_file import KeypointRecording
from .mocap import MocapPoints, load_points
from .records import Keypoints

T = TypeVar("T")
R = TypeVar("R")
# MediaPipe-33 landmarks of INPUT_POINTS, in that order (the others stay unseen).
_LANDMARKS = [i for i, name in enumerate(MEDIAPIPE_33.names) if name in MEDIAPIPE_33.points]
_HIPS = [INPUT_POINTS.index("l_hip"), INPUT_POINTS.index("r_hip")]
TARGET_MEDIAN_DEG = 2.0  # issue 20's target for the floor normal error
TARGET_P90_DEG = 5.0


@dataclass(frozen=True, slots=True)
class CameraRanges:
    """Where the random cameras may be; a draw that cannot frame the subject is redrawn whole.

    Height, pitch and roll are issue 20's ranges. A camera low and steeply pitched sees only
    the floor in front of the subject, so such draws are redrawn and the low cameras end up
    pitched less on average than the high ones: the results list each view's true values.
    """

    height_m: tuple[float, float] = (0.5, 2.5)
    pitch_deg: tuple[float, float] = (0.0, 35.0)  # down
    roll_deg: tuple[float, float] = (-15.0, 15.0)
    fov_deg: tuple[float, float] = (45.0, 75.0)  # across the longer image side, as contact_data's cameras
    # Horizontal distances tried, camera to the subject's mean root (m): from a room's corner
    # to the far side of a hall.
    distance_m: tuple[float, float] = (1.5, 15.0)
    distance_steps: int = 48  # candidate distances over that span, geometrically spaced (5 % apart)
    # The subject's direction off the optical axis, as a share of the half field of view
    # across: not always dead centre.
    off_centre: float = 0.5
    in_image_share: float = 0.9  # frames with every body point inside the image
    # The subject's median image height, as a share of the image height: footage framed for
    # capturing a person rarely shows one smaller, and a pose CNN misses more of them.
    min_subject_share: float = 0.25
    # Camera draws before a clip is given up: some acrobatics leave no framing for most draws.
    max_draws: int = 200


RANDOM_CAMERA = CameraRanges()


@dataclass(frozen=True, slots=True)
class DetectorErrorModel:
    """MediaPipe-like errors of the 3D keypoints (camera axes, root = hips' midpoint), plus
    ``contact_data.detector_noise`` on the 2D.

    The 3D of frame t is the truth's of ``t - lag_3d_s``, then per view a size and a depth
    scale, a fixed rotation about the root, per frame a slowly varying rotation, and per point
    a fixed offset plus slowly varying noise (Gaussian-smoothed; its correlation time is the
    lag where the autocorrelation falls to 1/e). ``3D = R_frame R_view (s diag(1, 1, k) truth)
    + offset + noise``; the hips' errors are opposite so their midpoint stays the root.

    Measured with ``measure_view`` and ``error_model_from`` on ../shared/data/footage/pose2sim_balancing
    (``benchmarks/floor.py --measure``):
    MediaPipe BlazePose (full) on each of the 4 calibrated views against the triangulated
    truth (its Butterworth-filtered .trc, in each camera's axes, hip-centred; the 16 points of
    ``footage_eval.POINTS``), 100 frames at 60 fps; cam02's 33 frames where MediaPipe's 3D took
    the subject for one facing the other way are left out (such flips are not modelled). One
    subject, one take of 1.7 s balancing on one leg, four views pitched 18-25 degrees down:
    little data. Each number is a plain mean or RMS
    over the four views, and a spread from four samples is rough. Per view (cam01..cam04):

    - size ``s``: 0.993, 0.980, 0.939, 0.967 (trunk length right, as DESIGN.md found);
    - depth ``k`` (the points' depth about the hips, relative to their x and y): 0.857, 0.802,
      0.935, 0.533. MediaPipe's 3D is flattened along the line of sight, and that is the lean
      seen before: its ankles-to-shoulders axis pitches 3.5, 4.6, 4.5, 2.9 deg less than the
      truth's own, but -0.1, -0.5, -3.0, +2.0 deg against the truth with its depth scaled by k;
    - the view's rotation, left after k, as the tilt of the vertical: pitch -1.0, +0.8, -2.4,
      +0.7 deg, roll +2.8, +1.7, -0.6, +2.1 deg; about the camera's y axis 9.4, -1.2, 3.8, 3.3;
    - the per-frame rotation: std about the camera's x (pitch), y, z (roll) axes 5.5/7.4/2.4,
      3.2/6.9/1.9, 3.7/5.3/2.6, 7.9/6.9/2.0 deg; correlation time 0.12, 0.07, 0.19, 0.21 s;
    - per point, after those (hips apart): fixed offsets x/y 30, 28, 39, 32 mm, depth 65, 52,
      87, 81 mm; noise x/y 36, 41, 48, 31 mm, depth 61, 59, 61, 61 mm; correlation time 0.12,
      0.07, 0.17, 0.18 s; the hips' errors 0.35, 0.35, 0.22, 0.57 of the other points';
    - lag: against the truth the 3D trails the 2D by +2.2, -0.8 (its 67 frames), +0.2, +0.9
      frames (velocity correlation). DESIGN.md's 2-3 frames was cam01's alone.
    """

    noise_2d: bool = True  # contact_data.detector_noise on the pixels (and its confidences)
    lag_3d_s: float = 0.011  # the 3D trails the 2D (0.6 frames at 60 fps)
    size_scale: float = 0.970
    size_scale_sd: float = 0.023  # per view
    depth_scale: float = 0.78
    depth_scale_sd: float = 0.17  # per view; a draw is kept within DEPTH_SCALE_LIMITS
    tilt_bias_deg: float = 1.7  # std per view, about the camera's x and z axes (RMS of pitch and roll)
    yaw_bias_deg: float = 5.3  # std per view, about the camera's y axis
    rotation_jitter_deg: tuple[float, float, float] = (5.4, 6.7, 2.2)  # std per frame about x, y, z
    rotation_correlation_s: float = 0.15
    point_offset_m: tuple[float, float] = (0.033, 0.073)  # std per view and point: x and y, depth
    point_noise_m: tuple[float, float] = (0.040, 0.061)  # std per frame: x and y, depth
    point_noise_correlation_s: float = 0.14
    hip_error_share: float = 0.37  # the hips' errors against the other points'

    @classmethod
    def perfect(cls) -> DetectorErrorModel:
        """No error at all: the 2D is the projection, the 3D the truth."""
        return cls(
            noise_2d=False,
            lag_3d_s=0.0,
            size_scale=1.0,
            size_scale_sd=0.0,
            depth_scale=1.0,
            depth_scale_sd=0.0,
            tilt_bias_deg=0.0,
            yaw_bias_deg=0.0,
            rotation_jitter_deg=(0.0, 0.0, 0.0),
            point_offset_m=(0.0, 0.0),
            point_noise_m=(0.0, 0.0),
            hip_error_share=0.0,
        )


MEASURED_ERRORS = DetectorErrorModel()

# The four measured views never exaggerated depth (k 0.53-0.94); the lower limit keeps a draw
# from the normal's tail from flattening the body into a sheet.
DEPTH_SCALE_LIMITS = (0.4, 1.0)


@dataclass(frozen=True, slots=True)
class SyntheticView:
    """One random camera's view of a stretch of a clip: the detector records and the truth."""

    keypoints: tuple[Keypoints, ...]  # MediaPipe-33, one per frame
    fps: float
    intrinsics: Intrinsics
    T_world_camera: FloatArray  # (4, 4) camera -> mocap world (Z up, floor at z = 0)
    start_s: float  # where in the clip the view starts
    truth: FloatArray  # (F, P, 3) world positions of INPUT_POINTS at the frames' instants

    @property
    def up(self) -> FloatArray:
        """The world's up direction in camera coordinates (3,)."""
        return self.T_world_camera[2, :3]

    @property
    def camera_height(self) -> float:
        return float(self.T_world_camera[2, 3])


def pitch_roll(up: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pitch and roll (degrees, module docstring) of a camera that sees the up direction ``up``
    (..., 3), camera coordinates."""
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    pitch = np.degrees(np.arcsin(np.clip(-up[..., 2], -1.0, 1.0)))
    return pitch, np.degrees(np.arctan2(-up[..., 0], -up[..., 1]))


def calibration_frames(fps: float) -> int:
    """How many first frames the capture calibrates on at ``fps``."""
    return max(MIN_CALIBRATION_FRAMES, round(CaptureOptions().calibration_seconds * fps))


def _place_camera(
    rng: np.random.Generator, world: FloatArray, ranges: CameraRanges
) -> tuple[FloatArray, FloatArray, Intrinsics]:
    """R_camera_world, the eye (world) and the intrinsics of a random camera framing the
    points ``world`` (F, P, 3)."""
    centre = world[:, _HIPS].mean(axis=(0, 1))
    distances = np.geomspace(*ranges.distance_m, ranges.distance_steps)
    for _ in range(ranges.max_draws):
        width, height = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
        fov = rng.uniform(*ranges.fov_deg)
        intrinsics = Intrinsics.from_fov(width, height, fov, "horizontal" if width >= height else "vertical")
        pitch, roll = np.radians(rng.uniform(*ranges.pitch_deg)), np.radians(rng.uniform(*ranges.roll_deg))
        eye_height, yaw = rng.uniform(*ranges.height_m), rng.uniform(0.0, 2.0 * np.pi)
        half_across = np.arctan(0.5 * width / intrinsics.fx)
        bearing = yaw + rng.uniform(-1.0, 1.0) * ranges.off_centre * half_across
        forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
        R_camera_world = rolled_camera_rotation(np.zeros(3), forward, roll)
        away = np.array([-np.cos(bearing), -np.sin(bearing), 0.0])
        fits = []
        for distance in distances:
            eye = np.array([centre[0], centre[1], eye_height]) + distance * away
            camera = (world - eye) @ R_camera_world.T
            pixels = intrinsics.project(np.where(camera[..., 2:] > 0.1, camera, np.nan))
            inside = np.all((pixels >= 0.0) & (pixels <= (width, height)), axis=(1, 2))
            tall = np.median(np.ptp(pixels[inside][..., 1], axis=1)) if inside.any() else 0.0
            if inside.mean() >= ranges.in_image_share and tall >= ranges.min_subject_share * height:
                fits.append(eye)
        if fits:
            return R_camera_world, fits[rng.integers(len(fits))], intrinsics
    raise ConfigError(f"no camera within the ranges frames the subject in {ranges.max_draws} draws")


def _rotations(rotvec_deg: FloatArray) -> FloatArray:
    return Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()


def _per_axis(xy_and_depth: tuple[float, float]) -> FloatArray:
    return np.array([xy_and_depth[0], xy_and_depth[0], xy_and_depth[1]])


def detector_3d(
    rng: np.random.Generator, relative: FloatArray, fps: float, model: DetectorErrorModel
) -> FloatArray:
    """MediaPipe-like 3D (F, P, 3) of the true root-relative points ``relative`` (F, P, 3,
    camera axes, ``INPUT_POINTS``; already delayed by ``model.lag_3d_s``)."""
    n_frames, n_points, _ = relative.shape
    size = rng.normal(model.size_scale, model.size_scale_sd)
    depth = np.clip(rng.normal(model.depth_scale, model.depth_scale_sd), *DEPTH_SCALE_LIMITS)
    bias = _rotations(rng.standard_normal(3) * (model.tilt_bias_deg, model.yaw_bias_deg, model.tilt_bias_deg))
    jitter = np.zeros((n_frames, 3))
    # Gaussian-smoothed white noise's autocorrelation falls to 1/e at twice the kernel's sigma.
    if any(model.rotation_jitter_deg):
        kernel = 0.5 * model.rotation_correlation_s * fps
        jitter = smooth_noise(rng, (n_frames, 3), kernel) * model.rotation_jitter_deg
    points = np.einsum("fij,fpj->fpi", _rotations(jitter) @ bias, size * relative * (1.0, 1.0, depth))
    offsets = rng.standard_normal((1, n_points, 3)) * _per_axis(model.point_offset_m)
    errors = np.repeat(offsets, n_frames, axis=0)
    if any(model.point_noise_m):
        kernel = 0.5 * model.point_noise_correlation_s * fps
        errors += smooth_noise(rng, (n_frames, n_points, 3), kernel) * _per_axis(model.point_noise_m)
    left, right = _HIPS
    errors[:, left] *= model.hip_error_share
    errors[:, right] = -errors[:, left]
    return points + errors


def synthetic_view(
    points: MocapPoints,
    rng: np.random.Generator,
    model: DetectorErrorModel = MEASURED_ERRORS,
    ranges: CameraRanges = RANDOM_CAMERA,
    fps: float | None = None,
    seconds: float | None = None,
) -> SyntheticView:
    """A random camera's Stage-I-like view of ``seconds`` of the clip (the first
    ``calibration_frames`` frames when None; at most the whole clip) from a random start (at
    ``fps``, or a random capture rate)."""
    span = valid_span(points)
    times = points.times[span]
    world = np.stack([points.track(n) for n in INPUT_POINTS], axis=1)[span]
    rate = float(fps if fps is not None else FPS_CHOICES[rng.integers(len(FPS_CHOICES))])
    capture_times, frames = resample(times, np.arange(len(times)), rate, rng)
    wanted = (
        calibration_frames(rate) if seconds is None else max(calibration_frames(rate), round(seconds * rate))
    )
    n = min(wanted, len(frames))
    if n < MIN_CALIBRATION_FRAMES:
        raise FormatError(
            f"the clip's valid part holds {len(frames)} frames at {rate:g} fps, "
            f"under the {MIN_CALIBRATION_FRAMES} a calibration needs"
        )
    first = int(rng.integers(len(frames) - n + 1))
    frames, capture_times = frames[first : first + n], capture_times[first : first + n]
    R_camera_world, eye, intrinsics = _place_camera(rng, world[frames], ranges)
    camera = (world - eye) @ R_camera_world.T
    seen = camera[frames]
    clean = intrinsics.project(seen)
    xy, confidence = detector_noise(rng, clean, rate) if model.noise_2d else (clean, np.ones(clean.shape[:2]))
    size = (intrinsics.width, intrinsics.height)
    inside = (seen[..., 2] > 0.0) & np.all((clean >= 0.0) & (clean <= size), axis=-1)
    confidence = np.where(inside, confidence, 0.0)  # a point outside the image is not seen
    lagged = camera[np.maximum(frames - round(model.lag_3d_s * points.fps), 0)]
    positions = detector_3d(rng, lagged - lagged[:, _HIPS].mean(axis=1, keepdims=True), rate, model)
    n = len(MEDIAPIPE_33.names)
    records = []
    for t, frame_xy, frame_positions, frame_confidence in zip(
        capture_times - capture_times[0], xy, positions, confidence, strict=True
    ):
        full_xy, full_positions, full_confidence = np.zeros((n, 2)), np.zeros((n, 3)), np.zeros(n)
        full_xy[_LANDMARKS], full_positions[_LANDMARKS] = frame_xy, frame_positions
        full_confidence[_LANDMARKS] = frame_confidence
        records.append(Keypoints(float(t), MEDIAPIPE_33.name, full_xy, full_positions, full_confidence, size))
    T_world_camera = np.eye(4)
    T_world_camera[:3, :3], T_world_camera[:3, 3] = R_camera_world.T, eye
    return SyntheticView(
        tuple(records), rate, intrinsics, T_world_camera, float(capture_times[0] - times[0]), world[frames]
    )


@dataclass(frozen=True, slots=True)
class ViewResult:
    """One view judged: the true camera, and the estimate's errors and what it said of itself.

    ``normal_error_deg``: angle between the estimated and the true world up, both in camera
    coordinates; ``height_error_m``: estimated minus true camera height over the floor. Both
    are NaN and ``failure`` says why when the calibration refused the view.
    """

    clip: str
    category: str
    view: int
    fps: float
    start_s: float
    camera_height_m: float
    pitch_deg: float
    roll_deg: float
    focal_px: float
    image_size: tuple[int, int]
    normal_error_deg: float
    height_error_m: float
    method: str = ""
    source: str = ""  # camera.FLOOR_SOURCES
    guessed: bool = False
    uncertainty_deg: float | None = None  # what the estimate says its tilt error typically is
    failure: str = ""


def judge_view(
    view: SyntheticView, clip: str, category: str, index: int, default_intrinsics: bool = False
) -> ViewResult:
    """``calibrate`` on the view (its true intrinsics, or the capture's default guess) against
    the true camera."""
    pitch, roll = pitch_roll(view.up)
    size = (view.intrinsics.width, view.intrinsics.height)
    intrinsics = Intrinsics.default(*size) if default_intrinsics else view.intrinsics
    known = dict(
        clip=clip,
        category=category,
        view=index,
        fps=view.fps,
        start_s=view.start_s,
        camera_height_m=view.camera_height,
        pitch_deg=float(pitch),
        roll_deg=float(roll),
        focal_px=view.intrinsics.fx,
        image_size=size,
    )
    try:
        floor = calibrate(list(view.keypoints), intrinsics, view.fps, height=None, floor="estimate").floor
    except PhyscapError as exc:
        return ViewResult(**known, normal_error_deg=np.nan, height_error_m=np.nan, failure=str(exc))
    T = floor.T_world_camera
    cosine = float(np.clip(T[2, :3] @ view.up, -1.0, 1.0))
    return ViewResult(
        **known,
        normal_error_deg=float(np.degrees(np.arccos(cosine))),
        height_error_m=float(T[2, 3]) - view.camera_height,
        method=floor.method,
        source=floor.source,
        guessed=floor.guessed,
        uncertainty_deg=floor.uncertainty_deg,
    )


def in_processes(function: Callable[[T], R], tasks: Sequence[T], jobs: int) -> list[R]:
    """``function`` over ``tasks``, results in the tasks' order: here for one job, else in
    ``jobs`` processes."""
    if jobs == 1:
        return [function(task) for task in tasks]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(function, tasks))


@dataclass(frozen=True, slots=True)
class _ClipTask:
    path: Path
    category: str
    views: int
    seed: int
    model: DetectorErrorModel
    ranges: CameraRanges
    default_intrinsics: bool


def _check_clip(task: _ClipTask) -> tuple[list[ViewResult], str]:
    """A clip's views judged, or why the clip could not be seen (too short, or no camera in
    the ranges framed its subject)."""
    # One generator per clip, seeded by its name: a clip's views depend on nothing else.
    rng = np.random.default_rng([task.seed, *task.path.stem.encode()])
    points = load_points(task.path)
    results = []
    for index in range(task.views):
        try:
            view = synthetic_view(points, rng, task.model, task.ranges)
        except PhyscapError as exc:
            return results, f"{task.path.stem}: {exc}"
        results.append(judge_view(view, task.path.stem, task.category, index, task.default_intrinsics))
    return results, ""


def _spread(values: FloatArray) -> dict[str, float | int]:
    """Median, 90th percentile and max; a NaN (a failed view) ranks as the worst error. The
    percentiles take the next value up rather than interpolating, so that a failure's infinity
    is never mixed with a finite neighbour."""
    ranked = np.where(np.isnan(values), np.inf, values)
    if ranked.size == 0:
        return {"views": 0, "median": np.nan, "p90": np.nan, "max": np.nan}
    return {
        "views": int(ranked.size),
        "median": float(np.percentile(ranked, 50, method="higher")),
        "p90": float(np.percentile(ranked, 90, method="higher")),
        "max": float(ranked.max()),
    }


@dataclass(frozen=True)
class FloorCheck:
    """Every view judged, the clips that could not be seen, and how the run was made."""

    views: tuple[ViewResult, ...]
    skipped: tuple[str, ...]
    views_per_clip: int
    seed: int
    default_intrinsics: bool
    seconds: float
    jobs: int

    def summary(self) -> dict[str, object]:
        """Per group (all views, then each category): the floor normal and |camera height|
        errors and the share of guesses; per floor source, the normal error and how often it
        stayed within the uncertainty the estimate stated; the target's verdict."""
        normal = np.array([v.normal_error_deg for v in self.views])
        height = np.array([v.height_error_m for v in self.views])
        guessed = np.array([v.guessed for v in self.views])
        category = np.array([v.category for v in self.views])
        rows = {"all": np.ones(len(self.views), dtype=bool)} | {
            c: category == c for c in CATEGORIES if (category == c).any()
        }
        groups = {
            name: {
                "normal_error_deg": _spread(normal[r]),
                "abs_height_error_m": _spread(np.abs(height[r])),
                "guessed_share": float(guessed[r].mean()) if r.any() else np.nan,
            }
            for name, r in rows.items()
        }
        sources = {}
        for source in sorted({v.source or "failed" for v in self.views}):
            chosen = [v for v in self.views if (v.source or "failed") == source]
            stated = [v for v in chosen if v.uncertainty_deg is not None]
            within = [v.normal_error_deg <= v.uncertainty_deg for v in stated]
            sources[source] = {
                "normal_error_deg": _spread(np.array([v.normal_error_deg for v in chosen])),
                "stated_uncertainty_deg": sorted({v.uncertainty_deg for v in stated}),
                "within_stated_uncertainty": float(np.mean(within)) if within else None,
            }
        overall = groups["all"]["normal_error_deg"]
        judged = height[np.isfinite(height)]
        passed = overall["median"] <= TARGET_MEDIAN_DEG and overall["p90"] <= TARGET_P90_DEG
        return {
            "views": len(self.views),
            "failed": int(np.isnan(normal).sum()),
            "skipped_clips": list(self.skipped),
            "groups": groups,
            "median_height_error_m": float(np.median(judged)) if judged.size else np.nan,
            "sources": sources,
            "target": {"median_deg": TARGET_MEDIAN_DEG, "p90_deg": TARGET_P90_DEG, "passed": bool(passed)},
        }

    def to_json(self) -> str:
        """The run's settings, summary and every view (non-finite numbers as null)."""

        def finite(value: object) -> object:
            if isinstance(value, float) and not np.isfinite(value):
                return None
            if isinstance(value, dict):
                return {k: finite(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [finite(v) for v in value]
            return value

        settings = {
            "views_per_clip": self.views_per_clip,
            "seed": self.seed,
            "default_intrinsics": self.default_intrinsics,
            "seconds": self.seconds,
            "jobs": self.jobs,
        }
        return json.dumps(
            finite(
                {"settings": settings, "summary": self.summary(), "views": [asdict(v) for v in self.views]}
            ),
            indent=1,
        )


def check_floor(
    mocap_dir: Path,
    views_per_clip: int = 2,
    seed: int = 0,
    clips: Sequence[str] | None = None,
    jobs: int = 1,
    model: DetectorErrorModel = MEASURED_ERRORS,
    ranges: CameraRanges = RANDOM_CAMERA,
    default_intrinsics: bool = False,
) -> FloorCheck:
    """Judge ``calibrate``'s floor on ``views_per_clip`` random views of every BVH clip in
    ``mocap_dir`` (or of the named ``clips``), ``jobs`` clips at a time in processes.
    ``default_intrinsics``: calibrate with the capture's guessed focal length, not the true one."""
    if views_per_clip < 1 or jobs < 1:
        raise ConfigError(f"views per clip and jobs must be at least 1, got {views_per_clip} and {jobs}")
    folder = Path(mocap_dir)
    paths = sorted(folder.glob("*.bvh"))
    if not paths:
        raise FormatError(f"no BVH clips in {folder}")
    if clips is not None:
        missing = sorted(set(clips) - {p.stem for p in paths})
        if missing:
            raise ConfigError(f"no clips {', '.join(missing)} in {folder}")
        paths = [p for p in paths if p.stem in set(clips)]
    descriptions = read_descriptions(folder)
    tasks = [
        _ClipTask(
            p,
            clip_category(descriptions.get(p.stem, "")),
            views_per_clip,
            seed,
            model,
            ranges,
            default_intrinsics,
        )
        for p in paths
    ]
    started = time.perf_counter()
    done = in_processes(_check_clip, tasks, jobs)
    views = tuple(v for results, _ in done for v in results)
    skipped = tuple(why for _, why in done if why)
    seconds = time.perf_counter() - started
    return FloorCheck(views, skipped, views_per_clip, seed, default_intrinsics, seconds, jobs)


def format_floor_check(check: FloorCheck) -> str:
    """The summary table and the target's verdict, as lines of text."""
    summary = check.summary()
    intrinsics = "the capture's default intrinsics" if check.default_intrinsics else "the true intrinsics"
    lines = [
        f"floor check: {summary['views']} views ({check.views_per_clip} per clip, seed {check.seed}), "
        f"{intrinsics}, {check.seconds:.0f} s with {check.jobs} job(s)",
        f"{'':<9} {'views':>5}  {'normal error (deg)':^20}  {'|camera height error| (m)':^25}  guessed",
        f"{'':<9} {'':>5}  {'median':>6} {'p90':>6} {'max':>6}  {'median':>8} {'p90':>8} {'max':>7}",
    ]
    for name, group in summary["groups"].items():
        normal, height = group["normal_error_deg"], group["abs_height_error_m"]
        lines.append(
            f"{name:<9} {normal['views']:>5}  {normal['median']:>6.1f} {normal['p90']:>6.1f} "
            f"{normal['max']:>6.1f}  {height['median']:>8.2f} {height['p90']:>8.2f} "
            f"{height['max']:>7.2f}  {group['guessed_share']:>7.0%}"
        )
    lines.append(f"camera height error, signed median: {summary['median_height_error_m']:+.2f} m")
    for source, found in summary["sources"].items():
        spread = found["normal_error_deg"]
        line = (
            f"floor from {source}: {spread['views']} views, normal error median {spread['median']:.1f}, "
            f"p90 {spread['p90']:.1f} deg"
        )
        if found["within_stated_uncertainty"] is not None:
            stated = ", ".join(f"{u:g}" for u in found["stated_uncertainty_deg"])
            line += f"; {found['within_stated_uncertainty']:.0%} within the stated {stated} deg"
        lines.append(line)
    if summary["failed"]:
        failures = sorted({v.failure for v in check.views if v.failure})
        lines.append(
            f"{summary['failed']} views failed (ranked as the worst errors): {'; '.join(failures[:3])}"
        )
    lines += [f"skipped {why}" for why in check.skipped]
    overall = summary["groups"]["all"]["normal_error_deg"]
    verdict = "PASS" if summary["target"]["passed"] else "FAIL"
    lines.append(
        f"target: median <= {TARGET_MEDIAN_DEG:g} deg and p90 <= {TARGET_P90_DEG:g} deg: {verdict} "
        f"(median {overall['median']:.1f}, p90 {overall['p90']:.1f})"
    )
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class MeasuredView:
    """MediaPipe's 3D against the truth in one calibrated view (``DetectorErrorModel``'s terms).

    ``axis_pitch_deg``, ``axis_roll_deg``: the ankles-to-shoulders axis' pitch and roll
    (``pitch_roll``) less the truth's own, median over frames; ``axis_pitch_flattened_deg``:
    the same against the truth with its depth scaled by ``depth_scale``. Point errors are
    (x and y, depth) RMS over the points other than the hips.
    """

    view: str
    frames: int
    flipped_frames: int  # MediaPipe's 3D facing the other way: left out
    lag_3d_s: float  # how much more the 3D trails the truth than the 2D does
    size_scale: float
    depth_scale: float
    tilt_pitch_deg: float
    tilt_roll_deg: float
    yaw_deg: float
    axis_pitch_deg: float
    axis_roll_deg: float
    axis_pitch_flattened_deg: float
    rotation_jitter_deg: tuple[float, float, float]
    rotation_correlation_s: float
    point_offset_m: tuple[float, float]
    point_noise_m: tuple[float, float]
    point_noise_correlation_s: float
    hip_error_share: float


def _trailing_frames(a: FloatArray, b: FloatArray, max_delay: int = 8) -> float:
    """Frames by which ``a`` (F, ...) trails ``b``: the delay that best correlates their
    frame-to-frame motions (constant offsets drop out), refined by a parabola."""
    da = np.diff(a, axis=0).reshape(len(a) - 1, -1)
    db = np.diff(b, axis=0).reshape(len(b) - 1, -1)
    da, db = da - da.mean(axis=0), db - db.mean(axis=0)
    n = len(da)
    if n <= 2 * max_delay + 2:
        raise FormatError(f"measuring a lag needs more than {2 * max_delay + 3} frames, got {n + 1}")
    delays = np.arange(-max_delay, max_delay + 1)
    scores = []
    for d in delays:
        x, y = da[max_delay + d : n - max_delay + d], db[max_delay : n - max_delay]
        scores.append(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))
    i = int(np.argmax(scores))
    if i in (0, len(scores) - 1):
        return float(delays[i])
    before, best, after = scores[i - 1], scores[i], scores[i + 1]
    return float(delays[i] + 0.5 * (before - after) / (before - 2.0 * best + after))


def _correlation_time(series: FloatArray, fps: float) -> float:
    """Seconds until the autocorrelation of ``series`` (F, ...; each column's mean removed)
    falls to 1/e, interpolated between frames."""
    x = series.reshape(len(series), -1)
    x = x - x.mean(axis=0)
    energy = np.sum(x * x)
    previous = 1.0
    for d in range(1, len(x) // 2):
        current = np.sum(x[:-d] * x[d:]) / energy
        if current < np.exp(-1.0):
            return float((d - 1 + (previous - np.exp(-1.0)) / (previous - current)) / fps)
        previous = current
    return float((len(x) // 2) / fps)


def _longest_run(mask: NDArray[np.bool_]) -> slice:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    starts, ends = edges[::2], edges[1::2]
    longest = int(np.argmax(ends - starts))
    return slice(int(starts[longest]), int(ends[longest]))


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def measure_view(take: Take, view: str, detections: KeypointRecording) -> MeasuredView:
    """MediaPipe's recorded detections of one view against the take's truth (best given with
    its filtered .trc: the triangulation's own noise is then out of the point errors)."""
    camera = take.cameras[view]
    points = list(POINTS)
    hips = [points.index("l_hip"), points.index("r_hip")]
    n = min(len(detections.times), len(take.truth))
    truth_lab = np.stack([take.marker(marker) for marker, _ in POINTS.values()], axis=1)[:n]
    landmarks = [MEDIAPIPE_33.index(landmark) for _, landmark in POINTS.values()]
    truth = camera.to_camera(truth_lab)
    truth -= truth[:, hips].mean(axis=1, keepdims=True)
    ours = detections.positions[:n, landmarks]
    ours = ours - ours[:, hips].mean(axis=1, keepdims=True)

    def across(p: FloatArray) -> FloatArray:
        return sum(p[:, points.index(f"l_{j}")] - p[:, points.index(f"r_{j}")] for j in ("hip", "shoulder"))

    kept = np.einsum("fi,fi->f", across(ours), across(truth)) > 0.0
    run = _longest_run(kept)
    truth_xy = camera.project(truth_lab)
    trailing = _trailing_frames(ours[run], truth[run]) - _trailing_frames(
        detections.image_xy[:n, landmarks][run], truth_xy[run]
    )
    a, b = ours[kept], truth[kept]

    def shaped(p: FloatArray, b: FloatArray) -> FloatArray:
        return p[0] * (b * (1.0, 1.0, p[1])) @ Rotation.from_rotvec(p[2:]).as_matrix().T

    # A robust loss: a few wild points (the raised leg's depth) should not set the view's scale.
    fit = least_squares(
        lambda p: (shaped(p, b) - a).ravel(), [1.0, 1.0, 0.0, 0.0, 0.0], loss="soft_l1", f_scale=0.1
    )
    size, depth = fit.x[:2]
    view_rotation = Rotation.from_rotvec(fit.x[2:])
    up = camera.rotation[:, 2]  # the lab's up in camera coordinates
    (pitch0, roll0), (pitch1, roll1) = pitch_roll(up), pitch_roll(view_rotation.apply(up))
    base = shaped(fit.x, b)
    frame_rotations = [Rotation.align_vectors(a[f], base[f])[0] for f in range(len(a))]
    jitter = np.degrees(np.array([r.as_rotvec() for r in frame_rotations]))
    residual = a - np.array([r.apply(p) for r, p in zip(frame_rotations, base, strict=True)])
    others = [i for i in range(len(points)) if i not in hips]
    offsets = residual.mean(axis=0)
    noise = residual - offsets

    def axis(p: FloatArray) -> FloatArray:
        shoulders = [points.index("l_shoulder"), points.index("r_shoulder")]
        ankles = [points.index("l_ankle"), points.index("r_ankle")]
        return p[:, shoulders].mean(axis=1) - p[:, ankles].mean(axis=1)

    (pitch_ours, roll_ours), (pitch_truth, roll_truth) = pitch_roll(axis(a)), pitch_roll(axis(b))
    pitch_flat, _ = pitch_roll(axis(b * (1.0, 1.0, depth)))
    return MeasuredView(
        view=view,
        frames=int(kept.sum()),
        flipped_frames=int((~kept).sum()),
        lag_3d_s=trailing / take.fps,
        size_scale=float(size),
        depth_scale=float(depth),
        tilt_pitch_deg=float(pitch1 - pitch0),
        tilt_roll_deg=float(roll1 - roll0),
        yaw_deg=float(np.degrees(fit.x[3])),
        axis_pitch_deg=float(np.median(pitch_ours - pitch_truth)),
        axis_roll_deg=float(np.median(roll_ours - roll_truth)),
        axis_pitch_flattened_deg=float(np.median(pitch_ours - pitch_flat)),
        rotation_jitter_deg=tuple(float(v) for v in jitter.std(axis=0)),
        rotation_correlation_s=_correlation_time(jitter, take.fps),
        point_offset_m=(_rms(offsets[others, :2]), _rms(offsets[others, 2])),
        point_noise_m=(_rms(noise[:, others, :2]), _rms(noise[:, others, 2])),
        point_noise_correlation_s=_correlation_time(noise[:, others], take.fps),
        hip_error_share=_rms(residual[:, hips]) / _rms(residual[:, others]),
    )


def error_model_from(views: Sequence[MeasuredView]) -> DetectorErrorModel:
    """The error model the measured views give: means (and their spread) of the per-view
    scales, RMS over views of the biases and noise sizes, mean correlation times."""
    if len(views) < 2:
        raise ConfigError(f"an error model needs at least 2 measured views for its spreads, got {len(views)}")

    def field(name: str) -> FloatArray:
        return np.array([getattr(v, name) for v in views], dtype=np.float64)

    def rms_per_axis(name: str) -> tuple[float, ...]:
        return tuple(float(v) for v in np.sqrt(np.mean(field(name) ** 2, axis=0)))

    tilts = np.concatenate((field("tilt_pitch_deg"), field("tilt_roll_deg")))
    return DetectorErrorModel(
        lag_3d_s=float(field("lag_3d_s").mean()),
        size_scale=float(field("size_scale").mean()),
        size_scale_sd=float(field("size_scale").std(ddof=1)),
        depth_scale=float(field("depth_scale").mean()),
        depth_scale_sd=float(field("depth_scale").std(ddof=1)),
        tilt_bias_deg=_rms(tilts),
        yaw_bias_deg=_rms(field("yaw_deg")),
        rotation_jitter_deg=rms_per_axis("rotation_jitter_deg"),
        rotation_correlation_s=float(field("rotation_correlation_s").mean()),
        point_offset_m=rms_per_axis("point_offset_m"),
        point_noise_m=rms_per_axis("point_noise_m"),
        point_noise_correlation_s=float(field("point_noise_correlation_s").mean()),
        hip_error_share=float(field("hip_error_share").mean()),
    )
