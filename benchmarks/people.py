"""Several people in view: the tracked capture's speed against the single-person one.

    .venv/bin/python benchmarks/people.py [--repeats N]

In one process, alternating (this machine's speed drifts by 10-20 % over a minute), on:
1. the lab video (one person in view): the default capture (the single-person detector, after
   its look at the first second) and ``--subject largest`` (everyone found and tracked);
2. the lab's cam01 and cam03 side by side (made here, each view at a quarter of its pixels):
   two people, tracked, ``--subject auto``.
Prints per run the end-to-end fps (frames posed per second, set-up out), the detect stage's
median ms and the default's look at the first second; then the medians and the tracked /
single-person ratio of each repeat.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from physcap.capture import CaptureOptions, capture
from physcap.sources import open_source

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
LAB_VIDEO = DATA / "video" / "pose2sim_balancing_cam01.mp4"
VIEWS = DATA / "footage" / "pose2sim_balancing" / "videos"


def side_by_side(left: Path, right: Path, out: Path, size: tuple[int, int] = (540, 960)) -> Path:
    """Two videos of the same length side by side, each resized to ``size``."""
    writer = None
    with open_source(str(left)) as a, open_source(str(right)) as b:
        for fa, fb in zip(a, b, strict=False):
            image = np.hstack([cv2.resize(f.image, size, interpolation=cv2.INTER_AREA) for f in (fa, fb)])
            if writer is None:
                shape = (image.shape[1], image.shape[0])
                writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), a.fps, shape)
            writer.write(image)
    writer.release()
    return out


def one_run(video: Path, subject: str, folder: Path) -> dict:
    report = capture(str(video), CaptureOptions(report=Path(folder) / "report.json", subject=subject)).report
    return {
        "fps": report["fps"],
        "detect_ms": report["stages_ms"]["detect"]["median_ms"],
        "look_s": report["people"]["look_s"],
        "detector": report["people"]["detector"],
        "people": report["people"]["people_seen"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        composite = side_by_side(VIEWS / "cam01.mp4", VIEWS / "cam03.mp4", Path(folder) / "two.mp4")
        runs = {
            ("lab video", "auto"): [],
            ("lab video", "largest"): [],
            ("two views", "auto"): [],
        }
        for repeat in range(args.repeats):
            for video_name, subject in runs:
                video = LAB_VIDEO if video_name == "lab video" else composite
                run = one_run(video, subject, Path(folder))
                runs[video_name, subject].append(run)
                look = "" if run["look_s"] is None else f", look {run['look_s']:.2f} s"
                print(  # noqa: T201
                    f"  {repeat + 1}: {video_name}, --subject {subject}: {run['fps']:.1f} fps, detect "
                    f"{run['detect_ms']:.1f} ms{look} ({run['detector']}; people seen: {run['people']})"
                )
    single = [run["fps"] for run in runs["lab video", "auto"]]
    print("\nmedians over the repeats:")  # noqa: T201
    for (video_name, subject), each in runs.items():
        fps = [run["fps"] for run in each]
        ratios = [f / s for f, s in zip(fps, single, strict=True)]
        print(  # noqa: T201
            f"  {video_name:<10} --subject {subject:<8} {np.median(fps):5.1f} fps, detect "
            f"{np.median([run['detect_ms'] for run in each]):5.1f} ms; to the single-person capture "
            f"of the same repeat: median {np.median(ratios):.2f} of {', '.join(f'{r:.2f}' for r in ratios)}"
        )


if __name__ == "__main__":
    main()
