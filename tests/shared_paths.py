"""Where the real data beside the repository lies (``../shared``), and how a CMU clip is read."""

from pathlib import Path

from physcap.exporters import bvh

from physcap.mocap import CMU_METRES_PER_UNIT
from physcap.records import Clip

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
DATA = SHARED / "data"
CMU = DATA / "mocap" / "cmu"


def load_cmu(path: Path) -> Clip:
    """A CMU BVH clip in our world frame (its lengths are CMU's ASF units)."""
    return bvh.loads(path.read_text(), metres_per_unit=CMU_METRES_PER_UNIT)
