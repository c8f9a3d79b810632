"""The recorded-keypoint file (``.npz``): per-frame 2D and 3D keypoints, replayable without the CNN.

``docs/keypoint-format.md`` documents the layout for people writing it from other
detectors. It is a NumPy ``.npz`` archive of plain arrays only, read with
``allow_pickle=False``, so a file cannot run code. ``dumps``/``loads`` convert to and from
bytes (exact: float64 arrays are stored bit for bit); ``save`` writes atomically.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .arrays import FloatArray
from .camera import Intrinsics
from .conventions import keypoint_set
from .errors import ConfigError, FormatError
from .files import write_atomic
from .records import Frame, Keypoints, frozen_array

FORMAT = "physcap-keypoints"
VERSION = 1


@dataclass(frozen=True, slots=True)
class KeypointRecording:
    """F frames of K keypoints in the set ``convention``.

    ``times`` (F,) s; ``image_xy`` (F, K, 2) px; ``positions`` (F, K, 3) m, camera axes,
    root-relative when ``root_relative``; ``confidence`` (F, K) in [0, 1], all 0 in frames
    with no person; ``image_size`` (width, height); ``intrinsics`` when known.
    """

    convention: str
    times: FloatArray
    image_xy: FloatArray
    positions: FloatArray
    confidence: FloatArray
    image_size: tuple[int, int]
    fps: float
    root_relative: bool = True
    intrinsics: Intrinsics | None = None
    source: str = ""

    def __post_init__(self) -> None:
        n = len(keypoint_set(self.convention).names)
        times = frozen_array(self.times, (-1,), "times")
        if times.size == 0:
            raise FormatError("keypoint recording has no frames")
        if np.any(np.diff(times) <= 0.0):
            raise FormatError("keypoint recording: frame times must increase")
        f = times.size
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "image_xy", frozen_array(self.image_xy, (f, n, 2), "image_xy"))
        object.__setattr__(self, "positions", frozen_array(self.positions, (f, n, 3), "positions"))
        confidence = frozen_array(self.confidence, (f, n), "confidence")
        if np.any((confidence < 0.0) | (confidence > 1.0)):
            raise FormatError("keypoint recording: confidences must lie in [0, 1]")
        object.__setattr__(self, "confidence", confidence)
        width, height = (int(v) for v in self.image_size)
        if width <= 0 or height <= 0:
            raise FormatError(f"keypoint recording: bad image size {self.image_size}")
        object.__setattr__(self, "image_size", (width, height))
        if not (np.isfinite(self.fps) and self.fps > 0.0):
            raise FormatError(f"keypoint recording: frame rate must be positive, got {self.fps}")

    @property
    def n_frames(self) -> int:
        return self.times.size

    def __len__(self) -> int:
        return self.n_frames

    def frame(self, i: int) -> Keypoints:
        """Frame ``i`` as the record a detector would have given."""
        return Keypoints(
            float(self.times[i]),
            self.convention,
            self.image_xy[i],
            self.positions[i],
            self.confidence[i],
            self.image_size,
            self.root_relative,
        )

    def __iter__(self) -> Iterator[Keypoints]:
        return (self.frame(i) for i in range(self.n_frames))

    @classmethod
    def from_keypoints(
        cls,
        keypoints: Iterable[Keypoints],
        fps: float,
        intrinsics: Intrinsics | None = None,
        source: str = "",
    ) -> KeypointRecording:
        """A recording of detector records (one set, one image size)."""
        frames = list(keypoints)
        if not frames:
            raise FormatError("no frames to record")
        first = frames[0]
        for k in frames:
            if (k.convention, k.image_size, k.root_relative) != (
                first.convention,
                first.image_size,
                first.root_relative,
            ):
                raise FormatError(
                    f"t={k.t:.3f}s: keypoint set, image size or root flag differs from the first frame's"
                )
        return cls(
            first.convention,
            np.array([k.t for k in frames]),
            np.array([k.image_xy for k in frames]),
            np.array([k.positions for k in frames]),
            np.array([k.confidence for k in frames]),
            first.image_size,
            fps,
            first.root_relative,
            intrinsics,
            source,
        )


def dumps(recording: KeypointRecording) -> bytes:
    """The ``.npz`` bytes of a recording."""
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION),
        "convention": np.array(recording.convention),
        "names": np.array(keypoint_set(recording.convention).names),
        "times": recording.times,
        "image_xy": recording.image_xy,
        "positions": recording.positions,
        "confidence": recording.confidence,
        "image_size": np.array(recording.image_size, dtype=np.int64),
        "fps": np.array(recording.fps, dtype=np.float64),
        "root_relative": np.array(recording.root_relative),
        "source": np.array(recording.source),
    }
    k = recording.intrinsics
    if k is not None:
        arrays["intrinsics"] = np.array([k.fx, k.fy, k.cx, k.cy])
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def loads(data: bytes, name: str = "keypoint file") -> KeypointRecording:
    """A recording from ``.npz`` bytes; ``FormatError`` naming ``name`` when it is not one."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(f"{name}: not a keypoint file (.npz): {exc}") from exc
    if str(arrays.get("format", "")) != FORMAT:
        raise FormatError(f"{name}: not a {FORMAT} file")
    if int(arrays.get("version", -1)) != VERSION:
        raise FormatError(f"{name}: version {arrays.get('version')} is not supported (expected {VERSION})")
    missing = sorted(
        {
            "convention",
            "names",
            "times",
            "image_xy",
            "positions",
            "confidence",
            "image_size",
            "fps",
            "root_relative",
        }
        - arrays.keys()
    )
    if missing:
        raise FormatError(f"{name}: missing arrays {', '.join(missing)}")
    try:
        convention = str(arrays["convention"])
        if tuple(str(n) for n in arrays["names"]) != keypoint_set(convention).names:
            raise FormatError(f"keypoint names do not match the {convention!r} set in order")
        width, height = (int(v) for v in arrays["image_size"])
        intrinsics = None
        if "intrinsics" in arrays:
            fx, fy, cx, cy = (float(v) for v in arrays["intrinsics"])
            intrinsics = Intrinsics(fx, fy, cx, cy, width, height)
        return KeypointRecording(
            convention,
            arrays["times"],
            arrays["image_xy"],
            arrays["positions"],
            arrays["confidence"],
            (width, height),
            float(arrays["fps"]),
            bool(arrays["root_relative"]),
            intrinsics,
            str(arrays.get("source", "")),
        )
    except (FormatError, ConfigError, ValueError, TypeError) as exc:
        raise FormatError(f"{name}: {exc}") from exc


def save(recording: KeypointRecording, path: Path) -> None:
    """Write a recording to ``path`` atomically (nothing is left behind on failure)."""
    write_atomic(Path(path), dumps(recording))


def load(path: Path) -> KeypointRecording:
    """Read a recording from ``path``."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read {path}: {exc.strerror}") from exc
    return loads(data, str(path))


def record(
    frames: Iterable[Frame],
    detector: Callable[[Frame], Keypoints],
    fps: float,
    intrinsics: Intrinsics | None = None,
    source: str = "",
    on_frame: Callable[[Keypoints], None] | None = None,
) -> KeypointRecording:
    """Run ``detector`` on every frame; ``on_frame`` sees each result (e.g. for progress)."""
    results = []
    for frame in frames:
        keypoints = detector(frame)
        results.append(keypoints)
        if on_frame is not None:
            on_frame(keypoints)
    return KeypointRecording.from_keypoints(results, fps, intrinsics, source)
