"""The Stage III plausibility benchmark: real mocap in, a Stage-I-like input, Stage III out.

For each BVH clip:

1. ground truth: the mocap's points (``physcap.mocap.load_points``), resampled to 25 fps;
   a character sized from them (``BodyDimensions.from_joint_positions``, 70 kg) and fitted per
   frame (``physcap.ik``, warm-started). The floor is calibrated as the paper does before
   tracking: the 10th percentile of the per-frame lowest contact point becomes z = 0.
2. a kinematic input with Stage I's kinds of error (``ErrorModel``): per-joint noise
   correlated over time, root depth jitter along a virtual camera's axis, a floor offset, a
   lean towards the camera and occasional dropped frames (the last pose held). The noisy
   points are fitted with the same IK (Stage I's E_IK), and projected into the virtual camera
   for Stage II's 2D input (laid out as the ``physcap`` keypoint set).
3. contact flags from a pluggable ``ContactSource``; the default, ``network_contacts``, is
   Stage II's network (``ContactDetector``, frame by frame as live) on that 2D, re-laid as
   MediaPipe-33 keypoints.
4. Stage III (``PhysicsOptimiser``, given the virtual camera's position as the capture gives
   it the real one), timed on its own.
5. the metrics of the input and of the output against the ground truth, side by side.
"""

from __future__ import annotations

import multiprocessing
import time
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from . import metrics
from .arrays import FloatArray
from .body import BodyDimensions
from .character import Character
from .contact_data import clip_category as categorise
from .contact_data import read_descriptions, subject_of
from .contacts import DEFAULT_WEIGHTS, ContactDetector
from .conventions import MEDIAPIPE_33, PHYSCAP_POINTS, to_keypoint_set
from .errors import ConfigError
from .ik import PointTargets, initial_root, solve_lm
from .mocap import MocapPoints, load_points
from .physics import PhysicsConfig, PhysicsOptimiser
from .records import ContactState, Keypoints, KinematicPose

BENCH_FPS = 25.0
# The 17 joints scored by MPJPE and friends (a Human3.6M-like set of the character's points).
METRIC_JOINTS: tuple[str, ...] = (
    "pelvis",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_hip",
    "r_knee",
    "r_ankle",
    "lumbar",
    "thoracic",
    "neck",
    "head_top",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
)
# Default clips of ../shared/data/mocap/cmu: walks, runs, jumps, standing and dances.
DEFAULT_CLIPS: tuple[str, ...] = (
    "02_01",
    "16_15",
    "16_33",
    "09_01",
    "16_35",
    "16_01",
    "16_05",
    "49_02",
    "14_37",
    "49_18",
    "05_02",
    "05_11",
)
# CMU subjects by split. Stage III's settings were tuned on the default clips, whose subjects
# make the development part; the validation part's subjects are for judging a candidate only.
# Validation holds walks, runs, runs with jumps and martial arts, but no standing or dance clip
# (every standing and dance clip's subject is a development one).
SPLITS: dict[str, tuple[str, ...]] = {
    "development": ("02", "05", "09", "14", "16", "49"),
    "validation": ("03", "127", "135"),
}
# Ground-truth contact labels (the paper's rule, Sec. 4.2, with the floor calibrated at z = 0).
GT_CONTACT_HEIGHT = 0.05  # m
GT_CONTACT_SPEED = 0.2  # m/s at 25 fps (the paper's 5 cm/s is below the fitted mocap's own jitter)
STANDING_ROOT_SPEED = 0.05  # m/s: ground truth standing still
LAG_MIN_SPEED = 0.2  # m/s mean joint speed: below it a clip is too still for its lag to mean anything


