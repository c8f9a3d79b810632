"""VMC protocol output (OSC over UDP) for VRM/Unity avatars, and its decoding.

A VMC *Marionette* (EVMC4U, VMC4UE, VSeeFace's receiver, ...) listens on port 39539 for
OSC bundles from a *Performer*. Per frame we send, with the argument types of the VMC
spec (protocol.vmc.info, Marionette spec):

- ``/VMC/Ext/Root/Pos`` (s "root", f p.x p.y p.z, f q.x q.y q.z q.w): the avatar root, on
  the floor under the hips, unrotated;
- ``/VMC/Ext/Bone/Pos`` (s name, f p.x p.y p.z, f q.x q.y q.z q.w) per mapped bone: its
  local position and rotation, Unity ``HumanBodyBones`` names; Hips's position is its
  height over the root;
- ``/VMC/Ext/OK`` (i loaded=1, i calibration state=3, i calibration mode=0, i tracking=1)
  and ``/VMC/Ext/T`` (f seconds since the stream's first frame).

Unity is left-handed, Y up, metres, avatars face +Z: our (x forward, y left, z up) becomes
Unity (X = -y, Y = z, Z = x). VMC rotations are those of a humanoid whose bones are all
unrotated in T-pose (a normalised VRM). ``VmcMapping`` says which skeleton joint drives
which bone and how the skeleton's rest pose differs from that T-pose.

Every datagram is a bundle of at most ``MAX_DATAGRAM`` bytes (a frame takes two or three).
OSC is written here from precomputed message prefixes (one ``tobytes`` per frame instead of
one builder object per message); python-osc decodes every datagram in the tests and in
``decode_bundle``, as the independent peer.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray
from ..errors import RetargetError
from ..geometry import quat_multiply
from ..records import Skeleton
from .protocol import MAX_DATAGRAM, DatagramError, DropReason, StreamPose

DEFAULT_VMC_PORT = 39539
ROOT_ADDRESS = "/VMC/Ext/Root/Pos"
BONE_ADDRESS = "/VMC/Ext/Bone/Pos"
OK_ADDRESS = "/VMC/Ext/OK"
TIME_ADDRESS = "/VMC/Ext/T"
OK_ARGS = (1, 3, 0, 1)  # loaded, calibrated, normal mode, tracking

# Unity's HumanBodyBones and each one's parent in the humanoid hierarchy (optional bones
# included; a receiver's avatar may lack some of them).
_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Little")
_SEGMENTS = ("Proximal", "Intermediate", "Distal")
HUMAN_BONE_PARENTS: dict[str, str | None] = {
    "Hips": None,
    "Spine": "Hips",
    "Chest": "Spine",
    "UpperChest": "Chest",
    "Neck": "UpperChest",
    "Head": "Neck",
    "LeftEye": "Head",
    "RightEye": "Head",
    "Jaw": "Head",
    **{
        f"{side}{bone}": f"{side}{parent}" if parent != "UpperChest" and parent != "Hips" else parent
        for side in ("Left", "Right")
        for bone, parent in (
            ("Shoulder", "UpperChest"),
            ("UpperArm", "Shoulder"),
            ("LowerArm", "UpperArm"),
            ("Hand", "LowerArm"),
            ("UpperLeg", "Hips"),
            ("LowerLeg", "UpperLeg"),
            ("Foot", "LowerLeg"),
            ("Toes", "Foot"),
        )
    },
    **{
        f"{side}{finger}{segment}": f"{side}{finger}{_SEGMENTS[i - 1]}" if i else f"{side}Hand"
        for side in ("Left", "Right")
        for finger in _FINGERS
        for i, segment in enumerate(_SEGMENTS)
    },
}

# The physics character's 20 links (``Character().skeleton``) to HumanBodyBones.
CHARACTER_BONES: dict[str, str] = {
    "pelvis": "Hips",
    "abdomen": "Spine",
    "thorax": "Chest",
    "head": "Head",
    **{
        f"{s}_{link}": f"{side}{bone}"
        for s, side in (("l", "Left"), ("r", "Right"))
        for link, bone in (
            ("clavicle", "Shoulder"),
            ("upper_arm", "UpperArm"),
            ("forearm", "LowerArm"),
            ("hand", "Hand"),
            ("thigh", "UpperLeg"),
            ("shank", "LowerLeg"),
            ("foot", "Foot"),
            ("toes", "Toes"),
        )
    },
}
# Its rest pose hangs the arms at the sides, palms in; abducting them 90 degrees about the
# forward axis gives the T-pose (palms down). Forearms and hands inherit the rotation.
CHARACTER_TPOSE: dict[str, tuple[float, float, float, float]] = {
    "l_upper_arm": tuple(Rotation.from_euler("x", 90, degrees=True).as_quat()),
    "r_upper_arm": tuple(Rotation.from_euler("x", -90, degrees=True).as_quat()),
}
# A CMU mocap skeleton (the "Motionbuilder-friendly" BVH names, as ../shared/data/mocap/cmu
# has them) to HumanBodyBones. Its rest faces -y in our world with the arms out: a quarter turn
# about z faces it +x in a T-pose.
CMU_BONES: dict[str, str] = {
    "Hips": "Hips",
    "LowerBack": "Spine",
    "Spine1": "Chest",
    "Neck": "Neck",
    "Head": "Head",
    **{
        f"{side}{cmu}": f"{side}{bone}"
        for side in ("Left", "Right")
        for cmu, bone in (
            ("Shoulder", "Shoulder"),
            ("Arm", "UpperArm"),
            ("ForeArm", "LowerArm"),
            ("Hand", "Hand"),
            ("UpLeg", "UpperLeg"),
            ("Leg", "LowerLeg"),
            ("Foot", "Foot"),
            ("ToeBase", "Toes"),
        )
    },
}
CMU_TPOSE: dict[str, tuple[float, float, float, float]] = {
    "Hips": tuple(Rotation.from_euler("z", 90, degrees=True).as_quat())
}

# Our world (x forward, y left, z up) to Unity's (X right, Y up, Z forward): a reflection.
M_UNITY_WORLD: FloatArray = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
M_UNITY_WORLD.flags.writeable = False
_IDENTITY = np.array([[0.0, 0.0, 0.0, 1.0]])


def quat_conjugate(q: NDArray) -> NDArray:
    """Inverse of unit ``quat_xyzw`` quaternions."""
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def unity_position(p: NDArray) -> NDArray:
    """(..., 3) positions in our world to Unity's axes."""
    return np.stack([-p[..., 1], p[..., 2], p[..., 0]], axis=-1)


