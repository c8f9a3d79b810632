"""How faithful a capture is on real footage: each calibrated view of a take as the input.

For a take (``physcap.footage``), every view's video is captured in turn, in three settings: the
defaults (a guessed field of view, an estimated floor), with the calibration's intrinsics, and
with the calibration's intrinsics and floor (the lab frame given as ``T_world_camera``). Each
capture is scored against the take's 3D truth, with our camera taken to be the calibrated
camera (no alignment), for three poses: MediaPipe's own metric 3D placed at Stage I's root,
Stage I's pose, and the final pose. Per pose:

- ``depth_bias``: median over frames of our root's depth (camera z) over the truth's, less 1;
  ``depth_drift``: the standard deviation over frames of that ratio over its median;
- ``pa_mpjpe_mm``, ``root_relative_mpjpe_mm``, ``global_mpjpe_mm``: over the points both
  have (hips, knees, ankles, heels, big toes, shoulders, elbows, wrists); the root is the
  hips' midpoint;
- ``e2d_px``: mean reprojection error against the truth's projection, per view, with lens
  distortion. The pose is first scaled about the input camera's centre by the median depth
  ratio: that keeps its image in the input view and takes out the depth scale a monocular
  capture cannot know, so the other views judge its shape and its depth *changes*;
- ``stance_sole_mm``: median height over the lab floor of our soles where the truth's foot is
  in stance (the truth's own foot markers sit 5-15 cm above the floor, so they are not the
  reference); ``pnp_lab``: share of frames with no contact point over 1 mm under the lab floor;
- ``max_root_step_m``: the largest root move between two frames; ``lag_frames``: the delay
  that best fits the truth (> 0: ours trails).

Per capture: the floor's normal error (degrees) and the camera height error (m) against the
calibration, the subject's height used and how it was found.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from . import keypoint_file
from .arrays import FloatArray
from .capture import CaptureOptions, CaptureResult, capture
from .conventions import MEDIAPIPE_33
from .detect import MediaPipePose
from .footage import CalibratedCamera, Take, load_take
from .metrics import joint_errors, lag, procrustes_align
from .settings import Settings
from .sources import open_source

# Our character point -> (the truth's marker, MediaPipe's landmark).
POINTS: dict[str, tuple[str, str]] = {
    f"{s}_{point}": (f"{side[0].upper()}{marker}", f"{side}_{landmark}")
    for s, side in (("l", "left"), ("r", "right"))
    for point, marker, landmark in (
        ("hip", "Hip", "hip"),
        ("knee", "Knee", "knee"),
        ("ankle", "Ankle", "ankle"),
        ("heel", "Heel", "heel"),
        ("toe_tip", "BigToe", "foot_index"),
        ("shoulder", "Shoulder", "shoulder"),
        ("elbow", "Elbow", "elbow"),
        ("wrist", "Wrist", "wrist"),
    )
}
SETTINGS = ("default", "intrinsics", "calibrated")
POSES = ("raw", "stage1", "final")
STANCE_SPEED = 0.15  # m/s: a truth foot slower than this and near its lowest is in stance
STANCE_HEIGHT = 0.05  # m above the foot's lowest height over the take


@dataclass(frozen=True)
class ViewInput:
    """One view: its video and MediaPipe's detections in it (the capture's own, as the CNN is
    deterministic), for the raw 3D that Stage I is compared with."""

    name: str
    video: Path
    raw_positions: FloatArray  # (F, P, 3) MediaPipe's metric 3D of ``POINTS``, camera axes, hip-centred
    seen: NDArray[np.bool_]  # (F,) frames with a person


def detect_views(
    take: Take, names: list[str], on_view: Callable[[str], None] | None = None
) -> list[ViewInput]:
    """Run the pose CNN over the take's views ``names``."""
    landmarks = [MEDIAPIPE_33.index(landmark) for _, landmark in POINTS.values()]
    views = []
    for name in names:
        video = take.videos[name]
        if on_view is not None:
            on_view(name)
        with open_source(video) as frames, MediaPipePose() as detector:
            recording = keypoint_file.record(frames, detector.process, frames.fps, source=str(video))
        seen = recording.confidence.max(axis=1) > 0.0
        views.append(ViewInput(name, video, recording.positions[:, landmarks], seen))
    return views


def _write_json(path: Path, value: object) -> Path:
    path.write_text(json.dumps(value))
    return path


