"""Frame sources: a video file, a folder of images or a webcam, each streaming ``Frame`` records.

Every source decodes one frame at a time (a video is never held in memory), stamps it with
the source's own time in seconds, and states what it knows up front: ``fps``, ``size``
(width, height) and ``frame_count`` (None when unknown, as for a webcam). Sources are
context managers; ``close()`` releases the file or device. A source that cannot deliver a
first frame raises at construction, so callers fail before writing anything.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from .errors import ConfigError, FormatError
from .records import Frame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_FOLDER_FPS = 30.0

# A source that cannot be read says so in its own one-line error; FFmpeg's and OpenCV's warnings
# about the same file or device ("moov atom not found", "can't open camera by index") only add
# lines nobody can act on. Levels the user set are kept.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET; read when FFmpeg is first used
if "OPENCV_LOG_LEVEL" not in os.environ:
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


class FrameSource(Protocol):
    """What the capture pipeline reads frames from: ``open_source``'s, or any object with
    these (``capture`` takes one in place of a path)."""

    fps: float
    size: tuple[int, int]
    frame_count: int | None

    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


class _Capture:
    """Shared OpenCV ``VideoCapture`` handling: the first frame is read at construction."""

    def __init__(self, capture: cv2.VideoCapture, name: str) -> None:
        self._capture = capture
        self._name = name
        ok, image = capture.read() if capture.isOpened() else (False, None)
        if not ok or image is None:
            capture.release()
            raise FormatError(f"{name}: cannot decode any frame (not a video OpenCV can read, or empty)")
        self._first: np.ndarray | None = image
        self.size = (int(image.shape[1]), int(image.shape[0]))

    def close(self) -> None:
        self._capture.release()

    def __enter__(self) -> _Capture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _images(self) -> Iterator[np.ndarray]:
        if self._first is None:
            raise ConfigError(f"{self._name}: a source can be iterated only once")
        image, self._first = self._first, None
        while image is not None:
            yield image
            ok, image = self._capture.read()
            if not ok:
                image = None


class VideoSource(_Capture):
    """A video file (any container and codec OpenCV's FFmpeg decodes, e.g. H.264, VP9)."""

    def __init__(self, path: Path) -> None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"{path}: no such video file")
        super().__init__(cv2.VideoCapture(str(path), cv2.CAP_FFMPEG), str(path))
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and fps > 0.0 else DEFAULT_FOLDER_FPS
        count = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_count: int | None = count if count > 0 else None

    def __iter__(self) -> Iterator[Frame]:
        """Frames stamped with their presentation time (index / fps where the file has none)."""
        last_t = -np.inf
        for index, image in enumerate(self._images()):
            # After a read, POS_MSEC is the decoded frame's own timestamp.
            t = self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if not np.isfinite(t) or t <= last_t:
                t = index / self.fps
            last_t = t
            yield Frame(t, index, image)


class WebcamSource(_Capture):
    """A live camera by device index; frames are stamped with the monotonic clock from the start."""

    def __init__(self, index: int = 0) -> None:
        try:
            super().__init__(cv2.VideoCapture(int(index)), f"webcam {index}")
        except FormatError:
            raise ConfigError(
                f"no webcam at index {index} (none connected, or it cannot be opened)"
            ) from None
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and fps > 0.0 else DEFAULT_FOLDER_FPS
        self.frame_count = None

    def __iter__(self) -> Iterator[Frame]:
        start = time.monotonic()
        for index, image in enumerate(self._images()):
            yield Frame(time.monotonic() - start, index, image)


def _natural_key(path: Path) -> list[object]:
    """Sort key putting frame2.png before frame10.png."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


class ImageFolderSource:
    """The images of a folder in natural name order, at a given frame rate."""

    def __init__(self, folder: Path, fps: float = DEFAULT_FOLDER_FPS) -> None:
        folder = Path(folder)
        if not folder.is_dir():
            raise ConfigError(f"{folder}: no such folder")
        if not (np.isfinite(fps) and fps > 0.0):
            raise ConfigError(f"frame rate must be positive, got {fps}")
        self.paths = sorted(
            (p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key
        )
        if not self.paths:
            raise FormatError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        first = self._read(self.paths[0])
        self.size = (int(first.shape[1]), int(first.shape[0]))
        self.fps = float(fps)
        self.frame_count: int | None = len(self.paths)

    @staticmethod
    def _read(path: Path) -> np.ndarray:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise FormatError(f"{path}: cannot decode the image")
        return image

    def __iter__(self) -> Iterator[Frame]:
        for index, path in enumerate(self.paths):
            image = self._read(path)
            if (image.shape[1], image.shape[0]) != self.size:
                raise FormatError(
                    f"{path}: image size {image.shape[1]}x{image.shape[0]} differs from the "
                    f"first image's {self.size[0]}x{self.size[1]}"
                )
            yield Frame(index / self.fps, index, image)

    def close(self) -> None:
        """Nothing to release (each image is opened and closed as it is read)."""

    def __enter__(self) -> ImageFolderSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_source(spec: str | Path, fps: float | None = None) -> VideoSource | ImageFolderSource | WebcamSource:
    """A source from a command-line spec: a video file, an image folder, or ``webcam:N``."""
    text = str(spec)
    if text.startswith("webcam:"):
        index = text.removeprefix("webcam:")
        if not index.isdigit():
            raise ConfigError(f"webcam spec must be webcam:N with N a device index, got {text!r}")
        return WebcamSource(int(index))
    path = Path(spec)
    if path.is_dir():
        return ImageFolderSource(path, DEFAULT_FOLDER_FPS if fps is None else fps)
    return VideoSource(path)