def unity_rotation(q: NDArray) -> NDArray:
    """(..., 4) ``quat_xyzw`` in our world to Unity's axes: M R M^T for the reflection M.

    A rotation's axis is a pseudovector, so it maps to det(M) M axis = (y, -z, -x).
    """
    return np.stack([q[..., 1], -q[..., 2], -q[..., 0], q[..., 3]], axis=-1)


@dataclass(frozen=True)
class VmcMapping:
    """Which skeleton joint drives which HumanBodyBone, and the skeleton's way to T-pose.

    ``bones``: joint name -> HumanBodyBones name (Hips required); ``tpose``: joint name ->
    ``quat_xyzw`` world rotation that turns that joint's subtree from the skeleton's rest
    pose into a T-pose facing +x (absent joints inherit their parent's, the root identity).
    """

    skeleton: Skeleton
    bones: Mapping[str, str]
    tpose: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = self.skeleton.names
        for joint in [*self.bones, *self.tpose]:
            if joint not in names:
                raise RetargetError(f"VMC mapping: skeleton has no joint {joint!r}")
        for bone in self.bones.values():
            if bone not in HUMAN_BONE_PARENTS:
                raise RetargetError(f"VMC mapping: {bone!r} is not a Unity HumanBodyBones name")
        if len(set(self.bones.values())) != len(self.bones):
            raise RetargetError("VMC mapping: a HumanBodyBone is driven by two joints")
        if "Hips" not in self.bones.values():
            raise RetargetError("VMC mapping: no joint drives Hips")
        for joint, bone in self.bones.items():
            ancestor = self.mapped_ancestor(names.index(joint))
            if (ancestor is None) != (bone == "Hips") or (
                ancestor is not None and not _is_human_ancestor(self.bones[names[ancestor]], bone)
            ):
                raise RetargetError(
                    f"VMC mapping: {joint!r} -> {bone!r} does not sit below "
                    f"{'nothing' if ancestor is None else self.bones[names[ancestor]]!r}"
                    " as in Unity's humanoid"
                )

    @classmethod
    def character(cls, skeleton: Skeleton) -> VmcMapping:
        """The physics character's mapping (``Character().skeleton``, any body size)."""
        return cls(skeleton, CHARACTER_BONES, CHARACTER_TPOSE)

    def mapped_ancestor(self, j: int) -> int | None:
        """The nearest proper ancestor of joint ``j`` that drives a bone, or None."""
        parent = self.skeleton.parents[j]
        while parent >= 0 and self.skeleton.names[parent] not in self.bones:
            parent = self.skeleton.parents[parent]
        return parent if parent >= 0 else None


