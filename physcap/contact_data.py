"""Stage II training and evaluation data: real mocap seen by randomised virtual cameras.

Each clip is labelled in 3D at its own rate (``physcap.contact_labels``), resampled to a
capture frame rate, projected through a random static pinhole camera (height, distance, yaw,
pitch, roll, field of view, image size) into the 2D layout the network reads
(``INPUT_POINTS``: MediaPipe-33's 18 body landmarks), and corrupted like a detector's output:
noise correlated over time, outliers, dropped joints (low confidence, larger error) and
occasional left/right leg swaps. Every draw comes from one seeded generator.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from .arrays import FloatArray
from .contact_labels import label_contacts, label_stationary
from .contacts import INPUT_POINTS, MIRROR
from .conventions import MEDIAPIPE_33
from .errors import FormatError
from .mocap import MocapPoints, load_points
from .records import Keypoints

# Mocap tracks that carry the contact labels, in CONTACT_NAMES order (forefoot = toe joint).
LABEL_POINTS: tuple[str, ...] = ("l_heel", "l_toe", "r_heel", "r_toe")
LEG_POINTS = tuple(
    i for i, p in enumerate(INPUT_POINTS) if p[2:] in ("hip", "knee", "ankle", "heel", "toe_tip")
)

FPS_CHOICES = (25.0, 30.0, 30.0, 60.0)  # capture rates, 30 fps twice as likely
IMAGE_SIZES = ((640, 480), (1280, 720), (1920, 1080), (720, 1280), (1080, 1920))
CATEGORIES = ("walk", "run", "jump", "dance", "standing", "other")


@dataclass(frozen=True, slots=True)
class View:
    """One clip seen by one camera: ``image_xy`` (F, 18, 2) pixels, ``confidence`` (F, 18),
    ``times`` (F,) seconds, ``labels`` (F, 5) in ``STATE_NAMES`` order."""

    clip: str
    category: str
    image_xy: FloatArray
    confidence: FloatArray
    times: FloatArray
    labels: NDArray[np.bool_]
    image_size: tuple[int, int]

    def keypoints(self) -> list[Keypoints]:
        """Per frame, the view as a MediaPipe-33 detector record (other landmarks unseen)."""
        index = [
            MEDIAPIPE_33.index(next(k for k, p in MEDIAPIPE_33.points.items() if p == point))
            for point in INPUT_POINTS
        ]
        n = len(MEDIAPIPE_33.names)
        frames = []
        for xy, confidence, t in zip(self.image_xy, self.confidence, self.times):
            full_xy, full_conf = np.zeros((n, 2)), np.zeros(n)
            full_xy[index], full_conf[index] = xy, confidence
            frames.append(
                Keypoints(float(t), MEDIAPIPE_33.name, full_xy, np.zeros((n, 3)), full_conf, self.image_size)
            )
        return frames


_CATEGORY_WORDS = (  # in order: the first category with a word that starts a word of the text
    ("dance", ("dance",)),
    ("jump", ("jump", "hop", "leap")),
    ("run", ("run", "jog")),
    ("walk", ("walk", "navigate")),
    ("standing", ("stand", "balance", "drink", "laugh", "wash")),
)


def clip_category(description: str) -> str:
    """Motion category of a clip from its description (CMU's INDEX.tsv wording). A word counts
    where a word of the description starts with it ("jumping", not "Mawashigeri" for "wash")."""
    words = re.findall(r"[a-z]+", description.lower())
    for category, starts in _CATEGORY_WORDS:
        if any(word.startswith(starts) for word in words):
            return category
    return "other"


def read_descriptions(folder: Path) -> dict[str, str]:
    """Clip stem -> description from an INDEX.tsv in ``folder`` or its parent (empty if none)."""
    for index in (folder / "INDEX.tsv", folder.parent / "INDEX.tsv"):
        if index.is_file():
            with index.open(newline="") as handle:
                rows = list(csv.DictReader(handle, delimiter="\t"))
            return {Path(r["file"]).stem: r.get("motion description", "") for r in rows if r.get("file")}
    return {}


def subject_of(clip: str) -> str:
    """CMU subject of a clip stem such as ``16_35``."""
    return clip.split("_")[0]


def valid_span(points: MocapPoints) -> slice:
    """The longest run of frames without a root jump over 0.1 m per frame (some CMU clips
    start with all-zero frames)."""
    pelvis = points.track("pelvis")
    breaks = np.flatnonzero(np.linalg.norm(np.diff(pelvis, axis=0), axis=1) > 0.1) + 1
    bounds = np.concatenate(([0], breaks, [len(pelvis)]))
    longest = int(np.argmax(np.diff(bounds)))
    return slice(int(bounds[longest]), int(bounds[longest + 1]))


def clip_labels(points: MocapPoints) -> NDArray[np.bool_]:
    """(F, 5) labels of a mocap clip at its own rate."""
    feet = np.stack([points.track(n) for n in LABEL_POINTS], axis=1)
    contact = label_contacts(feet, points.fps)
    stationary = label_stationary(points.track("pelvis"), feet, contact, points.fps)
    return np.concatenate((contact, stationary[:, None]), axis=1)


def rolled_camera_rotation(eye: FloatArray, target: FloatArray, roll: float) -> FloatArray:
    """R_camera_world of an OpenCV camera at ``eye`` looking at ``target`` (world Z up)."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    return np.stack((right, down, forward))


def project_random_camera(
    rng: np.random.Generator, world: FloatArray, pelvis: FloatArray
) -> tuple[FloatArray, tuple[int, int]]:
    """Pixels (F, P, 2) of world points (F, P, 3) through a random static camera framing the
    pelvis track (F, 3), and the image size (width, height)."""
    centre = pelvis.mean(axis=0)
    extent = float(np.max(np.linalg.norm(pelvis[:, :2] - centre[:2], axis=1)))
    distance = extent + rng.uniform(2.5, 6.0)
    yaw = rng.uniform(0.0, 2.0 * np.pi)
    eye = np.array(
        [centre[0] + distance * np.cos(yaw), centre[1] + distance * np.sin(yaw), rng.uniform(0.4, 2.2)]
    )
    target = np.array([centre[0], centre[1], rng.uniform(0.6, 1.3)])
    R_camera_world = rolled_camera_rotation(eye, target, roll=np.radians(rng.uniform(-5.0, 5.0)))
    width, height = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    focal = 0.5 * max(width, height) / np.tan(0.5 * np.radians(rng.uniform(45.0, 75.0)))
    camera = (world - eye) @ R_camera_world.T
    depth = np.maximum(camera[..., 2:], 0.1)
    return focal * camera[..., :2] / depth + np.array([width, height]) / 2.0, (int(width), int(height))


def smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma_frames: float) -> FloatArray:
    """Unit-variance Gaussian noise correlated over frames (axis 0) with a Gaussian kernel."""
    noise = gaussian_filter1d(rng.standard_normal(shape), sigma_frames, axis=0, mode="nearest")
    return noise / max(float(noise.std()), 1e-9)


