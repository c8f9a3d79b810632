"""The physcap stream protocol, version 1: pure record <-> datagram functions.

``docs/stream-protocol.md`` is the specification; this module is its reference codec.
Two messages: a *skeleton* (joint names, parents, rest offsets and rotations, units, up
axis), split into parts so that every datagram stays within ``MAX_DATAGRAM`` bytes, and a
*frame* per pose. Both exist as compact little-endian binary and as a JSON variant for
debugging; ``decode`` tells them apart by the first byte and raises only ``FormatError``.

Precision on the wire: the skeleton and the frame timestamp are float64 (exact); root
positions, rotations and forces are float32, so a decoded pose equals the sent one rounded
to float32, and decoding then re-encoding gives the same bytes.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import FormatError
from ..records import CONTACT_NAMES, BoolArray, Clip, FloatArray, Skeleton, frozen_array

VERSION = 1
MAGIC = b"PCST"
MAX_DATAGRAM = 1200
DEFAULT_PORT = 9763
UP_AXIS = "Z"
HANDEDNESS = "R"
METRES_PER_UNIT = 1.0

KIND_SKELETON = 1
KIND_FRAME = 2
FLAG_CONTACTS = 0x01
FLAG_FORCES = 0x02

_HEADER = struct.Struct("<4sBBI")  # magic, version, kind, skeleton id
_PART = struct.Struct("<HH")  # part index, part count
_FRAME = struct.Struct("<IIdHBB")  # sequence, frame index, t, joint count, flags, contact bits
_SKELETON_HEAD = struct.Struct("<HccI")  # joint count, up axis, handedness, reserved (0)
_FRAME_FIXED = _HEADER.size + _FRAME.size + 3 * 4  # without rotations and forces
_FORCES_BYTES = len(CONTACT_NAMES) * 3 * 4
MAX_FRAME_JOINTS = (MAX_DATAGRAM - _FRAME_FIXED - _FORCES_BYTES) // 16
_PART_CHUNK = MAX_DATAGRAM - _HEADER.size - _PART.size
_CONTACT_BITS = np.array([1 << i for i in range(len(CONTACT_NAMES))], dtype=np.uint8)
_NORM_TOLERANCE = 1e-5  # float32 rounding moves a unit quaternion's norm by about 1e-7


@dataclass(frozen=True, slots=True)
class StreamPose:
    """One streamed pose.

    ``t``: capture time, seconds; ``frame_index``: the source frame, >= 0;
    ``root_position``: (3,) metres, world; ``rotations``: (J, 4) ``quat_xyzw`` local
    rotations (a ``Clip`` frame's); ``contacts``: (4,) flags in ``CONTACT_NAMES`` order or
    None when unknown; ``forces``: (4, 3) contact forces, newtons, world, or None.
    """

    t: float
    frame_index: int
    root_position: FloatArray
    rotations: FloatArray
    contacts: BoolArray | None = None
    forces: FloatArray | None = None

    def __post_init__(self) -> None:
        if not (0 <= self.frame_index <= 0xFFFFFFFF) or not np.isfinite(self.t):
            raise FormatError(f"stream pose: bad frame index {self.frame_index} or time {self.t}")
        object.__setattr__(self, "root_position", frozen_array(self.root_position, (3,), "root_position"))
        rotations = frozen_array(self.rotations, (-1, 4), "rotations")
        squared_norms = np.einsum("ij,ij->i", rotations, rotations)
        if rotations.size and not (1.0 - 2 * _NORM_TOLERANCE <= squared_norms.min()
                                   and squared_norms.max() <= 1.0 + 2 * _NORM_TOLERANCE):
            raise FormatError("stream pose: rotations must be unit quaternions")
        object.__setattr__(self, "rotations", rotations)
        n = len(CONTACT_NAMES)
        if self.contacts is not None:
            object.__setattr__(self, "contacts", frozen_array(self.contacts, (n,), "contacts", np.bool_))
        if self.forces is not None:
            object.__setattr__(self, "forces", frozen_array(self.forces, (n, 3), "forces"))

    @classmethod
    def from_clip(cls, clip: Clip, i: int, forces: FloatArray | None = None) -> StreamPose:
        """Frame ``i`` of ``clip`` as a pose; ``forces`` (4, 3) are the frame's contact forces."""
        contacts = None if clip.contacts is None else clip.contacts[i]
        return cls(float(clip.times[i]), i, clip.root_positions[i], clip.rotations[i], contacts, forces)


@dataclass(frozen=True, slots=True)
class SkeletonPart:
    """One datagram of a skeleton message: ``chunk`` is part ``index`` of ``count``."""

    skeleton_id: int
    index: int
    count: int
    chunk: bytes
    is_json: bool = False


@dataclass(frozen=True, slots=True)
class SkeletonMessage:
    """A whole skeleton message, as reassembled from its parts."""

    skeleton_id: int
    skeleton: Skeleton
    metres_per_unit: float = METRES_PER_UNIT
    up_axis: str = UP_AXIS
    handedness: str = HANDEDNESS


@dataclass(frozen=True, slots=True)
class FrameMessage:
    """A decoded frame: the pose, its sender's sequence number and skeleton id."""

    skeleton_id: int
    sequence: int
    pose: StreamPose


Message = SkeletonPart | FrameMessage


# -- skeleton -----------------------------------------------------------------------------


def skeleton_payload(skeleton: Skeleton) -> bytes:
    """The skeleton message's payload before it is split into parts."""
    names = [name.encode() for name in skeleton.names]
    if any(len(name) > 255 for name in names) or len(names) > 0xFFFF:
        raise FormatError("skeleton: joint names must be at most 255 bytes, joints at most 65535")
    return b"".join([
        _SKELETON_HEAD.pack(len(names), UP_AXIS.encode(), HANDEDNESS.encode(), 0),
        struct.pack("<d", METRES_PER_UNIT),
        np.asarray(skeleton.parents, dtype="<i2").tobytes(),
        np.asarray(skeleton.offsets, dtype="<f8").tobytes(),
        np.asarray(skeleton.rest_rotations, dtype="<f8").tobytes(),
        *(bytes([len(name)]) + name for name in names),
    ])


def skeleton_id(skeleton: Skeleton) -> int:
    """The id frames refer to: CRC-32 of the skeleton payload (it doubles as its checksum)."""
    return zlib.crc32(skeleton_payload(skeleton))


def encode_skeleton(skeleton: Skeleton) -> list[bytes]:
    """The binary skeleton message as datagrams of at most ``MAX_DATAGRAM`` bytes."""
    payload = skeleton_payload(skeleton)
    sid = zlib.crc32(payload)
    chunks = [payload[i : i + _PART_CHUNK] for i in range(0, len(payload), _PART_CHUNK)]
    header = _HEADER.pack(MAGIC, VERSION, KIND_SKELETON, sid)
    return [header + _PART.pack(i, len(chunks)) + chunk for i, chunk in enumerate(chunks)]


def decode_skeleton_payload(payload: bytes, sid: int) -> SkeletonMessage:
    """A skeleton message from its reassembled payload; the CRC-32 must equal ``sid``."""
    if zlib.crc32(payload) != sid:
        raise FormatError("skeleton message: checksum does not match its id")
    if len(payload) < _SKELETON_HEAD.size + 8:
        raise FormatError("skeleton message: truncated")
    n, up, hand, _ = _SKELETON_HEAD.unpack_from(payload)
    (metres_per_unit,) = struct.unpack_from("<d", payload, _SKELETON_HEAD.size)
    at = _SKELETON_HEAD.size + 8
    arrays_end = at + n * (2 + 24 + 32)
    if len(payload) < arrays_end:
        raise FormatError("skeleton message: truncated joint arrays")
    parents = np.frombuffer(payload, "<i2", n, at)
    offsets = np.frombuffer(payload, "<f8", 3 * n, at + 2 * n).reshape(n, 3)
    rest = np.frombuffer(payload, "<f8", 4 * n, at + 26 * n).reshape(n, 4)
    names, at = [], arrays_end
    for _ in range(n):
        if at >= len(payload) or at + 1 + payload[at] > len(payload):
            raise FormatError("skeleton message: truncated joint names")
        try:
            names.append(payload[at + 1 : at + 1 + payload[at]].decode())
        except UnicodeDecodeError as exc:
            raise FormatError("skeleton message: a joint name is not UTF-8") from exc
        at += 1 + payload[at]
    if at != len(payload):
        raise FormatError("skeleton message: trailing bytes")
    skeleton = Skeleton(tuple(names), tuple(int(p) for p in parents), offsets, rest)
    return SkeletonMessage(sid, skeleton, metres_per_unit, up.decode("latin-1"), hand.decode("latin-1"))


class SkeletonAssembler:
    """Collects skeleton parts until a whole message is there.

    At most ``limit`` incomplete messages and ``limit`` skeletons are kept (oldest dropped
    first), so a flood of bogus parts cannot grow the receiver's memory.
    """

    def __init__(self, limit: int = 8) -> None:
        self.limit = limit
        self._parts: dict[tuple[int, bool, int], dict[int, bytes]] = {}
        self.skeletons: dict[int, SkeletonMessage] = {}

    def add(self, part: SkeletonPart) -> SkeletonMessage | None:
        """Add a part; returns the message when this part completes one never seen before."""
        if part.skeleton_id in self.skeletons:
            return None
        if not 0 <= part.index < part.count:
            raise FormatError(f"skeleton part: index {part.index} of {part.count}")
        key = (part.skeleton_id, part.is_json, part.count)
        parts = self._parts.setdefault(key, {})
        _evict(self._parts, self.limit)
        parts[part.index] = part.chunk
        if len(parts) < part.count:
            return None
        del self._parts[key]
        chunks = [parts[i] for i in range(part.count)]
        payload = _join_json_parts(chunks) if part.is_json else b"".join(chunks)
        message = decode_skeleton_payload(payload, part.skeleton_id)
        self.skeletons[part.skeleton_id] = message
        _evict(self.skeletons, self.limit)
        return message


def _evict(table: dict, limit: int) -> None:
    """Drop the oldest entries of an insertion-ordered dict beyond ``limit``."""
    while len(table) > limit:
        del table[next(iter(table))]


# -- frames -------------------------------------------------------------------------------


def encode_frame(pose: StreamPose, sid: int, sequence: int) -> bytes:
    """One binary frame datagram for ``pose``; ``sequence`` counts the sender's frames (mod 2**32)."""
    n = pose.rotations.shape[0]
    if n > MAX_FRAME_JOINTS:
        raise FormatError(f"frame: {n} joints do not fit a datagram (at most {MAX_FRAME_JOINTS})")
    flags, bits = 0, 0
    if pose.contacts is not None:
        flags, bits = FLAG_CONTACTS, int(_CONTACT_BITS[pose.contacts].sum())
    parts = [
        _HEADER.pack(MAGIC, VERSION, KIND_FRAME, sid),
        _FRAME.pack(sequence & 0xFFFFFFFF, pose.frame_index, pose.t, n,
                    flags | (FLAG_FORCES if pose.forces is not None else 0), bits),
        pose.root_position.astype("<f4").tobytes(),
        pose.rotations.astype("<f4").tobytes(),
    ]
    if pose.forces is not None:
        parts.append(pose.forces.astype("<f4").tobytes())
    return b"".join(parts)


def _decode_frame(datagram: bytes, sid: int) -> FrameMessage:
    if len(datagram) < _FRAME_FIXED:
        raise FormatError("frame: truncated header")
    sequence, index, t, n, flags, bits = _FRAME.unpack_from(datagram, _HEADER.size)
    forces_bytes = _FORCES_BYTES if flags & FLAG_FORCES else 0
    if flags & ~(FLAG_CONTACTS | FLAG_FORCES) or len(datagram) != _FRAME_FIXED + 16 * n + forces_bytes:
        raise FormatError(f"frame: {len(datagram)} bytes do not match {n} joints and flags {flags:#x}")
    values = np.frombuffer(datagram, "<f4", offset=_HEADER.size + _FRAME.size).astype(np.float64)
    contacts = (bits & _CONTACT_BITS) != 0 if flags & FLAG_CONTACTS else None
    forces = values[3 + 4 * n :].reshape(-1, 3) if forces_bytes else None
    pose = StreamPose(t, index, values[:3], values[3 : 3 + 4 * n].reshape(n, 4), contacts, forces)
    return FrameMessage(sid, sequence, pose)


# -- JSON variant -------------------------------------------------------------------------
# The same messages as JSON objects, for reading with a JSON library while debugging a
# plugin. Values are rounded to 6 decimals (1e-6 of a quaternion component, a micrometre,
# a millinewton) so that the character's 20 joints fit a datagram; the decoder renormalises
# quaternions. Skeleton parts are each a whole JSON object holding a run of joints.

_JSON_DECIMALS = 6


def _rounded(values: NDArray) -> list:
    return np.round(np.asarray(values, dtype=np.float64), _JSON_DECIMALS).tolist()


def _dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _json_head(kind: str, sid: int) -> dict:
    return {"magic": MAGIC.decode(), "version": VERSION, "type": kind, "skeleton_id": sid}


def encode_skeleton_json(skeleton: Skeleton) -> list[bytes]:
    """The skeleton message as JSON datagrams, each a whole object with a run of joints (exact floats)."""
    n = len(skeleton.names)
    head = {**_json_head("skeleton", skeleton_id(skeleton)), "part": 0, "parts": 0, "joint_count": n,
            "metres_per_unit": METRES_PER_UNIT, "up_axis": UP_AXIS, "handedness": HANDEDNESS}

    def run(first: int, stop: int) -> dict:
        return {**head, "first_joint": first, "names": list(skeleton.names[first:stop]),
                "parents": list(skeleton.parents[first:stop]),
                "offsets": skeleton.offsets[first:stop].tolist(),
                "rest_rotations": skeleton.rest_rotations[first:stop].tolist()}

    def fits(first: int, stop: int) -> bool:  # room left for the real part numbers
        return len(_dumps(run(first, stop))) <= MAX_DATAGRAM - 8

    runs, first = [], 0
    while first < n:
        if not fits(first, first + 1):
            raise FormatError(f"skeleton: joint {skeleton.names[first]!r} alone does not fit a JSON datagram")
        stop = first + 1
        while stop < n and fits(first, stop + 1):
            stop += 1
        runs.append((first, stop))
        first = stop
    return [_dumps({**run(a, b), "part": i, "parts": len(runs)}) for i, (a, b) in enumerate(runs)]


def encode_frame_json(pose: StreamPose, sid: int, sequence: int) -> bytes:
    """One JSON frame datagram; raises ``FormatError`` when it would exceed ``MAX_DATAGRAM``."""
    datagram = _dumps({
        **_json_head("frame", sid), "sequence": sequence & 0xFFFFFFFF, "frame_index": pose.frame_index,
        "t": pose.t, "root_position": _rounded(pose.root_position), "rotations": _rounded(pose.rotations),
        "contacts": None if pose.contacts is None else pose.contacts.tolist(),
        "forces": None if pose.forces is None else np.round(pose.forces, 3).tolist(),
    })
    if len(datagram) > MAX_DATAGRAM:
        raise FormatError(f"JSON frame of {pose.rotations.shape[0]} joints is {len(datagram)} bytes, over "
                          f"{MAX_DATAGRAM}: use the binary variant")
    return datagram


def _decode_json(datagram: bytes) -> Message:
    try:
        obj = json.loads(datagram)
        if not isinstance(obj, dict) or obj.get("magic") != MAGIC.decode():
            raise FormatError("JSON datagram: not a physcap stream message")
        if obj.get("version") != VERSION:
            raise WrongVersion(f"JSON datagram: protocol version {obj.get('version')!r}, expected {VERSION}")
        sid = int(obj["skeleton_id"])
        if obj["type"] == "frame":
            rotations = np.asarray(obj["rotations"], dtype=np.float64).reshape(-1, 4)
            rotations = rotations / np.linalg.norm(rotations, axis=1, keepdims=True)
            pose = StreamPose(float(obj["t"]), int(obj["frame_index"]), obj["root_position"], rotations,
                              obj["contacts"], obj["forces"])
            return FrameMessage(sid, int(obj["sequence"]) & 0xFFFFFFFF, pose)
        if obj["type"] == "skeleton":
            fragment = {key: obj[key] for key in ("joint_count", "first_joint", "names", "parents", "offsets",
                                                  "rest_rotations")}
            return SkeletonPart(sid, int(obj["part"]), int(obj["parts"]), _dumps(fragment), is_json=True)
        raise FormatError(f"JSON datagram: unknown message type {obj['type']!r}")
    except (ValueError, KeyError, TypeError, OverflowError, ZeroDivisionError) as exc:
        raise FormatError(f"JSON datagram: {exc}") from exc


def _join_json_parts(chunks: list[bytes]) -> bytes:
    """The binary payload a reassembled JSON skeleton stands for, so both variants check one CRC."""
    joints: dict[str, list] = {"names": [], "parents": [], "offsets": [], "rest_rotations": []}
    count = -1
    try:
        for chunk in chunks:
            fragment = json.loads(chunk)
            count = int(fragment["joint_count"])
            if fragment["first_joint"] != len(joints["names"]):
                raise FormatError("JSON skeleton parts: joints out of order")
            for key, values in joints.items():
                values += list(fragment[key])
        skeleton = Skeleton(tuple(joints["names"]), tuple(joints["parents"]), joints["offsets"],
                            joints["rest_rotations"])
    except (ValueError, KeyError, TypeError, OverflowError) as exc:
        raise FormatError(f"JSON skeleton parts: {exc}") from exc
    if count != len(skeleton.names):
        raise FormatError("JSON skeleton parts: joint count does not match")
    return skeleton_payload(skeleton)


class WrongVersion(FormatError):
    """A datagram of this protocol but another version."""


# -- decoding -----------------------------------------------------------------------------


def decode(datagram: bytes) -> Message:
    """A datagram of either variant as a ``SkeletonPart`` or a ``FrameMessage``.

    Raises ``FormatError`` (``WrongVersion`` for another protocol version) for anything else.
    """
    if len(datagram) > MAX_DATAGRAM:
        raise FormatError(f"datagram of {len(datagram)} bytes is over {MAX_DATAGRAM}")
    if datagram[:1] == b"{":
        return _decode_json(datagram)
    if len(datagram) < _HEADER.size or datagram[:4] != MAGIC:
        raise FormatError("datagram: not a physcap stream message")
    _, version, kind, sid = _HEADER.unpack_from(datagram)
    if version != VERSION:
        raise WrongVersion(f"datagram: protocol version {version}, expected {VERSION}")
    if kind == KIND_FRAME:
        return _decode_frame(datagram, sid)
    if kind == KIND_SKELETON:
        if len(datagram) <= _HEADER.size + _PART.size:
            raise FormatError("skeleton part: truncated")
        index, count = _PART.unpack_from(datagram, _HEADER.size)
        if index >= count:
            raise FormatError(f"skeleton part: index {index} of {count}")
        return SkeletonPart(sid, index, count, bytes(datagram[_HEADER.size + _PART.size :]))
    raise FormatError(f"datagram: unknown message kind {kind}")
