"""Retargeting benchmark: identity, round trips through every preset rig, feet on real clips,
throughput and process scaling.

    .venv/bin/python benchmarks/retarget_speed.py [--quick]

Prints medians and ratios against the targets of issue #7.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from physcap.retarget import metrics
from physcap.retarget.batch import Options, read_clip, retarget_files
from physcap.retarget.mapping import PRESETS, preset, suggest_mapping
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import description_from_rig, load_rig, rig_from_character, rig_from_skeleton
from physcap.retarget.solve import Retargeter, bind, floor_height

from physcap.character import Character
from physcap.ik import fit_points
from physcap.metrics import foot_skating, non_penetration
from physcap.mocap import CMU_METRES_PER_UNIT, points_from_clip
from physcap.records import Clip

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap"
FEET_CLIPS = (
    "cmu/02_01",
    "cmu/02_03",
    "cmu/02_04",
    "cmu/03_01",
    "cmu/05_03",
    "cmu/09_01",
    "cmu/16_11",
    "cmu/16_17",
    "cmu/49_04",
    "cmu/127_04",
    "cmu/135_04",
    "other/fair1_jumping",
    "other/cmu_3dsmax_jumping_jacks_30fps",
    "other/rokoko_jesse_dance",
)
RIG_VARIANTS = (("t", "y", 0.0), ("a", "x", 90.0), ("down", "world", -90.0))


def cmu(name: str) -> Clip:
    return read_clip(DATA / f"{name}.bvh", metres_per_unit=CMU_METRES_PER_UNIT)


def identity(frames: int) -> None:
    char = Character()
    clip = cmu("cmu/02_01")
    points = points_from_clip(clip)
    qs, q = [], None
    for f in range(0, min(frames, clip.n_frames)):
        q = fit_points(char, {n: points.positions[f, i] for i, n in enumerate(points.names)}, q)
        qs.append(q)
    physics = char.clip(clip.times[: len(qs)], np.array(qs))
    retargeter = Retargeter(rig_from_character(char), preset("physcap"), plant_feet=False)
    out = retargeter.retarget(physics, floor=0.0)
    rotation_error = np.abs(np.sum(out.rotations * physics.rotations, axis=-1)) - 1.0
    position_error = np.abs(out.world_positions() - physics.world_positions()).max()
    print(
        f"identity ({len(qs)} frames of CMU 02_01 fitted to the character): max joint position error "
        f"{position_error:.2e} m, max |1-|<q_in,q_out>|| {np.abs(rotation_error).max():.2e}  [target <= 1e-6]"
    )


def round_trips() -> None:
    clip = cmu("cmu/02_01")
    source = rig_from_skeleton(clip.skeleton, name="cmu_02")
    source_map = suggest_mapping(source)
    print(
        "round trip CMU 02_01 -> preset rig -> CMU, bone direction error (deg), all bones x frames "
        "[target: median <= 2]"
    )
    for name in PRESETS:
        for pose, axes, yaw in RIG_VARIANTS:
            rig = reference_rig(name, pose=pose, axes=axes, scale=1.1, yaw_deg=yaw)
            there = Retargeter(rig, preset(name), source, source_map)
            out = there.retarget(clip)
            links, before = metrics.bone_directions(there.source, clip.world_positions())
            row = []
            for plant in (True, False):
                back = Retargeter(source, source_map, rig, preset(name), plant_feet=plant)
                _, after = metrics.bone_directions(
                    there.source, back.retarget(out, floor=0.0).world_positions()
                )
                row.append(metrics.angles_deg(before, after))
            worst = links[int(np.argmax(np.median(row[0], axis=0)))]
            print(
                f"  {name:10s} {pose:4s} axes={axes:5s}: median {np.median(row[0]):.3f}, p90 "
                f"{np.percentile(row[0], 90):.2f}, worst bone {worst} {np.median(row[0], axis=0).max():.2f}"
                f" | feet free on the way back: median {np.median(row[1]):.3f},"
                f" p90 {np.percentile(row[1], 90):.2f}"
            )


def feet(targets: dict[str, tuple]) -> None:
    print(
        "feet on real clips (skating m/s while in contact; PNP share of frames without a foot below the "
        "floor) [targets: skating ratio <= 1.2, PNP target >= source]"
    )
    for label, (rig, joint_map) in targets.items():
        ratios, pnp_ok, rows = [], 0, []
        for name in FEET_CLIPS:
            clip = read_clip(DATA / f"{name}.bvh", metres_per_unit=0.01)
            source = rig_from_skeleton(clip.skeleton, name=name)
            retargeter = Retargeter(rig, joint_map, source, suggest_mapping(source), fps=clip.fps)
            out = retargeter.retarget(clip)
            source_points = retargeter.source_points(clip)
            world_p, world_R = out.world_transforms()
            target_points = retargeter.target.points(world_R, world_p)
            # Source in units of its legs, target too: skating is compared per leg length.
            s_skate = foot_skating(source_points, out.contacts, clip.fps) / retargeter.source.leg_length
            t_skate = foot_skating(target_points, out.contacts, clip.fps) / retargeter.target.leg_length
            s_pnp = non_penetration(source_points[..., 2] - floor_height(source_points))
            t_pnp = non_penetration(target_points[..., 2])
            ratios.append(t_skate / s_skate if s_skate > 0 else 0.0)
            pnp_ok += t_pnp >= s_pnp
            rows.append(f"{Path(name).name}:{t_skate / max(s_skate, 1e-12):.2f}/{s_pnp:.3f}->{t_pnp:.3f}")
        print(
            f"  {label}: {len(FEET_CLIPS)} clips, skating ratio median {np.median(ratios):.3f} max "
            f"{np.max(ratios):.3f}; PNP no lower than the source in {pnp_ok}/{len(FEET_CLIPS)}"
        )
        print("    " + "  ".join(rows))


def throughput(rig_path: Path) -> None:
    rig = reference_rig("mixamo")
    rates, cpu_rates = [], []
    for name in FEET_CLIPS:
        clip = read_clip(DATA / f"{name}.bvh", metres_per_unit=0.01)
        source = rig_from_skeleton(clip.skeleton)
        retargeter = Retargeter(rig, preset("mixamo"), source, suggest_mapping(source), fps=clip.fps)
        retargeter.retarget(clip)
        runs, cpu_runs = [], []
        for _ in range(5):
            start, cpu_start = time.perf_counter(), time.process_time()
            retargeter.retarget(clip)
            runs.append(time.perf_counter() - start)
            cpu_runs.append(time.process_time() - cpu_start)
        rates.append(clip.n_frames / np.median(runs) / clip.fps)
        cpu_rates.append(clip.n_frames / np.median(cpu_runs) / clip.fps)
    # On a shared machine wall time includes waiting for a core; CPU time is the cost per core.
    print(
        f"solve throughput onto mixamo (one process, per clip): median {np.median(rates):.0f}x real time "
        f"(wall), {np.median(cpu_rates):.0f}x per CPU second; min {np.min(rates):.0f}x / "
        f"{np.min(cpu_rates):.0f}x  [target >= 100x per core]"
    )
    live = Retargeter(reference_rig("ue5", pose="a", axes="x"), preset("ue5"), fps=30.0)
    char = Character()
    frame = char.clip(np.zeros(1), char.neutral_q()[None])
    contacts = np.array([True, True, False, False])
    times = []
    for k in range(600):
        start = time.perf_counter()
        live.process_frame(frame.root_positions[0], frame.rotations[0], contacts ^ (k % 30 < 15))
        times.append(time.perf_counter() - start)
    print(
        f"process_frame physics -> ue5 (live): median {1e6 * np.median(times[100:]):.0f} us, p99 "
        f"{1e6 * np.percentile(times[100:], 99):.0f} us  [target well under 1000 us]"
    )
    sources = sorted((DATA / "cmu").glob("16_*.bvh"))
    bound = bind(rig, preset("mixamo"))
    cpu_start, frames = time.process_time(), 0
    for path in sources:  # the batch's work without the writing: read, bind the source, solve
        clip = read_clip(path, metres_per_unit=CMU_METRES_PER_UNIT)
        source = rig_from_skeleton(clip.skeleton)
        Retargeter(bound, None, source, suggest_mapping(source), fps=clip.fps).retarget(clip)
        frames += clip.n_frames
    read_solve = time.process_time() - cpu_start
    print(
        f"read + solve of {len(sources)} CMU clips, no writing: {read_solve:.2f} CPU s "
        f"({frames / read_solve / 120:.0f}x real time per core)"
    )
    with tempfile.TemporaryDirectory() as out:
        options = Options(rig_path, Path(out), "bvh", "mixamo", source_metres_per_unit=CMU_METRES_PER_UNIT)
        frames = sum(read_clip(s).n_frames for s in sources)
        walls, work, cpu = {}, {}, {}
        for jobs in (1, 2):
            start, cpu_start, children = time.perf_counter(), time.process_time(), _children_cpu()
            results = retarget_files(sources, options, jobs=jobs)
            walls[jobs] = time.perf_counter() - start
            cpu[jobs] = time.process_time() - cpu_start + _children_cpu() - children  # workers joined
            work[jobs] = sum(r.seconds for r in results)
            failed = [r for r in results if r.error]
            if failed:
                print(f"  {len(failed)} failed: {failed[0].error}")
    print(
        f"batch of {len(sources)} CMU clips ({frames} frames at 120 fps, read + solve + write BVH): "
        f"-j1 {walls[1]:.2f} s wall ({frames / walls[1] / 120:.0f}x real time), {cpu[1]:.2f} CPU s "
        f"({frames / cpu[1] / 120:.0f}x per core); -j2 {walls[2]:.2f} s wall, {cpu[2]:.2f} CPU s; speed-up "
        f"{walls[1] / walls[2]:.2f}x [target close to 2x]; time inside workers {work[1]:.2f} s vs "
        f"{work[2]:.2f} s; {len(os.sched_getaffinity(0))} cores, load average {os.getloadavg()[0]:.1f}"
    )


def _children_cpu() -> float:
    """CPU seconds used by this process's finished child processes (the batch's workers)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer identity frames")
    parser.add_argument("--only-throughput", action="store_true", help="only the speed measurements")
    args = parser.parse_args()
    if args.only_throughput:
        with tempfile.TemporaryDirectory() as folder:
            rig_path = Path(folder) / "mixamo_t.json"
            rig_path.write_text(json.dumps(description_from_rig(reference_rig("mixamo"))))
            throughput(rig_path)
        return
    identity(30 if args.quick else 120)
    round_trips()
    with tempfile.TemporaryDirectory() as folder:
        rig_path = Path(folder) / "mixamo_t.json"
        rig_path.write_text(json.dumps(description_from_rig(reference_rig("mixamo"))))
        fair1 = load_rig(DATA / "other" / "fair1_dab.bvh", up="z", metres_per_unit=0.04)
        rokoko = load_rig(DATA / "other" / "rokoko_jesse_dance.bvh", up="y", metres_per_unit=0.01)
        feet(
            {
                "mixamo T-pose (y axes)": (reference_rig("mixamo"), preset("mixamo")),
                "ue5 A-pose (x axes)": (reference_rig("ue5", pose="a", axes="x"), preset("ue5")),
                "smpl arms down": (reference_rig("smpl", pose="down", axes="world"), preset("smpl")),
                "AnimatedDrawings fair1 (real)": (fair1, suggest_mapping(fair1)),
                "Rokoko (real)": (rokoko, suggest_mapping(rokoko)),
            }
        )
        throughput(rig_path)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
