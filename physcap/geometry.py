"""Rotations and frame changes used across the toolkit.

Glossary (used in every module):

- ``R``: (3, 3) rotation matrix; ``T``: (4, 4) homogeneous transform.
- ``T_a_b`` maps coordinates in frame ``b`` to frame ``a`` (``p_a = T_a_b @ p_b``).
- ``quat_xyzw``: unit quaternion, scalar last (scipy's order). USD and glTF orders are
  converted inside their exporters, never here.
- ``q``: the character's configuration in Pinocchio order (see ``physcap.character``).
- Units: metres, radians, seconds. Names carry a suffix only for exceptions (``fov_deg``).

World frame: right-handed, Z up, metres, floor at z = 0, gravity along -Z.
Camera frame: OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .arrays import FloatArray

# Rotation of +90 degrees about X: takes a Y-up right-handed frame to our Z-up world.
R_ZUP_YUP: FloatArray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
R_ZUP_YUP.flags.writeable = False


def quat_to_matrix(quat_xyzw: FloatArray) -> FloatArray:
    """(..., 4) scalar-last quaternions to (..., 3, 3) rotation matrices."""
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    flat = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix()
    return flat.reshape(quat.shape[:-1] + (3, 3))


def matrix_to_quat(R: FloatArray) -> FloatArray:
    """(..., 3, 3) rotation matrices to (..., 4) scalar-last quaternions with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    flat = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    flat *= np.where(flat[:, 3:4] < 0.0, -1.0, 1.0)
    return flat.reshape(R.shape[:-2] + (4,))


def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton products ``a b`` of ``quat_xyzw`` arrays (..., 4), broadcast: rotation ``b``, then ``a``."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def change_basis(R_new_old: FloatArray, R: FloatArray) -> FloatArray:
    """Express rotations ``R`` (..., 3, 3) given in frame ``old`` in frame ``new``."""
    return R_new_old @ R @ R_new_old.T


def forward_kinematics(
    parents: tuple[int, ...],
    offsets: FloatArray,
    root_positions: FloatArray,
    local_rotations: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """World positions (F, J, 3) and rotations (F, J, 3, 3) of a joint hierarchy.

    ``offsets`` (J, 3) are rest translations in the parent frame; ``local_rotations``
    (F, J, 3, 3) rotate each joint's frame relative to its parent; joint 0 is the root and
    sits at ``root_positions`` (F, 3). Parents must precede their children.
    """
    n_frames, n_joints = local_rotations.shape[:2]
    world_R = np.zeros((n_frames, n_joints, 3, 3))
    world_p = np.zeros((n_frames, n_joints, 3))
    for j, parent in enumerate(parents):
        if parent < 0:
            world_R[:, j] = local_rotations[:, j]
            world_p[:, j] = root_positions
            continue
        world_R[:, j] = world_R[:, parent] @ local_rotations[:, j]
        world_p[:, j] = world_p[:, parent] + world_R[:, parent] @ offsets[j]
    return world_p, world_R
