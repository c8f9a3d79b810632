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

Then, when the subject's height is given, every length is scaled so the standing height is
it; without it (``height=None``, the default) the detector's own metric scale is kept:
MediaPipe's 3D gives a person's size to a few per cent (on the calibrated lab take, 1.55-1.62 m
over the four views for a subject of about 1.70 m, against the 1.75 m default height used
before, whose trunk was 11 % too long and hips 16 % too wide), and mocap's is exact.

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

from .arrays import FloatArray
from .body import _HEIGHT_FRACTIONS, DEFAULT_MASS, BodyDimensions
from .camera import (
    FloorEstimate,
    Intrinsics,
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
from .scene import SceneVertical

FLOOR_MODES = ("estimate", "unknown")
RESTING_HEIGHTS_PER_S = 0.25  # a foot keypoint slower than this in the image counts as resting
MIN_BALANCE_FRAMES = 5  # frames with a resting foot the balance needs
# Resting contact points this far (m) above the frame's lowest do not carry the body (a foot
# held still in the air); a flat foot's heel and forefoot lie within it of each other.
SUPPORT_BAND = 0.05
BALANCE_ITERATIONS = 3
# Where a flat foot's centre of pressure lies ahead of its heel and forefoot contact points'
# midpoint, as a share of the subject's height: the character's centre of mass stood 5-6 cm
# ahead of it on CMU's standing and walking clips (subjects 02, 05, 14, 49, 135; error-free
# input), about 0.03 of their height (docs/real-footage-card.md).
PRESSURE_AHEAD = 0.03
# The scene's vertical edges are taken for the world's vertical only this close to the body's
# balance: the balance is good to a few degrees, so a larger gap means the edges were something
# else (a slanted roof, a tiled floor's lines). Unless the balance itself is that unsure: its
# frames' spread over their square root, times BALANCE_SIGNIFICANCE (on the 640x480 copy of
# sports2d, jumping jacks on a box, 9 resting frames spread 22 deg: 7 deg; the lab take's views,
# 46-56 frames spread 8-9 deg: 1.2-1.3 deg).
MAX_SCENE_BODY_ANGLE_DEG = 15.0
BALANCE_SIGNIFICANCE = 3.0
# How far off each up direction typically is (degrees), reported with the floor: the scene's
# vertical edges, measured on the four calibrated lab views (0.2-1.0 deg); the balance, the
# median error on CMU mocap seen by random cameras through MediaPipe-like input
# (``physcap eval floor``: 8.9 deg; 2-4 deg on the lab views, a one-leg balance).
SCENE_UNCERTAINTY_DEG = 1.0
BALANCE_UNCERTAINTY_DEG = 10.0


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


def body_from_keypoints(
    keypoints: Sequence[Keypoints], height: float | None = None, min_confidence: float = 0.5
) -> BodyDimensions:
    """Segment lengths measured on the given frames' 3D keypoints, scaled to ``height`` (m)."""
    tracks = point_tracks(keypoints, min_confidence)
    legs = [
        (
            _median_distance(tracks, f"{s}_hip", f"{s}_knee"),
            _median_distance(tracks, f"{s}_knee", f"{s}_ankle"),
        )
        for s in "lr"
    ]
    legs = [thigh + shank for thigh, shank in legs if thigh is not None and shank is not None]
    if height is not None and legs:
        # The detector's proportions at the subject's size, whatever its 3D's units.
        implied = float(np.mean(legs)) / (_HEIGHT_FRACTIONS["thigh"] + _HEIGHT_FRACTIONS["shank"])
        tracks = {k: v * (height / implied) for k, v in tracks.items()}
    try:
        dims = BodyDimensions.from_joint_positions({k: v for k, v in tracks.items() if np.isfinite(v).any()})
    except ConfigError as exc:  # the legs measured out of any person's range: keypoints in other units
        raise ConfigError(
            f"the keypoints' 3D does not measure a person ({exc}): give the subject's height"
        ) from exc
    updates: dict[str, float] = {}
    shoulders = [t for t in (tracks.get("l_shoulder"), tracks.get("r_shoulder")) if t is not None]
    if "neck" not in tracks and "lumbar" not in tracks and len(shoulders) == 2 and "pelvis" in tracks:
        trunk = _median_distance({"p": tracks["pelvis"], "s": 0.5 * (shoulders[0] + shoulders[1])}, "p", "s")
        if trunk is not None:
            s = trunk / (dims.spine_lower + dims.spine_upper + dims.clavicle_rise)
            updates |= {
                k: s * getattr(dims, k) for k in ("spine_lower", "spine_upper", "chest", "clavicle_rise")
            }
    half_width = 0.5 * (_median_distance(tracks, "l_shoulder", "r_shoulder") or 0.0)
    reach = [
        d for d in (_median_distance(tracks, "thoracic", f"{s}_shoulder") for s in "lr") if d is not None
    ]
    if reach and half_width > 0.0 and np.mean(reach) > half_width:
        updates["clavicle_rise"] = float(np.sqrt(np.mean(reach) ** 2 - half_width**2))
    updates |= _foot(tracks, dims)
    dims = replace(dims, **updates)
    if height is None:
        if not 0.5 <= dims.height <= 2.5:
            raise ConfigError(
                f"the keypoints' 3D measures the subject {dims.height:.2f} m tall, not a person's "
                "0.5-2.5 m: give the subject's height"
            )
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


def calibrate(
    keypoints: Sequence[Keypoints],
    intrinsics: Intrinsics,
    fps: float,
    height: float | None = None,
    floor: str | FloatArray = "estimate",
    config: FitConfig | None = None,
    mass: float = DEFAULT_MASS,
    scene: SceneVertical | None = None,
) -> Calibration:
    """Skeleton and floor from the first frames' keypoints (a second or two is plenty).

    ``height``: the subject's standing height (m); None takes the body's size from the
    detector's metric 3D. ``floor``: "estimate" (``estimate_scene_floor``), "unknown" (level
    camera, floor under the lowest foot), or a given ``T_world_camera`` (4, 4). ``scene``: the
    up direction the scene's vertical edges show (``physcap.scene``), when there is an image.
    """
    character = Character(body_from_keypoints(keypoints, height), mass)
    if not isinstance(floor, str):
        T = world_from_transform(floor)
        # The floor (world z = 0) in camera coordinates: R_wc[2] . x + t_wc[2] = 0.
        return Calibration(
            character,
            intrinsics,
            FloorEstimate(T[2, :3].copy(), float(T[2, 3]), 1.0, 0.0, 0, "given", T, "given", 0.0),
        )
    if floor not in FLOOR_MODES:
        raise ConfigError(f"floor must be one of {', '.join(FLOOR_MODES)} or a 4x4 transform, got {floor!r}")
    return Calibration(
        character,
        intrinsics,
        estimate_scene_floor(character, intrinsics, keypoints, fps, floor, config, scene),
    )


@dataclass(frozen=True, slots=True)
class _Observed:
    """What the calibration frames show, in camera coordinates: the contact points (F, 4, 3,
    ``CONTACT_NAMES``), which of them rest (F, 4), the centre of mass (F, 3), over the frames
    with the subject, and the subject's height (m)."""

    feet: FloatArray
    resting: NDArray[np.bool_]
    com: FloatArray
    height: float


def _observe(
    character: Character,
    intrinsics: Intrinsics,
    keypoints: Sequence[Keypoints],
    fps: float,
    config: FitConfig | None,
) -> _Observed:
    """Fit the frames in a provisional level-camera world and keep what the floor needs (the
    root as the image gives it: no speed limit on its cold start's settling)."""
    provisional = level_camera_world()
    fitter = KinematicFitter(
        character, intrinsics, provisional, fps, replace(config or FitConfig(), max_root_speed=np.inf)
    )
    T_camera_world = invert_transform(provisional)
    feet, com, resting_rows = [], [], []
    resting = _resting_contacts(
        keypoints, fps, config.min_confidence if config else FitConfig().min_confidence
    )
    for k, still in zip(keypoints, resting, strict=True):
        pose = fitter.process(k)
        if pose.valid:
            feet.append(character.contact_points(pose.q))
            com.append(character.center_of_mass(pose.q))
            resting_rows.append(still)
    if not feet:
        raise ConfigError("floor: no frame with a person to put a floor under")
    R, t = T_camera_world[:3, :3], T_camera_world[:3, 3]
    return _Observed(
        np.array(feet) @ R.T + t, np.array(resting_rows), np.array(com) @ R.T + t, character.dims.height
    )


@dataclass(frozen=True, slots=True)
class Balance:
    """The body's balance over the calibration frames: the mean up direction (camera frame),
    how many frames it averages and the RMS angle (degrees) of theirs about it."""

    up: FloatArray
    frames: int
    spread_deg: float

    @property
    def standard_error_deg(self) -> float:
        """How far the mean direction may lie off by chance (the frames' spread over sqrt(frames))."""
        return self.spread_deg / float(np.sqrt(self.frames))


def _pressure_direction(observed: _Observed, supporting: NDArray[np.bool_]) -> Balance:
    """The mean direction (camera frame) from the ``supporting`` points' (F, 4) centre of
    pressure to the centre of mass, over the frames where some point supports."""
    rows = supporting.any(axis=1)
    feet, com, supporting = observed.feet[rows], observed.com[rows], supporting[rows]
    pressure = feet.copy()
    ahead = PRESSURE_AHEAD * observed.height
    for heel, forefoot in ((0, 1), (2, 3)):  # CONTACT_NAMES: l_heel, l_forefoot, r_heel, r_forefoot
        flat = supporting[:, heel] & supporting[:, forefoot]
        along = feet[:, forefoot] - feet[:, heel]
        along /= np.maximum(np.linalg.norm(along, axis=1, keepdims=True), 1e-9)
        pressure[flat, heel] += ahead * along[flat]
        pressure[flat, forefoot] += ahead * along[flat]
    weights = supporting[..., None]
    towards = com - (pressure * weights).sum(axis=1) / weights.sum(axis=1)
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    up = np.mean(towards, axis=0)
    up /= np.linalg.norm(up)
    spread = float(np.degrees(np.sqrt(np.mean(np.arccos(np.clip(towards @ up, -1.0, 1.0)) ** 2))))
    return Balance(up, int(np.count_nonzero(rows)), spread)


def _lowest(observed: _Observed, up: FloatArray) -> NDArray[np.bool_]:
    """(F, 4) resting points within ``SUPPORT_BAND`` of their frame's lowest along ``up``."""
    heights = np.where(observed.resting, observed.feet @ up, np.inf)
    return observed.resting & (heights <= heights.min(axis=1, keepdims=True) + SUPPORT_BAND)


def balance_up(observed: _Observed) -> Balance | None:
    """The up direction a balanced body shows (camera frame), or None without enough resting frames.

    A standing or walking person keeps the centre of mass above the feet that carry it, on
    average over a second or so, however the trunk leans: per frame, the direction from the
    supporting contact points' centre of pressure to the centre of mass; their mean over the
    frames. A camera's roll and a body's sideways lean look alike in any one frame; the balance
    tells them apart. A flat foot's centre of pressure lies ``PRESSURE_AHEAD`` ahead of its heel
    and forefoot points' midpoint.

    A foot held still in the air rests in the image too, so which resting points support is
    decided first: both feet, the left or the right, whichever leaves its supporting points
    the lowest (within ``SUPPORT_BAND``) along the up direction it gives on the most frames;
    then the support is the resting points within the band of each frame's lowest along the
    current estimate, refined a few times.
    """
    if np.count_nonzero(observed.resting.any(axis=1)) < MIN_BALANCE_FRAMES:
        return None
    left, right = np.array([True, True, False, False]), np.array([False, False, True, True])
    best, best_score = None, -1.0
    for foot in (left | right, left, right):  # ties go to both feet
        supporting = observed.resting & foot
        if np.count_nonzero(supporting.any(axis=1)) < MIN_BALANCE_FRAMES:
            continue
        balance = _pressure_direction(observed, supporting)
        lowest = _lowest(observed, balance.up)
        rows = supporting.any(axis=1)
        score = float(np.mean(np.all(lowest[rows] >= supporting[rows], axis=1)))
        if score > best_score + 1e-9:
            best, best_score = balance, score
    balance = best
    for _ in range(BALANCE_ITERATIONS):
        balance = _pressure_direction(observed, _lowest(observed, balance.up))
    return balance


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))


