"""A calibrated multi-camera take with 3D truth, laid out as Pose2Sim writes one.

    TAKE/
      Calib_*.toml          per camera: matrix (K), distortions (k1 k2 p1 p2), rotation
                            (Rodrigues) and translation, X_cam = R X_lab + t; lab Z up, metres
      videos/NAME.mp4       one synchronised video per camera (frame i is one instant in all)
      pose-3d/*.trc         the 3D markers, metres, one data row per video frame

A video is matched to its camera by the number in its name (``cam01.mp4`` is ``[cam_01]``).
Pose2Sim's .trc files are Y up while its calibration is Z up: a lab point is
``(x, y, z)_lab = (Z, X, Y)_trc`` (``TRC_TO_LAB``). ``load_take`` checks that the markers then
lie in front of every camera and inside its image, so a take in other axes is refused, not
scored wrongly.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .arrays import FloatArray
from .errors import FormatError

# Row i of the lab axes is the .trc axis it comes from: lab x = trc Z, lab y = trc X, lab z = trc Y.
TRC_TO_LAB = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# Share of marker projections that must land inside each camera's image for the axes to be taken as right.
MIN_SHARE_IN_VIEW = 0.9


@dataclass(frozen=True, slots=True)
class CalibratedCamera:
    """One camera of the take: ``X_cam = R X_lab + t`` (OpenCV axes), K (3, 3), distortion (4,)."""

    name: str
    matrix: FloatArray
    distortion: FloatArray
    rotation: FloatArray  # R (3, 3), lab -> camera
    translation: FloatArray  # t (3,)
    size: tuple[int, int]  # (width, height) of its video, pixels

    @property
    def T_lab_camera(self) -> FloatArray:
        """(4, 4) camera coordinates -> lab coordinates."""
        T = np.eye(4)
        T[:3, :3] = self.rotation.T
        T[:3, 3] = -self.rotation.T @ self.translation
        return T

    @property
    def centre(self) -> FloatArray:
        """The camera centre in the lab (3,)."""
        return -self.rotation.T @ self.translation

    def to_camera(self, lab: FloatArray) -> FloatArray:
        """Lab points (..., 3) in this camera's frame."""
        return np.asarray(lab) @ self.rotation.T + self.translation

    def project(self, lab: FloatArray) -> FloatArray:
        """Pixels (..., 2) of lab points (..., 3), lens distortion included (cv2.projectPoints)."""
        lab = np.asarray(lab, dtype=np.float64)
        rvec, _ = cv2.Rodrigues(self.rotation)
        pixels, _ = cv2.projectPoints(
            lab.reshape(-1, 1, 3), rvec, self.translation, self.matrix, self.distortion
        )
        return pixels.reshape(*lab.shape[:-1], 2)


@dataclass(frozen=True, slots=True)
class Take:
    """Cameras with their videos, and the markers' lab positions ``truth`` (F, M, 3) at ``fps``."""

    folder: Path
    cameras: dict[str, CalibratedCamera]
    videos: dict[str, Path]
    marker_names: tuple[str, ...]
    truth: FloatArray
    fps: float

    def marker(self, name: str) -> FloatArray:
        """(F, 3) lab positions of one marker."""
        try:
            return self.truth[:, self.marker_names.index(name)]
        except ValueError:
            raise FormatError(f"{self.folder}: the truth has no marker {name!r}") from None


def _camera_number(name: str) -> int | None:
    digits = re.findall(r"\d+", name)
    return int(digits[-1]) if digits else None


def read_calibration(path: Path, sizes: dict[int, tuple[int, int]]) -> dict[int, CalibratedCamera]:
    """Cameras of a Pose2Sim calibration TOML by their number; ``sizes`` gives each video's size
    (the file's ``size`` can differ from the video's by padding)."""
    try:
        sections = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise FormatError(f"{path}: not a readable calibration TOML ({exc})") from exc
    cameras = {}
    for key, section in sections.items():
        number = _camera_number(key)
        if not isinstance(section, dict) or "matrix" not in section or number is None:
            continue
        try:
            matrix = np.array(section["matrix"], dtype=np.float64).reshape(3, 3)
            distortion = np.array(section.get("distortions", [0, 0, 0, 0]), dtype=np.float64).ravel()
            rotation, _ = cv2.Rodrigues(np.array(section["rotation"], dtype=np.float64).reshape(3, 1))
            translation = np.array(section["translation"], dtype=np.float64).reshape(3)
        except (KeyError, ValueError, TypeError) as exc:
            raise FormatError(
                f"{path} [{key}]: expected matrix, distortions, rotation and translation ({exc})"
            ) from exc
        width, height = sizes.get(number, tuple(int(v) for v in section.get("size", (0, 0))))
        cameras[number] = CalibratedCamera(
            str(section.get("name", key)),
            matrix,
            distortion,
            rotation,
            translation,
            (int(width), int(height)),
        )
    return cameras


