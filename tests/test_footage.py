"""The calibrated multi-camera take (``physcap.footage``) and the capture's evaluation on it
(``physcap.footage_eval``): the real take read in the right axes, metrics with known answers,
bad takes refused, and one view captured and scored end to end."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shared_paths import DATA

from physcap.conventions import MEDIAPIPE_33, other_side
from physcap.detect import ConsistentSides, MediaPipePose
from physcap.errors import ConfigError, FormatError
from physcap.footage import TRC_TO_LAB, load_take
from physcap.footage_eval import POINTS, evaluate_take, score_pose
from physcap.settings import load_settings
from physcap.sources import open_source

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

TAKE = DATA / "footage" / "pose2sim_balancing"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def take():
    return load_take(TAKE)


def truth_points(take) -> np.ndarray:
    return np.stack([take.marker(marker) for marker, _ in POINTS.values()], axis=1)


def test_the_real_take_is_read_in_the_labs_axes(take) -> None:
    assert sorted(take.cameras) == ["cam01", "cam02", "cam03", "cam04"]
    assert take.truth.shape == (100, 21, 3) and take.fps == 60.0
    # Z up, the lab floor at z = 0: the feet lie just above it, the head 1.5-1.8 m up.
    assert 0.0 < take.marker("RBigToe")[:, 2].min() < 0.1
    assert 1.5 < take.marker("Head")[:, 2].max() < 1.8
    for camera in take.cameras.values():
        assert 1.5 < camera.centre[2] < 2.3  # the lab cameras stand 1.7-2.1 m up
        pixels = camera.project(take.truth)
        assert np.all((pixels >= 0.0) & (pixels <= camera.size))


def test_a_pose_scored_against_itself_has_no_error_and_a_scaled_one_its_depth_bias(take) -> None:
    truth = truth_points(take)
    frames = np.ones(len(truth), bool)
    exact = score_pose(take, "cam02", truth, None, frames)
    assert exact["depth_bias"] == pytest.approx(0.0, abs=1e-12)
    assert exact["pa_mpjpe_mm"] < 1e-6 and exact["global_mpjpe_mm"] < 1e-6
    assert max(exact["e2d_px"].values()) < 1e-6 and exact["lag_frames"] == 0
    # 10 % further along every line of sight of cam02: the same image in cam02, a depth bias of
    # +10 %, and none in the other views once that depth scale is taken out.
    camera = take.cameras["cam02"]
    further = (camera.to_camera(truth) * 1.1 - camera.translation) @ camera.rotation
    scaled = score_pose(take, "cam02", further, None, frames)
    assert scaled["depth_bias"] == pytest.approx(0.1, abs=1e-9)
    assert max(scaled["e2d_px"].values()) < 1e-6
    assert scaled["global_mpjpe_mm"] > 100.0
    assert exact["depth_drift"] < 1e-12 and scaled["depth_drift"] < 1e-9
    # Half the frames 10 % further, half as the truth: a drift of about half the step.
    drifting = np.where((np.arange(len(truth)) % 2 == 0)[:, None, None], further, truth)
    assert 0.045 < score_pose(take, "cam02", drifting, None, frames)["depth_drift"] < 0.05
    # Soles 2 cm under the lab floor in every frame: no frame passes PNP.
    soles = np.zeros((len(truth), 4, 3)) + [0.0, 0.0, -0.02]
    assert score_pose(take, "cam02", truth, soles, frames)["pnp_lab"] == 0.0


def test_a_take_in_other_axes_or_incomplete_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="expected a calibration"):
        load_take(tmp_path)
    copy = tmp_path / "take"
    (copy / "pose-3d").mkdir(parents=True)
    (copy / "videos").symlink_to(TAKE / "videos")
    shutil.copy(TAKE / "Calib_qualisys.toml", copy)
    source = next(p for p in (TAKE / "pose-3d").glob("*.trc") if "filt" not in p.stem)
    lines = source.read_text().splitlines()
    swapped = lines[:5]
    for line in lines[5:]:  # Z up in the file as well: the lab axes applied twice
        cells = line.split("\t")
        values = np.array(cells[2:], dtype=float).reshape(-1, 3) @ TRC_TO_LAB.T
        swapped.append("\t".join(cells[:2] + [repr(float(v)) for v in values.ravel()]))
    (copy / "pose-3d" / source.name).write_text("\n".join(swapped) + "\n")
    with pytest.raises(FormatError, match="not in Pose2Sim's axes"):
        load_take(copy)


def test_one_view_captured_and_scored(take) -> None:
    results = evaluate_take(TAKE, ("calibrated",), ("cam04",))
    scores = results["views"]["cam04"]["calibrated"]
    assert scores["floor"]["normal_error_deg"] < 1e-6 and abs(scores["floor"]["camera_height_error_m"]) < 1e-6
    poses = scores["poses"]
    assert set(poses) == {"raw", "stage1", "final"}
    assert poses["final"]["pnp_lab"] >= 0.98
    assert 50.0 < poses["stage1"]["pa_mpjpe_mm"] < 150.0  # a real detector on a real take
    assert abs(poses["stage1"]["depth_bias"]) < 0.1
    assert scores["input_e2d_change_px"] == pytest.approx(
        poses["final"]["e2d_px"]["cam04"] - poses["stage1"]["e2d_px"]["cam04"]
    )
    with pytest.raises(ConfigError, match="no views cam09"):
        evaluate_take(TAKE, ("calibrated",), ("cam09",))


def test_the_command_refuses_unknown_settings() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "physcap", "eval", "footage", str(TAKE), "--settings", "best"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "--settings" in result.stderr


def test_stage_settings_change_stage_three_only_and_are_reported(take) -> None:
    stages = load_settings(assignments=["physics.sight_depth_error=0.05"])
    changed = evaluate_take(TAKE, ("calibrated",), ("cam02",), stages=stages)
    default = evaluate_take(TAKE, ("calibrated",), ("cam02",))
    assert changed["settings"] == {"physics": {"sight_depth_error": 0.05}} and default["settings"] == {}
    ours, theirs = (r["views"]["cam02"]["calibrated"]["poses"] for r in (changed, default))
    assert ours["stage1"] == theirs["stage1"]
    assert ours["final"]["global_mpjpe_mm"] != theirs["final"]["global_mpjpe_mm"]


def test_the_command_refuses_a_misspelt_stage_setting_before_any_work() -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "physcap",
            "eval",
            "footage",
            str(TAKE),
            "--set",
            "physics.sight_depth_eror=0",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "did you mean 'sight_depth_error'" in result.stderr
    assert "detecting" not in result.stdout


def test_the_detectors_left_right_swaps_on_the_real_take_are_all_undone(take) -> None:
    # MediaPipe exchanges the subject's sides in cam02 in 30 of its 100 frames, in runs broken
    # by frames that fit neither labelling. A frame counts as swapped when its 2D labels lie
    # at least twice as near the truth's other side as the truth's own side (and as given when
    # the other way round); every swapped one must be undone and no other.
    camera = take.cameras["cam02"]
    landmarks = [MEDIAPIPE_33.index(landmark) for _, landmark in POINTS.values()]
    names = list(POINTS)
    other = [names.index(other_side(name)) for name in names]
    truth = camera.project(truth_points(take))
    sides = ConsistentSides()
    swapped, given, undone = [], [], []
    with open_source(take.videos["cam02"]) as frames, MediaPipePose() as detector:
        for index, frame in enumerate(frames):
            keypoints = detector.process(frame)
            xy = keypoints.image_xy[landmarks]
            as_labelled = np.linalg.norm(xy - truth[index], axis=1).mean()
            exchanged = np.linalg.norm(xy - truth[index][other], axis=1).mean()
            if exchanged < 0.5 * as_labelled:
                swapped.append(index)
            elif as_labelled < 0.5 * exchanged:
                given.append(index)
            if sides.correct(keypoints) is not keypoints:
                undone.append(index)
    assert len(swapped) >= 30 and len(swapped) + len(given) >= 95
    assert set(swapped) <= set(undone) and not set(given) & set(undone)
