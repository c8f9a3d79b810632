"""Retargeting a clip from one rig to another, offline or one frame at a time.

How a pose crosses over (all in world space, so rigs may differ in rest pose and local axes):

1. Each rig is first put in the physics character's rest posture (upright, arms down, feet
   forward; the *canonical pose*): its pelvis frame (left from the hips, up towards the head)
   is turned onto the character's, then every mapped bone is swung by the smallest rotation
   that points it like the character's bone. ``Binding.canonical`` holds these world rotations
   ``C`` (a T-posed arm gets 90 degrees about the forward axis, an A-posed one 45).
2. A mapped bone's world rotation on the target is the source's times a constant per-bone
   offset, ``G_t = G_s C_s^T C_t``: the bone moves away from the canonical pose on the target
   as it does on the source, whatever either rig's rest pose or local axes. Joints that are not
   mapped (extra spine bones, twist bones, fingers) keep their rest rotation to their parent.
3. The pelvis goes where the source's goes, scaled by the ratio of leg lengths, with its height
   above the floor scaled the same way.
4. Floor contacts: where a source heel or forefoot is in contact, the target's stays where it
   touched down, on the floor (z = 0), easing in and out over ``BLEND_S``; no target foot point
   goes below the floor. A point touching down beside its planted partner is anchored at the
   foot's length from it, so both anchors fit the rigid foot. The foot is turned about the
   point planted first (met exactly; the partner is tilted no lower than the floor) and moved
   onto it, the leg follows by two-bone IK (the pelvis is lowered when a leg cannot reach).

Foot points of a rig: the *forefoot* lies under the toe joint and the *heel* behind the ankle
(by the heel-to-ball proportion of ``physcap.body``), both on the sole in the canonical pose
and fixed to the foot bone; order ``CONTACT_NAMES``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from physcap.arrays import BoolArray, FloatArray
from physcap.body import _HEIGHT_FRACTIONS
from physcap.contact_labels import label_contacts  # imported here, so that forked workers share it
from physcap.errors import RetargetError
from physcap.geometry import quat_to_matrix
from physcap.records import CONTACT_NAMES, Clip

from .mapping import LINKS, NEXT_LINK, JointMap, preset, suggest_mapping
from .rig import Rig, rest_transforms, rig_from_character

BLEND_S = 0.08  # seconds over which a planted foot settles onto the floor or lets go
HEEL_PER_BALL = _HEIGHT_FRACTIONS["heel_length"] / _HEIGHT_FRACTIONS["ball_length"]
_EPS = 1e-4  # metres: shorter bones have no direction
_REACH = 0.9995  # of a leg's length: two-bone IK never straightens it fully
_IDENTITY = np.eye(3)
_IDENTITY.flags.writeable = False
_PREVIOUS_LINK = {b: a for a, b in NEXT_LINK.items() if b is not None}


# -- rotation helpers, vectorised over leading axes ------------------------------------------


def _norm(v: FloatArray) -> FloatArray:
    return np.sqrt((v * v).sum(axis=-1))


def _unit(v: FloatArray) -> FloatArray:
    return v / np.maximum(_norm(v), 1e-12)[..., None]


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """np.cross for (..., 3) without its axis bookkeeping (it dominates small batches)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _matrix_from_quat(q: FloatArray) -> FloatArray:
    """quat_xyzw (..., 4) to rotation matrices (..., 3, 3)."""
    q = q / _norm(q)[..., None]
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - z * w),
        2 * (x * z + y * w),
    )
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = (
        2 * (x * y + z * w),
        1 - 2 * (x * x + z * z),
        2 * (y * z - x * w),
    )
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = (
        2 * (x * z - y * w),
        2 * (y * z + x * w),
        1 - 2 * (x * x + y * y),
    )
    return R


