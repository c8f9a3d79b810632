"""Before tracking: the subject's skeleton and the floor, from the first frames' keypoints.

Skeleton (paper Sec. 4.1): bone lengths are the median over the first frames of the 3D
detections (``BodyDimensions.from_joint_positions`` on the keypoints mapped to the
character's points), refined here for what that function cannot see from a detector's set:

- the trunk, when no spine or neck keypoint exists (MediaPipe): the pelvis (the hips'
  midpoint) to the shoulders' midpoint spans lumbar + thoracic segments and the clavicle
  rise; those three (and the chest) are scaled together to match it;
- the clavicle rise, when the thoracic joint and the shoulders are both seen;
- the foot, from the ankle-heel-toe triangle (heel and toe lie at the same height below the
  ankle in the character's rest pose).

Then every length is scaled so the standing height is the subject's (``height``; the
default is ``physcap.body.DEFAULT_HEIGHT``, 1.75 m); ``height=None`` keeps the detector's own
metric scale (right for mocap, not for a monocular CNN, whose scale is a guess).

MediaPipe's hip and shoulder landmarks lie on the body surface, not at the joint centres:
they are used as the character's hip and shoulder points without offsets, so the measured hip
and shoulder widths are the landmarks' (a few centimetres wider than the joint centres), which
is what lets the fit reproduce them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import NDArray

from .body import DEFAULT_HEIGHT, DEFAULT_MASS, BodyDimensions
from .camera import (
    FloorEstimate,
    Intrinsics,
    estimate_floor,
    floor_under_lowest_foot,
    floor_with_normal,
    invert_transform,
    level_camera_world,
    world_from_transform,
)
from .character import Character
from .conventions import keypoint_set
from .errors import ConfigError
from .kinematic_fit import FitConfig, KinematicFitter
from .records import Keypoints

FloatArray = NDArray[np.float64]

FLOOR_MODES = ("estimate", "unknown")
RESTING_HEIGHTS_PER_S = 0.25  # a foot keypoint slower than this in the image counts as resting
# A plane through the resting feet is kept only within this angle of the body's vertical.
# Feet resting in one spot (a balance, a stance) pin the plane's tilt badly: on the real
# pose2sim clip (camera about 2 m up, looking down) it came out rolled 27 degrees with the
# camera 0.40 m above it, and every Stage I foot 1-20 cm under it.
MAX_FLOOR_BODY_ANGLE_DEG = 10.0
MAX_CAMERA_PITCH_DEG = 60.0  # a body's vertical further from the image's is not taken for the camera's pitch


def point_tracks(keypoints: Sequence[Keypoints], min_confidence: float = 0.5) -> dict[str, FloatArray]:
    """(F, 3) root-relative 3D tracks of the character points the keypoints observe; NaN where
    unsure. The pelvis is the hips' midpoint when the set has none."""
    if not keypoints:
        raise ConfigError("calibration needs at least one frame of keypoints")
    kp_set = keypoint_set(keypoints[0].convention)
    names = {p: kp_set.index(k) for k, p in kp_set.points.items()}
    positions = np.array([k.positions for k in keypoints])
    positions[np.array([k.confidence for k in keypoints]) < min_confidence] = np.nan
    tracks = {p: positions[:, i] for p, i in names.items()}
    if "pelvis" not in tracks and {"l_hip", "r_hip"} <= tracks.keys():
        tracks["pelvis"] = 0.5 * (tracks["l_hip"] + tracks["r_hip"])
    return tracks


def _median_distance(tracks: dict[str, FloatArray], a: str, b: str) -> float | None:
    if a not in tracks or b not in tracks:
        return None
    d = np.linalg.norm(tracks[a] - tracks[b], axis=-1)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else None