def _is_human_ancestor(ancestor: str, bone: str) -> bool:
    parent = HUMAN_BONE_PARENTS[bone]
    while parent is not None and parent != ancestor:
        parent = HUMAN_BONE_PARENTS[parent]
    return parent == ancestor


def _osc_string(text: str) -> bytes:
    data = text.encode() + b"\0"
    return data + b"\0" * (-len(data) % 4)


def _osc_message(address: str, tags: str, args: bytes) -> bytes:
    return _osc_string(address) + _osc_string("," + tags) + args


def _element(message: bytes) -> bytes:
    """A bundle element: the message preceded by its size."""
    return struct.pack(">i", len(message)) + message


_BUNDLE_HEADER = b"#bundle\0" + struct.pack(">Q", 1)  # timetag 1 = "immediately"
_ELEMENT_OVERHEAD = 4


class VmcEncoder:
    """Turns poses of one skeleton into VMC bundles (stateless after construction)."""

    def __init__(self, mapping: VmcMapping) -> None:
        self.mapping = mapping
        sk = mapping.skeleton
        n = len(sk.names)
        rest = np.array(sk.rest_rotations, dtype=np.float64)
        offsets = np.array(sk.offsets)  # writable: scipy rejects read-only input
        rest_world = np.zeros((n, 4))
        tpose = np.zeros((n, 4))
        for j, parent in enumerate(sk.parents):
            rest_world[j] = rest[j] if parent < 0 else quat_multiply(rest_world[parent], rest[j])
            given = mapping.tpose.get(sk.names[j])
            tpose[j] = given if given is not None else ([0, 0, 0, 1.0] if parent < 0 else tpose[parent])
        tpose /= np.linalg.norm(tpose, axis=1, keepdims=True)
        # World rotation of joint j in the T-pose, and its T-pose position.
        tpose_world = quat_multiply(tpose, rest_world)
        tpose_position = np.zeros((n, 3))
        for j, parent in enumerate(sk.parents):
            if parent >= 0:
                turned = Rotation.from_quat(tpose_world[parent]).apply(offsets[j])
                tpose_position[j] = tpose_position[parent] + turned
        # The VMC bone's world rotation is W_j K_j, W_j the joint's: identity when the joint is in T-pose.
        k = quat_conjugate(tpose_world)
        joints = [sk.names.index(name) for name in sk.names if name in mapping.bones]
        ancestors = [mapping.mapped_ancestor(j) for j in joints]
        self.bone_names = tuple(mapping.bones[sk.names[j]] for j in joints)
        self._hips = self.bone_names.index("Hips")
        # Path of local rotations from the mapped ancestor (exclusive) down to the joint,
        # padded with an identity row (index n) to one length.
        paths = []
        for j, a in zip(joints, ancestors):
            path = [j]
            while sk.parents[path[-1]] != (-1 if a is None else a):
                path.append(sk.parents[path[-1]])
            paths.append(path[::-1])
        self._hips_path = paths[self._hips]
        width = max(len(p) for p in paths)
        self._paths = np.array([p + [n] * (width - len(p)) for p in paths])
        # The Unity local rotation is U(K_a^-1 * chain * K_j), linear in the chain: one 4x4 map per bone.
        k_ancestor_inv = np.array([[0, 0, 0, 1.0] if a is None else tpose_world[a] for a in ancestors])
        basis = np.eye(4)
        left = np.swapaxes(quat_multiply(k_ancestor_inv[:, None], basis), 1, 2)
        right = np.swapaxes(quat_multiply(basis, k[joints][:, None]), 1, 2)
        self._maps = unity_rotation(basis).T @ left @ right
        # Hamilton product as a bilinear tensor: (a * b)_i = T_ijk a_j b_k (one einsum per step).
        self._product = np.moveaxis(quat_multiply(basis[:, None], basis[None, :]), -1, 0)
        self._offsets = offsets
        local_positions = [
            np.zeros(3) if a is None else tpose_position[j] - tpose_position[a]
            for j, a in zip(joints, ancestors)
        ]
        self.bone_positions = unity_position(np.array(local_positions))
        # Each message's bytes up to its seven floats, bundle-element size included: the
        # per-frame work is then one float32 conversion and a join.
        root = _osc_message(ROOT_ADDRESS, "sfffffff", _osc_string("root") + bytes(28))
        self._root_prefix = _element(root)[:-28]
        self._prefixes = [
            _element(_osc_message(BONE_ADDRESS, "sfffffff", _osc_string(name) + bytes(28)))[:-28]
            for name in self.bone_names
        ]
        self._ok = _element(_osc_message(OK_ADDRESS, "iiii", struct.pack(">4i", *OK_ARGS)))
        self._time_prefix = _element(_osc_message(TIME_ADDRESS, "f", bytes(4)))[:-4]
        # Bundle boundaries: consecutive messages, each bundle within MAX_DATAGRAM.
        sizes = [
            len(self._root_prefix) + 28,
            *(len(p) + 28 for p in self._prefixes),
            len(self._ok),
            len(self._time_prefix) + 4,
        ]
        self._splits, used = [], len(_BUNDLE_HEADER)
        for i, size in enumerate(sizes):
            if used + size > MAX_DATAGRAM:
                self._splits.append(i)
                used = len(_BUNDLE_HEADER)
            used += size

    def bones(self, pose: StreamPose) -> tuple[FloatArray, FloatArray]:
        """Root position (3,) and per-bone (B, 7) position + ``quat_xyzw``, in Unity axes."""
        local = np.concatenate((pose.rotations, _IDENTITY))
        chain = local[self._paths[:, 0]]
        for column in self._paths.T[1:]:  # only rigs with joints between mapped ones
            chain = np.einsum("ijk,bj,bk->bi", self._product, chain, local[column])
        hips = pose.root_position
        world = local[self._hips_path[0]]
        for j in self._hips_path[1:]:  # only rigs whose hips are not the root joint
            hips = hips + Rotation.from_quat(world).apply(self._offsets[j])
            world = quat_multiply(world, local[j])
        values = np.zeros((len(self.bone_names), 7))
        values[:, :3] = self.bone_positions
        values[:, 3:] = (self._maps @ chain[:, :, None])[:, :, 0]
        hips_unity = M_UNITY_WORLD @ hips
        values[self._hips, :3] = (0.0, hips_unity[1], 0.0)
        return np.array([hips_unity[0], 0.0, hips_unity[2]]), values

    def encode(self, pose: StreamPose, elapsed: float) -> list[bytes]:
        """The bundles of one frame; ``elapsed``: seconds since the stream's first frame."""
        root, values = self.bones(pose)
        packed = values.astype(">f4").tobytes()
        elements = [self._root_prefix + struct.pack(">7f", *root, 0.0, 0.0, 0.0, 1.0)]
        elements += [prefix + packed[28 * i : 28 * i + 28] for i, prefix in enumerate(self._prefixes)]
        elements += [self._ok, self._time_prefix + struct.pack(">f", elapsed)]
        bounds = [0, *self._splits, len(elements)]
        return [_BUNDLE_HEADER + b"".join(elements[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


@dataclass(frozen=True, slots=True)
class VmcMessage:
    """One decoded VMC message: its address and arguments."""

    address: str
    args: tuple


def decode_bundle(datagram: bytes) -> list[VmcMessage]:
    """The messages of one OSC datagram, decoded by python-osc, those used here checked.

    Raises ``DatagramError``: ``BAD_OSC`` when it is not OSC, ``BAD_VMC_ARGS`` when a root,
    bone or time message does not carry the VMC spec's arguments (``_args_fit``) or the
    datagram holds more than one time message (each ends a frame: one frame per datagram).
    """
    from pythonosc.osc_packet import OscPacket, ParseError

    _check_osc(datagram)
    try:
        packet = OscPacket(datagram)
    except (ParseError, ValueError, IndexError, struct.error) as exc:
        raise DatagramError(DropReason.BAD_OSC, f"not an OSC datagram: {exc}") from exc
    messages = []
    for timed in packet.messages:
        message = VmcMessage(timed.message.address, tuple(timed.message.params))
        tags = _type_tags(timed.message.dgram)
        if not _args_fit(message, tags, len(timed.message.dgram)):
            raise DatagramError(
                DropReason.BAD_VMC_ARGS, f"{message.address}: arguments ,{tags[:40]} are not the VMC spec's"
            )
        messages.append(message)
    if sum(message.address == TIME_ADDRESS for message in messages) > 1:
        raise DatagramError(DropReason.BAD_VMC_ARGS, f"more than one {TIME_ADDRESS} in one datagram")
    return messages


# The arguments of the messages used here, numbers written "n": root (name, position, rotation,
# and in VMC 2.1 optionally scale and offset), bone (HumanBodyBones name, position, rotation),
# time. A number is an OSC int32, int64, float32 or float64 (python-osc makes an RGBA colour an
# int too, hence the check on type tags rather than on values), and must be finite.
_ARGUMENTS = {
    ROOT_ADDRESS: ("s" + "n" * 7, "s" + "n" * 13),
    BONE_ADDRESS: ("s" + "n" * 7,),
    TIME_ADDRESS: ("n",),
}
_NUMBER_TAGS_AS_N = str.maketrans("ihfd", "nnnn")


def _args_fit(message: VmcMessage, tags: str, size: int) -> bool:
    """Whether a message of ``size`` bytes carries what the VMC spec says (other addresses:
    blend shapes, cameras, ... are not used here and pass as they are).

    The size is checked against the type tags because python-osc reads a float cut off at the
    end of a message as if zero bytes followed (a leniency for one sender).
    """
    shapes = _ARGUMENTS.get(message.address)
    if shapes is None:
        return True
    if tags.translate(_NUMBER_TAGS_AS_N) not in shapes:
        return False
    named = tags[0] == "s"
    if message.address == BONE_ADDRESS and message.args[0] not in HUMAN_BONE_PARENTS:
        return False
    expected = (
        _padded(len(message.address.encode()) + 1)
        + _padded(len(tags) + 2)
        + (_padded(len(message.args[0].encode()) + 1) if named else 0)
        + sum(8 if tag in "hd" else 4 for tag in tags[named:])
    )
    return size == expected and all(map(math.isfinite, message.args[named:]))


def _padded(size: int) -> int:
    """``size`` rounded up to OSC's 4-byte alignment."""
    return size + -size % 4


def _type_tags(message: bytes) -> str:
    """An OSC message's type tags without the comma ("" for none), once ``_check_osc`` passed it."""
    tags_at = message.find(b"\0") + 4 & ~3
    if tags_at >= len(message):
        return ""
    tags_end = message.find(b"\0", tags_at)
    return message[tags_at + 1 : tags_end if tags_end >= 0 else len(message)].decode("ascii")


# python-osc skips (and logs a warning for) bundle elements it cannot identify and type tags
# it does not know: checked first, so that a bad datagram is refused whole, without a log storm.
_KNOWN_TAGS = frozenset(b"ihfdsbrmtTFN[]")


def _check_osc(data: bytes) -> None:
    if data.startswith(b"#bundle\0"):
        at = len(_BUNDLE_HEADER)
        if len(data) < at:
            raise DatagramError(DropReason.BAD_OSC, "OSC bundle: truncated time tag")
        while at < len(data):
            size = int.from_bytes(data[at : at + 4], "big", signed=True)
            if at + 4 > len(data) or size <= 0 or at + 4 + size > len(data):
                raise DatagramError(DropReason.BAD_OSC, "OSC bundle: element size out of bounds")
            _check_osc(data[at + 4 : at + 4 + size])
            at += 4 + size
    elif data.startswith(b"/"):
        if len(data) % 4:
            raise DatagramError(DropReason.BAD_OSC, "OSC message: size not a multiple of 4")
        tags_at = data.find(b"\0") + 4 & ~3
        if 0 < tags_at < len(data):
            tags_end = data.find(b"\0", tags_at)
            if not set(data[tags_at + 1 : tags_end if tags_end >= 0 else len(data)]) <= _KNOWN_TAGS:
                raise DatagramError(DropReason.BAD_OSC, "OSC message: unknown argument type tag")
    else:
        raise DatagramError(DropReason.BAD_OSC, "OSC datagram: neither a message nor a bundle")