@dataclass(frozen=True, slots=True)
class ErrorModel:
    """Stage-I-like errors added to the ground truth (per clip, seeded by the clip's name).

    Noise processes are AR(1) at 25 fps: ``x_t = rho x_(t-1) + sqrt(1 - rho^2) sigma e_t``.
    """

    joint_noise: float = 0.015  # m, std of each joint's slow error, per axis
    joint_noise_correlation: float = 0.9  # rho per frame (0.4 s correlation time)
    joint_jitter: float = 0.005  # m, std of each joint's frame-to-frame jitter, per axis (white)
    depth_jitter: float = 0.025  # m, std of the whole body's shift along the camera axis
    depth_jitter_correlation: float = 0.3  # mostly frame-to-frame, as monocular depth is
    max_floor_offset: float = 0.03  # m; each clip's input floor is off by U(-max, max)
    lean_deg: float = 6.0  # towards the camera, about the pelvis (monocular depth ambiguity)
    drop_probability: float = 0.02  # chance per frame that a dropout of 1-3 held frames starts
    # Which draw of these errors: 0 is the reference the targets were met on. Other draws show
    # how much a result rests on one draw: with draws 1-5 the shipped Stage II and III missed
    # the MPJPE target on 1-5 clips each (worst 1.001-1.093 of the input's, 05_11 in four)
    # and the standing force in two (0.78 and 0.82 BW).
    draw: int = 0
    camera_distance: float = 6.0  # m, horizontal, from the clip's mean root position
    camera_height: float = 1.5  # m
    focal_px: float = 800.0  # virtual camera, 1280 x 720 pixels (77 degrees across)
    image_size: tuple[int, int] = (1280, 720)


@dataclass(frozen=True, slots=True)
class VirtualCamera:
    """A pinhole camera: ``R_world_camera`` (OpenCV axes in world) and ``position`` (world)."""

    R_world_camera: FloatArray
    position: FloatArray
    focal_px: float
    image_size: tuple[int, int]

    @property
    def axis(self) -> FloatArray:
        """The optical axis (camera z) in the world."""
        return self.R_world_camera[:, 2]

    def project(self, points: FloatArray) -> FloatArray:
        """(..., 2) pixel coordinates of world points (..., 3)."""
        p = (points - self.position) @ self.R_world_camera
        centre = np.array(self.image_size, dtype=np.float64) / 2.0
        return self.focal_px * p[..., :2] / np.maximum(p[..., 2:3], 1e-6) + centre


@dataclass(frozen=True)
class BenchClip:
    """One prepared clip: ground truth, the kinematic input and what Stage II gets."""

    name: str
    category: str
    character: Character
    times: FloatArray  # (F,) s at BENCH_FPS
    gt_q: FloatArray  # (F, 43)
    gt_contacts: NDArray[np.bool_]  # (F, 4) labels, CONTACT_NAMES
    inputs: tuple[KinematicPose, ...]  # Stage I-like poses, 2D keypoints in the physcap set's order
    camera: VirtualCamera
    draw: int = 0  # of the Stage-I-like errors (``ErrorModel.draw``)


ContactSource = Callable[[BenchClip], Sequence[ContactState]]


@dataclass
class ClipResult:
    """Metrics of one clip: ``input`` and ``output`` (and ``truth``) rows of name -> value."""

    name: str
    category: str
    frames: int
    fps: float  # Stage III frames per second
    truth: dict[str, float]
    input: dict[str, float]
    output: dict[str, float]
    fallbacks: int
    corrected_frames: int
    contact_accuracy: float  # the contact source's flags against the ground-truth labels
    forces: dict[str, float] = field(default_factory=dict)
    draw: int = 0  # of the Stage-I-like errors (``ErrorModel.draw``)
    # Stage III's time over that of its Pinocchio calls alone, the same calls timed in a loop
    # in the same run (a ratio, so that it holds on any machine).
    time_over_dynamics: float = float("nan")


def resample(points: MocapPoints, fps: float) -> tuple[FloatArray, FloatArray]:
    """Times (F,) and positions (F, P, 3) linearly interpolated at ``fps``."""
    times = np.arange(points.times[0], points.times[-1] + 1e-9, 1.0 / fps)
    flat = points.positions.reshape(points.positions.shape[0], -1)
    out = np.stack([np.interp(times, points.times, column) for column in flat.T], axis=1)
    return times, out.reshape(times.shape[0], *points.positions.shape[1:])


def fit_sequence(character: Character, names: Sequence[str], positions: FloatArray) -> FloatArray:
    """(F, 43) configurations fitted frame by frame to (F, P, 3) point targets, warm-started."""
    block = PointTargets(character, names)
    qs = np.zeros((positions.shape[0], character.model.nq))
    q = initial_root(character, dict(zip(names, positions[0])))
    for f, targets in enumerate(positions):
        block.set(targets)
        q, _ = solve_lm(q, block, character.q_lower, character.q_upper)
        qs[f] = q
    return qs


