"""What the formats share: a file's up axis and length unit, rest-pose matrices, body meshes
placed in the bind pose, JSON text.

A file's frame is the world frame rotated by ``R_file_world`` and scaled by
``1 / metres_per_unit``. Changing the basis of every joint frame in the same way (the rest
offsets and root positions rotate and scale, each local rotation ``R`` becomes
``R_file_world R R_file_world^T``) keeps the hierarchy intact, so joint world positions in the
file are exactly the world positions rotated and scaled.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from physcap.arrays import FloatArray
from physcap.errors import ConfigError, FormatError
from physcap.geometry import R_ZUP_YUP, quat_to_matrix
from physcap.records import Clip, Skeleton

if TYPE_CHECKING:
    import trimesh


# R_world_file for each supported up axis of a right-handed file.
R_WORLD_FILE: dict[str, FloatArray] = {"y": R_ZUP_YUP, "z": np.eye(3)}


def check_units(up: str, metres_per_unit: float) -> FloatArray:
    """``R_world_file`` for ``up``, after checking both options."""
    if up not in R_WORLD_FILE:
        raise ConfigError(f"up axis must be one of {sorted(R_WORLD_FILE)}, got {up!r}")
    if not (
        isinstance(metres_per_unit, int | float) and math.isfinite(metres_per_unit) and metres_per_unit > 0
    ):
        raise ConfigError(f"metres_per_unit must be a positive number, got {metres_per_unit!r}")
    return R_WORLD_FILE[up]


def rotate_quats(R: FloatArray, quat_xyzw: FloatArray) -> FloatArray:
    """Quaternions of ``R Q R^T`` for rotations ``Q`` (..., 4): the axis turns, the angle stays."""
    out = np.array(quat_xyzw, dtype=np.float64)
    out[..., :3] = out[..., :3] @ R.T
    return out


def reframe(clip: Clip, R_new_old: FloatArray, scale: float) -> Clip:
    """The same motion with every length rotated by ``R_new_old`` and multiplied by ``scale``."""
    skeleton = clip.skeleton
    return Clip(
        skeleton=Skeleton(
            names=skeleton.names,
            parents=skeleton.parents,
            offsets=scale * skeleton.offsets @ R_new_old.T,
            rest_rotations=rotate_quats(R_new_old, skeleton.rest_rotations),
        ),
        times=clip.times,
        root_positions=scale * clip.root_positions @ R_new_old.T,
        rotations=rotate_quats(R_new_old, clip.rotations),
        contacts=clip.contacts,
    )


def to_file(clip: Clip, up: str, metres_per_unit: float) -> Clip:
    """``clip`` in a file's axes (``up``: "y" or "z") and units."""
    R_world_file = check_units(up, metres_per_unit)
    return reframe(clip, R_world_file.T, 1.0 / metres_per_unit)


def from_file(clip: Clip, up: str, metres_per_unit: float) -> Clip:
    """A clip read in a file's axes and units, in the Z-up metre world frame."""
    R_world_file = check_units(up, metres_per_unit)
    return reframe(clip, R_world_file, metres_per_unit)


def rest_matrices(skeleton: Skeleton) -> tuple[FloatArray, FloatArray]:
    """Local (J, 4, 4) and world (J, 4, 4) rest transforms ``T_parent_joint``, ``T_world_joint``."""
    n = len(skeleton.names)
    local = np.tile(np.eye(4), (n, 1, 1))
    local[:, :3, :3] = quat_to_matrix(skeleton.rest_rotations)
    local[:, :3, 3] = skeleton.offsets
    world = local.copy()
    for j, parent in enumerate(skeleton.parents):
        if parent >= 0:
            world[j] = world[parent] @ local[j]
    return local, world


def proxies_in_bind_pose(
    proxies: Mapping[str, trimesh.Trimesh],
    names: tuple[str, ...],
    world_rest: FloatArray,
    R_file_world: FloatArray,
    metres_per_unit: float,
) -> list[tuple[int, trimesh.Trimesh]]:
    """Each proxy with its joint's index, moved from its link frame (world axes, metres) into
    the file's axes and units and placed by that joint's file-frame rest transform
    ``world_rest`` (J, 4, 4), where a skin binds it. Refuses proxies of joints not in ``names``."""
    unknown = sorted(set(proxies) - set(names))
    if unknown:
        raise FormatError(f"proxy meshes for joints the skeleton lacks: {', '.join(unknown)}")
    file_from_link = np.eye(4)
    file_from_link[:3, :3] = R_file_world / metres_per_unit
    placed = []
    for joint_name, mesh in proxies.items():
        j = names.index(joint_name)
        placed.append((j, mesh.copy().apply_transform(world_rest[j] @ file_from_link)))
    return placed


def euler_degrees(rotations: Rotation, sequence: str) -> FloatArray:
    """Euler angles (..., 3) in degrees of scipy ``sequence`` (upper case: intrinsic).

    At gimbal lock scipy warns and sets the third angle to zero; the angles still give the
    same rotation, so the file is right and the warning is noise for a writer.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Gimbal lock detected", UserWarning)
        return rotations.as_euler(sequence, degrees=True)


def json_text(document: object, what: str, **options: object) -> str:
    """``document`` as JSON text, refusing NaN and infinity: Python would write them as bare
    ``NaN``, which is not JSON and which other readers reject."""
    try:
        return json.dumps(document, allow_nan=False, **options)
    except ValueError:
        raise FormatError(
            f"{what}: a value is NaN or infinite, which JSON cannot hold; nothing was written"
        ) from None