def detector_noise(
    rng: np.random.Generator, image_xy: FloatArray, fps: float
) -> tuple[FloatArray, FloatArray]:
    """Detector-like corruption of clean pixels (F, 18, 2): noisy pixels and confidences (F, 18)."""
    n_frames, n_points, _ = image_xy.shape
    shoulders = [INPUT_POINTS.index(p) for p in ("l_shoulder", "r_shoulder")]
    hips = [INPUT_POINTS.index(p) for p in ("l_hip", "r_hip")]
    torso = np.linalg.norm(image_xy[:, shoulders].mean(1) - image_xy[:, hips].mean(1), axis=-1)[:, None, None]
    level = rng.uniform(0.005, 0.03)  # noise std as a fraction of torso length
    feet = np.ones((1, n_points, 1))
    feet[0, [INPUT_POINTS.index(p) for p in INPUT_POINTS if p[2:] in ("ankle", "heel", "toe_tip")]] = 1.5
    slow = smooth_noise(rng, (n_frames, n_points, 2), rng.uniform(0.03, 0.12) * fps)
    white = rng.standard_normal((n_frames, n_points, 2))
    noisy = image_xy + torso * feet * level * (0.8 * slow + 0.4 * white)
    confidence = np.clip(0.85 + 0.08 * smooth_noise(rng, (n_frames, n_points), 0.1 * fps), 0.0, 1.0)
    # Dropped joints: occluded for a while (1-7 % of the time), low confidence, larger error.
    dropped = smooth_noise(rng, (n_frames, n_points), 0.1 * fps) > rng.uniform(1.5, 2.3)
    noisy += dropped[..., None] * torso * 0.15 * rng.standard_normal((n_frames, n_points, 2))
    confidence[dropped] = rng.uniform(0.0, 0.35, int(dropped.sum()))
    # Outliers: a joint jumps far away for a frame.
    outlier = rng.random((n_frames, n_points)) < 0.004
    noisy += outlier[..., None] * torso * rng.uniform(-1.0, 1.0, (n_frames, n_points, 2))
    # Left/right leg swaps lasting a few frames.
    for _ in range(rng.poisson(n_frames / fps / 10.0)):
        start = int(rng.integers(n_frames))
        span = slice(start, start + int(rng.integers(1, 6)))
        legs = np.array(LEG_POINTS)
        noisy[span, legs] = noisy[span][:, [MIRROR[i] for i in legs]]
    return noisy, confidence


