"""Batch retargeting and the ``physcap retarget`` command."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from physcap.retarget.batch import Options, read_clip, retarget_files, summary
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import description_from_rig
from shared_paths import CMU
from typer.testing import CliRunner

from physcap import exporters
from physcap.cli import app
from physcap.errors import RetargetError


@pytest.fixture()
def rig_file(tmp_path: Path) -> Path:
    path = tmp_path / "mixamo_rig.json"
    path.write_text(json.dumps(description_from_rig(reference_rig("mixamo"), up="y", metres_per_unit=0.01)))
    return path


@pytest.mark.parametrize("jobs", [1, 2])
def test_batch_goes_on_past_a_bad_clip(tmp_path: Path, rig_file: Path, jobs: int) -> None:
    bad = tmp_path / "truncated.bvh"
    bad.write_text((CMU / "02_01.bvh").read_text()[:3000])
    sources = [CMU / "02_01.bvh", bad, CMU / "16_15.bvh"]
    options = Options(rig_file, tmp_path / "out", "bvh", "mixamo")
    results = retarget_files(sources, options, jobs=jobs)
    assert [r.error is None for r in results] == [True, False, True]
    assert results[1].error.startswith(f"{bad}: line 128: expected 'CHANNELS'")
    written = exporters.load(tmp_path / "out" / "02_01.bvh")
    assert written.n_frames == read_clip(CMU / "02_01.bvh").n_frames
    assert written.skeleton.names[: len(reference_rig("mixamo").names)] == reference_rig("mixamo").names
    assert "retargeted 2 of 3 clips" in summary(results) and "failed: " in summary(results)


def test_bad_rig_fails_before_any_clip(tmp_path: Path) -> None:
    rig = tmp_path / "cyclic.toml"
    rig.write_text(
        '[[joints]]\nname = "a"\nparent = "b"\noffset = [0, 1, 0]\n'
        '[[joints]]\nname = "b"\nparent = "a"\noffset = [0, 1, 0]\n'
    )
    with pytest.raises(RetargetError, match="no root"):
        retarget_files([CMU / "02_01.bvh"], Options(rig, tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_cli_reports_each_clip_and_a_summary(tmp_path: Path, rig_file: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(
        app,
        [
            "retarget",
            str(CMU / "02_01.bvh"),
            "--rig",
            str(rig_file),
            "--out",
            str(tmp_path / "out"),
            "--format",
            "usd",
            "-j",
            "1",
        ],
    )
    assert result.exit_code == 0 and "retargeted 1 of 1 clips" in result.output
    usd = exporters.load(tmp_path / "out" / "02_01.usda")
    assert usd.n_frames == 343 and usd.skeleton.names[0] == reference_rig("mixamo").names[0]
    bad = runner.invoke(
        app,
        [
            "retarget",
            str(CMU / "02_01.bvh"),
            "--rig",
            str(tmp_path / "none.toml"),
            "--out",
            str(tmp_path / "out"),
        ],
    )
    assert bad.exit_code == 2 and "cannot read rig" in bad.output
    wrong = runner.invoke(
        app,
        [
            "retarget",
            str(CMU / "02_01.bvh"),
            "--rig",
            str(rig_file),
            "--out",
            str(tmp_path / "out"),
            "--format",
            "abc",
        ],
    )
    assert wrong.exit_code == 2 and "output format must be one of" in wrong.output
