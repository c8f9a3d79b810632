"""A user's rig: a joint hierarchy at rest, in our Z-up metre world, with where it came from.

Sources: a BVH hierarchy (its zero pose is the rest pose), a USD Skeleton, a glTF skin, an FBX
LimbNode hierarchy or our JSON clip (read through ``exporters.load``), the physics character
itself, or a small rig description in JSON or TOML:

.. code-block:: toml

    name = "my_rig"          # optional
    up = "y"                 # the description's up axis: "y" (default) or "z"
    metres_per_unit = 0.01   # default 0.01 (centimetres)
    sole = 0.0               # optional: height of the sole below the lowest foot joint, metres

    [[joints]]               # any order; exactly one joint has no parent
    name = "Hips"
    offset = [0.0, 94.0, 0.0]          # rest translation in the parent's frame, file units
    rotation = [0.0, 0.0, 0.0, 1.0]    # optional rest rotation, quat_xyzw, parent frame

    [[joints]]
    name = "Spine"
    parent = "Hips"
    offset = [0.0, 10.0, 0.0]

JSON takes the same keys (``{"up": "y", "joints": [{"name": ..., "parent": ..., ...}]}``).
Every way in checks the hierarchy the same way: a rig without a root, with several roots,
with a cycle, with a duplicate joint name or a parent that does not exist is refused with a
``RetargetError`` that names the problem.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physcap.arrays import FloatArray
from physcap.errors import FormatError, RetargetError
from physcap.geometry import R_ZUP_YUP, change_basis, matrix_to_quat, quat_to_matrix
from physcap.records import Skeleton

_UP_AXES = {"y": R_ZUP_YUP, "z": np.eye(3)}
_EXPORTER_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz", ".gltf", ".glb", ".fbx", ".json")


@dataclass(frozen=True)
class Rig:
    """A rig at rest. ``skeleton`` is in our world (Z up, metres); ``tips``: leaf joint name ->
    (3,) end point in that joint's frame (metres), for leaves that have no child joint;
    ``sole``: metres from the lowest foot joint down to the sole; ``up`` and
    ``metres_per_unit`` record the source file's convention."""

    skeleton: Skeleton
    name: str = "rig"
    up: str = "z"
    metres_per_unit: float = 1.0
    sole: float = 0.0
    tips: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return self.skeleton.names

    def rest_transforms(self) -> tuple[FloatArray, FloatArray]:
        """World rest positions (J, 3) and rotations (J, 3, 3), root at its offset."""
        return rest_transforms(self.skeleton)


def rest_transforms(skeleton: Skeleton) -> tuple[FloatArray, FloatArray]:
    """World rest positions (J, 3) and rotations (J, 3, 3) of a skeleton, root at its offset."""
    local = quat_to_matrix(skeleton.rest_rotations)
    world_R = np.zeros_like(local)
    world_p = np.zeros((len(skeleton.names), 3))
    for j, parent in enumerate(skeleton.parents):
        if parent < 0:
            world_R[j], world_p[j] = local[j], skeleton.offsets[j]
        else:
            world_R[j] = world_R[parent] @ local[j]
            world_p[j] = world_p[parent] + world_R[parent] @ skeleton.offsets[j]
    return world_p, world_R