def contact_points(character: Character, qs: FloatArray) -> FloatArray:
    """(F, 4, 3) contact points of configurations (F, 43)."""
    return np.array([character.contact_points(q) for q in qs])


def joint_positions(character: Character, qs: FloatArray) -> FloatArray:
    """(F, 17, 3) positions of ``METRIC_JOINTS``."""
    index = [character.point_names.index(n) for n in METRIC_JOINTS]
    return np.array([character.point_positions(q)[index] for q in qs])


def ground_truth_contacts(points: FloatArray, fps: float) -> NDArray[np.bool_]:
    """(F, 4) labels: low and slow contact points (paper's rule, floor at z = 0)."""
    speed = np.linalg.norm(np.gradient(points, axis=0), axis=-1) * fps
    return (points[..., 2] < GT_CONTACT_HEIGHT) & (speed < GT_CONTACT_SPEED)


def _virtual_camera(rng: np.random.Generator, centre: FloatArray, model: ErrorModel) -> VirtualCamera:
    heading = rng.uniform(0.0, 2.0 * np.pi)
    position = np.array(
        [
            centre[0] + model.camera_distance * np.cos(heading),
            centre[1] + model.camera_distance * np.sin(heading),
            model.camera_height,
        ]
    )
    z = np.array([centre[0], centre[1], 1.0]) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return VirtualCamera(np.column_stack([x, np.cross(z, x), z]), position, model.focal_px, model.image_size)


def _ar1(rng: np.random.Generator, shape: tuple[int, ...], sigma: float, rho: float) -> FloatArray:
    """An AR(1) process along axis 0 with stationary std ``sigma``."""
    noise = rng.normal(0.0, sigma, shape)
    for t in range(1, shape[0]):
        noise[t] = rho * noise[t - 1] + np.sqrt(1.0 - rho**2) * noise[t]
    return noise


def stage_one_points(
    rng: np.random.Generator,
    positions: FloatArray,
    names: Sequence[str],
    camera: VirtualCamera,
    model: ErrorModel,
) -> FloatArray:
    """Ground-truth points (F, P, 3) with the model's errors except dropouts."""
    n_frames = positions.shape[0]
    noisy = positions + _ar1(rng, positions.shape, model.joint_noise, model.joint_noise_correlation)
    noisy += rng.normal(0.0, model.joint_jitter, positions.shape)
    depth = _ar1(rng, (n_frames, 1, 1), model.depth_jitter, model.depth_jitter_correlation)
    noisy += depth * camera.axis
    lean_axis = camera.R_world_camera[:, 0]  # horizontal, across the view
    lean = Rotation.from_rotvec(-np.radians(model.lean_deg) * lean_axis)  # the head comes towards the camera
    pelvis = noisy[:, list(names).index("pelvis")][:, None]
    noisy = pelvis + lean.apply((noisy - pelvis).reshape(-1, 3)).reshape(noisy.shape)
    noisy[..., 2] += rng.uniform(-model.max_floor_offset, model.max_floor_offset)
    return noisy


def prepare_clip(path: Path, category: str, model: ErrorModel = ErrorModel()) -> BenchClip:
    """Ground truth and a Stage-I-like kinematic input for one BVH clip."""
    mocap = load_points(path)
    rng = np.random.default_rng(zlib.crc32(path.stem.encode()) + model.draw)
    character = Character(BodyDimensions.from_joint_positions(mocap.as_dict()))
    times, positions = resample(mocap, BENCH_FPS)
    gt_q = fit_sequence(character, mocap.names, positions)
    floor = np.percentile(contact_points(character, gt_q)[..., 2].min(axis=1), 10)
    gt_q[:, 2] -= floor
    positions[..., 2] -= floor
    gt_contacts = ground_truth_contacts(contact_points(character, gt_q), BENCH_FPS)
    camera = _virtual_camera(rng, positions[:, mocap.names.index("pelvis")].mean(axis=0), model)
    noisy = stage_one_points(rng, positions, mocap.names, camera, model)
    input_q = fit_sequence(character, mocap.names, noisy)
    # The 2D keypoints in the physcap set's order; points the mocap lacks get confidence 0.
    layout = [mocap.names.index(n) if n in mocap.names else -1 for n in PHYSCAP_POINTS.names]
    keypoints = camera.project(noisy)[:, np.maximum(layout, 0)]
    confidence = (np.array(layout) >= 0).astype(np.float64)
    inputs: list[KinematicPose] = []
    held = 0
    for f, t in enumerate(times):
        if held == 0 and f > 0 and rng.random() < model.drop_probability:
            held = int(rng.integers(1, 4))
        if held and f > 0:
            held -= 1
            previous = inputs[-1]
            inputs.append(
                KinematicPose(t, previous.q, previous.keypoints_2d, previous.confidence, valid=False)
            )
            continue
        inputs.append(KinematicPose(t, input_q[f], keypoints[f], confidence))
    return BenchClip(
        path.stem, category, character, times, gt_q, gt_contacts, tuple(inputs), camera, model.draw
    )


