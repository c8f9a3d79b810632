"""Encoding speed of every exporter: 10 000 frames per file, budget 2 s each.

Run: ``PYTHONPATH=. python benchmarks/export_speed.py [--frames N] [--repeats R]``. Two clips: the
character's 20-joint skeleton (a seeded sweep through every joint's range) and the 38-joint CMU
skeleton (``../shared/data/mocap/cmu/02_01.bvh`` repeated). Prints, per format, the median
seconds of ``EXPORTERS[ext](clip)`` (encoding; ``save`` adds one file write), its ratio to the
budget and the file size; then FBX against its own target (issue 23: at most 2 s, or at most
twice the glTF writer's time in the same run) with the ratio of the two.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from physcap.exporters import EXPORTERS, bvh

from physcap.character import Character
from physcap.mocap import CMU_METRES_PER_UNIT
from physcap.records import Clip

BUDGET_S = 2.0
CMU_CLIP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap" / "cmu" / "02_01.bvh"


def motion(character: Character, n_frames: int, fps: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """A seeded walk-like sweep through every joint's range: times (F,) and configurations (F, 43)."""
    rng = np.random.default_rng(7)
    t = np.arange(n_frames) / fps
    phase = rng.uniform(0.0, 2.0 * np.pi, 37)
    mid = 0.5 * (character.q_lower[6:] + character.q_upper[6:])
    half = 0.4 * (character.q_upper[6:] - character.q_lower[6:])
    qs = np.tile(character.neutral_q(), (n_frames, 1))
    qs[:, 0] = 1.2 * t  # walking forward
    qs[:, 3] = 0.3 * np.sin(0.2 * t)  # slowly turning
    qs[:, 6:] = mid + half * np.sin(2.0 * np.pi * 0.8 * t[:, None] + phase)
    return t, qs


def cmu_clip(n_frames: int) -> Clip:
    """The real CMU walk, repeated up to ``n_frames`` at its own frame rate."""
    clip = bvh.loads(CMU_CLIP.read_text(), metres_per_unit=CMU_METRES_PER_UNIT)
    repeat = np.arange(n_frames) % clip.n_frames
    return Clip(
        clip.skeleton, np.arange(n_frames) / clip.fps, clip.root_positions[repeat], clip.rotations[repeat]
    )


FBX_GLTF_RATIO = 2.0


def report(label: str, clip: Clip, repeats: int) -> None:
    print(f"\n{label}: {clip.n_frames} frames, {len(clip.skeleton.names)} joints, median of {repeats} runs")
    medians: dict[str, float] = {}
    print(f"{'format':<8}{'median s':>10}{'/ 2 s budget':>14}{'size MB':>10}")
    for extension, encode in EXPORTERS.items():
        seconds = []
        for _ in range(repeats):
            start = time.perf_counter()
            data = encode(clip)
            seconds.append(time.perf_counter() - start)
        parts = data.values() if isinstance(data, dict) else [data]
        size = sum(len(p) for p in parts) / 1e6
        median = medians[extension] = float(np.median(seconds))
        print(f"{extension:<8}{median:>10.3f}{median / BUDGET_S:>14.2f}{size:>10.1f}")
    ratio = medians["fbx"] / medians["glb"]
    met = medians["fbx"] <= BUDGET_S or ratio <= FBX_GLTF_RATIO
    print(
        f"fbx {medians['fbx']:.3f} s, glb {medians['glb']:.3f} s: fbx/glb {ratio:.2f}"
        f" (target <= {BUDGET_S:.0f} s or <= {FBX_GLTF_RATIO:.0f}x): {'met' if met else 'NOT met'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    character = Character()
    report("character", character.clip(*motion(character, args.frames)), args.repeats)
    report("CMU 02_01", cmu_clip(args.frames), args.repeats)


if __name__ == "__main__":
    main()
