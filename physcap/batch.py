"""Many takes at once: each captured (a video or recorded keypoints) or retargeted (an animation
file) onto one or several rigs, on this machine's processes or on a Ray cluster.

A take is one input file. Its outputs go to ``OUT/<take>/``: ``<take>.<ext>`` per format (the
capture's physics skeleton; none for an animation input), ``<rig>/<take>.<ext>`` per rig and
format, ``capture.json`` (the capture's report) and ``report.json``, written last: the take's
status, the content hash of its input and settings (``take_hash``) and every output's SHA-256.
A take whose ``report.json`` says it succeeded with the same hash, and whose outputs are there
unchanged, is skipped. A take that fails is reported with its error and the others go on;
``retry`` runs failed takes again. The engines (``LocalEngine``: a process pool; ``RayEngine``:
Ray tasks) run the same ``run_take``, so their outputs are the same bytes.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import json
import os
import signal
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from physcap import exporters

from . import __version__
from .body import DEFAULT_MASS
from .errors import ConfigError, PhyscapError
from .files import write_atomic

CAPTURE_SUFFIXES = frozenset({".npz", ".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v"})
ANIMATION_SUFFIXES = frozenset({".bvh", ".json", ".fbx", ".gltf", ".glb", ".usda", ".usdc", ".usd"})
FORMAT_SUFFIXES: dict[str, str] = {"usd": ".usda", **{name: f".{name}" for name in exporters.EXPORTERS}}
REPORT = "report.json"
CAPTURE_REPORT = "capture.json"
SUMMARY = "summary.json"
# glibc gives each thread that allocates its own heap (arena), up to 8 per core, and a video
# take's decoder and CNN threads allocate whole frames: a worker's RSS rose 920 -> 1320 MB over
# its first three video takes before levelling off; with two arenas 940 -> 1000 MB over eight
# takes, and no slower. A worker is started with this unless the user's environment says otherwise.
MALLOC_ARENA_MAX = "MALLOC_ARENA_MAX"
WORKER_ENV = {MALLOC_ARENA_MAX: "2"}
RUNNING = ".running"  # in a take's folder while a worker is on it: which process (and host)
PROGRESS_INTERVAL_S = (
    0.5  # how often a capturing worker rewrites its frames into RUNNING, and the driver reads them
)
ENGINES = ("local", "ray")


@dataclass(frozen=True)
class RigTarget:
    """A rig to retarget onto: its file, joint map (preset or file; None: suggested) and, for a
    BVH rig, its up axis and metres per unit. Its outputs go to the folder named ``name``."""

    path: Path
    map: str | None = None
    up: str = "y"
    metres_per_unit: float = 0.01

    @property
    def name(self) -> str:
        return self.path.stem


@dataclass(frozen=True)
class Take:
    """One input and everything done with it (picklable: each worker gets a copy)."""

    name: str
    input: Path
    formats: tuple[str, ...] = ("usd",)
    rigs: tuple[RigTarget, ...] = ()
    height: float | None = None  # capture: m; None: measured
    mass: float = DEFAULT_MASS
    fov: float | None = None
    intrinsics: Path | None = None
    floor: str = "auto"  # auto, unknown or a T_world_camera file
    frames: int | None = None  # capture: end after this many frames
    duration: float | None = None  # capture: end after this many seconds of the source
    source_up: str = "auto"  # retarget: a BVH input's up axis (y, z, auto)
    source_units: float = 0.01  # retarget: a BVH input's metres per unit
    source_map: str | None = None

    @property
    def kind(self) -> str:
        return "capture" if self.input.suffix.lower() in CAPTURE_SUFFIXES else "retarget"

    def outputs(self, out: Path) -> list[Path]:
        """The animation files the take writes under ``out`` (a .gltf's .bin beside it)."""
        folder = out / self.name
        names = [Path(f"{self.name}{FORMAT_SUFFIXES[f]}") for f in self.formats]
        own = [folder / n for n in names] if self.kind == "capture" else []
        return own + [folder / rig.name / n for rig in self.rigs for n in names]


@dataclass
class TakeResult:
    """What became of a take: ``status`` ok, skipped (up to date) or failed (``error``)."""

    name: str
    input: str
    kind: str
    status: str
    seconds: float = 0.0
    frames: int = 0
    fps: float = 0.0
    plausibility: dict[str, object] | None = None  # the capture report's, Stage I and final
    error: str | None = None
    attempts: int = 0
    worker: dict[str, object] = field(default_factory=dict)  # pid, host, rss_mb after the take

    @property
    def ok(self) -> bool:
        return self.status != "failed"


# ---------------------------------------------------------------------------------------------
# Takes from the command line's paths, globs and manifests

_COLUMNS = {f.name for f in fields(Take)} | {"map", "rig", "format", "rig_up", "rig_units"}
_COLUMNS -= {"rigs", "formats"}


def takes_from_inputs(inputs: Sequence[str], defaults: Mapping[str, object]) -> list[Take]:
    """Takes from paths, globs, folders (their files with a known suffix) and manifests
    (``.csv``, or ``.json`` given as a manifest: ``manifest_takes``); ``defaults`` are the
    row values (``_COLUMNS``) of every take a row does not override."""
    takes: list[Take] = []
    for spec in inputs:
        path = Path(spec)
        if path.suffix.lower() == ".csv" or (path.suffix.lower() == ".json" and _is_manifest(path)):
            takes += manifest_takes(path, defaults)
            continue
        matches = sorted(glob.glob(spec)) if glob.has_magic(spec) else [spec]
        if not matches:
            raise ConfigError(f"{spec}: matches no file")
        for match in map(Path, matches):
            if match.is_dir():
                takes += [
                    take_from_row({"input": str(p)}, defaults, Path(), str(p))
                    for p in sorted(match.iterdir())
                    if p.suffix.lower() in CAPTURE_SUFFIXES | ANIMATION_SUFFIXES
                ]
            else:
                takes.append(take_from_row({"input": str(match)}, defaults, Path(), str(match)))
    names = [t.name for t in takes]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(
            f"takes would share an output folder: {', '.join(twice)} (give them names in a manifest)"
        )
    if not takes:
        raise ConfigError("no takes: give input files, globs, folders or a manifest")
    return takes


def _is_manifest(path: Path) -> bool:
    """A .json input is a manifest when it holds a list of rows (an animation holds an object)."""
    try:
        document = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(document, list) or (isinstance(document, dict) and "takes" in document)


def manifest_takes(path: Path, defaults: Mapping[str, object]) -> list[Take]:
    """The takes of a manifest: a CSV with a header row, or JSON (a list of objects, or
    ``{"takes": [...]}``), one take per row; relative paths are relative to the manifest.
    Every bad row is named, each on its line of the one error."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"manifest {path}: cannot read it ({exc.strerror})") from exc
    if path.suffix.lower() == ".csv":
        rows = [
            {k: v for k, v in row.items() if v not in (None, "")} for row in csv.DictReader(text.splitlines())
        ]
        first = 2  # the header is line 1
    else:
        try:
            document = json.loads(text)
        except ValueError as exc:
            raise ConfigError(f"manifest {path}: not JSON ({exc})") from exc
        rows = document["takes"] if isinstance(document, dict) else document
        first = 1
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise ConfigError(f"manifest {path}: expected a list of objects, one per take")
    takes, errors = [], []
    for k, row in enumerate(rows):
        where = f"{path} row {k + first}"
        try:
            takes.append(take_from_row(row, defaults, path.parent, where))
        except ConfigError as exc:
            errors.append(str(exc))
    if errors:
        raise ConfigError("\n".join(errors))
    return takes


def _listed(value: object) -> list[str]:
    """A list cell: a JSON list, or text separated by ";" (an empty part stays: "mixamo;" is a
    map for the first rig and a suggested one for the second)."""
    if isinstance(value, list | tuple):
        return [str(v).strip() for v in value]
    return [part.strip() for part in str(value).split(";")] if str(value).strip() else []


def take_from_row(row: Mapping[str, object], defaults: Mapping[str, object], base: Path, where: str) -> Take:
    """One take from a row (the manifest's columns, ``_COLUMNS``) over ``defaults``; paths
    relative to ``base``; a bad value raises a ``ConfigError`` that starts with ``where``."""
    unknown = sorted(set(row) - _COLUMNS)
    if unknown:
        raise ConfigError(
            f"{where}: unknown column {', '.join(map(repr, unknown))} (known: {', '.join(sorted(_COLUMNS))})"
        )
    values = {**defaults, **row}

    def path(value: object) -> Path:
        # Absolute, as a worker on another node (another working folder) must find it.
        return (base / Path(value)).absolute()

    def number(key: str, kind: type = float) -> object:
        value = values.get(key)
        if value is None:
            return None
        try:
            return kind(value)
        except (TypeError, ValueError):
            raise ConfigError(
                f"{where}: {key}: expected a{'n integer' if kind is int else ' number'}, got {value!r}"
            ) from None

    def existing(key: str, value: object) -> Path:
        p = path(value)
        if not p.exists():
            raise ConfigError(f"{where}: {key}: {p} does not exist")
        return p

    if "input" not in values:
        raise ConfigError(f"{where}: no input")
    source = existing("input", values["input"])
    suffix = source.suffix.lower()
    if suffix not in CAPTURE_SUFFIXES | ANIMATION_SUFFIXES:
        raise ConfigError(
            f"{where}: input {source}: unknown kind {suffix!r} (capture: "
            f"{', '.join(sorted(CAPTURE_SUFFIXES))}; retarget: {', '.join(sorted(ANIMATION_SUFFIXES))})"
        )
    formats = tuple(_listed(values.get("format", "usd")))
    bad = [f for f in formats if f not in FORMAT_SUFFIXES]
    if bad or not formats:
        raise ConfigError(
            f"{where}: format {', '.join(bad) or '(none)'}: expected some of {', '.join(FORMAT_SUFFIXES)}"
        )
    rig_files = [existing("rig", r) for r in _listed(values.get("rig", ""))]
    maps = _listed(values.get("map", ""))
    if len(maps) not in (0, 1, len(rig_files)) or (maps and not rig_files):
        raise ConfigError(
            f"{where}: map: give one map, or one per rig ({len(rig_files)} rigs), got {len(maps)}"
        )
    maps = maps * len(rig_files) if len(maps) == 1 else maps or [None] * len(rig_files)
    maps = [_map_spec(m, path) for m in maps]
    up, units = str(values.get("rig_up", "y")), number("rig_units") or 0.01
    rigs = tuple(RigTarget(f, m, up, units) for f, m in zip(rig_files, maps, strict=True))
    rig_names = [r.name for r in rigs]
    if len(set(rig_names)) < len(rig_names):
        raise ConfigError(f"{where}: two rigs named alike would share a folder: {', '.join(rig_names)}")
    frames = number("frames", int)
    if frames is not None and frames < 1:
        raise ConfigError(f"{where}: frames: expected at least 1, got {frames}")
    take = Take(
        name=str(values.get("name") or source.stem),
        input=source,
        formats=formats,
        rigs=rigs,
        height=number("height"),
        mass=number("mass") or DEFAULT_MASS,
        fov=number("fov"),
        intrinsics=existing("intrinsics", values["intrinsics"]) if values.get("intrinsics") else None,
        floor=str(values.get("floor") or "auto"),
        frames=frames,
        duration=number("duration"),
        source_up=str(values.get("source_up", "auto")),
        source_units=number("source_units") or 0.01,
        source_map=_map_spec(values.get("source_map"), path),
    )
    if take.floor not in ("auto", "unknown"):
        take = replace(take, floor=str(existing("floor", take.floor)))
    if take.kind == "retarget" and not rigs:
        raise ConfigError(f"{where}: input {source} is an animation: give a rig to retarget it onto")
    if "/" in take.name or take.name in ("", ".", ".."):
        raise ConfigError(f"{where}: name {take.name!r} is no folder name")
    clash = {REPORT, CAPTURE_REPORT} & {p.name for p in take.outputs(Path())}
    if clash:
        raise ConfigError(
            f"{where}: take {take.name!r} would write {', '.join(clash)} over its report: rename it"
        )
    try:
        _check_take(take)
    except PhyscapError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return take


def _map_spec(spec: object, path: Callable[[object], Path]) -> str | None:
    """A map cell: None (suggested), a map file (made absolute) or a preset's name."""
    if not spec:
        return None
    return str(path(spec)) if path(spec).is_file() else str(spec)


def _check_take(take: Take) -> None:
    """The checks a take's worker would make first, before any worker starts."""
    if take.kind == "capture":
        from .body import BodyDimensions
        from .character import Character

        if take.height is not None:
            BodyDimensions.from_height(take.height)
        if take.mass != DEFAULT_MASS:
            Character(mass=take.mass)
        if take.fov is not None and take.intrinsics is not None:
            raise ConfigError("give fov or intrinsics, not both")
    for rig in take.rigs:
        _binding(rig)


def _binding(rig: RigTarget):
    from physcap.retarget.batch import bound_rig

    return bound_rig(rig.path, rig.map, rig.up, rig.metres_per_unit)


# ---------------------------------------------------------------------------------------------
# The content hash and the up-to-date check


def _file_digest(path: Path) -> str:
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def take_hash(take: Take) -> str:
    """SHA-256 of the input's bytes, of every file the take reads (rigs, maps, camera, floor)
    and of its settings and the toolkit's version: whatever changes the outputs."""

    def by_content(value: object) -> object:
        # Paths are absolute (``take_from_row``): a preset's or an option's name is no file.
        if isinstance(value, Path) or (
            isinstance(value, str) and os.path.isabs(value) and os.path.isfile(value)
        ):
            return {"file": Path(value).name, "sha256": _file_digest(Path(value))}
        if isinstance(value, dict):
            return {k: by_content(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [by_content(v) for v in value]
        return value

    settings = by_content(asdict(take))
    text = json.dumps({"physcap": __version__, "take": settings}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def up_to_date(take: Take, out: Path, digest: str) -> TakeResult | None:
    """The skipped result of a take already done with the same hash and outputs, else None."""
    try:
        report = json.loads((out / take.name / REPORT).read_text())
    except (OSError, ValueError):
        return None
    if report.get("status") != "ok" or report.get("take_hash") != digest:
        return None
    folder = out / take.name
    for relative, sha in report.get("outputs", {}).items():
        if not (folder / relative).is_file() or _file_digest(folder / relative) != sha:
            return None
    return TakeResult(
        take.name,
        str(take.input),
        take.kind,
        "skipped",
        0.0,
        report.get("frames", 0),
        report.get("fps", 0.0),
        report.get("plausibility"),
    )


# ---------------------------------------------------------------------------------------------
# One take, in a worker process

_worker_state: dict[str, object] = {}  # per process: the CNN once loaded, whether threads are set


def _one_thread_each() -> None:
    """torch and OpenCV on one thread in each worker: the workers are the parallelism."""
    if _worker_state.get("threads"):
        return
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    _worker_state["threads"] = True


def _detector():
    """The process's CNN, loaded on its first video and reset for each next one."""
    if "detector" not in _worker_state:
        from .detect import MediaPipePose

        _worker_state["detector"] = MediaPipePose()
    return _worker_state["detector"]


def _rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def run_take(take: Take, out: Path, digest: str) -> TakeResult:
    """Do one take and write its outputs and ``report.json`` under ``out/<take>``; any error is
    the take's result, never raised."""
    started = time.perf_counter()
    folder = out / take.name
    worker = {"pid": os.getpid(), "host": socket.gethostname()}
    result = TakeResult(take.name, str(take.input), take.kind, "failed", worker=worker)
    try:
        _one_thread_each()
        folder.mkdir(parents=True, exist_ok=True)
        (folder / REPORT).unlink(missing_ok=True)  # the old report is no longer this folder's
        write_atomic(folder / RUNNING, json.dumps(worker).encode())
        for rig in take.rigs:
            (folder / rig.name).mkdir(exist_ok=True)
        clip = (
            _capture(take, folder, result, _ProgressMark(folder / RUNNING, worker))
            if take.kind == "capture"
            else _read_source(take, result)
        )
        for rig in take.rigs:
            _retarget(clip, take, rig, folder)
        result.status = "ok"
    except PhyscapError as error:
        result.error = str(error)
    except Exception as error:  # noqa: BLE001 - the batch boundary: one take's bug is its own failure
        result.error = f"internal error: {type(error).__name__}: {error}"
    result.seconds = time.perf_counter() - started
    result.worker["rss_mb"] = round(_rss_mb(), 1)
    written = take.outputs(out)
    written += [p.with_suffix(".bin") for p in written if p.suffix == ".gltf"]
    try:
        outputs = {str(p.relative_to(folder)): _file_digest(p) for p in written} if result.ok else {}
    except OSError as error:
        outputs, result.status, result.error = {}, "failed", f"cannot read an output back: {error}"
    report = {
        "take": take.name,
        "input": str(take.input),
        "kind": take.kind,
        "take_hash": digest,
        "status": result.status,
        "error": result.error,
        "seconds": result.seconds,
        "frames": result.frames,
        "fps": result.fps,
        "plausibility": result.plausibility,
        "outputs": outputs,
        "worker": result.worker,
    }
    try:
        write_atomic(folder / REPORT, json.dumps(report, indent=1, allow_nan=False).encode())
        (folder / RUNNING).unlink(missing_ok=True)
    except (OSError, PhyscapError) as error:
        result.status, result.error = "failed", f"cannot write {folder / REPORT}: {error}"
    return result


class _ProgressMark:
    """The take's running mark (``RUNNING``), rewritten with the frames posed so far at most
    every ``PROGRESS_INTERVAL_S``: the driver reads it for the frames bar, on any engine whose
    workers share the output folder."""

    def __init__(self, path: Path, worker: dict[str, object]) -> None:
        self.path, self.worker, self._last = path, worker, time.monotonic()

    def __call__(self, done: int, _total: int | None) -> None:
        now = time.monotonic()
        if now - self._last >= PROGRESS_INTERVAL_S:
            self._last = now
            write_atomic(self.path, json.dumps({**self.worker, "frames": done}).encode())


def frames_running(folder: Path) -> int:
    """The frames a take's running mark says are posed (0 when there is none, or none yet)."""
    try:
        return int(json.loads((folder / RUNNING).read_text()).get("frames", 0))
    except (OSError, ValueError, AttributeError):  # not there (any more), or being replaced
        return 0


def _capture(take: Take, folder: Path, result: TakeResult, on_frame: Callable[[int, int | None], None]):
    from .capture import CaptureOptions, capture

    floor: str | Path = take.floor if take.floor in ("auto", "unknown") else Path(take.floor)
    options = CaptureOptions(
        exports=tuple(p for p in take.outputs(folder.parent) if p.parent == folder),
        height=take.height,
        mass=take.mass,
        fov_deg=take.fov,
        intrinsics=take.intrinsics,
        floor=floor,
        report=folder / CAPTURE_REPORT,
        max_frames=take.frames,
        max_seconds=take.duration,
    )
    detector = None if take.input.suffix.lower() == ".npz" else _detector()
    captured = capture(str(take.input), options, on_frame, detector=detector)
    result.frames, result.fps = captured.clip.n_frames, float(captured.report["input"]["fps"])
    result.plausibility = captured.report["plausibility"]
    return captured.clip


def _read_source(take: Take, result: TakeResult):
    from physcap.retarget.batch import read_clip

    clip = read_clip(take.input, up=take.source_up, metres_per_unit=take.source_units)
    result.frames, result.fps = clip.n_frames, clip.fps
    return clip


def _retarget(clip, take: Take, rig: RigTarget, folder: Path) -> None:
    from physcap.retarget.batch import retarget_clip

    moved = retarget_clip(clip, take.name, _binding(rig), take.source_map)
    for fmt in take.formats:
        path = folder / rig.name / f"{take.name}{FORMAT_SUFFIXES[fmt]}"
        exporters.save(moved, path, **exporters.rig_option(path, rig.path))


# ---------------------------------------------------------------------------------------------
# Engines: submit takes, get results as they finish


def _lost(take: Take, why: str) -> TakeResult:
    return TakeResult(take.name, str(take.input), take.kind, "failed", error=why)


def _stop_on_sigterm() -> None:
    """A local worker that the pool stops (because another one died) leaves its take unmarked,
    so that the take is given to the next pool rather than counted as lost."""

    def stop(_number: int, _frame: object) -> None:
        current = _worker_state.get("running")
        if current is not None:
            Path(current).unlink(missing_ok=True)
        os._exit(143)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle


def _run_local(take: Take, out: Path, digest: str) -> TakeResult:
    _worker_state["running"] = str(out / take.name / RUNNING)
    try:
        return run_take(take, out, digest)
    finally:
        _worker_state["running"] = None


class LocalEngine:
    """A pool of ``jobs`` processes on this machine (forked from a server that has imported
    the toolkit once). A worker that dies loses its own take only: the pool breaks, and the
    takes the other workers were on, or that were waiting, go to a new pool."""

    def __init__(self, jobs: int) -> None:
        import multiprocessing
        from multiprocessing import forkserver

        self.jobs = jobs
        self._context = multiprocessing.get_context("forkserver")
        self._context.set_forkserver_preload([__name__, "physcap.capture", "physcap.retarget.batch"])
        unset = {key: value for key, value in WORKER_ENV.items() if key not in os.environ}
        os.environ.update(unset)
        try:
            forkserver.ensure_running()  # the workers' environment is the server's, from now
        finally:
            for key in unset:
                os.environ.pop(key)
        self._pool = self._new_pool()
        self._futures: dict[Future, tuple[Take, Path, str]] = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.jobs, mp_context=self._context, initializer=_stop_on_sigterm)

    def submit(self, take: Take, out: Path, digest: str) -> None:
        (out / take.name / RUNNING).unlink(missing_ok=True)  # a dead batch's mark is no loss of this one
        self._futures[self._pool.submit(_run_local, take, out, digest)] = (take, out, digest)

    def next_result(self, timeout: float | None = None) -> tuple[Take, TakeResult] | None:
        """The next take settled, or None when none is within ``timeout`` seconds."""
        done, _ = wait(self._futures, timeout=timeout, return_when=FIRST_COMPLETED)
        if not done:
            return None
        future = next(iter(done))
        item = self._futures.pop(future)
        try:
            return item[0], future.result()
        except BrokenProcessPool:
            self._restart([item, *self._futures.values()])
            return self.next_result(timeout)
        except Exception as error:  # noqa: BLE001 - e.g. a take that cannot be sent to a worker
            return item[0], _lost(item[0], f"internal error: {type(error).__name__}: {error}")

    def _restart(self, unfinished: list[tuple[Take, Path, str]]) -> None:
        """After a worker died: the take marked running by it is lost, the others are submitted
        again to a new pool (the pool's stopping them unmarked theirs: ``_stop_on_sigterm``)."""
        self._pool.shutdown(wait=True)
        self._futures.clear()
        self._pool = self._new_pool()
        for item in unfinished:
            take, out, _ = item
            if (out / take.name / RUNNING).exists():
                self._futures[_settled(_lost(take, _DIED))] = item
            else:
                self.submit(*item)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


_DIED = "worker process died (killed, or out of memory) while on this take"


def _settled(result: TakeResult) -> Future:
    future: Future = Future()
    future.set_result(result)
    return future


class RayEngine:
    """Ray tasks, one CPU each, on the cluster at ``address`` ("auto", "HOST:PORT") or on a
    local Ray started here with ``jobs`` CPUs (its logs under ``temp_dir``). Ray's own retries
    are off: a crashed worker's take is reported failed, and ``retry`` decides, as locally."""

    def __init__(self, jobs: int, address: str | None = None, temp_dir: Path | None = None) -> None:
        try:
            import ray
        except ImportError as exc:
            raise ConfigError("--engine ray needs Ray: pip install 'physcap[ray]'") from exc
        self._ray = ray
        env = {key: os.environ.get(key, value) for key, value in WORKER_ENV.items()}
        kwargs = {"log_to_driver": False, "include_dashboard": False, "runtime_env": {"env_vars": env}}
        if address is None:
            kwargs |= {
                "num_cpus": jobs,
                "_temp_dir": None if temp_dir is None else str(Path(temp_dir).resolve()),
            }
        try:
            ray.init(address=address, **kwargs)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise ConfigError(f"--address {address}: cannot connect to a Ray cluster ({exc})") from exc
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_take)
        self._refs: dict[object, Take] = {}

    def submit(self, take: Take, out: Path, digest: str) -> None:
        self._refs[self._remote.remote(take, out, digest)] = take

    def next_result(self, timeout: float | None = None) -> tuple[Take, TakeResult] | None:
        """The next take settled, or None when none is within ``timeout`` seconds."""
        ready, _ = self._ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        if not ready:
            return None
        (ref,) = ready
        take = self._refs.pop(ref)
        try:
            return take, self._ray.get(ref)
        except self._ray.exceptions.RayError as error:
            why = (
                _DIED
                if isinstance(error, self._ray.exceptions.WorkerCrashedError)
                else (f"ray: {type(error).__name__}: {str(error).splitlines()[0]}")
            )
            return take, _lost(take, why)

    def close(self) -> None:
        for ref in self._refs:
            self._ray.cancel(ref, force=True)
        self._ray.shutdown()


# ---------------------------------------------------------------------------------------------
# The batch


@dataclass(frozen=True)
class BatchOptions:
    """How to run a batch: the engine, its parallelism, retries, a Ray cluster's address and
    a local Ray's temporary folder; ``force`` redoes takes that are up to date."""

    out: Path
    engine: str = "local"
    jobs: int = 1
    retry: int = 0
    address: str | None = None
    temp_dir: Path | None = None
    force: bool = False

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ConfigError(f"--engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.jobs < 1 or self.retry < 0:
            raise ConfigError(
                f"-j must be at least 1 and --retry at least 0, got {self.jobs} and {self.retry}"
            )
        if (self.address is not None or self.temp_dir is not None) and self.engine != "ray":
            raise ConfigError("--address and --temp-dir need --engine ray")
        if self.address is not None and self.temp_dir is not None:
            raise ConfigError("--temp-dir is for a Ray started here; a cluster at --address has its own")
        if Path(self.out).exists() and not Path(self.out).is_dir():
            raise ConfigError(f"--out {self.out}: is a file; give a folder")


def run_batch(
    takes: Sequence[Take],
    options: BatchOptions,
    on_result: Callable[[TakeResult, int], None] | None = None,
    on_frames: Callable[[int], None] | None = None,
) -> list[TakeResult]:
    """Run every take not up to date, retrying failures ``options.retry`` times; results in the
    order of ``takes``, written to ``OUT/summary.json``. ``on_result(result, remaining)`` is
    called as each take is settled (skipped, done, or failed for the last time)."""
    out = Path(options.out).absolute()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the folder ({exc.strerror})") from exc
    results: dict[str, TakeResult] = {}
    todo: list[tuple[Take, str]] = []
    for take in takes:
        digest = take_hash(take)
        skipped = None if options.force else up_to_date(take, out, digest)
        if skipped is None:
            todo.append((take, digest))
        else:
            results[take.name] = skipped
            if on_result:
                on_result(skipped, len(takes) - len(results))
    if todo:
        engine = (
            LocalEngine(options.jobs)
            if options.engine == "local"
            else RayEngine(options.jobs, options.address, options.temp_dir)
        )
        try:
            _drive(engine, todo, out, options.retry, results, len(takes), on_result, on_frames)
        finally:
            engine.close()
    ordered = [results[t.name] for t in takes]
    write_atomic(out / SUMMARY, json.dumps(summary_json(ordered), indent=1, allow_nan=False).encode())
    return ordered


def _drive(
    engine,
    todo: list[tuple[Take, str]],
    out: Path,
    retry: int,
    results: dict[str, TakeResult],
    total: int,
    on_result: Callable[[TakeResult, int], None] | None,
    on_frames: Callable[[int], None] | None,
) -> None:
    digests = dict((t.name, d) for t, d in todo)
    attempts = {t.name: 1 for t, _ in todo}
    for take, digest in todo:
        engine.submit(take, out, digest)
    outstanding = len(todo)
    # Frames posed per take: the most its running mark has said (a mark is gone a moment before
    # its result comes), then the result's; back to 0 when a take starts again.
    frames = {t.name: 0 for t, _ in todo}
    while outstanding:
        settled = engine.next_result(None if on_frames is None else PROGRESS_INTERVAL_S)
        if settled is None:
            for name in frames.keys() - results.keys():
                frames[name] = max(frames[name], frames_running(out / name))
        else:
            take, result = settled
            result.attempts = attempts[take.name]
            if not result.ok and attempts[take.name] <= retry:
                attempts[take.name] += 1
                frames[take.name] = 0
                engine.submit(take, out, digests[take.name])
            else:
                outstanding -= 1
                frames[take.name] = result.frames if result.ok else 0
                results[take.name] = result
                if on_result:
                    on_result(result, total - len(results))
        if on_frames is not None:
            on_frames(sum(frames.values()))


def summary_json(results: Sequence[TakeResult]) -> dict[str, object]:
    """The batch's summary: counts, then each take's result."""
    counts = {status: sum(r.status == status for r in results) for status in ("ok", "skipped", "failed")}
    return {"takes": len(results), **counts, "results": [asdict(r) for r in results]}


def _metric(result: TakeResult, name: str, spec: str) -> str:
    value = (result.plausibility or {}).get("final", {}).get(name)
    return "" if value is None else format(value, spec)


def summary_table(results: Sequence[TakeResult]):
    """A rich table: per take its status, seconds, frames, the final pose's plausibility and
    the failure."""
    from rich.table import Table

    counts = summary_json(results)
    table = Table(
        title=f"{counts['ok']} done, {counts['skipped']} skipped (up to date), "
        f"{counts['failed']} failed of {len(results)} takes"
    )
    for column in (
        "take",
        "kind",
        "status",
        "tries",
        "s",
        "frames",
        "PNP",
        "skating m/s",
        "jitter m",
        "error",
    ):
        table.add_column(
            column, justify="right" if column in ("tries", "s", "frames") else "left", overflow="fold"
        )
    for r in results:
        table.add_row(
            r.name,
            r.kind,
            r.status,
            str(r.attempts or ""),
            f"{r.seconds:.1f}",
            str(r.frames),
            _metric(r, "pnp", ".1%"),
            _metric(r, "foot_skating_m_per_s", ".3f"),
            _metric(r, "jitter_m", ".4f"),
            r.error or "",
        )
    return table


def run_with_progress(takes: Sequence[Take], options: BatchOptions) -> list[TakeResult]:
    """``run_batch`` with one rich progress bar over the takes (rate, ETA, the last one settled),
    a line under it counting the frames posed (captures as they go, retargets when done) and
    their rate, and a line per failure as it happens."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[last]}"),
    )
    with Progress(*columns) as progress:
        task = progress.add_task("batch", total=len(takes), rate="", last="")
        frames_task = progress.add_task("frames", total=None, rate="", last="", visible=False)
        started, ran = time.perf_counter(), [0]

        def frames(done: int) -> None:
            rate = f"{done / max(time.perf_counter() - started, 1e-9):.1f} frames/s"
            progress.update(frames_task, completed=done, rate=rate, visible=done > 0)

        def settled(result: TakeResult, _remaining: int) -> None:
            ran[0] += result.status != "skipped"
            elapsed = time.perf_counter() - started
            rate = f"{60.0 * ran[0] / elapsed:.1f} takes/min" if ran[0] else ""
            progress.update(task, advance=1, rate=rate, last=f"{result.name} {result.status}")
            if result.status == "failed":
                progress.console.print(
                    f"failed: {result.name}: {result.error}", markup=False, highlight=False, soft_wrap=True
                )

        return run_batch(takes, options, settled, frames)