def network_contacts(clip: BenchClip, weights: Path = DEFAULT_WEIGHTS) -> list[ContactState]:
    """Stage II's flags for the clip: its network, frame by frame, on the input's 2D keypoints.

    Held (dropped) frames pass their held keypoints on, as a live Stage I would; the network
    never sees the ground truth.
    """
    detector = ContactDetector(weights)
    size = clip.camera.image_size
    states = []
    for pose in clip.inputs:
        keypoints = Keypoints(
            pose.t,
            PHYSCAP_POINTS.name,
            pose.keypoints_2d,
            np.zeros((pose.keypoints_2d.shape[0], 3)),
            pose.confidence,
            size,
        )
        states.append(detector.process(to_keypoint_set(keypoints, MEDIAPIPE_33)))
    return states


def _score(
    character: Character, qs: FloatArray, gt_joints: FloatArray, gt_contacts: NDArray[np.bool_]
) -> dict[str, float]:
    joints = joint_positions(character, qs)
    moving = np.linalg.norm(np.diff(gt_joints, axis=0), axis=-1).mean() * BENCH_FPS > LAG_MIN_SPEED
    points = contact_points(character, qs)
    pelvis = METRIC_JOINTS.index("pelvis")
    return {
        "mpjpe_mm": 1e3 * metrics.mpjpe(joints, gt_joints),
        "mpjpe_root_relative_mm": 1e3 * metrics.mpjpe(joints, gt_joints, root=pelvis),
        "mpjpe_procrustes_mm": 1e3 * metrics.mpjpe(joints, gt_joints, procrustes=True),
        "pck150": 100 * metrics.pck(joints, gt_joints, root=pelvis),
        "auc": 100 * metrics.auc(joints, gt_joints, root=pelvis),
        "root_error_mm": 1e3 * metrics.root_error(joints[:, pelvis], gt_joints[:, pelvis]),
        "e_smooth_mm": 1e3 * metrics.e_smooth(joints, gt_joints),
        "jitter_mm": 1e3 * metrics.jitter(joints),
        "mpe_mm": 1e3 * metrics.penetration(points[..., 2], gt_contacts),
        "pnp": 100 * metrics.non_penetration(points[..., 2]),
        "skating_mps": metrics.foot_skating(points, gt_contacts, BENCH_FPS),
        # Lag is defined only where the subject moves (mean joint speed over 0.2 m/s).
        "lag_frames": float(metrics.lag(joints, gt_joints)) if moving else float("nan"),
    }