def estimate_scene_floor(
    character: Character,
    intrinsics: Intrinsics,
    keypoints: Sequence[Keypoints],
    fps: float,
    mode: str = "estimate",
    config: FitConfig | None = None,
    scene: SceneVertical | None = None,
) -> FloorEstimate:
    """The floor under the resting feet, square to the best up direction the footage gives.

    The frames are fitted in a provisional level-camera world. A foot contact counts as
    resting where its 2D keypoint is still in the image (the fitted depth is far noisier than
    the 2D). The up direction, in order of trust: the scene's vertical edges, when they agree
    with the body's balance within ``MAX_SCENE_BODY_ANGLE_DEG`` (a wall does not lean; a
    far-off agreement means the edges were not vertical); else the balance (``balance_up``),
    a guess good to a few degrees; else, with no resting feet, a level camera. The floor lies
    under the resting feet (``floor_with_normal``: a low percentile of each frame's lowest point).
    """
    observed = _observe(character, intrinsics, keypoints, fps, config)
    if mode != "estimate":
        return floor_under_lowest_foot(observed.feet.reshape(-1, 3))
    body = balance_up(observed)
    rows = observed.resting.any(axis=1)
    standing = observed.feet[rows] if np.count_nonzero(rows) >= MIN_BALANCE_FRAMES else observed.feet
    if scene is not None:
        if body is None:
            return floor_with_normal(
                scene.up,
                standing,
                f"square to {scene.describe()}, under the resting feet",
                "scene",
                SCENE_UNCERTAINTY_DEG,
            )
        gap = _angle_deg(scene.up, body.up)
        # A disagreement counts only beyond what the balance's own frames leave open.
        tolerance = max(MAX_SCENE_BODY_ANGLE_DEG, BALANCE_SIGNIFICANCE * body.standard_error_deg)
        if gap <= tolerance:
            return floor_with_normal(
                scene.up,
                standing,
                f"square to {scene.describe()}, {gap:.0f} deg from the "
                "body's balance, under the resting feet",
                "scene",
                SCENE_UNCERTAINTY_DEG,
            )
        rejected = f"; the scene's edges, {gap:.0f} deg from it, were not taken for vertical"
    else:
        rejected = ""
    if body is None:
        guess = floor_under_lowest_foot(observed.feet.reshape(-1, 3))
        return replace(guess, method=f"{guess.method} (no resting feet to balance on)")
    return floor_with_normal(
        body.up,
        standing,
        f"square to the body's balance over {body.frames} frames (spread "
        f"{body.spread_deg:.0f} deg), under the resting feet{rejected}",
        "balance",
        BALANCE_UNCERTAINTY_DEG,
    )


def _resting_contacts(keypoints: Sequence[Keypoints], fps: float, min_confidence: float) -> NDArray[np.bool_]:
    """(F, 4) contacts (``CONTACT_NAMES``) whose 2D keypoint moves less than
    ``RESTING_HEIGHTS_PER_S`` body heights per second (central difference over +-2 frames)."""
    kp_set = keypoint_set(keypoints[0].convention)
    by_point = {p: kp_set.index(k) for k, p in kp_set.points.items()}
    columns = []
    for side in "lr":
        columns += [
            by_point.get(f"{side}_heel"),
            by_point.get(f"{side}_toe", by_point.get(f"{side}_toe_tip")),
        ]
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
            still[:, c] = np.nan_to_num(speed, nan=np.inf) < RESTING_HEIGHTS_PER_S * np.nan_to_num(
                body, nan=0.0
            )
    return still
