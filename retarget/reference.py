"""Reference rigs in each preset's naming, built from its public hierarchy for tests and examples.

Joint positions come from the physics character's proportions (height 1.75 m, scaled by
``scale``): mapped joints sit where their link's joint is; joints between two mapped ones are
spread evenly along the way; a root above the pelvis (UE5's ``root``) lies on the floor under
it; other leaves sit half a bone beyond their parent. ``pose`` puts the arms in a T-pose ("t"),
an A-pose ("a", 45 degrees down) or at the sides ("down"); ``axes`` gives every joint's local
frame: "world" (identity rest rotations, as BVH), "y" (local +Y along the bone, as Mixamo and
Unity FBX rigs) or "x" (local +X along the bone, as Unreal); ``yaw_deg`` turns the whole rig
about the vertical (a Y-up file facing +Z faces -Y in our world).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from physcap.arrays import FloatArray
from physcap.geometry import matrix_to_quat

from .mapping import JointMap, preset
from .rig import Rig, rest_transforms, rig_from_character, rig_from_joints

_ARM_RAISE_DEG = {"t": 90.0, "a": 45.0, "down": 0.0}


def _template() -> tuple[dict[str, FloatArray], dict[str, FloatArray]]:
    """The physics character's rest joint positions and leaf tips, by link name."""
    physics = rig_from_character()
    positions, _ = rest_transforms(physics.skeleton)
    joints = {name: positions[j] for j, name in enumerate(physics.names)}
    tips = {name: joints[name] + np.asarray(tip) for name, tip in physics.tips.items()}
    return joints, tips


def _raise_arms(joints: dict[str, FloatArray], tips: dict[str, FloatArray], degrees: float) -> None:
    for side, sign in (("l", 1.0), ("r", -1.0)):
        pivot = joints[f"{side}_upper_arm"]
        R = Rotation.from_euler("x", sign * degrees, degrees=True).as_matrix()
        for part in ("upper_arm", "forearm", "hand"):
            joints[f"{side}_{part}"] = pivot + R @ (joints[f"{side}_{part}"] - pivot)
        tips[f"{side}_hand"] = pivot + R @ (tips[f"{side}_hand"] - pivot)


def _frame_along(direction: FloatArray, axis: str) -> FloatArray:
    """A rotation whose local ``axis`` points along ``direction`` and whose local Z (for "y")
    or Y (for "x") stays as close to world forward/left as it can."""
    along = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(along[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    side = np.cross(along, helper)
    side /= np.linalg.norm(side)
    third = np.cross(side, along)
    if axis == "y":  # columns x, y, z with y along the bone
        return np.column_stack([side, along, np.cross(side, along)])
    return np.column_stack([along, third, np.cross(along, third)])


def reference_rig(
    name: str,
    *,
    pose: str = "t",
    axes: str = "y",
    scale: float = 1.0,
    yaw_deg: float = 0.0,
    joint_map: JointMap | None = None,
) -> Rig:
    """A rig in preset ``name``'s naming and hierarchy (module docstring for the options)."""
    mapping = joint_map or preset(name)
    joints, tips = _template()
    _raise_arms(joints, tips, _ARM_RAISE_DEG[pose])
    link_of = {joint: link for link, joint in mapping.joints.items()}
    parent_of = {joint: (parent or None) for joint, parent in mapping.hierarchy.items()}
    children: dict[str, list[str]] = {j: [] for j in parent_of}
    for joint, parent in parent_of.items():
        if parent is not None:
            children[parent].append(joint)

    def mapped_below(joint: str) -> list[str]:
        """The path from ``joint`` down to its first mapped descendant (first child first)."""
        for child in children[joint]:
            if child in link_of:
                return [child]
            path = mapped_below(child)
            if path:
                return [child, *path]
        return []

    position: dict[str, FloatArray] = {}
    order = [j for j in parent_of if parent_of[j] is None]
    for joint in order:  # breadth first: parents are placed before children
        order.extend(children[joint])
    for joint in order:
        parent = parent_of[joint]
        if joint in link_of:
            position[joint] = joints[link_of[joint]].copy()
            continue
        path = mapped_below(joint)
        if parent is None:  # a root above the pelvis: on the floor under it
            below = joints[link_of[path[-1]]]
            position[joint] = np.array([below[0], below[1], 0.0])
        elif path:
            end = joints[link_of[path[-1]]]
            position[joint] = position[parent] + (end - position[parent]) / len(path)
        else:
            link = link_of.get(parent)
            if link in tips:
                bone = tips[link] - position[parent]
            else:
                grand = parent_of[parent]
                bone = position[parent] - (
                    position[grand] if grand is not None else position[parent] - [0, 0, 0.1]
                )
            position[joint] = position[parent] + 0.5 * bone
    yaw = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    world = {j: scale * (yaw @ p) for j, p in position.items()}
    frames: dict[str, FloatArray] = {}
    for joint in order:
        if axes == "world":
            frames[joint] = np.eye(3)
            continue
        ahead = children[joint][0] if children[joint] else None
        direction = world[ahead] - world[joint] if ahead is not None else np.zeros(3)
        if np.linalg.norm(direction) < 1e-6:
            parent = parent_of[joint]
            direction = (
                world[joint] - world[parent] if parent is not None else yaw @ np.array([0.0, 0.0, 1.0])
            )
        if np.linalg.norm(direction) < 1e-6:
            direction = yaw @ np.array([0.0, 0.0, 1.0])
        frames[joint] = _frame_along(direction, axes)
    entries = []
    for joint in order:
        parent = parent_of[joint]
        parent_R = frames[parent] if parent is not None else np.eye(3)
        parent_p = world[parent] if parent is not None else np.zeros(3)
        offset = parent_R.T @ (world[joint] - parent_p)
        rotation = matrix_to_quat(parent_R.T @ frames[joint])
        entries.append((joint, parent, offset, rotation))
    return rig_from_joints(entries, name=f"{mapping.name}_{pose}_{axes}", up="z", metres_per_unit=1.0)
