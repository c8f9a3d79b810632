"""The whole capture judged on simulated footage: mocap seen by random cameras through
MediaPipe-like detections, scored as a real calibrated take is.

``physcap eval footage`` has one real take with 3D truth; the rules it judges must also hold
on other cameras, subjects and motions. Here every CMU clip of a split is seen by random
static cameras (``floor_check.RANDOM_CAMERA``: height 0.5-2.5 m, pitch 0-35 degrees down, roll
+-15 degrees) through ``floor_check.synthetic_view``'s detector records, whose 2D and
root-relative 3D carry MediaPipe's errors as measured on the real take
(``floor_check.DetectorErrorModel``). Each view's ``seconds`` from a random start are captured
as a recorded keypoint file is, with default options (the floor and the subject's size
estimated; the true intrinsics recorded with the keypoints, or the default guess), and scored
by ``footage_eval.score_capture`` against the mocap as the truth, in the input camera and in
two side cameras at its distance and height, 90 degrees round the subject either way.

What it does not simulate: images (so no scene lines: the floor comes from the body alone),
MediaPipe's front/back flips, a person lost or another found.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .capture import CaptureOptions, capture
from .contact_data import clip_category, read_descriptions, rolled_camera_rotation
from .contacts import INPUT_POINTS
from .conventions import MEDIAPIPE_33
from .errors import ConfigError, FormatError, PhyscapError
from .floor_check import (
    MEASURED_ERRORS,
    RANDOM_CAMERA,
    DetectorErrorModel,
    SyntheticView,
    in_processes,
    synthetic_view,
)
from .footage import CalibratedCamera, Take
from .footage_eval import POINTS, ViewInput, score_capture
from .keypoint_file import KeypointRecording, save
from .mocap import load_points
from .physics_bench import split_clips
from .settings import Settings

# The capture's guessed focal length; the true one; the true one and the true floor (given
# as ``T_world_camera``, as a calibrated user would give it).
SETTINGS = ("default", "intrinsics", "calibrated")
SIDE_ANGLES_DEG = (90.0, -90.0)
INPUT_VIEW = "input"
# Issue 20's targets for the final pose against Stage I's, per view (px, mm).
MAX_INPUT_E2D_INCREASE_PX = 2.0


def _camera(name: str, R_camera_world: np.ndarray, eye: np.ndarray, view: SyntheticView) -> CalibratedCamera:
    k = view.intrinsics
    matrix = np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
    return CalibratedCamera(
        name, matrix, np.zeros(4), R_camera_world, -R_camera_world @ eye, (k.width, k.height)
    )


def simulated_take(view: SyntheticView, clip: str) -> tuple[Take, ViewInput, KeypointRecording]:
    """The view as a calibrated take (the mocap world is the lab: Z up, floor at z = 0), the
    input view's raw 3D, and its detector records as a keypoint recording with the true
    intrinsics."""
    markers = tuple(marker for marker, _ in POINTS.values())
    truth = view.truth[:, [INPUT_POINTS.index(point) for point in POINTS]]
    R_world_camera, eye = view.T_world_camera[:3, :3], view.T_world_camera[:3, 3]
    cameras = {INPUT_VIEW: _camera(INPUT_VIEW, R_world_camera.T, eye, view)}
    hips = [list(POINTS).index(p) for p in ("l_hip", "r_hip")]
    centre = truth[:, hips].mean(axis=(0, 1))
    for angle in SIDE_ANGLES_DEG:
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        offset = eye[:2] - centre[:2]
        side_eye = np.array(
            [centre[0] + c * offset[0] - s * offset[1], centre[1] + s * offset[0] + c * offset[1], eye[2]]
        )
        target = np.array([centre[0], centre[1], centre[2]])
        cameras[f"side{angle:+.0f}"] = _camera(
            f"side{angle:+.0f}", rolled_camera_rotation(side_eye, target, 0.0), side_eye, view
        )
    take = Take(Path(clip), cameras, {}, markers, truth, view.fps)
    landmarks = [MEDIAPIPE_33.index(landmark) for _, landmark in POINTS.values()]
    records = view.keypoints
    recording = KeypointRecording(
        MEDIAPIPE_33.name,
        np.array([k.t for k in records]),
        np.array([k.image_xy for k in records]),
        np.array([k.positions for k in records]),
        np.array([k.confidence for k in records]),
        records[0].image_size,
        view.fps,
        intrinsics=view.intrinsics,
        source=f"simulated view of {clip}",
    )
    raw = recording.positions[:, landmarks]
    seen = recording.confidence.max(axis=1) > 0.0
    return take, ViewInput(INPUT_VIEW, Path(clip), raw, seen), recording


@dataclass(frozen=True, slots=True)
class _ClipTask:
    path: Path
    category: str
    views: int
    seed: int
    seconds: float
    settings: tuple[str, ...]
    stages: Settings
    model: DetectorErrorModel


def _simulate_clip(task: _ClipTask) -> tuple[list[dict[str, object]], str]:
    """Every view of one clip captured in every setting and scored, or why the clip could not
    be seen."""
    # One generator per clip, seeded by its name: a clip's views depend on nothing else.
    rng = np.random.default_rng([task.seed, *task.path.stem.encode()])
    points = load_points(task.path)
    rows: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory(prefix="physcap-sim-") as scratch:
        for index in range(task.views):
            try:
                view = synthetic_view(points, rng, task.model, RANDOM_CAMERA, seconds=task.seconds)
            except PhyscapError as exc:
                return rows, f"{task.path.stem}: {exc}"
            take, view_input, recording = simulated_take(view, task.path.stem)
            for setting in task.settings:
                path = Path(scratch) / f"{task.path.stem}-{index}-{setting}.npz"
                save(replace(recording, intrinsics=None) if setting == "default" else recording, path)
                floor: str | Path = "auto"
                if setting == "calibrated":
                    floor = path.with_suffix(".floor.json")
                    floor.write_text(json.dumps(view.T_world_camera.tolist()))
                options = CaptureOptions(report=path.with_suffix(".json"), floor=floor, settings=task.stages)
                started = time.perf_counter()
                try:
                    result = capture(str(path), options)
                except PhyscapError as exc:
                    rows.append(_row(task, index, setting, view, failure=str(exc)))
                    continue
                seconds = time.perf_counter() - started
                scores = score_capture(take, view_input, result)
                rows.append(_row(task, index, setting, view, scores=scores, seconds=seconds))
    return rows, ""


def _row(
    task: _ClipTask,
    index: int,
    setting: str,
    view: SyntheticView,
    scores: dict[str, object] | None = None,
    seconds: float = float("nan"),
    failure: str = "",
) -> dict[str, object]:
    up = view.up
    return {
        "clip": task.path.stem,
        "category": task.category,
        "view": index,
        "setting": setting,
        "fps": view.fps,
        "frames": len(view.keypoints),
        "camera_height_m": view.camera_height,
        "pitch_deg": float(np.degrees(np.arcsin(np.clip(-up[2], -1.0, 1.0)))),
        "image_size": [view.intrinsics.width, view.intrinsics.height],
        "seconds": seconds,
        "failure": failure,
        "scores": scores,
    }


# Per view, the measure (a path into ``score_capture``'s result) and how it is summarised.
def _measures(scores: dict[str, object]) -> dict[str, float]:
    poses = scores["poses"]
    stage1, final, raw = poses["stage1"], poses["final"], poses["raw"]
    return {
        "floor_normal_error_deg": scores["floor"]["normal_error_deg"],
        "abs_camera_height_error_m": abs(scores["floor"]["camera_height_error_m"]),
        "abs_depth_bias": abs(stage1["depth_bias"]),
        "depth_drift": stage1["depth_drift"],
        "stage1_minus_raw_root_relative_mm": stage1["root_relative_mpjpe_mm"] - raw["root_relative_mpjpe_mm"],
        "input_e2d_change_px": scores["input_e2d_change_px"],
        "side_e2d_change_px": final["side_e2d_mean_px"] - stage1["side_e2d_mean_px"],
        "pa_mpjpe_change_mm": final["pa_mpjpe_mm"] - stage1["pa_mpjpe_mm"],
        "root_relative_change_mm": final["root_relative_mpjpe_mm"] - stage1["root_relative_mpjpe_mm"],
        "final_pnp": final["pnp_lab"],
        "final_max_root_step_m": final["max_root_step_m"],
    }


def summarise(rows: Sequence[dict[str, object]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per setting, per measure: median, 90th percentile and worst over the views scored, and
    the share of views meeting issue 20's final-against-Stage-I targets."""
    summary: dict[str, dict[str, dict[str, float]]] = {}
    for setting in sorted({str(r["setting"]) for r in rows}):
        scored = [_measures(r["scores"]) for r in rows if r["setting"] == setting and r["scores"]]
        if not scored:
            continue
        table: dict[str, dict[str, float]] = {}
        for name in scored[0]:
            values = np.array([m[name] for m in scored], dtype=np.float64)
            values = values[np.isfinite(values)]
            worst = values.min() if name == "final_pnp" else values.max()
            table[name] = {
                "median": float(np.median(values)),
                "p90": float(np.percentile(values, 10 if name == "final_pnp" else 90)),
                "worst": float(worst),
            }
        meets = [
            m["input_e2d_change_px"] <= MAX_INPUT_E2D_INCREASE_PX
            and m["side_e2d_change_px"] <= 0.0
            and m["pa_mpjpe_change_mm"] <= 0.0
            for m in scored
        ]
        table["meets_final_targets"] = {"share": float(np.mean(meets)), "views": float(len(scored))}
        summary[setting] = table
    return summary