def body_from_keypoints(keypoints: Sequence[Keypoints], height: float | None = DEFAULT_HEIGHT,
                        min_confidence: float = 0.5) -> BodyDimensions:
    """Segment lengths measured on the given frames' 3D keypoints, scaled to ``height`` (m)."""
    tracks = point_tracks(keypoints, min_confidence)
    dims = BodyDimensions.from_joint_positions({k: v for k, v in tracks.items() if np.isfinite(v).any()})
    updates: dict[str, float] = {}
    shoulders = [t for t in (tracks.get("l_shoulder"), tracks.get("r_shoulder")) if t is not None]
    if "neck" not in tracks and "lumbar" not in tracks and len(shoulders) == 2 and "pelvis" in tracks:
        trunk = _median_distance({"p": tracks["pelvis"], "s": 0.5 * (shoulders[0] + shoulders[1])}, "p", "s")
        if trunk is not None:
            s = trunk / (dims.spine_lower + dims.spine_upper + dims.clavicle_rise)
            updates |= {k: s * getattr(dims, k) for k in ("spine_lower", "spine_upper", "chest", "clavicle_rise")}
    half_width = 0.5 * (_median_distance(tracks, "l_shoulder", "r_shoulder") or 0.0)
    reach = [d for d in (_median_distance(tracks, "thoracic", f"{s}_shoulder") for s in "lr") if d is not None]
    if reach and half_width > 0.0 and np.mean(reach) > half_width:
        updates["clavicle_rise"] = float(np.sqrt(np.mean(reach) ** 2 - half_width**2))
    updates |= _foot(tracks, dims)
    dims = replace(dims, **updates)
    if height is None:
        return dims
    if not (np.isfinite(height) and 0.5 <= height <= 2.5):
        raise ConfigError(f"subject height must be between 0.5 and 2.5 m, got {height}")
    scale = height / dims.height
    return replace(dims, **{f.name: scale * getattr(dims, f.name) for f in fields(dims)})


def _foot(tracks: dict[str, FloatArray], dims: BodyDimensions) -> dict[str, float]:
    """Ankle height, heel and ball lengths from the ankle-heel-toe triangle, both sides averaged.

    Heel and toe sit ``e = ankle_height - r`` below the ankle, the heel ``h = heel_length - r``
    behind it, the toe ``a`` ahead: ``a + h = |heel-toe|``, ``a^2 - h^2 = |ankle-toe|^2 -
    |ankle-heel|^2``. A toe tip stands in for the toe joint, the toe length taken off.
    """
    r = dims.contact_radius
    found = []
    for side in "lr":
        toe, extra = (f"{side}_toe", 0.0) if f"{side}_toe" in tracks else (f"{side}_toe_tip", dims.toe_length)
        d_ht = _median_distance(tracks, f"{side}_heel", toe)
        d_at = _median_distance(tracks, f"{side}_ankle", toe)
        d_ah = _median_distance(tracks, f"{side}_ankle", f"{side}_heel")
        if d_ht is None or d_at is None or d_ah is None or d_ht < 1e-3:
            continue
        ahead = 0.5 * (d_ht + (d_at**2 - d_ah**2) / d_ht)
        behind = d_ht - ahead
        drop_sq = d_at**2 - ahead**2
        if ahead - extra > 0.0 and behind > 0.0 and drop_sq > 0.0:
            found.append((ahead - extra, behind + r, np.sqrt(drop_sq) + r))
    if not found:
        return {}
    ball, heel, ankle = np.mean(found, axis=0)
    return {"ball_length": float(ball), "heel_length": float(heel), "ankle_height": float(ankle)}


@dataclass(frozen=True, slots=True)
class Calibration:
    """What tracking needs: the subject's character and the camera's place over the floor."""

    character: Character
    intrinsics: Intrinsics
    floor: FloorEstimate

    @property
    def T_world_camera(self) -> FloatArray:
        return self.floor.T_world_camera


def calibrate(keypoints: Sequence[Keypoints], intrinsics: Intrinsics, fps: float,
              height: float | None = DEFAULT_HEIGHT, floor: str | FloatArray = "estimate",
              config: FitConfig | None = None, mass: float = DEFAULT_MASS) -> Calibration:
    """Skeleton and floor from the first frames' keypoints (a few seconds is plenty).

    ``floor``: "estimate" (from resting feet, falling back to "unknown" when they do not
    support a plane), "unknown" (level camera, floor under the lowest foot), or a given
    ``T_world_camera`` (4, 4).
    """
    character = Character(body_from_keypoints(keypoints, height), mass)
    if not isinstance(floor, str):
        T = world_from_transform(floor)
        # The floor (world z = 0) in camera coordinates: R_wc[2] . x + t_wc[2] = 0.
        return Calibration(character, intrinsics, FloorEstimate(T[2, :3].copy(), float(T[2, 3]), 1.0, 0.0, 0, "given", T))
    if floor not in FLOOR_MODES:
        raise ConfigError(f"floor must be one of {', '.join(FLOOR_MODES)} or a 4x4 transform, got {floor!r}")
    return Calibration(character, intrinsics, estimate_scene_floor(character, intrinsics, keypoints, fps, floor, config))


