"""Simulated-footage benchmark: the whole capture on CMU mocap seen by random cameras through
MediaPipe-like detections, scored as a calibrated real take is (``physcap eval simulated``).

    PYTHONPATH=. python benchmarks/simulated_footage.py [--split development|validation|all]
        [--settings default,intrinsics,calibrated] [-j 2] [--set SECTION.FIELD=VALUE]
        [--compare-set SECTION.FIELD=VALUE] [--json]

Default mocap: ../shared/data/mocap/cmu. Prints, per setting, the median, 90th percentile and
worst over the views of the floor and camera height errors, Stage I's depth bias and its
root-relative error against the raw 3D's, the final pose's change against Stage I's (input-view
and side-view e_2D, PA- and root-relative MPJPE), PNP against the true floor and the largest
root step; with --compare-set, settings B against A on the same views.
"""

from __future__ import annotations

import sys
from pathlib import Path

from physcap.cli import app

MOCAP = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "cmu"

if __name__ == "__main__":
    given = sys.argv[1:]
    defaults = [] if "--mocap" in given else ["--mocap", str(MOCAP)]
    app(["eval", "simulated", *defaults, *given])
