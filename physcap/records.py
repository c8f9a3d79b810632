"""Typed, immutable records that pass between the stages.

Units and frames, stated once for every record here:

- world frame: right-handed, Z up, metres, floor at z = 0, gravity along -Z;
- camera frame: OpenCV (x right, y down, z forward), metres;
- image coordinates: pixels, origin at the top-left corner of the top-left pixel;
- ``t``: capture time from the source, seconds; rotations as ``quat_xyzw``;
- ``q``: the character's 43 generalised coordinates (``physcap.character`` documents the
  order): root position (3, world), root orientation (3, intrinsic Z-Y-X Euler angles) and
  37 joint angles (radians).

Every array is copied on construction and made read-only, so a record can be shared between
threads and stages without one of them changing another's data; changed copies come from
``dataclasses.replace``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .arrays import BoolArray, FloatArray
from .errors import FormatError
from .geometry import forward_kinematics, quat_to_matrix

N_Q = 43
CONTACT_NAMES: tuple[str, ...] = ("l_heel", "l_forefoot", "r_heel", "r_forefoot")
STATE_NAMES: tuple[str, ...] = CONTACT_NAMES + ("stationary",)


def frozen_array(value: object, shape: tuple[int, ...], name: str, dtype: type = np.float64) -> NDArray:
    """A read-only copy of ``value`` with the given shape; -1 in ``shape`` matches any size."""
    array = np.array(value, dtype=dtype)
    if array.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, array.shape)):
        raise FormatError(f"{name}: expected shape {shape} (-1 = any), got {array.shape}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise FormatError(f"{name}: contains NaN or infinity")
    array.flags.writeable = False
    return array


def _freeze(record: object, name: str, shape: tuple[int, ...], dtype: type = np.float64) -> None:
    object.__setattr__(record, name, frozen_array(getattr(record, name), shape, name, dtype))


@dataclass(frozen=True, slots=True)
class Frame:
    """One image from a source. ``image``: (H, W, 3) uint8, BGR as OpenCV decodes it."""

    t: float
    index: int
    image: NDArray[np.uint8]

    def __post_init__(self) -> None:
        _freeze(self, "image", (-1, -1, 3), np.uint8)


@dataclass(frozen=True, slots=True)
class Keypoints:
    """A detector's output for one frame, in the joint set ``convention``.

    ``image_xy``: (K, 2) pixels; ``positions``: (K, 3) metres, camera frame, relative to the
    root joint when ``root_relative``; ``confidence``: (K,) in [0, 1].
    """

    t: float
    convention: str
    image_xy: FloatArray
    positions: FloatArray
    confidence: FloatArray
    image_size: tuple[int, int]  # (width, height) in pixels
    root_relative: bool = True

    def __post_init__(self) -> None:
        _freeze(self, "image_xy", (-1, 2))
        n = self.image_xy.shape[0]
        _freeze(self, "positions", (n, 3))
        _freeze(self, "confidence", (n,))


@dataclass(frozen=True, slots=True)
class KinematicPose:
    """Stage I's result for one frame.

    ``q``: (43,) world frame; ``keypoints_2d``: (K, 2) pixels, the detections the fit used;
    ``confidence``: (K,) per keypoint; ``valid`` is False when the frame had no usable person
    and ``q`` was held or interpolated.
    """

    t: float
    q: FloatArray
    keypoints_2d: FloatArray
    confidence: FloatArray
    valid: bool = True

    def __post_init__(self) -> None:
        _freeze(self, "q", (N_Q,))
        _freeze(self, "keypoints_2d", (-1, 2))
        _freeze(self, "confidence", (self.keypoints_2d.shape[0],))


@dataclass(frozen=True, slots=True)
class ContactState:
    """Stage II's result: probabilities (5,) in ``STATE_NAMES`` order and their flags."""

    t: float
    probabilities: FloatArray
    threshold: float = 0.5

    def __post_init__(self) -> None:
        _freeze(self, "probabilities", (len(STATE_NAMES),))

    @property
    def contacts(self) -> BoolArray:
        """(4,) heel/forefoot flags in ``CONTACT_NAMES`` order."""
        return self.probabilities[:4] >= self.threshold

    @property
    def stationary(self) -> bool:
        return bool(self.probabilities[4] >= self.threshold)


