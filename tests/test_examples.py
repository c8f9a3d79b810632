"""The three scripts in examples/ run as a user would run them, and do what they say."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest
from physcap.retarget.batch import read_clip
from shared_paths import CMU

from physcap import exporters

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
pytestmark = pytest.mark.slow


def example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_capture_to_usd_writes_the_take_and_its_report(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    example("capture_to_usd").main(["--out", str(tmp_path), "--frames", "45"])
    clip = exporters.load(tmp_path / "take.usda")
    assert clip.n_frames == 45 and (tmp_path / "report.json").is_file()
    assert "-> 100.0%" in capsys.readouterr().out  # the final pose's PNP on the sample


def test_stream_to_vmc_delivers_root_and_bones_every_frame() -> None:
    frames = 20
    received = example("stream_to_vmc").main(["--frames", str(frames)])
    # Local UDP may still lose a datagram; the receiver must get nearly every frame's bundle.
    assert received["/VMC/Ext/Root/Pos"] >= 0.9 * frames
    assert received["/VMC/Ext/Bone/Pos"] >= 0.9 * frames * 20  # the character's 20 bones
    assert received["/VMC/Ext/OK"] >= 0.9 * frames


def test_batch_retarget_goes_past_a_bad_clip(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    sources = tmp_path / "clips"
    sources.mkdir()
    for name in ("02_01", "16_15"):
        (sources / f"{name}.bvh").symlink_to(CMU / f"{name}.bvh")
    (sources / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n")
    results = example("batch_retarget").main([str(sources), "--out", str(tmp_path / "out"), "-j", "2"])
    assert [r.source.name for r in results if r.error is not None] == ["broken.bvh"]
    for name in ("02_01", "16_15"):
        written = exporters.load(tmp_path / "out" / f"{name}.bvh")
        assert written.n_frames == read_clip(CMU / f"{name}.bvh").n_frames
    assert "retargeted 2 of 3 clips" in capsys.readouterr().out
