"""Retargeting many recorded clips onto one rig, in parallel processes.

Sources are clips in any format the exporters read: BVH (``Options.source_up`` and
``source_metres_per_unit`` give its convention; by default the up axis is found from the
body and units are centimetres; units only scale the source, which retargeting normalises by
leg length) or USD, glTF and
our JSON (``exporters.load``), including the capture command's outputs (the physics skeleton).
Each source's rig is its own skeleton, mapped with ``Options.source_map`` or by
``suggest_mapping``. A clip that fails is reported with its error; the others go on.

Onto a glTF/GLB rig written as glTF, or a USD rig written as USD (``exporters.keeps_rig``), the
output is a copy of the rig's file (its meshes, skins, materials and textures, rest pose and
bind matrices untouched) with the new animation on its own joints; a glTF/GLB, USD or FBX rig
written in another of those formats carries its meshes, skin and base colour materials across;
BVH and JSON outputs hold the rig's skeleton.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from physcap.exporters import fbx

from physcap import exporters
from physcap.errors import ConfigError, FormatError, PhyscapError
from physcap.geometry import forward_kinematics, quat_to_matrix
from physcap.records import Clip

from .mapping import JointMap, load_mapping, preset, suggest_mapping
from .rig import Rig, load_rig, rig_from_skeleton
from .solve import Binding, Retargeter, bind

SUFFIXES: dict[str, str] = {"usd": ".usda", "bvh": ".bvh", "json": ".json", "gltf": ".glb", "fbx": ".fbx"}


@dataclass(frozen=True)
class Options:
    """One batch's settings (picklable: each worker process gets a copy)."""

    rig: Path
    out_dir: Path
    format: str = "bvh"
    rig_map: str | None = None  # preset name or map file; None: suggested
    source_map: str | None = None
    rig_up: str = "y"
    rig_metres_per_unit: float = 0.01
    source_up: str = "auto"
    source_metres_per_unit: float = 0.01
    fbx_target: str = "unity"  # FBX output's axes and units: exporters.fbx.TARGETS

    def __post_init__(self) -> None:
        if self.format not in SUFFIXES:
            raise ConfigError(f"output format must be one of {', '.join(SUFFIXES)}, got {self.format!r}")
        if self.fbx_target not in fbx.TARGETS:
            raise ConfigError(f"FBX target must be one of {', '.join(fbx.TARGETS)}, got {self.fbx_target!r}")
        if Path(self.out_dir).exists() and not Path(self.out_dir).is_dir():
            raise ConfigError(f"--out {self.out_dir}: is a file; give a folder for the retargeted clips")


@dataclass(frozen=True)
class Result:
    """What happened to one source: ``output`` written, or ``error``."""

    source: Path
    output: Path | None
    frames: int
    fps: float
    seconds: float
    error: str | None = None


