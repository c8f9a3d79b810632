"""Capture a take to USD skeletal animation, with its JSON report.

    python examples/capture_to_usd.py [SOURCE] [--out FOLDER] [--frames N]

SOURCE is a video, an image folder or a recorded keypoint file (default: the shipped sample,
real CMU mocap seen by a virtual camera). Writes FOLDER/take.usda and FOLDER/report.json and
prints the capture's plausibility figures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from physcap.capture import CaptureOptions, capture

SAMPLE = Path(__file__).resolve().parents[1] / "assets" / "samples" / "cmu_09_12_keypoints.npz"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", nargs="?", type=Path, default=SAMPLE)
    parser.add_argument("--out", type=Path, default=Path("out"))
    parser.add_argument("--frames", type=int, help="end the take after this many frames")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    options = CaptureOptions(
        exports=(args.out / "take.usda",), report=args.out / "report.json", max_frames=args.frames
    )
    result = capture(str(args.source), options)
    stage1, final = (result.report["plausibility"][key] for key in ("stage1", "final"))
    print(f"{result.report['physics']['frames']} frames -> {', '.join(str(p) for p in result.written)}")
    print(
        f"PNP {stage1['pnp']:.1%} -> {final['pnp']:.1%}, foot skating "
        f"{stage1['foot_skating_m_per_s']:.3f} -> {final['foot_skating_m_per_s']:.3f} m/s"
    )


if __name__ == "__main__":
    main()
