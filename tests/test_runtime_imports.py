"""The live pipeline runs without the training and evaluation code: a capture of the shipped
sample in a process where importing any of those modules fails."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "assets" / "samples" / "cmu_09_12_keypoints.npz"
# Code that makes training data, trains or evaluates: none of it may be on the capture's path.
OFFLINE_MODULES = (
    "physcap.contact_data",
    "physcap.contact_training",
    "physcap.mocap",
    "physcap.floor_check",
    "physcap.physics_bench",
    "physcap.footage_eval",
    "physcap.footage_sim",
    "physcap.footage",
)
RUNTIME = f"""
import json, sys
for name in {OFFLINE_MODULES!r}:
    sys.modules[name] = None  # importing it now raises ImportError
from pathlib import Path
import physcap.cli, physcap.stream.transport, physcap.retarget.batch
from physcap.capture import CaptureOptions, capture
result = capture({str(SAMPLE)!r}, CaptureOptions(report=Path(sys.argv[1]), max_frames=15))
print(json.dumps(sorted(name for name in sys.modules if name in {OFFLINE_MODULES!r} and sys.modules[name])))
"""


def test_a_capture_imports_nothing_of_training_or_evaluation(tmp_path: Path) -> None:
    report = tmp_path / "report.json"
    result = subprocess.run(
        [sys.executable, "-c", RUNTIME, str(report)], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.splitlines()[-1]) == []
    assert json.loads(report.read_text())["input"]["frames"] == 15


def test_the_blocking_is_real() -> None:
    """The same blocking makes the training code fail to import, so the test above can fail."""
    code = "import sys; sys.modules['physcap.contact_data'] = None\nimport physcap.contact_training"
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert result.returncode != 0 and "import of physcap.contact_data halted" in result.stderr