def simulate(
    mocap_dir: Path,
    split: str = "validation",
    views_per_clip: int = 1,
    seed: int = 0,
    seconds: float = 10.0,
    settings: tuple[str, ...] = ("default",),
    stages: Settings | None = None,
    clips: Sequence[str] | None = None,
    jobs: int = 1,
    model: DetectorErrorModel = MEASURED_ERRORS,
) -> dict[str, object]:
    """Capture and score ``views_per_clip`` random views of each clip of ``split`` (or the
    named ``clips``), ``seconds`` each, in ``settings``, ``jobs`` clips at a time."""
    if views_per_clip < 1 or jobs < 1 or not seconds > 0.0:
        raise ConfigError(
            f"views per clip and jobs must be at least 1 and seconds positive, got "
            f"{views_per_clip}, {jobs} and {seconds}"
        )
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown or not settings:
        raise ConfigError(
            f"simulated footage settings are {', '.join(SETTINGS)}, got {', '.join(unknown) or 'none'}"
        )
    folder = Path(mocap_dir)
    names = list(clips) if clips is not None else split_clips(folder, split)
    paths = [folder / f"{name}.bvh" for name in names]
    missing = [p.stem for p in paths if not p.exists()]
    if missing:
        raise FormatError(f"no clips {', '.join(missing)} in {folder}")
    descriptions = read_descriptions(folder)
    stages = Settings() if stages is None else stages
    tasks = [
        _ClipTask(
            p,
            clip_category(descriptions.get(p.stem, "")),
            views_per_clip,
            seed,
            seconds,
            settings,
            stages,
            model,
        )
        for p in paths
    ]
    started = time.perf_counter()
    done = in_processes(_simulate_clip, tasks, jobs)
    rows = [row for clip_rows, _ in done for row in clip_rows]
    return {
        "split": split if clips is None else None,
        "clips": names,
        "views_per_clip": views_per_clip,
        "seed": seed,
        "seconds_per_view": seconds,
        "stages": stages.changed(),
        "elapsed_s": time.perf_counter() - started,
        "skipped": [why for _, why in done if why],
        "failed": [f"{r['clip']}/{r['view']} {r['setting']}: {r['failure']}" for r in rows if r["failure"]],
        "summary": summarise(rows),
        "views": rows,
    }