def estimate_scene_floor(character: Character, intrinsics: Intrinsics, keypoints: Sequence[Keypoints],
                         fps: float, mode: str = "estimate", config: FitConfig | None = None) -> FloorEstimate:
    """Fit the frames in a provisional level-camera world, then put a floor under the feet.

    A foot contact counts as resting where its 2D keypoint is still in the image (the fitted
    depth is far noisier than the 2D); the fitted contact points of resting feet go to the
    robust plane fit. That plane is kept when it agrees with the body's vertical (the ankles'
    midpoint to the shoulders', median over the frames); otherwise the floor is laid square to
    that vertical, with the camera's roll taken as zero (a body leans sideways far more often
    than a camera is rolled), under the feet (``floor_with_normal``).
    """
    provisional = level_camera_world()
    fitter = KinematicFitter(character, intrinsics, provisional, fps, config)
    T_camera_world = invert_transform(provisional)
    feet, axes, resting_rows = [], [], []
    resting = _resting_contacts(keypoints, fps, config.min_confidence if config else FitConfig().min_confidence)
    for k, still in zip(keypoints, resting):
        pose = fitter.process(k)
        if pose.valid:
            feet.append(character.contact_points(pose.q))
            axes.append(_body_axis(character, pose.q))
            resting_rows.append(still)
    if not feet:
        raise ConfigError("floor: no frame with a person to put a floor under")
    feet_cam = np.array(feet) @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]  # (F, 4, 3)
    if mode != "estimate":
        return floor_under_lowest_foot(feet_cam.reshape(-1, 3))
    rows = np.array(resting_rows)
    axes_cam = np.array(axes) @ T_camera_world[:3, :3].T
    up = np.median(axes_cam / np.linalg.norm(axes_cam, axis=1, keepdims=True), axis=0)
    up /= np.linalg.norm(up)
    try:
        plane = estimate_floor(feet_cam[rows])
        off = float(np.degrees(np.arccos(np.clip(plane.normal @ up, -1.0, 1.0))))
        if off <= MAX_FLOOR_BODY_ANGLE_DEG:
            return plane
        reason = f"the resting feet's plane lies {off:.0f} deg off the body's vertical"
    except ConfigError as exc:  # too few or degenerate resting points
        reason = str(exc)
    upright = np.array([0.0, up[1], up[2]])  # no camera roll
    pitch = float(np.degrees(np.arctan2(-upright[2], -upright[1])))
    if abs(pitch) > MAX_CAMERA_PITCH_DEG:
        guess = floor_under_lowest_foot(feet_cam.reshape(-1, 3))
        return replace(guess, method=f"{guess.method} ({reason}; the body's vertical is {pitch:.0f} deg off the image's)")
    standing = feet_cam[rows.any(axis=1)] if np.count_nonzero(rows.any(axis=1)) >= 5 else feet_cam
    return floor_with_normal(upright, standing, f"square to the body's vertical, under the resting feet ({reason})")


def _body_axis(character: Character, q: FloatArray) -> FloatArray:
    """The body's vertical in a pose (world frame): the ankles' midpoint to the shoulders'."""
    points = dict(zip(character.point_names, character.point_positions(q)))
    return 0.5 * (points["l_shoulder"] + points["r_shoulder"] - points["l_ankle"] - points["r_ankle"])


def _resting_contacts(keypoints: Sequence[Keypoints], fps: float, min_confidence: float) -> NDArray[np.bool_]:
    """(F, 4) contacts (``CONTACT_NAMES``) whose 2D keypoint moves less than
    ``RESTING_HEIGHTS_PER_S`` body heights per second (central difference over +-2 frames)."""
    kp_set = keypoint_set(keypoints[0].convention)
    by_point = {p: kp_set.index(k) for k, p in kp_set.points.items()}
    columns = []
    for side in "lr":
        columns += [by_point.get(f"{side}_heel"), by_point.get(f"{side}_toe", by_point.get(f"{side}_toe_tip"))]
    xy = np.array([k.image_xy for k in keypoints])
    confident = np.array([k.confidence for k in keypoints]) >= min_confidence
    seen_xy = np.where(confident[..., None], xy, np.nan)
    still = np.zeros((len(keypoints), len(columns)), dtype=bool)
    if len(keypoints) < 5:
        return still
    ys = np.where(confident, xy[..., 1], np.nan)
    rows = confident.any(axis=1)
    body = np.full(len(keypoints), np.nan)
    body[rows] = np.nanmax(ys[rows], axis=1) - np.nanmin(ys[rows], axis=1)  # the person's height, px
    for c, column in enumerate(columns):
        if column is None:
            continue
        track = seen_xy[:, column]
        speed = np.full(len(track), np.inf)
        speed[2:-2] = np.linalg.norm(track[4:] - track[:-4], axis=1) * fps / 4.0
        with np.errstate(invalid="ignore"):
            still[:, c] = np.nan_to_num(speed, nan=np.inf) < RESTING_HEIGHTS_PER_S * np.nan_to_num(body, nan=0.0)
    return still
