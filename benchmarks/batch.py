"""``physcap batch`` throughput and memory: the same takes on the local pool with -j 1 and
-j 2 and on a local Ray (2 CPUs, started in this process), in one run.

Prints per run the wall time (engine start-up included), takes per minute and the mean
seconds of a take of each kind, then the targets of the batch issue: -j 2 at least 1.7 times
-j 1, Ray within 15 % of the local pool; and each worker's RSS after every take it ran
(growth from its first take to its last: the detector and the rigs are loaded on the first).

    .venv/bin/python benchmarks/batch.py [--takes 20] [--video-frames 30] [--keypoint-frames 120]
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's physcap, whatever is installed

from physcap.retarget.reference import reference_rig  # noqa: E402
from physcap.retarget.rig import description_from_rig  # noqa: E402

from physcap.batch import BatchOptions, TakeResult, run_batch, takes_from_inputs  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
SAMPLE = ROOT / "assets" / "samples" / "cmu_09_12_keypoints.npz"
VIDEO = DATA / "video" / "pose2sim_balancing_cam01.mp4"
CLIPS = sorted((DATA / "mocap" / "cmu").glob("09_*.bvh"))
FAIR_RIG = DATA / "mocap" / "other" / "fair1_dab.bvh"


def manifest(folder: Path, n_takes: int, video_frames: int, keypoint_frames: int) -> Path:
    """``n_takes`` takes in turn: recorded keypoints captured, a CMU clip onto two rigs, the
    video captured (names of their own, so the same input is several takes)."""
    rig = folder / "mixamo.json"
    rig.write_text(json.dumps(description_from_rig(reference_rig("mixamo"), up="y", metres_per_unit=0.01)))
    rows = []
    for k in range(n_takes):
        kind = k % 3
        if kind == 0:
            rows.append(
                {
                    "input": str(SAMPLE),
                    "name": f"keypoints_{k:03d}",
                    "frames": keypoint_frames,
                    "format": "usda;bvh",
                }
            )
        elif kind == 1:
            clip = CLIPS[k % len(CLIPS)]
            rows.append(
                {
                    "input": str(clip),
                    "name": f"{clip.stem}_{k:03d}",
                    "rig": f"{rig};{FAIR_RIG}",
                    "map": "mixamo;",
                    "format": "usdc;glb",
                }
            )
        else:
            rows.append(
                {"input": str(VIDEO), "name": f"video_{k:03d}", "frames": video_frames, "format": "usda"}
            )
    path = folder / "takes.json"
    path.write_text(json.dumps(rows))
    return path


def run(
    takes, out: Path, engine: str, jobs: int, temp: Path
) -> tuple[float, list[float], list[TakeResult], list[TakeResult]]:
    """Wall seconds, when each take finished (from the start), the results in take order and
    in the order they finished."""
    finished: list[TakeResult] = []
    times: list[float] = []
    started = time.perf_counter()

    def settled(result: TakeResult, _left: int) -> None:
        finished.append(result)
        times.append(time.perf_counter() - started)

    results = run_batch(
        takes,
        BatchOptions(out, engine, jobs, temp_dir=temp if engine == "ray" else None, force=True),
        settled,
    )
    return time.perf_counter() - started, times, results, finished


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--takes", type=int, default=20)
    parser.add_argument("--video-frames", type=int, default=30)
    parser.add_argument("--keypoint-frames", type=int, default=120)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="physcap-batch-bench-") as tmp:
        folder = Path(tmp)
        # Ray's workers import this checkout too, and its token stays in the folder.
        os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))
        (folder / "ray_token").write_text(secrets.token_hex(32))
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(folder / "ray_token")
        takes = takes_from_inputs(
            [str(manifest(folder, args.takes, args.video_frames, args.keypoint_frames))], {}
        )
        print(
            f"{len(takes)} takes: keypoints ({args.keypoint_frames} frames), CMU clips onto two rigs, "
            f"{VIDEO.name} ({args.video_frames} frames)"
        )
        walls: dict[str, float] = {}
        steady: dict[str, float] = {}  # seconds a take once the engine has given its first result
        every: dict[str, list[TakeResult]] = {}
        for label, engine, jobs in (
            ("local -j 1", "local", 1),
            ("local -j 2", "local", 2),
            ("ray 2 CPUs", "ray", 2),
        ):
            wall, times, results, finished = run(
                takes, folder / label.replace(" ", "_"), engine, jobs, folder / "ray"
            )
            failed = [r for r in results if not r.ok]
            if failed:
                raise SystemExit(f"{label}: {failed[0].name} failed: {failed[0].error}")
            walls[label], every[label] = wall, finished
            steady[label] = (times[-1] - times[0]) / (len(times) - 1)
            per_kind = defaultdict(list)
            for r in results:
                per_kind[_kind(r)].append(r.seconds)
            kinds = ", ".join(f"{kind} {statistics.mean(s):.2f} s" for kind, s in sorted(per_kind.items()))
            print(
                f"{label}: {wall:.1f} s wall ({times[0]:.1f} s to the first take: engine start-up and "
                f"imports), {60 * len(takes) / wall:.1f} takes/min, {60 / steady[label]:.1f} takes/min after "
                "the first; "
                f"mean per take: {kinds}"
            )
        for name, measure in (("wall", walls), ("after the first take", steady)):
            speedup = measure["local -j 1"] / measure["local -j 2"]
            overhead = measure["ray 2 CPUs"] / measure["local -j 2"] - 1.0
            print(
                f"{name}: -j 2 / -j 1 speed-up {speedup:.2f}x (target >= 1.7x: "
                f"{'met' if speedup >= 1.7 else 'NOT met'}); Ray against the local pool (-j 2) "
                f"{overhead:+.1%} "
                f"(target within 15 %: {'met' if overhead <= 0.15 else 'NOT met'})"
            )
        for label, finished in every.items():
            by_worker: dict[object, list[TakeResult]] = defaultdict(list)
            for r in finished:
                by_worker[r.worker["pid"]].append(r)
            for pid, ran in by_worker.items():
                rss = [r.worker["rss_mb"] for r in ran]
                # Growth is counted once the worker has run a take of each kind (the CNN and the
                # video decoder come with the first video, the USD library with the first USD file).
                kinds = [_kind(r) for r in ran]
                warm = max(kinds.index(kind) for kind in set(kinds))
                growth = rss[-1] - rss[warm]
                print(
                    f"{label}: worker {pid}: {len(rss)} takes, RSS {' '.join(f'{v:.0f}' for v in rss)} MB; "
                    f"after its first take of each kind (take {warm + 1}) {rss[warm]:.0f} -> "
                    f"{rss[-1]:.0f} MB, "
                    f"{growth / max(len(rss) - 1 - warm, 1):+.1f} MB a take"
                )


def _kind(result: TakeResult) -> str:
    return result.name.split("_")[0] if result.kind == "capture" else "retarget"


if __name__ == "__main__":
    main()
