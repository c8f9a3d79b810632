"""A rig's skinned meshes as plain arrays: what a writer needs to carry a user's character from
the rig's own format into another one (a glTF, FBX or USD rig written as another of them).

Everything is in our Z-up metre world, as clips are; a writer moves it into its file's axes and
units with ``reframed``, as ``axes.to_file`` moves a clip. Skinning is linear blend skinning in
the glTF and UsdSkel sense: a point ``p`` of a mesh goes to
``sum_k weights[v, k] * T_world_joint(t)[joints[v, k]] @ inverse(bind[joints[v, k]]) @ p``,
``bind`` being each joint's world transform at bind time (the inverse of glTF's inverse bind
matrix), which may differ from the rest pose of the joint's node.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from physcap.arrays import FloatArray
from physcap.errors import FormatError

# Rig files by format; any of them a writer of another format can carry the meshes of (``read``).
GLTF_RIGS, FBX_RIGS, USD_RIGS = (".gltf", ".glb"), (".fbx",), (".usd", ".usda", ".usdc", ".usdz")
CARRIED_RIGS = GLTF_RIGS + FBX_RIGS + USD_RIGS


@dataclass(frozen=True, slots=True)
class Image:
    """An image file's bytes: ``suffix`` its extension (``.png``, ``.jpg``)."""

    name: str
    data: bytes
    suffix: str


@dataclass(frozen=True, slots=True)
class Material:
    """A base colour (RGBA, linear, 0..1) and, optionally, the index of the image that it
    multiplies (sRGB, read at a mesh's ``uvs``)."""

    name: str
    base_color: tuple[float, float, float, float]
    image: int | None = None


@dataclass(frozen=True, slots=True)
class SkinnedMesh:
    """One triangle mesh at bind time. points, normals: (V, 3); faces: (F, 3) vertex indices,
    counter-clockwise seen from the front; uvs: (V, 2) with v up (origin at the image's bottom
    left, as USD and FBX have it); joints, weights: (V, K) influences, indices into
    ``RigMeshes.joint_names``, weights summing to one; material: index into ``RigMeshes.materials``."""

    name: str
    points: FloatArray
    faces: NDArray[np.int64]
    joints: NDArray[np.int64]
    weights: FloatArray
    normals: FloatArray | None = None
    uvs: FloatArray | None = None
    material: int | None = None


@dataclass(frozen=True, slots=True)
class RigMeshes:
    """A rig's meshes, the joints they are skinned to (``joint_names``, with ``bind`` (J, 4, 4)
    each one's world transform at bind time), their materials and images."""

    joint_names: tuple[str, ...]
    bind: FloatArray
    meshes: tuple[SkinnedMesh, ...]
    materials: tuple[Material, ...] = ()
    images: tuple[Image, ...] = ()

    def reframed(self, R_new_old: FloatArray, scale: float) -> RigMeshes:
        """The same meshes with every length rotated by ``R_new_old`` and multiplied by
        ``scale`` (``axes.reframe`` for a clip): points scale and turn, each transform ``T``
        becomes ``C T C^-1`` with ``C = scale * R_new_old``, so skinning commutes with the change."""
        C = np.eye(4)
        C[:3, :3] = scale * R_new_old
        bind = C @ self.bind @ np.linalg.inv(C)
        meshes = tuple(
            replace(
                mesh,
                points=scale * mesh.points @ R_new_old.T,
                normals=None if mesh.normals is None else mesh.normals @ R_new_old.T,
            )
            for mesh in self.meshes
        )
        return replace(self, bind=bind, meshes=meshes)

    def joint_order(self, names: tuple[str, ...]) -> NDArray[np.int64]:
        """For each of ``joint_names``, its index in ``names`` (a writer's skeleton order)."""
        return np.array([names.index(joint) for joint in self.joint_names], dtype=np.int64)


def from_polygons(
    name: str,
    control_points: FloatArray,
    counts: NDArray[np.int64],
    corners: NDArray[np.int64],
    joints: NDArray[np.int64],
    weights: FloatArray,
    T_bind: FloatArray,
    *,
    normals: FloatArray | None = None,
    uvs: FloatArray | None = None,
    material: int | None = None,
) -> SkinnedMesh:
    """A SkinnedMesh of a polygon mesh as FBX and USD hold one: ``counts`` (P,) corners per
    polygon, ``corners`` (C,) the control point of each corner, ``joints``/``weights`` (N, K)
    per control point, ``normals`` (C, 3) and ``uvs`` (C, 2) per corner; ``T_bind`` (4, 4) places
    the control points where the skin binds them. Polygons become triangle fans; a control point
    becomes one vertex per distinct normal and UV among its corners, in control-point order (so
    a mesh without such seams keeps its points' order)."""
    if np.any(counts < 3) or counts.sum() != len(corners):
        raise FormatError(f"mesh {name!r}: polygons of fewer than three corners, or corners missing")
    starts = np.cumsum(counts) - counts
    fan = [
        np.stack([start + np.zeros(n - 2, int), start + np.arange(1, n - 1), start + np.arange(2, n)], axis=1)
        for start, n in zip(starts.tolist(), counts.tolist(), strict=True)
    ]
    triangles = np.concatenate(fan) if fan else np.zeros((0, 3), dtype=np.int64)
    keys = np.concatenate([corners[:, None], *(a for a in (normals, uvs) if a is not None)], axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    points_of = unique[:, 0].astype(np.int64)
    placed_normals = None
    if normals is not None:
        placed_normals = unique[:, 1:4] @ np.linalg.inv(T_bind[:3, :3])  # the inverse transpose
        placed_normals /= np.linalg.norm(placed_normals, axis=1, keepdims=True)
    return SkinnedMesh(
        name=name,
        points=control_points[points_of] @ T_bind[:3, :3].T + T_bind[:3, 3],
        faces=inverse.reshape(-1)[triangles],
        joints=joints[points_of],
        weights=weights[points_of],
        normals=placed_normals,
        uvs=None if uvs is None else unique[:, -2:],
        material=material,
    )


def read(path: Path | str) -> RigMeshes:
    """The skinned meshes of a .gltf/.glb (``gltf.read_meshes``), .fbx (``fbx.read_meshes``) or
    USD (``usd.read_meshes``) rig."""
    # Imported here: the readers build on this module, and USD's library is optional.
    from . import fbx, gltf

    suffix = Path(path).suffix.lower()
    if suffix not in CARRIED_RIGS:
        raise FormatError(
            f"rig {path}: meshes are carried from {', '.join(CARRIED_RIGS)} rigs, not {suffix!r}"
        )
    if suffix in USD_RIGS:
        from . import usd

        return usd.read_meshes(Path(path))
    return fbx.read_meshes(Path(path)) if suffix in FBX_RIGS else gltf.read_meshes(Path(path))