def _looks_z_up(clip: Clip) -> bool:
    """Whether a BVH clip read as Y-up is lying down: its pelvis-to-head direction points
    along our Y (the file's Z) rather than up."""
    rig = Rig(clip.skeleton)  # names are all the suggestion needs; the clip's skeleton is checked
    joint_map = suggest_mapping(rig)
    every = slice(None, None, max(1, clip.n_frames // 32))  # about 32 frames tell the body's up
    skeleton = clip.skeleton
    positions, _ = forward_kinematics(
        skeleton.parents, skeleton.offsets, clip.root_positions[every], quat_to_matrix(clip.rotations[every])
    )
    spine = np.median(
        positions[:, rig.names.index(joint_map.joints["head"])]
        - positions[:, rig.names.index(joint_map.joints["pelvis"])],
        axis=0,
    )
    return abs(spine[1]) > abs(spine[2])


def read_clip(path: Path, *, up: str = "auto", metres_per_unit: float = 0.01) -> Clip:
    """A clip from a BVH file (its up axis "y", "z" or "auto": from the body's own up, and
    its units) or from any file ``exporters.load`` reads."""
    path = Path(path)
    if path.suffix.lower() == ".bvh":
        from physcap.exporters import bvh

        try:
            text = path.read_text()
        except OSError as exc:
            raise FormatError(f"cannot read {path}: {exc.strerror}") from exc
        try:
            clip = bvh.loads(text, metres_per_unit=metres_per_unit, up="y" if up == "auto" else up)
            if up == "auto" and _looks_z_up(clip):
                clip = bvh.loads(text, metres_per_unit=metres_per_unit, up="z")
        except FormatError as exc:
            raise FormatError(f"{path}: {exc}") from exc
        return clip
    return exporters.load(path)


@lru_cache(maxsize=4)
def bound_rig(rig: Path, rig_map: str | None, up: str = "y", metres_per_unit: float = 0.01) -> Binding:
    """The target rig bound to its map (None: suggested from its names), once per process."""
    target = load_rig(rig, up=up, metres_per_unit=metres_per_unit)
    return bind(target, load_mapping(rig_map) if rig_map else suggest_mapping(target))


def _source_map(source: Rig, spec: str | None) -> JointMap:
    if spec:
        return load_mapping(spec)
    physics = preset("physcap")
    if set(physics.joints.values()) <= set(source.names):
        return physics
    return suggest_mapping(source)


def retarget_clip(clip: Clip, name: str, target: Binding, source_map: str | None = None) -> Clip:
    """``clip`` (its skeleton the source rig, called ``name``) moved onto the bound ``target``;
    the source's map from ``source_map`` (a preset or map file), else the physics skeleton's
    or one suggested from its joint names."""
    rig = rig_from_skeleton(clip.skeleton, name=name)
    return Retargeter(target, None, rig, _source_map(rig, source_map), fps=clip.fps or 30.0).retarget(clip)


def retarget_file(source: Path, options: Options) -> Result:
    """Retarget one source file onto the batch's rig and write it to ``options.out_dir``."""
    start = time.perf_counter()
    frames, fps = 0, 0.0
    try:
        target = bound_rig(options.rig, options.rig_map, options.rig_up, options.rig_metres_per_unit)
        clip = read_clip(source, up=options.source_up, metres_per_unit=options.source_metres_per_unit)
        frames, fps = clip.n_frames, clip.fps
        result = retarget_clip(clip, Path(source).stem, target, options.source_map)
        output = Path(options.out_dir) / (Path(source).stem + SUFFIXES[options.format])
        # Where the format can carry the rig's character, it does: the user's character moving.
        extra = exporters.rig_option(output, options.rig)
        if options.format == "fbx":
            extra["target"] = options.fbx_target
        exporters.save(result, output, **extra)
    except PhyscapError as error:
        return Result(Path(source), None, frames, fps, time.perf_counter() - start, str(error))
    return Result(Path(source), output, frames, fps, time.perf_counter() - start)


def retarget_files(
    sources: Sequence[Path],
    options: Options,
    *,
    jobs: int = 1,
    on_result: Callable[[Result], None] | None = None,
) -> list[Result]:
    """Retarget every source, ``jobs`` processes at a time (1: in this process); results in
    the order of ``sources``. ``on_result`` is called as each one finishes."""
    stems = [Path(s).stem for s in sources]
    clashes = sorted({s for s in stems if stems.count(s) > 1})
    if clashes:
        raise ConfigError(f"sources would overwrite each other's output: {', '.join(clashes)}")
    # A bad rig or map fails the batch at once. Forked workers inherit what this builds (the
    # bound target rig, the physics character's bone directions): made once, not once per process.
    bound_rig(options.rig, options.rig_map, options.rig_up, options.rig_metres_per_unit)
    try:
        Path(options.out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {options.out_dir}: cannot create the folder ({exc.strerror})") from exc
    results: dict[int, Result] = {}

    def finish(k: int, outcome: Callable[[], Result]) -> None:
        # The batch boundary: even an unexpected error in one clip is reported, not fatal.
        try:
            results[k] = outcome()
        except Exception as error:  # noqa: BLE001
            results[k] = Result(
                Path(sources[k]), None, 0, 0.0, 0.0, f"internal error: {type(error).__name__}: {error}"
            )
        if on_result:
            on_result(results[k])

    if jobs <= 1:
        for k, source in enumerate(sources):
            finish(k, lambda source=source: retarget_file(Path(source), options))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(retarget_file, Path(s), options): k for k, s in enumerate(sources)}
            for future in as_completed(futures):
                finish(futures[future], future.result)
    return [results[k] for k in range(len(sources))]


def retarget_with_progress(sources: Sequence[Path], options: Options, *, jobs: int = 1) -> list[Result]:
    """``retarget_files`` with a rich progress bar on the terminal (for the CLI)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (
        TextColumn("retarget"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[last]}"),
    )
    with Progress(*columns, transient=False) as progress:
        task = progress.add_task("retarget", total=len(sources), last="")

        def advance(result: Result) -> None:
            mark = "ok" if result.error is None else "FAILED"
            progress.update(task, advance=1, last=f"{result.source.name} {mark}")

        return retarget_files(sources, options, jobs=jobs, on_result=advance)


def summary(results: Sequence[Result]) -> str:
    """A few lines: how many clips were written, each failure with its reason."""
    done = [r for r in results if r.error is None]
    failed = [r for r in results if r.error is not None]
    frames = sum(r.frames for r in done)
    seconds = sum(r.seconds for r in done)
    lines = [f"retargeted {len(done)} of {len(results)} clips ({frames} frames, {seconds:.2f} s of work)"]
    lines += [f"  failed: {r.source}: {r.error}" for r in failed]
    return "\n".join(lines)