def resample(
    times: FloatArray, tracks: FloatArray, fps: float, rng: np.random.Generator
) -> tuple[FloatArray, NDArray]:
    """Capture times at ``fps`` (random phase) within ``times`` and the nearest source frames."""
    start = times[0] + rng.uniform(0.0, 1.0 / fps)
    new_times = np.arange(start, times[-1], 1.0 / fps)
    nearest = np.clip(np.searchsorted(times, new_times), 0, len(times) - 1)
    return new_times, tracks[nearest]


def synthetic_views(
    points: MocapPoints,
    clip: str,
    category: str,
    n_views: int,
    rng: np.random.Generator,
    fps: float | None = None,
) -> list[View]:
    """``n_views`` noisy 2D views of a mocap clip with their labels (random fps unless given)."""
    span = valid_span(points)
    points = MocapPoints(points.times[span], points.names, points.positions[span])
    if len(points.times) < 10:
        raise FormatError(f"{clip}: too short to label ({len(points.times)} frames)")
    labels = clip_labels(points)
    world = np.stack([points.track(n) for n in INPUT_POINTS], axis=1)
    pelvis = points.track("pelvis")
    index = np.arange(len(points.times))
    views = []
    for _ in range(n_views):
        rate = fps if fps is not None else float(FPS_CHOICES[rng.integers(len(FPS_CHOICES))])
        times, frames = resample(points.times, index, rate, rng)
        clean, image_size = project_random_camera(rng, world[frames], pelvis[frames])
        noisy, confidence = detector_noise(rng, clean, rate)
        views.append(View(clip, category, noisy, confidence, times - times[0], labels[frames], image_size))
    return views


def load_views(
    folder: Path,
    n_views: int,
    seed: int,
    subjects: set[str] | None = None,
    exclude: bool = False,
    fps: float | None = None,
) -> list[View]:
    """Views of every BVH clip in ``folder`` (only, or all but, the CMU ``subjects``)."""
    paths = sorted(Path(folder).glob("*.bvh"))
    if not paths:
        raise FormatError(f"no BVH clips in {folder}")
    descriptions = read_descriptions(Path(folder))
    views = []
    for path in paths:
        if subjects is not None and (subject_of(path.stem) in subjects) == exclude:
            continue
        # One generator per clip, seeded by name, so a clip's views do not depend on the others.
        rng = np.random.default_rng([seed, *path.stem.encode()])
        category = clip_category(descriptions.get(path.stem, ""))
        views += synthetic_views(load_points(path), path.stem, category, n_views, rng, fps)
    return views
