"""Real-footage benchmark: each calibrated view of a take as the input, scored against its 3D truth.

    PYTHONPATH=. python benchmarks/footage.py [TAKE] [--json] [--config FILE] [--set SECTION.FIELD=VALUE]

Default take: ../shared/data/footage/pose2sim_balancing (four cameras, one subject balancing).
Prints, per view and setting (defaults / the calibration's intrinsics / intrinsics and floor),
the floor and camera height errors, and for MediaPipe's own 3D, Stage I and the final pose
the depth bias, PA-, root-relative and global MPJPE, e_2D in every view, stance sole height,
PNP against the lab floor, the largest root step and the lag; then the acceptance checks of
the real-footage issue (``physcap.footage_eval.targets``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from physcap.footage_eval import evaluate_take, format_results
from physcap.settings import load_settings

TAKE = Path(__file__).resolve().parents[2] / "shared" / "data" / "footage" / "pose2sim_balancing"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("take", nargs="?", type=Path, default=TAKE)
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--config", type=Path, help="settings file (TOML, docs/settings.md)")
    parser.add_argument(
        "--set", dest="assignments", action="append", default=[], help="one setting, SECTION.FIELD=VALUE"
    )
    args = parser.parse_args()
    started = time.perf_counter()
    stages = load_settings(args.config, args.assignments)
    results = evaluate_take(args.take, log=None if args.json else print, stages=stages)
    print(json.dumps(results, indent=1) if args.json else format_results(results))
    if not args.json:
        print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