@dataclass(frozen=True, slots=True)
class PhysicsPose:
    """Stage III's result for one frame.

    ``q``, ``qdot``: (43,); ``contacts``: (4,) states used, ``CONTACT_NAMES`` order;
    ``contact_forces``: (4, 3) newtons, world frame, zero where not in contact;
    ``residual_wrench``: (6,) the direct root actuation, force (N) then torque (N m) in the
    root coordinates' own space; ``status``: "ok" or why the kinematic pose was used instead.
    """

    t: float
    q: FloatArray
    qdot: FloatArray
    contacts: BoolArray
    contact_forces: FloatArray
    residual_wrench: FloatArray
    status: str = "ok"

    def __post_init__(self) -> None:
        _freeze(self, "q", (N_Q,))
        _freeze(self, "qdot", (N_Q,))
        _freeze(self, "contacts", (len(CONTACT_NAMES),), np.bool_)
        _freeze(self, "contact_forces", (len(CONTACT_NAMES), 3))
        _freeze(self, "residual_wrench", (6,))


@dataclass(frozen=True, slots=True)
class Skeleton:
    """A joint hierarchy at rest.

    ``parents[j]`` is the index of joint j's parent (-1 for the root; parents precede
    children); ``offsets``: (J, 3) rest translation of each joint in its parent's frame
    (the root's is its rest position); ``rest_rotations``: (J, 4) ``quat_xyzw`` local
    rotations of the rest (bind) pose, identity unless given (rigs whose joints have their
    own local axes, such as an A-posed USD or glTF skin, have others).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: FloatArray
    rest_rotations: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", tuple(int(p) for p in self.parents))
        if len(self.parents) != len(self.names):
            raise FormatError(f"skeleton: {len(self.names)} names but {len(self.parents)} parents")
        if len(set(self.names)) != len(self.names):
            raise FormatError("skeleton: joint names are not unique")
        for j, parent in enumerate(self.parents):
            if (j == 0) != (parent < 0) or parent >= j:
                raise FormatError(
                    f"skeleton: joint {self.names[j]!r} has parent index {parent}; the root must"
                    " come first and every parent before its children"
                )
        _freeze(self, "offsets", (len(self.names), 3))
        if self.rest_rotations is None:
            object.__setattr__(self, "rest_rotations", np.tile([0.0, 0.0, 0.0, 1.0], (len(self.names), 1)))
        _freeze(self, "rest_rotations", (len(self.names), 4))

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise FormatError(f"skeleton has no joint {name!r}") from None


@dataclass(frozen=True, slots=True)
class Clip:
    """An animation: a skeleton and, per frame, the root position and local rotations.

    ``times``: (F,) seconds, increasing; ``root_positions``: (F, 3) world;
    ``rotations``: (F, J, 4) ``quat_xyzw`` of each joint relative to its parent, applied
    after the joint's rest offset (the whole local rotation, rest rotation included);
    ``contacts``: optional (F, 4) flags, ``CONTACT_NAMES``.
    """

    skeleton: Skeleton
    times: FloatArray
    root_positions: FloatArray
    rotations: FloatArray
    contacts: BoolArray | None = field(default=None)

    def __post_init__(self) -> None:
        _freeze(self, "times", (-1,))
        n_frames = self.times.shape[0]
        if n_frames == 0:
            raise FormatError("clip has no frames")
        if np.any(np.diff(self.times) <= 0.0):
            raise FormatError("clip: frame times must increase")
        _freeze(self, "root_positions", (n_frames, 3))
        _freeze(self, "rotations", (n_frames, len(self.skeleton.names), 4))
        norms = np.linalg.norm(self.rotations, axis=-1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise FormatError("clip: rotations must be unit quaternions")
        if self.contacts is not None:
            _freeze(self, "contacts", (n_frames, len(CONTACT_NAMES)), np.bool_)

    @property
    def n_frames(self) -> int:
        return self.times.shape[0]

    @property
    def fps(self) -> float:
        """Frame rate from the median frame interval (1 frame: 0)."""
        return 0.0 if self.n_frames < 2 else float(1.0 / np.median(np.diff(self.times)))

    def world_transforms(self) -> tuple[FloatArray, FloatArray]:
        """World joint positions (F, J, 3) and rotations (F, J, 3, 3)."""
        return forward_kinematics(
            self.skeleton.parents,
            self.skeleton.offsets,
            self.root_positions,
            quat_to_matrix(self.rotations),
        )

    def world_positions(self) -> FloatArray:
        """World joint positions (F, J, 3), metres."""
        return self.world_transforms()[0]
