"""Where the real data beside the repository lies (``../shared``), for tests and fixtures."""

from pathlib import Path

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
DATA = SHARED / "data"
CMU = DATA / "mocap" / "cmu"