_SETTING_LABELS = {
    "default": "the guessed focal length, the floor estimated",
    "intrinsics": "the true focal length, the floor estimated",
    "calibrated": "the true focal length and floor",
}
_MEASURE_LABELS = {
    "floor_normal_error_deg": "floor normal error (deg)",
    "abs_camera_height_error_m": "|camera height error| (m)",
    "abs_depth_bias": "|Stage I depth bias|",
    "depth_drift": "Stage I depth drift (sd of depth / its median)",
    "stage1_minus_raw_root_relative_mm": "Stage I - raw 3D, root-relative MPJPE (mm)",
    "input_e2d_change_px": "final - Stage I, input-view e_2D (px)",
    "side_e2d_change_px": "final - Stage I, side-view e_2D (px)",
    "pa_mpjpe_change_mm": "final - Stage I, PA-MPJPE (mm)",
    "root_relative_change_mm": "final - Stage I, root-relative MPJPE (mm)",
    "final_pnp": "final PNP against the true floor",
    "final_max_root_step_m": "final largest root step (m)",
}


def format_simulation(results: dict[str, object]) -> str:
    """Per setting, the summary table (median, 90th percentile, worst over views) as text."""
    lines = [
        f"simulated footage: {len(results['clips'])} clips x {results['views_per_clip']} views, "
        f"{results['seconds_per_view']:g} s each, seed {results['seed']}"
        + (f", settings {results['stages']}" if results["stages"] else "")
        + f" ({results['elapsed_s']:.0f} s)"
    ]
    for why in (*results["skipped"], *results["failed"]):
        lines.append(f"  not scored: {why}")
    for setting, table in results["summary"].items():
        lines.append(f"{setting} ({_SETTING_LABELS[setting]}):")
        lines.append(f"  {'':46}{'median':>9}{'p90':>9}{'worst':>9}")
        for name, label in _MEASURE_LABELS.items():
            row = table[name]
            lines.append(f"  {label:46}" + "".join(f"{row[k]:9.3f}" for k in ("median", "p90", "worst")))
        meets = table["meets_final_targets"]
        lines.append(
            f"  views where the final pose is no worse than Stage I's (input-view e_2D within "
            f"+{MAX_INPUT_E2D_INCREASE_PX:g} px, side views and PA-MPJPE not higher): "
            f"{100 * meets['share']:.0f} % of {meets['views']:.0f}"
        )
    return "\n".join(lines)