def rig_from_joints(
    joints: Sequence[tuple[str, str | None, Sequence[float], Sequence[float] | None]],
    *,
    name: str = "rig",
    up: str = "z",
    metres_per_unit: float = 1.0,
    sole: float = 0.0,
) -> Rig:
    """A Rig from (name, parent or None, offset, rest quat_xyzw or None) in file units and axes,
    in any order; the hierarchy is checked and sorted parents first."""
    if up not in _UP_AXES:
        raise RetargetError(f"rig {name!r}: up axis must be 'y' or 'z', got {up!r}")
    if not (np.isfinite(metres_per_unit) and metres_per_unit > 0.0):
        raise RetargetError(f"rig {name!r}: metres_per_unit must be positive, got {metres_per_unit}")
    if not joints:
        raise RetargetError(f"rig {name!r} has no joints")
    by_name: dict[str, tuple[str | None, Sequence[float], Sequence[float] | None]] = {}
    for joint_name, parent, offset, rotation in joints:
        if not isinstance(joint_name, str) or not joint_name:
            raise RetargetError(f"rig {name!r}: a joint has no name")
        if joint_name in by_name:
            raise RetargetError(f"rig {name!r}: duplicate joint name {joint_name!r}")
        by_name[joint_name] = (parent or None, offset, rotation)
    roots = [n for n, (parent, _, _) in by_name.items() if parent is None]
    if not roots:
        raise RetargetError(f"rig {name!r} has no root: every joint names a parent")
    if len(roots) > 1:
        raise RetargetError(f"rig {name!r} has {len(roots)} roots ({', '.join(roots)}); it needs exactly one")
    for joint_name, (parent, _, _) in by_name.items():
        if parent is not None and parent not in by_name:
            raise RetargetError(f"rig {name!r}: joint {joint_name!r} names a missing parent {parent!r}")
    children: dict[str, list[str]] = {n: [] for n in by_name}
    for joint_name, (parent, _, _) in by_name.items():
        if parent is not None:
            children[parent].append(joint_name)
    order: list[str] = []
    stack = [roots[0]]
    while stack:  # depth first, children in the given order
        current = stack.pop()
        order.append(current)
        stack.extend(reversed(children[current]))
    unreached = [n for n in by_name if n not in set(order)]
    if unreached:
        raise RetargetError(
            f"rig {name!r} has a cyclic hierarchy: {', '.join(unreached)} never reach the root {roots[0]!r}"
        )
    R_world_file = _UP_AXES[up]
    offsets, quats = [], []
    for joint_name in order:
        _, offset, rotation = by_name[joint_name]
        offset = np.asarray(offset, dtype=np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise RetargetError(f"rig {name!r}: joint {joint_name!r} needs an offset of three numbers")
        quat = np.array([0.0, 0.0, 0.0, 1.0] if rotation is None else rotation, dtype=np.float64)
        if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-9:
            raise RetargetError(f"rig {name!r}: joint {joint_name!r} needs a rotation of four numbers (xyzw)")
        offsets.append(offset)
        quats.append(quat / np.linalg.norm(quat))
    rotations = change_basis(R_world_file, quat_to_matrix(np.array(quats)))  # one conversion for all
    index = {n: i for i, n in enumerate(order)}
    parents = tuple(-1 if by_name[n][0] is None else index[by_name[n][0]] for n in order)
    offsets_world = np.array(offsets) @ R_world_file.T * metres_per_unit
    skeleton = Skeleton(tuple(order), parents, offsets_world, matrix_to_quat(rotations))
    return Rig(skeleton, name=name, up=up, metres_per_unit=metres_per_unit, sole=sole)


def rig_from_description(data: Mapping[str, object], name: str = "rig") -> Rig:
    """A Rig from a parsed JSON/TOML rig description (module docstring)."""
    joints = data.get("joints")
    if not isinstance(joints, list) or not joints:
        raise RetargetError(f"rig description {name!r} needs a non-empty 'joints' list")
    entries = []
    for k, joint in enumerate(joints):
        if not isinstance(joint, Mapping) or "name" not in joint or "offset" not in joint:
            raise RetargetError(f"rig description {name!r}: joint #{k} needs 'name' and 'offset'")
        entries.append((joint["name"], joint.get("parent"), joint["offset"], joint.get("rotation")))
    return rig_from_joints(
        entries,
        name=str(data.get("name", name)),
        up=str(data.get("up", "y")),
        metres_per_unit=float(data.get("metres_per_unit", 0.01)),
        sole=float(data.get("sole", 0.0)),
    )


def description_from_rig(rig: Rig, *, up: str = "y", metres_per_unit: float = 0.01) -> dict[str, object]:
    """The rig as a JSON/TOML-ready description in the given up axis and units."""
    if up not in _UP_AXES:
        raise RetargetError(f"up axis must be 'y' or 'z', got {up!r}")
    R_file_world = _UP_AXES[up].T
    skeleton = rig.skeleton
    rotations = matrix_to_quat(change_basis(R_file_world, quat_to_matrix(skeleton.rest_rotations)))
    joints = []
    for j, joint_name in enumerate(skeleton.names):
        entry: dict[str, object] = {
            "name": joint_name,
            "offset": (R_file_world @ skeleton.offsets[j] / metres_per_unit).tolist(),
            "rotation": rotations[j].tolist(),
        }
        if skeleton.parents[j] >= 0:
            entry["parent"] = skeleton.names[skeleton.parents[j]]
        joints.append(entry)
    return {
        "name": rig.name,
        "up": up,
        "metres_per_unit": metres_per_unit,
        "sole": rig.sole,
        "joints": joints,
    }


def rig_from_skeleton(skeleton: Skeleton, name: str = "rig", **metadata: object) -> Rig:
    """A Rig from a Skeleton already in our world (a clip read by an exporter)."""
    entries = [
        (n, None if p < 0 else skeleton.names[p], skeleton.offsets[j], skeleton.rest_rotations[j])
        for j, (n, p) in enumerate(zip(skeleton.names, skeleton.parents, strict=True))
    ]
    rig = rig_from_joints(entries, name=name, up="z", metres_per_unit=1.0)
    return Rig(rig.skeleton, name=name, **metadata)  # type: ignore[arg-type]


def rig_from_character(character: object | None = None) -> Rig:
    """The physics character's exported skeleton as a rig (``Character().skeleton``), with the
    end points of its head, hands and toes and its contact-sphere radius as the sole."""
    from physcap.character import Character

    char = character if isinstance(character, Character) else Character()
    tips = {
        link.name: point
        for link in char.links
        for name, point in link.points.items()
        if name.endswith("_tip") or name == "head_top"
    }
    return Rig(char.skeleton, name="physcap", sole=char.contact_radius, tips=tips)


def load_rig(path: Path, *, up: str = "y", metres_per_unit: float = 0.01) -> Rig:
    """A rig from a file: ``.bvh`` (``up`` and ``metres_per_unit`` give its convention), a
    ``.toml``/``.json`` rig description, or a USD/glTF/FBX file read by ``exporters.load``."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".bvh":
            from physcap.exporters import bvh

            clip = bvh.loads(path.read_text(), metres_per_unit=metres_per_unit, up=up)
            return rig_from_skeleton(clip.skeleton, name=path.stem, up=up, metres_per_unit=metres_per_unit)
        if suffix == ".toml":
            return rig_from_description(tomllib.loads(path.read_text()), name=path.stem)
        if suffix == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict) and "joints" in data:
                return rig_from_description(data, name=path.stem)
        if suffix in _EXPORTER_SUFFIXES:
            from physcap import exporters

            return rig_from_skeleton(exporters.load(path).skeleton, name=path.stem)
    except OSError as exc:
        raise RetargetError(f"cannot read rig {path}: {exc.strerror}") from exc
    except (FormatError, tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise RetargetError(f"{path}: not a usable rig: {exc}") from exc
    except RetargetError as exc:
        raise RetargetError(f"{path}: {exc}") from exc
    raise RetargetError(
        f"{path}: unknown rig format {suffix!r} (use .bvh, .toml, .json, .usd*, .gltf, .glb or .fbx)"
    )