def read_trc(path: Path) -> tuple[tuple[str, ...], FloatArray, float]:
    """Marker names, positions (F, M, 3) in the file's own axes and units, and the data rate."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise FormatError(f"cannot read {path}: {exc.strerror}") from exc
    if len(lines) < 6:
        raise FormatError(f"{path}: too short for a .trc file (a 5-line header, then data)")
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=False))  # trailing tabs vary
    try:
        rate = float(header["DataRate"])
    except (KeyError, ValueError) as exc:
        raise FormatError(f"{path}: the header gives no DataRate") from exc
    names = tuple(n for n in lines[3].split("\t")[2:] if n.strip())
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    try:
        data = np.array([[float(v) for v in row[2 : 2 + 3 * len(names)]] for row in rows])
    except ValueError as exc:
        raise FormatError(f"{path}: a data row is not numeric ({exc})") from exc
    if data.ndim != 2 or data.shape[1] != 3 * len(names):
        raise FormatError(f"{path}: expected {3 * len(names)} coordinates per row for {len(names)} markers")
    return names, data.reshape(len(rows), len(names), 3), rate


def _video_size(path: Path) -> tuple[int, int]:
    capture = cv2.VideoCapture(str(path))
    try:
        size = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        capture.release()
    if min(size) <= 0:
        raise FormatError(f"{path}: cannot read the video's size")
    return size


def load_take(folder: Path, trc: str | None = None) -> Take:
    """The take in ``folder``; ``trc``: which .trc under pose-3d/ (default: the unfiltered one)."""
    folder = Path(folder)
    calibrations = sorted(folder.glob("Calib*.toml")) or sorted(folder.glob("*.toml"))
    videos = {p.stem: p for p in sorted((folder / "videos").glob("*.mp4"))}
    trcs = sorted((folder / "pose-3d").glob("*.trc"))
    if not calibrations or not videos or not trcs:
        raise FormatError(f"{folder}: expected a calibration .toml, videos/*.mp4 and pose-3d/*.trc")
    if trc is not None:
        trcs = [p for p in trcs if p.name == trc]
        if not trcs:
            raise FormatError(f"{folder}: no pose-3d/{trc}")
    trc_path = next((p for p in trcs if "filt" not in p.stem), trcs[0])
    numbers = {name: _camera_number(name) for name in videos}
    cameras_by_number = read_calibration(
        calibrations[0], {n: _video_size(videos[v]) for v, n in numbers.items() if n is not None}
    )
    unmatched = sorted(v for v, n in numbers.items() if n not in cameras_by_number)
    if unmatched:
        raise FormatError(
            f"{folder}: no camera in {calibrations[0].name} for the videos {', '.join(unmatched)}"
        )
    names, markers, rate = read_trc(trc_path)
    truth = markers @ TRC_TO_LAB.T
    cameras = {v: cameras_by_number[n] for v, n in numbers.items()}
    for video, camera in cameras.items():
        depth = camera.to_camera(truth)[..., 2]
        pixels = camera.project(truth)
        inside = (depth > 0.0) & np.all((pixels >= 0.0) & (pixels <= np.array(camera.size)), axis=-1)
        if inside.mean() < MIN_SHARE_IN_VIEW:
            raise FormatError(
                f"{trc_path.name}: only {inside.mean():.0%} of the markers project into {video}'s "
                "image: the .trc is not in Pose2Sim's axes (Y up) or not of this calibration"
            )
    return Take(folder, cameras, {v: videos[v] for v in cameras}, names, truth, rate)