def run_clip(
    clip: BenchClip, contact_source: ContactSource = network_contacts, config: PhysicsConfig | None = None
) -> ClipResult:
    """Stage III over one prepared clip and the metrics of its input and output."""
    character = clip.character
    contacts = list(contact_source(clip))
    optimiser = PhysicsOptimiser(character, BENCH_FPS, config, camera_position=clip.camera.position)
    start = time.perf_counter()
    outputs = [optimiser.process(pose, state) for pose, state in zip(clip.inputs, contacts)]
    elapsed = time.perf_counter() - start
    # The same Pinocchio calls for as many steps, along the output's states, timed alone: what
    # Stage III costs beyond them is its own overhead.
    start = time.perf_counter()
    for output in outputs:
        for _ in range(optimiser.n_steps):
            optimiser.dynamics(output.q, output.qdot)
    dynamics_elapsed = time.perf_counter() - start
    gt_joints = joint_positions(character, clip.gt_q)
    output_q = np.array([o.q for o in outputs])
    input_q = np.array([p.q for p in clip.inputs])
    flags = np.array([c.contacts for c in contacts])
    forces_n = np.array([o.contact_forces for o in outputs])
    force_ratio = metrics.vertical_force_ratio(forces_n, optimiser.body_weight)
    root_speed = np.linalg.norm(np.gradient(clip.gt_q[:, :2], axis=0), axis=-1) * BENCH_FPS
    standing = (root_speed < STANDING_ROOT_SPEED) & clip.gt_contacts.any(axis=1)
    supported = clip.gt_contacts.any(axis=1)
    # A step is a run of frames in which one foot (heel or forefoot) is labelled down.
    steps = np.concatenate(
        [
            metrics.step_peaks(force_ratio, clip.gt_contacts[:, side].any(axis=1))
            for side in (slice(0, 2), slice(2, 4))
        ]
    )
    forces = {
        "standing_frames": float(standing.sum()),
        "standing_mean_bw": float(force_ratio[standing].mean()) if standing.any() else float("nan"),
        "supported_p95_bw": (
            float(np.percentile(force_ratio[supported], 95)) if supported.any() else float("nan")
        ),
        "step_peak_bw": float(np.median(steps)) if steps.size else float("nan"),
        "steps": float(steps.size),
        "max_bw": float(force_ratio.max()),
    }
    return ClipResult(
        name=clip.name,
        category=clip.category,
        frames=len(outputs),
        fps=len(outputs) / elapsed,
        time_over_dynamics=elapsed / dynamics_elapsed,
        truth=_score(character, clip.gt_q, gt_joints, clip.gt_contacts),
        input=_score(character, input_q, gt_joints, clip.gt_contacts),
        output=_score(character, output_q, gt_joints, clip.gt_contacts),
        fallbacks=optimiser.report.fallback_frames,
        corrected_frames=optimiser.report.corrected_frames,
        contact_accuracy=100 * float((flags == clip.gt_contacts).mean()),
        forces=forces,
        draw=clip.draw,
    )


def clip_category(mocap_dir: Path, name: str) -> str:
    """A clip's kind of motion (``contact_data.CATEGORIES``) from the INDEX.tsv beside its folder."""
    return categorise(read_descriptions(mocap_dir).get(name, ""))


def split_clips(mocap_dir: Path, split: str) -> list[str]:
    """The clips in ``mocap_dir`` whose CMU subject is in ``split`` (a ``SPLITS`` key, or "all")."""
    if split != "all" and split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}: choose {', '.join([*SPLITS, 'all'])}")
    names = sorted(path.stem for path in mocap_dir.glob("*.bvh"))
    chosen = [n for n in names if split == "all" or subject_of(n) in SPLITS[split]]
    if not chosen:
        raise ConfigError(f"{mocap_dir}: no clip of the {split} split (CMU-named NAME.bvh)")
    return chosen


@dataclass
class BenchReport:
    """All runs' results (a clip on a draw each); the resolved Stage III issue's ``targets``;
    per category and overall, the median and worst over runs (``summarise``); and issue 21's
    targets over the runs (``suite_targets``). Each target has its value and verdict."""

    clips: list[ClipResult]
    targets: dict[str, dict[str, object]]
    summary: dict[str, dict[str, float]]
    suite_targets: dict[str, dict[str, object]]

    def to_json(self) -> dict:
        return {
            "clips": [asdict(c) for c in self.clips],
            "targets": self.targets,
            "summary": self.summary,
            "suite_targets": self.suite_targets,
        }


def _ratios(results: Sequence[ClipResult], key: str) -> FloatArray:
    """Each run's output over its input for metric ``key``."""
    return np.array([r.output[key] / max(r.input[key], 1e-12) for r in results])


def _verdicts(values: dict[str, tuple[float, str, Callable[[float], bool]]]) -> dict[str, dict[str, object]]:
    return {k: {"value": v, "target": t, "pass": bool(check(v))} for k, (v, t, check) in values.items()}


