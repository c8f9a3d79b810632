"""Preview of a capture: the input with the reprojected skeleton beside a side view of the
3D skeleton on the floor, and plots of contact states and ground reaction forces."""

from __future__ import annotations

import os
import tempfile
from io import BytesIO
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .arrays import FloatArray
from .character import Character
from .errors import ConfigError
from .files import write_atomic
from .records import CONTACT_NAMES

Image = NDArray[np.uint8]

_KINEMATIC_BGR = (0, 200, 255)
_PHYSICS_BGR = (255, 180, 0)
_CONTACT_BGR = (0, 0, 255)


class SkeletonPainter:
    """Draws the character's bones from point positions (P, 2) in pixels."""

    def __init__(self, character: Character) -> None:
        index = {name: i for i, name in enumerate(character.point_names)}
        self._bones = np.array([(index[a], index[b]) for a, b in character.bones])
        self._contacts = np.array([index[name] for name in CONTACT_NAMES])

    def draw(
        self,
        image: Image,
        pixels: FloatArray,
        colour: tuple[int, int, int],
        contacts: NDArray[np.bool_] | None = None,
    ) -> None:
        if not np.all(np.isfinite(pixels)):
            return
        points = np.round(pixels).astype(np.int32)
        thickness = max(1, image.shape[1] // 320)
        for a, b in self._bones:
            cv2.line(image, tuple(points[a]), tuple(points[b]), colour, thickness, cv2.LINE_AA)
        if contacts is not None:
            for on, i in zip(contacts, self._contacts):
                if on:
                    cv2.circle(image, tuple(points[i]), 3 * thickness, _CONTACT_BGR, -1, cv2.LINE_AA)


def side_view(
    painter: SkeletonPainter,
    world_points: FloatArray,
    contacts: NDArray[np.bool_],
    size: tuple[int, int],
    metres_across: float = 3.0,
    floor_height: float = 0.0,
) -> Image:
    """An orthographic view along the world y axis (x right, z up), centred on the pelvis,
    with the floor line at the support's height (world z) ``floor_height``."""
    width, height = size
    image = np.full((height, width, 3), 40, np.uint8)
    floor_row = int(height * 0.9)
    scale = min(width / metres_across, floor_row / 2.2)  # 2.2 m of height always fits
    cv2.line(image, (0, floor_row), (width, floor_row), (120, 120, 120), 1)
    centre_x = world_points[0, 0]
    pixels = np.stack(
        [
            (world_points[:, 0] - centre_x) * scale + width / 2,
            floor_row - (world_points[:, 2] - floor_height) * scale,
        ],
        axis=1,
    )
    painter.draw(image, pixels, _PHYSICS_BGR, contacts)
    return image


class PreviewWriter:
    """Writes side-by-side preview frames to an MP4, atomically: the file appears at ``path``
    only when ``close`` succeeds."""

    def __init__(self, path: Path, fps: float, frame_size: tuple[int, int], max_width: int = 640) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ConfigError(f"cannot write {self.path}: folder {self.path.parent} does not exist")
        width, height = frame_size
        self.scale = min(1.0, max_width / width)
        self.panel = (int(width * self.scale) // 2 * 2, int(height * self.scale) // 2 * 2)
        fd, self._tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".mp4", dir=self.path.parent)
        os.close(fd)
        self._writer = cv2.VideoWriter(
            self._tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * self.panel[0], self.panel[1])
        )
        if not self._writer.isOpened():
            Path(self._tmp).unlink(missing_ok=True)
            raise ConfigError(f"cannot open a video writer for {self.path}")

    def write(
        self,
        image: Image,
        painter: SkeletonPainter,
        kinematic_px: FloatArray,
        physics_px: FloatArray,
        world_points: FloatArray,
        contacts: NDArray[np.bool_],
        floor_height: float = 0.0,
    ) -> None:
        """One preview frame: input with both reprojected skeletons, and the side view on the
        support at world height ``floor_height``."""
        left = cv2.resize(image, self.panel, interpolation=cv2.INTER_AREA)
        painter.draw(left, kinematic_px * self.scale, _KINEMATIC_BGR)
        painter.draw(left, physics_px * self.scale, _PHYSICS_BGR, contacts)
        right = side_view(painter, world_points, contacts, self.panel, floor_height=floor_height)
        self._writer.write(np.ascontiguousarray(np.hstack([left, right])))

    def close(self) -> None:
        self._writer.release()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        self._writer.release()
        Path(self._tmp).unlink(missing_ok=True)


def plot_contacts_and_forces(
    path: Path,
    times: FloatArray,
    probabilities: FloatArray,
    contacts: NDArray[np.bool_],
    forces: FloatArray,
    body_weight: float,
) -> None:
    """A PNG like the paper's Fig. 10: per contact link the network's probability and the
    contact used (top), and the vertical ground reaction forces in body weights (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, name in enumerate(CONTACT_NAMES):
        (line,) = top.plot(times, probabilities[:, k] + 1.2 * k, lw=1, label=name)
        top.fill_between(times, 1.2 * k, 1.2 * k + contacts[:, k], color=line.get_color(), alpha=0.25, lw=0)
    top.plot(times, probabilities[:, 4] + 1.2 * 4, lw=1, color="k", label="stationary")
    top.set_yticks([])
    top.set_ylabel("contact probability / used")
    top.legend(loc="upper right", fontsize="small", ncol=5)
    for k, name in enumerate(CONTACT_NAMES):
        bottom.plot(times, forces[:, k, 2] / body_weight, lw=1, label=name)
    bottom.plot(times, forces[:, :, 2].sum(axis=1) / body_weight, lw=1.5, color="k", label="total")
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel("vertical GRF (body weights)")
    bottom.legend(loc="upper right", fontsize="small", ncol=5)
    figure.tight_layout()
    buffer = BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    write_atomic(path, buffer.getvalue())
