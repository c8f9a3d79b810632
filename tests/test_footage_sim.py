"""Simulated footage (``physcap.footage_sim``): mocap seen by a random camera through
MediaPipe-like detections, captured and scored as a calibrated take is."""

from __future__ import annotations

import numpy as np
import pytest
from shared_paths import CMU
from typer.testing import CliRunner

from physcap import floor_check as fc
from physcap import footage_sim as fs
from physcap.cli import app
from physcap.errors import ConfigError, FormatError
from physcap.footage_eval import POINTS
from physcap.mocap import load_points

CLIP = "02_01"  # a walk


@pytest.fixture(scope="module")
def perfect_view() -> fc.SyntheticView:
    rng = np.random.default_rng([0, *CLIP.encode()])
    return fc.synthetic_view(
        load_points(CMU / f"{CLIP}.bvh"), rng, fc.DetectorErrorModel.perfect(), fc.RANDOM_CAMERA, seconds=2.0
    )


@pytest.fixture(scope="module")
def perfect_run() -> dict[str, object]:
    return fs.simulate(
        CMU, clips=[CLIP], seconds=3.0, settings=("calibrated",), model=fc.DetectorErrorModel.perfect()
    )


def test_the_simulated_take_sees_the_mocap_through_the_views_camera(perfect_view: fc.SyntheticView) -> None:
    take, view, recording = fs.simulated_take(perfect_view, CLIP)
    assert len(recording.times) >= round(2.0 * perfect_view.fps) - 1
    camera = take.cameras[fs.INPUT_VIEW]
    landmarks = [fs.MEDIAPIPE_33.index(landmark) for _, landmark in POINTS.values()]
    seen = recording.confidence[:, landmarks] > 0.0
    pixels = camera.project(take.truth)
    assert np.abs(pixels - recording.image_xy[:, landmarks])[seen].max() < 1e-6
    # Without detector error the raw 3D is the truth's, hip-centred, in the camera's axes.
    truth = camera.to_camera(take.truth)
    hips = [list(POINTS).index(p) for p in ("l_hip", "r_hip")]
    truth -= truth[:, hips].mean(axis=1, keepdims=True)
    assert np.abs(view.raw_positions - truth).max() < 1e-9
    # The side cameras see the subject from its distance and height, a quarter turn round it.
    centre = take.truth[:, hips].mean(axis=(0, 1))
    towards = (centre - camera.centre)[:2]
    for name in ("side+90", "side-90"):
        side = take.cameras[name]
        side_towards = (centre - side.centre)[:2]
        assert side_towards @ towards == pytest.approx(0.0, abs=1e-9)
        assert np.linalg.norm(side_towards) == pytest.approx(np.linalg.norm(towards))
        assert side.centre[2] == pytest.approx(camera.centre[2])
        x, y = side.project(centre)
        assert 0.0 <= x <= side.size[0] and 0.0 <= y <= side.size[1]


def test_perfect_detections_with_the_true_camera_are_captured_close_to_the_mocap(
    perfect_run: dict[str, object],
) -> None:
    (row,) = perfect_run["views"]
    scores = row["scores"]
    assert scores["floor"]["normal_error_deg"] < 1e-6
    assert abs(scores["floor"]["camera_height_error_m"]) < 1e-6
    raw, stage1, final = (scores["poses"][p] for p in ("raw", "stage1", "final"))
    assert raw["root_relative_mpjpe_mm"] < 1e-6
    assert abs(stage1["depth_bias"]) < 0.01
    assert stage1["e2d_px"][fs.INPUT_VIEW] < 5.0
    assert stage1["root_relative_mpjpe_mm"] < 30.0
    assert final["pnp_lab"] >= 0.98
    summary = perfect_run["summary"]["calibrated"]
    assert summary["meets_final_targets"]["views"] == 1
    assert summary["floor_normal_error_deg"]["median"] < 1e-6


def test_a_paired_run_against_itself_changes_nothing(perfect_run: dict[str, object]) -> None:
    lines = fs.format_paired_simulation(perfect_run, perfect_run).splitlines()
    for label in fs._MEASURE_LABELS.values():
        (row,) = [line for line in lines if line.startswith(f"  {label} ")]
        a, b, difference = (float(v) for v in row[len(label) + 2 :].split()[:3])
        assert a == b and difference == 0.0


def test_bad_requests_are_refused() -> None:
    with pytest.raises(ConfigError, match="settings"):
        fs.simulate(CMU, clips=[CLIP], settings=("sideways",))
    with pytest.raises(ConfigError, match="views per clip"):
        fs.simulate(CMU, clips=[CLIP], views_per_clip=0)
    with pytest.raises(FormatError, match="no clips 99_99"):
        fs.simulate(CMU, clips=["99_99"])


def test_the_command_prints_its_summary_and_refuses_a_bad_setting() -> None:
    runner = CliRunner()
    args = ["eval", "simulated", "--mocap", str(CMU), "--clips", CLIP, "--seconds", "2", "--settings"]
    result = runner.invoke(app, [*args, "calibrated"])
    assert result.exit_code == 0, result.output
    assert "simulated footage: 1 clips x 1 views" in result.output
    assert "final - Stage I, input-view e_2D (px)" in result.output
    refused = runner.invoke(app, [*args, "sideways"])
    assert refused.exit_code == 2
    assert "simulated footage settings are default, intrinsics, calibrated" in refused.output