def evaluate(results: list[ClipResult]) -> dict[str, dict[str, object]]:
    """The resolved Stage III issue's targets over all runs (medians of per-run ratios where relative)."""
    standing = [r.forces["standing_mean_bw"] for r in results if r.category == "standing"]
    lags = [r.output["lag_frames"] for r in results]
    # A walk's peak: the median over its steps of each step's maximum vertical force (a step:
    # a run of frames with one foot labelled down), as gait analysis reports the force peak;
    # the 95th percentile over supported frames is printed beside it and agrees within 0.1 BW.
    walking = [r.forces["step_peak_bw"] for r in results if r.category == "walk"]
    return _verdicts(
        {
            "pnp_min": (min(r.output["pnp"] for r in results), ">= 98 %", lambda v: v >= 98.0),
            "mpe_max_mm": (max(r.output["mpe_mm"] for r in results), "<= 15 mm", lambda v: v <= 15.0),
            "skating_ratio_median": (
                float(np.median(_ratios(results, "skating_mps"))),
                "<= 0.30 of input",
                lambda v: v <= 0.30,
            ),
            "e_smooth_ratio_median": (
                float(np.median(_ratios(results, "e_smooth_mm"))),
                "<= 0.60 of input",
                lambda v: v <= 0.60,
            ),
            "mpjpe_ratio_max": (
                float(_ratios(results, "mpjpe_mm").max()),
                "<= 1.0 of input (every clip)",
                lambda v: v <= 1.0,
            ),
            "lag_frames_max_abs": (
                max((abs(lag) for lag in lags if np.isfinite(lag)), default=float("nan")),
                "0 frames (moving clips)",
                lambda v: v == 0,
            ),
            # The standing clip whose mean vertical force (over its frames standing still) is
            # farthest from body weight: every standing clip must hold it within 15 %.
            "standing_force_bw": (
                max(standing, key=lambda v: abs(v - 1.0)) if standing else float("nan"),
                "1 +- 0.15 BW (every clip)",
                lambda v: abs(v - 1.0) <= 0.15,
            ),
            "walking_peak_force_bw": (
                float(np.max(walking)) if walking else float("nan"),
                "1.0 .. 1.5 BW",
                lambda v: 1.0 <= v <= 1.5,
            ),
            "fps_median": (float(np.median([r.fps for r in results])), ">= 500", lambda v: v >= 500.0),
        }
    )


SUMMARY_RATIOS = ("mpjpe_mm", "skating_mps", "e_smooth_mm", "jitter_mm")


def summarise(results: Sequence[ClipResult]) -> dict[str, dict[str, float]]:
    """Per category present (and "all"): the runs, each ratio's median and worst over them, the
    lowest PNP."""
    groups = {"all": list(results)}
    for category in sorted({r.category for r in results}):
        groups[category] = [r for r in results if r.category == category]
    summary = {}
    for name, group in groups.items():
        row: dict[str, float] = {"runs": float(len(group))}
        for key in SUMMARY_RATIOS:
            ratios = _ratios(group, key)
            row[f"{key}_ratio_median"], row[f"{key}_ratio_worst"] = (
                float(np.median(ratios)),
                float(ratios.max()),
            )
        row["pnp_min"] = min(r.output["pnp"] for r in group)
        summary[name] = row
    return summary


def suite_targets(results: Sequence[ClipResult]) -> dict[str, dict[str, object]]:
    """Issue 21's targets over the runs (each a clip on one draw): meant for the validation split
    over draws 0-4."""
    mpjpe = _ratios(results, "mpjpe_mm")
    by_category = {c: [r for r in results if r.category == c] for c in {r.category for r in results}}
    skating = max(float(np.median(_ratios(group, "skating_mps"))) for group in by_category.values())
    lags = [abs(r.output["lag_frames"]) for r in results if np.isfinite(r.output["lag_frames"])]
    standing = [
        r.forces["standing_mean_bw"]
        for r in by_category.get("standing", [])
        if np.isfinite(r.forces["standing_mean_bw"])
    ]
    peaks = [
        r.forces["step_peak_bw"] for r in by_category.get("walk", []) if np.isfinite(r.forces["step_peak_bw"])
    ]
    nan = float("nan")
    return _verdicts(
        {
            "mpjpe_ratio_median": (float(np.median(mpjpe)), "<= 0.95 of input", lambda v: v <= 0.95),
            "mpjpe_ratio_p95": (float(np.percentile(mpjpe, 95)), "<= 1.0 of input", lambda v: v <= 1.0),
            "mpjpe_ratio_max": (float(mpjpe.max()), "<= 1.03 of input (every run)", lambda v: v <= 1.03),
            "skating_ratio_worst_category": (
                skating,
                "<= 0.30 (each category's median)",
                lambda v: v <= 0.30,
            ),
            "e_smooth_ratio_median": (
                float(np.median(_ratios(results, "e_smooth_mm"))),
                "<= 0.60 of input",
                lambda v: v <= 0.60,
            ),
            "jitter_ratio_median": (
                float(np.median(_ratios(results, "jitter_mm"))),
                "<= 0.60 of input",
                lambda v: v <= 0.60,
            ),
            "lag_frames_max_abs": (max(lags, default=nan), "0 frames (moving clips)", lambda v: v == 0),
            "pnp_min": (min(r.output["pnp"] for r in results), ">= 99.5 % (every run)", lambda v: v >= 99.5),
            # Share of standing runs whose mean vertical force standing still is within 15 % of body weight.
            "standing_force_share": (
                float(np.mean([abs(v - 1.0) <= 0.15 for v in standing])) if standing else nan,
                ">= 0.95 of standing runs",
                lambda v: v >= 0.95,
            ),
            "walking_peak_low_bw": (min(peaks, default=nan), ">= 1.0 BW (every walk)", lambda v: v >= 1.0),
            "walking_peak_high_bw": (max(peaks, default=nan), "<= 1.5 BW (every walk)", lambda v: v <= 1.5),
            "time_over_dynamics_median": (
                float(np.median([r.time_over_dynamics for r in results])),
                "<= 10x the dynamics calls alone",
                lambda v: v <= 10.0,
            ),
        }
    )


