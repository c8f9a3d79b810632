"""The console command, driven as a user would."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pinocchio as pin

from physcap import __version__


def physcap(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "physcap", *args], capture_output=True, text=True, timeout=120)


def test_version_and_help() -> None:
    assert physcap("--version").stdout.strip() == f"physcap {__version__}"
    result = physcap("--help")
    assert result.returncode == 0 and "character" in result.stdout


def test_character_summary_and_urdf(tmp_path: Path) -> None:
    urdf = tmp_path / "humanoid.urdf"
    result = physcap("character", "--height", "1.62", "--mass", "58", "--urdf", str(urdf))
    assert result.returncode == 0, result.stderr
    assert "height 1.620 m, mass 58.0 kg" in result.stdout
    assert pin.buildModelFromUrdf(str(urdf)).nq == 43


def test_bad_options_fail_cleanly_and_write_nothing(tmp_path: Path) -> None:
    urdf = tmp_path / "humanoid.urdf"
    result = physcap("character", "--height", "7", "--urdf", str(urdf))
    assert result.returncode == 2 and "height must be between" in result.stderr
    assert not urdf.exists()
    result = physcap("character", "--urdf", str(tmp_path / "missing" / "x.urdf"))
    assert result.returncode == 2 and "does not exist" in result.stderr
    assert list(tmp_path.iterdir()) == []