def capture_view(
    take: Take, view: ViewInput, setting: str, folder: Path, stages: Settings | None = None
) -> CaptureResult:
    """Capture one view in one of ``SETTINGS``, with the default options otherwise and the
    stages' ``stages`` (the defaults when None)."""
    camera = take.cameras[view.name]
    K = camera.matrix
    intrinsics = (
        None
        if setting == "default"
        else _write_json(
            folder / f"{view.name}-intrinsics.json",
            {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
        )
    )
    floor: str | Path = (
        "auto"
        if setting != "calibrated"
        else _write_json(folder / f"{view.name}-floor.json", camera.T_lab_camera.tolist())
    )
    options = CaptureOptions(
        report=folder / f"{view.name}-{setting}-report.json",
        intrinsics=intrinsics,
        floor=floor,
        settings=Settings() if stages is None else stages,
    )
    return capture(str(view.video), options)


def _in_lab(result: CaptureResult, camera: CalibratedCamera, q: FloatArray, names: list[str]) -> FloatArray:
    """(F, P, 3) lab positions of the character's points ``names`` over poses ``q`` (F, 43),
    our camera taken as the calibrated one."""
    character = result.calibration.character
    index = [character.point_names.index(n) for n in names]
    world = np.array([character.point_positions(pose)[index] for pose in q])
    return _camera_to_lab(camera, _world_to_camera(result, world))


def _world_to_camera(result: CaptureResult, world: FloatArray) -> FloatArray:
    T = result.calibration.T_world_camera
    return (world - T[:3, 3]) @ T[:3, :3]


def _camera_to_lab(camera: CalibratedCamera, points: FloatArray) -> FloatArray:
    return (points - camera.translation) @ camera.rotation


def _stance(take: Take) -> NDArray[np.bool_]:
    """(F, 2) whether the truth's left and right feet are in stance."""
    columns = []
    for side in "LR":
        foot = np.stack([take.marker(f"{side}Heel"), take.marker(f"{side}BigToe")], axis=1)  # (F, 2, 3)
        speed = np.zeros(len(foot))
        speed[1:-1] = np.linalg.norm(foot[2:] - foot[:-2], axis=-1).max(axis=1) * take.fps / 2.0
        speed[[0, -1]] = speed[[1, -2]]
        low = foot[..., 2].min(axis=1)
        columns.append((speed < STANCE_SPEED) & (low < np.nanmin(low) + STANCE_HEIGHT))
    return np.stack(columns, axis=1)


def score_pose(
    take: Take, view: str, points: FloatArray, soles: FloatArray | None, frames: NDArray[np.bool_]
) -> dict[str, object]:
    """The metrics of one pose sequence: ``points`` (F, P, 3) lab positions of ``POINTS``,
    ``soles`` (F, 4, 3) its contact points (``CONTACT_NAMES``) or None, on ``frames`` (F,)."""
    truth = np.stack([take.marker(marker) for marker, _ in POINTS.values()], axis=1)[: len(points)]
    points, truth = points[: len(truth)], truth
    frames = frames[: len(truth)] & np.all(np.isfinite(truth), axis=(1, 2))
    camera = take.cameras[view]
    hips = [list(POINTS).index(f"{s}_hip") for s in "lr"]
    ours_cam, truth_cam = camera.to_camera(points), camera.to_camera(truth)
    ratio = truth_cam[:, hips, 2].mean(axis=1) / ours_cam[:, hips, 2].mean(axis=1)
    scale = float(np.median(ratio[frames]))
    rescaled = _camera_to_lab(camera, ours_cam * scale)
    p, t = points[frames], truth[frames]
    root_p, root_t = p[:, hips].mean(axis=1, keepdims=True), t[:, hips].mean(axis=1, keepdims=True)
    e2d = {}
    for name, other in take.cameras.items():
        e2d[name] = float(np.linalg.norm(other.project(rescaled[frames]) - other.project(t), axis=-1).mean())
    side = [v for k, v in e2d.items() if k != view]
    root = points[:, hips].mean(axis=1)
    steps = np.linalg.norm(np.diff(root, axis=0), axis=1)[frames[1:] & frames[:-1]]
    scores: dict[str, object] = {
        "depth_bias": float(1.0 / scale - 1.0),
        "depth_drift": float(np.std(scale / ratio[frames])),
        "pa_mpjpe_mm": 1e3 * float(joint_errors(procrustes_align(p, t), t).mean()),
        "root_relative_mpjpe_mm": 1e3 * float(np.linalg.norm((p - root_p) - (t - root_t), axis=-1).mean()),
        "global_mpjpe_mm": 1e3 * float(joint_errors(p, t).mean()),
        "e2d_px": e2d,
        "side_e2d_mean_px": float(np.mean(side)) if side else None,
        "max_root_step_m": float(steps.max()) if steps.size else 0.0,
        "lag_frames": lag(p - root_p, t - root_t) if len(p) > 16 else None,
    }
    if soles is not None:
        soles = soles[: len(truth)]
        stance = _stance(take)[: len(soles)] & frames[:, None]
        lowest = np.stack([soles[:, :2, 2].min(axis=1), soles[:, 2:, 2].min(axis=1)], axis=1)
        scores["stance_sole_mm"] = 1e3 * float(np.median(lowest[stance])) if stance.any() else None
        scores["pnp_lab"] = float((soles[frames, :, 2].min(axis=1) >= -0.001).mean())
    return scores


def score_capture(take: Take, view: ViewInput, result: CaptureResult) -> dict[str, object]:
    """Floor, subject and the three poses' metrics of one capture of ``view``."""
    camera = take.cameras[view.name]
    motion, calibration = result.motion, result.calibration
    frames = motion.valid & view.seen[: len(motion.valid)]
    names = list(POINTS)
    stage1 = _in_lab(result, camera, motion.q_kinematic, names)
    final = _in_lab(result, camera, motion.q_final, names)
    character = calibration.character
    soles = {
        key: _camera_to_lab(
            camera, _world_to_camera(result, np.array([character.contact_points(p) for p in q]))
        )
        for key, q in (("stage1", motion.q_kinematic), ("final", motion.q_final))
    }
    hips = [names.index(f"{s}_hip") for s in "lr"]
    root_cam = camera.to_camera(stage1[:, hips].mean(axis=1))
    raw = _camera_to_lab(camera, view.raw_positions[: len(root_cam)] + root_cam[:, None])
    T = calibration.T_world_camera
    true_up = camera.rotation[:, 2]  # the lab's z axis in camera coordinates
    ours_up = T[2, :3]
    poses = {
        "raw": score_pose(take, view.name, raw, None, frames),
        "stage1": score_pose(take, view.name, stage1, soles["stage1"], frames),
        "final": score_pose(take, view.name, final, soles["final"], frames),
    }
    return {
        "floor": {
            "normal_error_deg": float(np.degrees(np.arccos(np.clip(true_up @ ours_up, -1.0, 1.0)))),
            "camera_height_error_m": float(T[2, 3] - camera.centre[2]),
            "method": calibration.floor.method,
        },
        "subject": result.report["subject"],
        "camera_source": result.report["camera"]["source"],
        "poses": poses,
        "input_e2d_change_px": poses["final"]["e2d_px"][view.name] - poses["stage1"]["e2d_px"][view.name],
    }


def evaluate_take(
    folder: Path,
    settings: tuple[str, ...] = SETTINGS,
    views: tuple[str, ...] | None = None,
    log: Callable[[str], None] | None = None,
    stages: Settings | None = None,
) -> dict[str, object]:
    """Every view of the take at ``folder`` captured in every setting and scored, with the
    stages' ``stages`` (``--config``, ``--set``; the defaults when None)."""
    stages = Settings() if stages is None else stages
    take = load_take(folder)
    unknown = sorted(set(views or ()) - take.cameras.keys())
    if unknown:
        from .errors import ConfigError

        raise ConfigError(f"{folder}: no views {', '.join(unknown)} (it has {', '.join(take.cameras)})")
    results: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory(prefix="physcap-footage-") as scratch:
        inputs = detect_views(
            take,
            list(views or take.videos),
            on_view=None if log is None else (lambda name: log(f"detecting {name}")),
        )
        for view in inputs:
            results[view.name] = {}
            for setting in settings:
                if log is not None:
                    log(f"capturing {view.name} ({setting})")
                results[view.name][setting] = score_capture(
                    take, view, capture_view(take, view, setting, Path(scratch), stages)
                )
    return {
        "take": str(folder),
        "fps": take.fps,
        "frames": int(take.truth.shape[0]),
        "settings": stages.changed(),
        "views": results,
    }


def targets(results: dict[str, object]) -> list[tuple[str, str, bool]]:
    """The real-footage issue's acceptance checks: (check, values per view, passed)."""
    views = results["views"]
    checks = []

    def check(
        name: str, setting: str, value: Callable[[dict], float], ok: Callable[[float], bool], fmt: str
    ) -> None:
        values = {view: value(settings[setting]) for view, settings in views.items() if setting in settings}
        if values:
            text = " ".join(f"{view} {fmt.format(v)}" for view, v in values.items())
            checks.append((f"{name} [{setting}]", text, all(ok(v) for v in values.values())))

    for setting in ("default", "intrinsics"):
        check(
            "floor normal error <= 3 deg",
            setting,
            lambda s: s["floor"]["normal_error_deg"],
            lambda v: v <= 3.0,
            "{:.1f}",
        )
        check(
            "camera height error <= 5 cm",
            setting,
            lambda s: s["floor"]["camera_height_error_m"],
            lambda v: abs(v) <= 0.05,
            "{:+.3f}",
        )
    check(
        "Stage I root depth bias within 4 %",
        "intrinsics",
        lambda s: s["poses"]["stage1"]["depth_bias"],
        lambda v: abs(v) <= 0.04,
        "{:+.1%}",
    )
    check(
        "final root depth bias within 4 %",
        "intrinsics",
        lambda s: s["poses"]["final"]["depth_bias"],
        lambda v: abs(v) <= 0.04,
        "{:+.1%}",
    )
    check(
        "root depth bias, guessed field of view (reported)",
        "default",
        lambda s: s["poses"]["final"]["depth_bias"],
        lambda v: True,
        "{:+.1%}",
    )
    for setting in SETTINGS:
        check(
            "Stage I root-relative MPJPE - MediaPipe's <= 0 mm",
            setting,
            lambda s: s["poses"]["stage1"]["root_relative_mpjpe_mm"]
            - s["poses"]["raw"]["root_relative_mpjpe_mm"],
            lambda v: v <= 0.0,
            "{:+.1f}",
        )
    for setting in SETTINGS:
        check(
            "final - Stage I input-view e_2D <= +2 px",
            setting,
            lambda s: s["input_e2d_change_px"],
            lambda v: v <= 2.0,
            "{:+.1f}",
        )
        check(
            "final - Stage I PA-MPJPE <= 0 mm",
            setting,
            lambda s: s["poses"]["final"]["pa_mpjpe_mm"] - s["poses"]["stage1"]["pa_mpjpe_mm"],
            lambda v: v <= 0.0,
            "{:+.1f}",
        )
        check(
            "final - Stage I side-view e_2D <= 0 px",
            setting,
            lambda s: s["poses"]["final"]["side_e2d_mean_px"] - s["poses"]["stage1"]["side_e2d_mean_px"],
            lambda v: v <= 0.0,
            "{:+.1f}",
        )
    check(
        "final PNP against the lab floor >= 98 %",
        "calibrated",
        lambda s: s["poses"]["final"]["pnp_lab"],
        lambda v: v >= 0.98,
        "{:.0%}",
    )
    return checks


def format_results(results: dict[str, object]) -> str:
    """A table per view: each setting's floor and subject, and each pose's metrics; then the checks."""
    changed = results.get("settings") or {}
    lines = (
        [
            "settings changed: "
            + "; ".join(
                f"{section}.{name}={value}"
                for section, diff in changed.items()
                for name, value in diff.items()
            )
        ]
        if changed
        else []
    )
    for view, settings in results["views"].items():
        lines.append(f"{view} as the input")
        for setting, scores in settings.items():
            floor, subject = scores["floor"], scores["subject"]
            lines.append(
                f"  {setting}: floor {floor['normal_error_deg']:.1f} deg off, camera height "
                f"{floor['camera_height_error_m']:+.3f} m; subject {subject['height_m']:.2f} m "
                f"({subject.get('height_source', 'given')}); {floor['method']}"
            )
            lines.append(
                "    pose    depth   PA-MPJPE  root-rel  global  e2D in  e2D side  sole mm  PNP lab  "
                "max step  lag"
            )
            for pose, m in scores["poses"].items():
                sole = "" if m.get("stance_sole_mm") is None else f"{m['stance_sole_mm']:.0f}"
                pnp = "" if m.get("pnp_lab") is None else f"{m['pnp_lab']:.0%}"
                lines.append(
                    f"    {pose:<7} {m['depth_bias']:+6.1%} {m['pa_mpjpe_mm']:9.1f} "
                    f"{m['root_relative_mpjpe_mm']:9.1f} {m['global_mpjpe_mm']:7.0f} "
                    f"{m['e2d_px'][view]:7.1f} {m['side_e2d_mean_px']:9.1f} {sole:>8} {pnp:>8} "
                    f"{m['max_root_step_m']:9.3f} {m['lag_frames']!s:>4}"
                )
    lines.append("checks:")
    for name, values, passed in targets(results):
        lines.append(f"  {'pass' if passed else 'FAIL'}  {name}: {values}")
    return "\n".join(lines)