def _run_one(
    path: Path, category: str, errors: ErrorModel, contact_source: ContactSource, config: PhysicsConfig | None
) -> ClipResult:
    return run_clip(prepare_clip(path, category, errors), contact_source, config)


def _one_thread() -> None:
    # Each worker process runs one clip at a time: torch's intra-op threads would only compete.
    import torch

    torch.set_num_threads(1)


def run_bench(
    mocap_dir: Path,
    clips: Sequence[str] | None = None,
    contact_source: ContactSource = network_contacts,
    config: PhysicsConfig | None = None,
    progress: Callable[[ClipResult], None] | None = None,
    errors: ErrorModel = ErrorModel(),
    draws: Sequence[int] | None = None,
    jobs: int = 1,
) -> BenchReport:
    """Prepare and run every clip (default ``DEFAULT_CLIPS``) found in ``mocap_dir`` on each of
    ``draws`` of ``errors`` (default: its own draw), in ``jobs`` processes; the results are in
    the order of the clips, then the draws, whatever the order they finish in."""
    names = list(clips) if clips else list(DEFAULT_CLIPS)
    missing = [n for n in names if not (mocap_dir / f"{n}.bvh").exists()]
    if missing:
        raise ConfigError(f"{mocap_dir}: no clip(s) {', '.join(missing)} (expected NAME.bvh)")
    if jobs < 1:
        raise ConfigError(f"jobs must be at least 1, got {jobs}")
    draws = [errors.draw] if draws is None else list(draws)
    tasks = [
        (
            mocap_dir / f"{name}.bvh",
            clip_category(mocap_dir, name),
            replace(errors, draw=draw),
            contact_source,
            config,
        )
        for name in names
        for draw in draws
    ]
    results: list[ClipResult | None] = [None] * len(tasks)
    if jobs == 1:
        for k, task in enumerate(tasks):
            results[k] = _run_one(*task)
            if progress is not None:
                progress(results[k])
    else:
        context = multiprocessing.get_context("fork")  # workers inherit the loaded modules
        with ProcessPoolExecutor(jobs, mp_context=context, initializer=_one_thread) as pool:
            futures = {pool.submit(_run_one, *task): k for k, task in enumerate(tasks)}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                if progress is not None:
                    progress(future.result())
    done = [r for r in results if r is not None]
    return BenchReport(done, evaluate(done), summarise(done), suite_targets(done))


_COLUMNS = (
    ("mpjpe_mm", "MPJPE"),
    ("mpjpe_procrustes_mm", "PA-MPJPE"),
    ("root_error_mm", "root"),
    ("e_smooth_mm", "e_smooth"),
    ("jitter_mm", "jitter"),
    ("mpe_mm", "MPE"),
    ("pnp", "PNP%"),
    ("skating_mps", "skate"),
    ("lag_frames", "lag"),
)