def format_paired_simulation(a: dict[str, object], b: dict[str, object]) -> str:
    """Settings B against A on the same views: per setting and measure, the median of A, of B,
    and of B - A per view, and the share of views where B is better."""
    lines = ["B against A, the same simulated views (paired):"]
    pairs = [(ra, rb) for ra, rb in zip(a["views"], b["views"], strict=True) if ra["scores"] and rb["scores"]]
    for setting in sorted({str(ra["setting"]) for ra, _ in pairs}):
        chosen = [
            (_measures(ra["scores"]), _measures(rb["scores"])) for ra, rb in pairs if ra["setting"] == setting
        ]
        lines.append(f"{setting}: {len(chosen)} views")
        lines.append(f"  {'':46}{'A':>9}{'B':>9}{'B - A':>9}{'B better':>10}")
        for name, label in _MEASURE_LABELS.items():
            va = np.array([ma[name] for ma, _ in chosen], dtype=np.float64)
            vb = np.array([mb[name] for _, mb in chosen], dtype=np.float64)
            better = vb > va if name == "final_pnp" else vb < va
            changed = vb != va
            lines.append(
                f"  {label:46}{np.nanmedian(va):9.3f}{np.nanmedian(vb):9.3f}{np.nanmedian(vb - va):9.3f}"
                f"{100 * better[changed].mean() if changed.any() else 0.0:9.0f}%"
            )
    return "\n".join(lines)
