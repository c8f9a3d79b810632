"""Retarget a folder of recorded clips onto a rig, in parallel, and print the batch's summary.

    python examples/batch_retarget.py SOURCES_DIR [--rig RIG] [--out FOLDER] [--format bvh] [-j 2]

SOURCES_DIR holds BVH clips (or our JSON, USD or glTF clips). RIG is a BVH, USD or glTF file or
a rig description; without one, a Mixamo-named reference rig (Y up, centimetres) is written to
FOLDER/mixamo_rig.json and used, so the script runs as it is on a folder of CMU BVH files.
A clip that cannot be read is reported and the batch goes on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from physcap.retarget.batch import Options, Result, retarget_files, summary
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import description_from_rig


def main(argv: list[str] | None = None) -> list[Result]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sources", type=Path)
    parser.add_argument("--rig", type=Path)
    parser.add_argument("--out", type=Path, default=Path("out") / "retargeted")
    parser.add_argument("--format", default="bvh", help="bvh, usd, json, glb or fbx")
    parser.add_argument("-j", "--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    rig, rig_map = args.rig, None
    if rig is None:
        args.out.mkdir(parents=True, exist_ok=True)
        rig, rig_map = args.out / "mixamo_rig.json", "mixamo"
        description = description_from_rig(reference_rig("mixamo"), up="y", metres_per_unit=0.01)
        rig.write_text(json.dumps(description))
    sources = sorted(args.sources.glob("*.bvh"))
    results = retarget_files(sources, Options(rig, args.out, args.format, rig_map), jobs=args.jobs)
    print(summary(results))
    return results


if __name__ == "__main__":
    main()