def format_clip(result: ClipResult) -> str:
    """Lines for one clip: the truth, input and output rows."""
    drawn = f", draw {result.draw}" if result.draw else ""
    head = (
        f"{result.name} ({result.category}{drawn}, {result.frames} frames, Stage III {result.fps:.0f} fps "
        f"= {result.time_over_dynamics:.1f}x its dynamics calls' time, "
        f"contacts {result.contact_accuracy:.0f} % right, {result.corrected_frames} corrected, "
        f"{result.fallbacks} fallbacks; force: standing {result.forces['standing_mean_bw']:.2f} BW "
        f"over {result.forces['standing_frames']:.0f} frames, "
        f"p95 {result.forces['supported_p95_bw']:.2f} BW, "
        f"step peak {result.forces['step_peak_bw']:.2f} BW over {result.forces['steps']:.0f} steps)"
    )
    header = "  " + f"{'':7}" + "".join(f"{label:>10}" for _, label in _COLUMNS)
    rows = [
        f"  {label:7}" + "".join(f"{values[key]:10.3g}" for key, _ in _COLUMNS)
        for label, values in (("truth", result.truth), ("input", result.input), ("output", result.output))
    ]
    return "\n".join([head, header, *rows])


_PAIRED = (
    ("mpjpe_mm", "MPJPE"),
    ("skating_mps", "skating"),
    ("e_smooth_mm", "e_smooth"),
    ("jitter_mm", "jitter"),
)


def format_paired(a: BenchReport, b: BenchReport) -> str:
    """Settings B against A on the same clips and draws: per clip, B's output over A's for each
    of ``_PAIRED``'s metrics, then their medians and worst (largest) ratios over the clips."""
    ratios = np.array(
        [
            [rb.output[key] / max(ra.output[key], 1e-12) for key, _ in _PAIRED]
            for ra, rb in zip(a.clips, b.clips, strict=True)
        ]
    )
    header = f"  {'clip':10}" + "".join(f"{label:>10}" for _, label in _PAIRED)
    rows = [
        f"  {ra.name + (f'/{ra.draw}' if ra.draw else ''):10}" + "".join(f"{v:10.3f}" for v in row)
        for ra, row in zip(a.clips, ratios, strict=True)
    ]
    summary = [
        f"  {'median':10}" + "".join(f"{v:10.3f}" for v in np.median(ratios, axis=0)),
        f"  {'worst':10}" + "".join(f"{v:10.3f}" for v in ratios.max(axis=0)),
    ]
    return "\n".join(
        ["B / A, Stage III output (paired: the same clips and error draws):", header, *rows, *summary]
    )


def format_summary(summary: dict[str, dict[str, float]]) -> str:
    """``summarise``'s table: a row per category, output / input ratios as median and worst."""
    labels = {"mpjpe_mm": "MPJPE", "skating_mps": "skating", "e_smooth_mm": "e_smooth", "jitter_mm": "jitter"}
    header = f"  {'':10}{'runs':>5}" + "".join(f"{labels[key] + ' med/worst':>22}" for key in SUMMARY_RATIOS)
    rows = [
        f"  {name:10}{row['runs']:5.0f}"
        + "".join(
            f"{row[f'{key}_ratio_median']:13.3f} /{row[f'{key}_ratio_worst']:6.3f}" for key in SUMMARY_RATIOS
        )
        + f"   PNP min {row['pnp_min']:.1f} %"
        for name, row in summary.items()
    ]
    return "\n".join(["output / input over runs (a clip on a draw each):", header, *rows])


def parse_draws(spec: str) -> list[int]:
    """Draw numbers from ``0-4``, ``0,2,5`` or a mix (``0-2,7``)."""
    draws: list[int] = []
    for part in spec.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            low, high = int(first), int(last if dash else first)
        except ValueError:
            raise ConfigError(f"--draws {spec!r}: expected numbers and ranges such as 0-4 or 0,2,5") from None
        if low < 0 or high < low:
            raise ConfigError(f"--draws {spec!r}: draws are 0 or more, ranges low-high")
        draws += [d for d in range(low, high + 1) if d not in draws]
    return draws


def format_targets(targets: dict[str, dict[str, object]]) -> str:
    """One line per acceptance target."""
    return "\n".join(
        f"  {name:28} {float(t['value']):9.3f}   target {t['target']:28} {'PASS' if t['pass'] else 'FAIL'}"
        for name, t in targets.items()
    )