def _quat_from_matrix(R: FloatArray) -> FloatArray:
    """Rotation matrices (..., 3, 3) to quat_xyzw (..., 4) with w >= 0. Shepperd's method
    without branches: all four candidates are formed, each divided by its own largest
    component, and the best conditioned one is kept."""
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    candidates = np.empty(R.shape[:-2] + (4, 4))  # row k is 4 q_k times q, q_k largest in branch k
    candidates[..., 0, 0], candidates[..., 1, 1] = 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22
    candidates[..., 2, 2], candidates[..., 3, 3] = 1.0 - m00 - m11 + m22, 1.0 + m00 + m11 + m22
    candidates[..., 0, 1] = candidates[..., 1, 0] = m01 + m10
    candidates[..., 0, 2] = candidates[..., 2, 0] = m02 + m20
    candidates[..., 1, 2] = candidates[..., 2, 1] = m12 + m21
    candidates[..., 0, 3] = candidates[..., 3, 0] = m21 - m12
    candidates[..., 1, 3] = candidates[..., 3, 1] = m02 - m20
    candidates[..., 2, 3] = candidates[..., 3, 2] = m10 - m01
    diagonal = np.empty(R.shape[:-2] + (4,))
    diagonal[..., 0], diagonal[..., 1], diagonal[..., 2] = m00, m11, m22
    diagonal[..., 3] = m00 + m11 + m22
    best = np.argmax(diagonal, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q /= _norm(q)[..., None]
    return np.where(q[..., 3:] < 0.0, -q, q)


def _cross_matrix(k: FloatArray) -> FloatArray:
    K = np.zeros(k.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    return K


def _axis_angle(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rotations (..., 3, 3) by ``angle`` (...) about unit ``axis`` (..., 3) (Rodrigues)."""
    K = _cross_matrix(axis)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return _IDENTITY + s * K + (1.0 - c) * (K @ K)


def _swing(u: FloatArray, v: FloatArray) -> FloatArray:
    """The smallest rotations (..., 3, 3) turning directions ``u`` onto ``v`` (..., 3)."""
    a, b = _unit(u), _unit(v)
    c = (a * b).sum(axis=-1)
    K = _cross_matrix(_cross(a, b))
    opposite = c < -1.0 + 1e-9
    R = _IDENTITY + K + (K @ K) / np.maximum(1.0 + c, 1e-9)[..., None, None]
    if np.any(opposite):  # half a turn about any axis normal to u
        helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        axis = _unit(_cross(a, np.broadcast_to(helper, a.shape)))
        R = np.where(opposite[..., None, None], 2.0 * axis[..., :, None] * axis[..., None, :] - np.eye(3), R)
    return R


# -- kinematics -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Kinematics:
    """Forward kinematics of one skeleton as a few batched products: world rotations level by
    level (``levels``: joints by depth, with their parents), positions as the root plus the sum
    of the world bone vectors on each joint's path (``paths`` (J, J): 1 where column k is joint
    j or one of its ancestors below the root)."""

    parents: NDArray[np.intp]
    offsets: FloatArray
    levels: tuple[tuple[NDArray[np.intp], NDArray[np.intp]], ...]
    paths: FloatArray

    @classmethod
    def of(cls, parents: tuple[int, ...], offsets: FloatArray) -> _Kinematics:
        depth = np.zeros(len(parents), dtype=int)
        paths = np.zeros((len(parents), len(parents)))
        for j, p in enumerate(parents):
            if p >= 0:
                depth[j] = depth[p] + 1
                paths[j] = paths[p]
                paths[j, j] = 1.0
        parent_array = np.maximum(np.asarray(parents), 0)
        levels = tuple(
            (g, parent_array[g]) for d in range(1, depth.max() + 1) if (g := np.flatnonzero(depth == d)).size
        )
        return cls(parent_array, np.asarray(offsets), levels, paths)

    def world_rotations(self, local: FloatArray) -> FloatArray:
        """World rotations (F, J, 3, 3) from local ones."""
        G = local.copy()
        for joints, parents in self.levels:
            G[:, joints] = G[:, parents] @ local[:, joints]
        return G

    def positions(self, world_R: FloatArray, root: FloatArray) -> FloatArray:
        """World joint positions (F, J, 3) from world rotations (F, J, 3, 3) and the root (F, 3)."""
        bones = np.einsum("fjab,jb->fja", world_R[:, self.parents], self.offsets)
        return root[:, None] + np.einsum("jk,fka->fja", self.paths, bones)


# -- binding a rig to the physics links -----------------------------------------------------


@dataclass(frozen=True)
class Binding:
    """A rig with its map resolved: joint ``index`` per mapped link, world rotations
    ``canonical`` (J, 3, 3) and ``positions`` (J, 3) in the canonical pose (module docstring),
    the sole's height ``floor`` there, the pelvis's height above it, the mean leg length
    (hip-knee-ankle) and the foot points (4, 3) in their foot's frame."""

    rig: Rig
    joint_map: JointMap
    index: dict[str, int]
    canonical: FloatArray
    positions: FloatArray
    floor: float
    pelvis_height: float
    leg_length: float
    foot_points: FloatArray

    def points(self, world_R: FloatArray, world_p: FloatArray) -> FloatArray:
        """World foot points (F, 4, 3), ``CONTACT_NAMES`` order, of posed joints."""
        feet = [self.index[f"{c[0]}_foot"] for c in CONTACT_NAMES]
        return world_p[:, feet] + np.einsum("fkij,kj->fki", world_R[:, feet], self.foot_points)


def _descendants(parents: tuple[int, ...], j: int) -> list[int]:
    found, frontier = [], [j]
    while frontier:
        frontier = [k for k, p in enumerate(parents) if p in frontier]
        found += frontier
    return found


def _bone_direction(rig: Rig, index: dict[str, int], P: FloatArray, R: FloatArray, link: str) -> FloatArray:
    """A link's rest direction: towards the next mapped link's joint, else the nearest
    generation of descendants, else the rig's tip, else the previous link's direction."""
    j = index[link]
    parents = rig.skeleton.parents
    following = NEXT_LINK[link]
    if following in index and np.linalg.norm(P[index[following]] - P[j]) > _EPS:
        return _unit(P[index[following]] - P[j])
    generation = [j]
    while True:
        generation = [k for k, p in enumerate(parents) if p in generation]
        if not generation:
            break
        towards = P[generation].mean(axis=0) - P[j]
        if np.linalg.norm(towards) > _EPS:
            return _unit(towards)
    tip = rig.tips.get(rig.names[j])
    if tip is not None:
        return _unit(R[j] @ np.asarray(tip))
    previous = _PREVIOUS_LINK.get(link)
    if previous is None or previous not in index:
        raise RetargetError(f"rig {rig.name!r}: link {link} ({rig.names[j]!r}) has no bone to point with")
    return _bone_direction(rig, index, P, R, previous)


def _pelvis_frame(index: dict[str, int], P: FloatArray) -> FloatArray:
    """Columns forward, left, up of a rig's body at rest (left from the hips, up to the head)."""
    left = _unit(P[index["l_thigh"]] - P[index["r_thigh"]])
    up = P[index["head"]] - P[index["pelvis"]]
    up = _unit(up - np.dot(up, left) * left)
    return np.column_stack([np.cross(left, up), left, up])


@lru_cache(maxsize=1)
def _canonical_directions() -> dict[str, tuple[float, float, float]]:
    """Each link's bone direction in the physics character's rest pose."""
    physics = rig_from_character()
    index = {link: physics.names.index(link) for link in LINKS}
    P, R = rest_transforms(physics.skeleton)
    return {link: tuple(_bone_direction(physics, index, P, R, link)) for link in LINKS}


def bind(rig: Rig, joint_map: JointMap) -> Binding:
    """Resolve ``joint_map`` on ``rig`` and put the rig in the canonical pose."""
    joint_map.check(rig)
    index = {link: rig.names.index(joint) for link, joint in joint_map.joints.items()}
    P0, R0 = rest_transforms(rig.skeleton)
    if np.linalg.norm(P0[index["l_thigh"]] - P0[index["r_thigh"]]) < _EPS:
        raise RetargetError(f"rig {rig.name!r}: the hip joints coincide, so the rig has no left and right")
    to_body = _pelvis_frame(index, P0).T
    canonical_dirs = _canonical_directions()
    mapped = {j: link for link, j in index.items()}
    local = quat_to_matrix(rig.skeleton.rest_rotations)
    C = np.zeros_like(R0)
    for j, parent in enumerate(rig.skeleton.parents):
        link = mapped.get(j)
        if link == "pelvis":
            C[j] = to_body @ R0[j]
        elif link is not None:
            direction = to_body @ _bone_direction(rig, index, P0, R0, link)
            C[j] = _swing(direction, np.asarray(canonical_dirs[link])) @ to_body @ R0[j]
        else:
            C[j] = (C[parent] if parent >= 0 else to_body @ np.eye(3)) @ local[j]
    P = _Kinematics.of(rig.skeleton.parents, rig.skeleton.offsets).positions(
        C[None], rig.skeleton.offsets[:1]
    )[0]
    foot_joints = sorted(
        {
            j
            for s in "lr"
            for j in (index[f"{s}_foot"], *_descendants(rig.skeleton.parents, index[f"{s}_foot"]))
        }
    )
    floor = float(P[foot_joints, 2].min()) - rig.sole
    legs = [
        np.linalg.norm(P[index[f"{s}_shank"]] - P[index[f"{s}_thigh"]])
        + np.linalg.norm(P[index[f"{s}_foot"]] - P[index[f"{s}_shank"]])
        for s in "lr"
    ]
    foot_points = []
    for name in CONTACT_NAMES:
        side = name[0]
        ankle = P[index[f"{side}_foot"]]
        if f"{side}_toes" in index:
            toe = P[index[f"{side}_toes"]]
        else:  # no toe joint: the foot's most forward descendant, else a typical foot length
            below = _descendants(rig.skeleton.parents, index[f"{side}_foot"])
            toe = (
                P[max(below, key=lambda k: P[k, 0])] if below else ankle + [0.09 * float(np.mean(legs)), 0, 0]
            )
        ahead = np.array([toe[0] - ankle[0], toe[1] - ankle[1], 0.0])
        point = toe.copy() if name.endswith("forefoot") else ankle - HEEL_PER_BALL * ahead
        point[2] = floor
        foot_points.append(C[index[f"{side}_foot"]].T @ (point - ankle))
    return Binding(
        rig,
        joint_map,
        index,
        C,
        P,
        floor,
        float(P[index["pelvis"], 2] - floor),
        float(np.mean(legs)),
        np.array(foot_points),
    )


# -- floor contacts -------------------------------------------------------------------------


class _FootPlanter:
    """Targets for the 4 foot points: planted where in contact (settling onto the floor over
    the blend), eased back to the free motion after release, never below z = 0. A point that
    touches down while its partner on the same foot is planted is anchored at the foot's
    length from the partner's anchor (two touching down together: about their midpoint), so
    the two anchors fit the rigid foot once settled and either can stay put when the other
    lets go. Runs on a batch of frames at once and keeps its state between batches, so a clip
    in one batch and the same clip frame by frame give the same targets."""

    def __init__(self, fps: float, foot_lengths: FloatArray) -> None:
        self.blend = max(1, int(round(BLEND_S * fps)))
        self.foot_lengths = np.asarray(foot_lengths, dtype=np.float64)  # heel to forefoot, per side
        self.reset()

    def reset(self) -> None:
        n = len(CONTACT_NAMES)
        self.anchor = np.zeros((n, 3))  # where each point touched down
        self.frames_in = np.full(n, -1)  # frames since touch-down, -1 when free
        self.frames_out = np.full(n, 1 << 20)  # frames since release
        self.release = np.zeros((n, 3))  # target minus free point at release, eased out
        self.last = np.zeros((n, 3))  # the previous frame's targets

    def _anchors_at_touch_down(self, points: FloatArray, contact: BoolArray, touch: BoolArray) -> FloatArray:
        """Where each point would be anchored (F, 4, 3) if it touched down in that frame: the
        free point, moved horizontally to the foot's length from a planted partner."""
        at_touch = points.copy()
        current = self.anchor.copy()  # each point's latest anchor so far
        for f in np.flatnonzero(touch.any(axis=1)):  # a few touch-downs per step: a short loop
            for side, length in enumerate(self.foot_lengths):
                heel, ball = 2 * side, 2 * side + 1
                if touch[f, heel] and touch[f, ball]:
                    along = points[f, ball, :2] - points[f, heel, :2]
                    distance = float(np.hypot(*along))
                    if distance > _EPS:
                        middle = 0.5 * (points[f, ball, :2] + points[f, heel, :2])
                        at_touch[f, heel, :2] = middle - 0.5 * length / distance * along
                        at_touch[f, ball, :2] = middle + 0.5 * length / distance * along
                elif touch[f, heel] != touch[f, ball]:
                    point, partner = (heel, ball) if touch[f, heel] else (ball, heel)
                    if contact[f, partner]:
                        away = points[f, point, :2] - current[partner, :2]
                        if np.hypot(*away) < _EPS:  # right above the partner: the foot's heading
                            away = points[f, point, :2] - points[f, partner, :2]
                        distance = max(float(np.hypot(*away)), 1e-12)
                        at_touch[f, point, :2] = current[partner, :2] + length / distance * away
            current[touch[f]] = at_touch[f, touch[f]]
        return at_touch

    def targets(self, points: FloatArray, contact: BoolArray) -> tuple[FloatArray, NDArray[np.intp]]:
        """Targets (F, 4, 3) for free foot points (F, 4, 3) and contacts (F, 4), and the frames
        (F, 4) since each point touched down (-1 while free)."""
        n_frames = points.shape[0]
        frame = np.arange(n_frames)[:, None]
        before = np.concatenate([(self.frames_in >= 0)[None], contact[:-1]])
        touch = contact & ~before
        touched = np.maximum.accumulate(np.where(touch, frame, -1), axis=0)
        at_touch = self._anchors_at_touch_down(points, contact, touch) if touch.any() else points
        anchor = np.where(
            (touched >= 0)[..., None], at_touch[np.maximum(touched, 0), np.arange(4)], self.anchor
        )
        frames_in = np.where(touched >= 0, frame - touched, self.frames_in + frame + 1)
        settle = np.minimum(1.0, (frames_in + 1) / self.blend)
        planted = anchor.copy()
        planted[..., 2] = (1.0 - settle) * np.maximum(anchor[..., 2], 0.0)
        previous = np.concatenate([self.last[None], planted[:-1]])  # valid where a point lets go
        let_go = ~contact & before
        released = np.maximum.accumulate(np.where(let_go, frame, -1), axis=0)
        safe = np.maximum(released, 0)
        columns = np.arange(4)
        release = np.where(
            (released >= 0)[..., None], previous[safe, columns] - points[safe, columns], self.release
        )
        frames_out = np.where(released >= 0, frame - released, self.frames_out + frame + 1)
        ease = np.maximum(0.0, 1.0 - frames_out / self.blend)[..., None]
        target = np.where(contact[..., None], planted, points + ease * release)
        target[..., 2] = np.maximum(target[..., 2], 0.0)
        self.anchor, self.release, self.last = anchor[-1], release[-1], target[-1]
        frames_in = np.where(contact, frames_in, -1)
        self.frames_in = frames_in[-1]
        self.frames_out = frames_out[-1]
        return target, frames_in


def floor_height(points: FloatArray) -> float:
    """A clip's floor from its foot points (F, 4, 3): the 10th percentile of the lowest point."""
    return float(np.percentile(points[..., 2].min(axis=1), 10.0))


# -- the retargeter -------------------------------------------------------------------------


class Retargeter:
    """Moves motion from a source rig (default: the physics character) onto a target rig.

    ``retarget(clip)`` does a whole clip; ``process_frame`` does one live frame with the same
    result frame by frame (the foot planting keeps state between calls; ``reset`` clears it).
    ``target`` is a rig (bound with ``target_map``, else a suggested map) or a ``Binding``
    made once by ``bind`` for many sources.
    """

    def __init__(
        self,
        target: Rig | Binding,
        target_map: JointMap | None = None,
        source: Rig | None = None,
        source_map: JointMap | None = None,
        *,
        fps: float = 30.0,
        plant_feet: bool = True,
    ) -> None:
        source = source if source is not None else rig_from_character()
        if source_map is None:
            source_map = preset("physcap") if source.name == "physcap" else suggest_mapping(source)
        self.source = bind(source, source_map)
        if isinstance(target, Binding):
            if target_map is not None:
                raise RetargetError("a bound target rig already has its map: give no target_map")
            self.target = target
        else:
            self.target = bind(target, target_map if target_map is not None else suggest_mapping(target))
        self.fps = float(fps)
        self.plant_feet = plant_feet
        links = [link for link in LINKS if link in self.source.index and link in self.target.index]
        self._source_joints = np.array([self.source.index[link] for link in links])
        self._target_joints = np.array([self.target.index[link] for link in links])
        self._offsets = (
            np.swapaxes(self.source.canonical[self._source_joints], -1, -2)
            @ self.target.canonical[self._target_joints]
        )
        t_skel, s_skel = self.target.rig.skeleton, self.source.rig.skeleton
        self._scale = self.target.leg_length / self.source.leg_length
        self._source_kinematics = _Kinematics.of(s_skel.parents, s_skel.offsets)
        self._target_kinematics = _Kinematics.of(t_skel.parents, t_skel.offsets)
        self._target_parents = np.array(t_skel.parents[1:])
        # A joint that is not mapped turns with its nearest mapped ancestor, by the product of
        # the rest rotations on the way (slot len(links): no mapped ancestor, the identity).
        rest = quat_to_matrix(t_skel.rest_rotations)
        slot_of = {j: k for k, j in enumerate(self._target_joints)}
        self._free_joints = np.array([j for j in range(len(t_skel.names)) if j not in slot_of], dtype=np.intp)
        anchors, products = [], []
        for j in self._free_joints:
            product, up = rest[j], t_skel.parents[j]
            while up >= 0 and up not in slot_of:
                product, up = rest[up] @ product, t_skel.parents[up]
            anchors.append(slot_of.get(up, len(links)))
            products.append(product)
        self._free_anchors = np.array(anchors, dtype=np.intp)
        self._free_products = np.array(products).reshape(-1, 3, 3)
        slot = {link: k for k, link in enumerate(links)}
        self._leg_slots = np.array([[slot[f"{s}_{p}"] for p in ("thigh", "shank", "foot")] for s in "lr"])
        self._leg_joints = np.array(
            [[self.target.index[f"{s}_{p}"] for p in ("thigh", "shank", "foot")] for s in "lr"]
        )
        C = self.target.canonical
        feet = self.target.foot_points
        self._foot_lengths = np.linalg.norm(feet[1::2] - feet[0::2], axis=-1)
        self._knee_axes = np.einsum("kji,j->ki", C[self._leg_joints[:, 0]], [0.0, 1.0, 0.0])  # thigh-local
        self._planter = _FootPlanter(self.fps, self._foot_lengths)
        self.source_floor = 0.0  # live input (the physics stage) stands on z = 0

    def reset(self) -> None:
        """Forget the planted feet (a new take)."""
        self._planter.reset()

    # -- one batch of frames ------------------------------------------------------------

    def _pose(self, mapped_R: FloatArray, pelvis: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Target world rotations and positions from the mapped joints' world rotations and the
        pelvis joint's world position (F, 3)."""
        n_frames = mapped_R.shape[0]
        G = np.empty((n_frames, len(self.target.rig.names), 3, 3))
        G[:, self._target_joints] = mapped_R
        if self._free_joints.size:
            anchors = np.concatenate([mapped_R, np.broadcast_to(_IDENTITY, (n_frames, 1, 3, 3))], axis=1)
            G[:, self._free_joints] = anchors[:, self._free_anchors] @ self._free_products
        P = self._target_kinematics.positions(G, np.zeros((n_frames, 3)))
        P += (pelvis - P[:, self.target.index["pelvis"]])[:, None]
        return G, P

    def _source_pose(self, root: FloatArray, local_quats: FloatArray) -> tuple[FloatArray, FloatArray]:
        G = self._source_kinematics.world_rotations(_matrix_from_quat(local_quats))
        return G, self._source_kinematics.positions(G, root)

    def _solve(
        self,
        source_R: FloatArray,
        source_P: FloatArray,
        contacts: BoolArray | None,
        floor: float,
        planter: _FootPlanter,
    ) -> tuple[FloatArray, FloatArray]:
        """Target root positions (F, 3) and local rotations (F, J, 4) from the source's world
        rotations and positions; ``contacts`` (F, 4) or None to leave the feet free."""
        mapped_R = source_R[:, self._source_joints] @ self._offsets
        source_pelvis = source_P[:, self.source.index["pelvis"]]
        pelvis = self._scale * source_pelvis
        pelvis[:, 2] = self.target.pelvis_height + self._scale * (
            source_pelvis[:, 2] - floor - self.source.pelvis_height
        )
        G, P = self._pose(mapped_R, pelvis)
        if self.plant_feet and contacts is not None:
            free = self.target.points(G, P)
            targets, frames_in = planter.targets(free, contacts)
            if not np.array_equal(targets, free):  # feet already where they should be: no IK
                mapped_R, shift = self._fit_legs(mapped_R, G, P, free, targets, frames_in)
                G, P = self._pose(mapped_R, pelvis + shift)
        local = G.copy()
        local[:, 1:] = np.swapaxes(G[:, self._target_parents], -1, -2) @ G[:, 1:]
        return P[:, 0], _quat_from_matrix(local)

    def _fit_legs(
        self,
        mapped_R: FloatArray,
        G: FloatArray,
        P: FloatArray,
        free: FloatArray,
        targets: FloatArray,
        frames_in: NDArray[np.intp],
    ) -> tuple[FloatArray, FloatArray]:
        """Move each foot onto its targets and the leg after it by two-bone IK; lower the
        pelvis where a leg cannot reach. The point planted first is met exactly and the foot
        turns about it towards its partner's target, tilted no lower than the floor; two
        points touching down together (or two free ones) share the misfit."""
        hip, knee, ankle = (P[:, self._leg_joints[:, k]] for k in range(3))  # (F, 2, 3)
        heel, ball = free[:, 0::2], free[:, 1::2]
        heel_t, ball_t = targets[:, 0::2], targets[:, 1::2]
        heel_in, ball_in = frames_in[:, 0::2], frames_in[:, 1::2]
        heel_first, ball_first = heel_in > ball_in, ball_in > heel_in
        direction = _unit(ball_t - heel_t)
        # The partner of a pivot at height h stays above the floor while the foot's slope
        # (heel to forefoot) is at least -h / length (heel pivot) or at most h / length.
        length = self._foot_lengths
        slope = np.clip(
            direction[..., 2],
            np.where(heel_first, -heel_t[..., 2] / length, -1.0),
            np.where(ball_first, ball_t[..., 2] / length, 1.0),
        )
        level = _norm(direction[..., :2])
        tilted = level > 1e-9
        direction[..., :2] *= np.where(tilted, np.sqrt(1.0 - slope**2) / np.where(tilted, level, 1.0), 1.0)[
            ..., None
        ]
        direction[..., 2] = np.where(tilted, slope, direction[..., 2])
        turn = _swing(ball - heel, direction)
        heel_arm = np.einsum("flij,flj->fli", turn, heel - ankle)
        ball_arm = np.einsum("flij,flj->fli", turn, ball - ankle)
        heel_weight = np.where(heel_first, 1.0, np.where(ball_first, 0.0, 0.5))[..., None]
        ankle_t = heel_weight * (heel_t - heel_arm) + (1.0 - heel_weight) * (ball_t - ball_arm)
        # Shared misfits (targets from different frames need not fit the rigid foot): whatever
        # the least squares leaves below the floor is lifted onto it.
        ankle_t[..., 2] += np.maximum(
            0.0, -np.minimum(ankle_t[..., 2] + heel_arm[..., 2], ankle_t[..., 2] + ball_arm[..., 2])
        )
        upper, lower, reach = _norm(knee - hip), _norm(ankle - knee), _norm(ankle_t - hip)
        excess = np.maximum(0.0, reach - _REACH * (upper + lower))
        shift = (excess[..., None] * _unit(ankle_t - hip)).sum(axis=1)
        hip, knee, ankle = hip + shift[:, None], knee + shift[:, None], ankle + shift[:, None]
        to_target = ankle_t - hip
        reach = np.clip(_norm(to_target), np.abs(upper - lower) + 1e-6, _REACH * (upper + lower))
        thigh_R = G[:, self._leg_joints[:, 0]]
        hinge = np.einsum("flij,lj->fli", thigh_R, self._knee_axes)
        normal = _unit(_cross(knee - hip, ankle - knee) + 1e-2 * (upper * lower)[..., None] * hinge)
        bend = np.arccos(np.clip((_unit(knee - hip) * _unit(ankle - knee)).sum(axis=-1), -1.0, 1.0))
        cos_inner = (upper**2 + lower**2 - reach**2) / (2.0 * upper * lower)
        bend_target = np.pi - np.arccos(np.clip(cos_inner, -1.0, 1.0))
        knee_turn = _axis_angle(normal, bend_target - bend)
        new_ankle = knee + np.einsum("flij,flj->fli", knee_turn, ankle - knee)
        hip_turn = _swing(new_ankle - hip, to_target)
        out = mapped_R.copy()
        thigh, shank, foot = (self._leg_slots[:, k] for k in range(3))
        out[:, thigh] = hip_turn @ mapped_R[:, thigh]
        out[:, shank] = hip_turn @ knee_turn @ mapped_R[:, shank]
        out[:, foot] = turn @ mapped_R[:, foot]
        return out, shift

    # -- public API -----------------------------------------------------------------------

    def source_points(self, clip: Clip) -> FloatArray:
        """The source rig's foot points (F, 4, 3) in ``clip``."""
        G, P = self._source_pose(clip.root_positions, clip.rotations)
        return self.source.points(G, P)

    def retarget(self, clip: Clip, *, floor: float | None = None) -> Clip:
        """``clip`` (on the source rig) on the target rig. ``floor``: the source's floor height
        (None: estimated from its feet); contacts from ``clip.contacts`` or else labelled from
        the source's foot points."""
        if clip.skeleton.names != self.source.rig.names:
            raise RetargetError(f"clip's skeleton is not the source rig {self.source.rig.name!r}")
        G, P = self._source_pose(clip.root_positions, clip.rotations)
        points = self.source.points(G, P)
        floor = floor_height(points) if floor is None else float(floor)
        contacts = clip.contacts
        if contacts is None and self.plant_feet:
            contacts = label_contacts(points - [0.0, 0.0, floor], clip.fps if clip.n_frames > 1 else self.fps)
        planter = _FootPlanter(clip.fps if clip.n_frames > 1 else self.fps, self._foot_lengths)
        root, rotations = self._solve(G, P, contacts, floor, planter)
        return Clip(self.target.rig.skeleton, clip.times, root, rotations, contacts)

    def process_frame(
        self,
        root_position: FloatArray,
        rotations: FloatArray,
        contacts: BoolArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """One live frame: the source root (3,) and local rotations (J_s, 4) quat_xyzw, the
        contacts (4,) -> the target root (3,) and local rotations (J_t, 4)."""
        G, P = self._source_pose(
            np.asarray(root_position, dtype=np.float64)[None], np.asarray(rotations)[None]
        )
        flags = None if contacts is None else np.asarray(contacts, dtype=bool)[None]
        root, local = self._solve(G, P, flags, self.source_floor, self._planter)
        return root[0], local[0]
