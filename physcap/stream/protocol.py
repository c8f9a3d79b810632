"""The physcap stream protocol, version 1: pure record <-> datagram functions.

``docs/stream-protocol.md`` is the specification; this module is its reference codec.
Two messages: a *skeleton* (joint names, parents, rest offsets and rotations, units, up
axis), split into parts so that every datagram stays within ``MAX_DATAGRAM`` bytes, and a
*frame* per pose. Both exist as compact little-endian binary and as a JSON variant for
debugging; ``decode`` tells them apart by the first byte and raises only ``DatagramError``,
whose ``reason`` (a ``DropReason``) is what a receiver counts the datagram under.

Precision on the wire: the skeleton and the frame timestamp are float64 (exact); root
positions, rotations and forces are float32, so a decoded pose equals the sent one rounded
to float32, and decoding then re-encoding gives the same bytes.
"""

from __future__ import annotations

import enum
import json
import math
import struct
import sys
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray
from ..errors import FormatError
from ..records import CONTACT_NAMES, Clip, Skeleton, frozen_array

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
# A skeleton that can be streamed has at most MAX_FRAME_JOINTS joints, and every part holds
# at least one of them (JSON) or a full chunk (binary): more parts than that is no skeleton.
MAX_SKELETON_PARTS = MAX_FRAME_JOINTS
PART_TIMEOUT = 3.0  # seconds from a message's first part: three of the sender's repeats
_CONTACT_BITS = np.array([1 << i for i in range(len(CONTACT_NAMES))], dtype=np.uint8)
_ALL_CONTACT_BITS = (1 << len(CONTACT_NAMES)) - 1
_NORM_TOLERANCE = 1e-5  # float32 rounding moves a unit quaternion's norm by about 1e-7


class DropReason(enum.StrEnum):
    """Why a receiver dropped a datagram (or a recorder a frame); the values are stable names,
    listed in docs/stream-protocol.md."""

    OVERSIZED = "oversized"  # over MAX_DATAGRAM bytes
    NOT_STREAM = "not_stream"  # not a message of this protocol (another magic, not a PCST JSON object)
    WRONG_VERSION = "wrong_version"
    UNKNOWN_KIND = "unknown_kind"  # a message kind or type this version does not define
    BAD_LENGTH = "bad_length"  # truncated, or a length that does not match the header
    BAD_JSON = "bad_json"  # starts with "{" but is not JSON (or holds NaN, infinity, deep nesting)
    BAD_VALUE = "bad_value"  # a field missing, of the wrong type, out of range or not finite
    BAD_PART = "bad_part"  # a skeleton part whose index, count or size cannot be
    BAD_SKELETON = "bad_skeleton"  # the part that completed a skeleton failing its checksum or checks
    UNKNOWN_SKELETON = "unknown_skeleton"  # a frame whose skeleton has not (yet) arrived
    JOINT_COUNT = "joint_count"  # a frame whose joint count is not its skeleton's
    BAD_OSC = "bad_osc"  # VMC: not an OSC message or bundle that parses
    BAD_VMC_ARGS = "bad_vmc_args"  # VMC: a message used here with arguments of the wrong type or count
    TIME_BACKWARDS = "time_backwards"  # recorder: a frame not later than the last one kept


class DatagramError(FormatError):
    """A datagram that is not a well-formed message; ``reason`` says why."""

    def __init__(self, reason: DropReason, message: str) -> None:
        super().__init__(message)
        self.reason = reason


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
        if not (0 <= self.frame_index <= 0xFFFFFFFF) or not math.isfinite(self.t):
            raise FormatError(f"stream pose: bad frame index {self.frame_index} or time {self.t}")
        object.__setattr__(self, "root_position", frozen_array(self.root_position, (3,), "root_position"))
        rotations = frozen_array(self.rotations, (-1, 4), "rotations")
        squared_norms = np.einsum("ij,ij->i", rotations, rotations)
        if rotations.size and not (
            1.0 - 2 * _NORM_TOLERANCE <= squared_norms.min()
            and squared_norms.max() <= 1.0 + 2 * _NORM_TOLERANCE
        ):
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

    def __post_init__(self) -> None:
        if not 0 <= self.index < self.count <= MAX_SKELETON_PARTS:
            raise DatagramError(
                DropReason.BAD_PART,
                f"skeleton part: index {self.index} of {self.count} (at most {MAX_SKELETON_PARTS} parts)",
            )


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
    return b"".join(
        [
            _SKELETON_HEAD.pack(len(names), UP_AXIS.encode(), HANDEDNESS.encode(), 0),
            struct.pack("<d", METRES_PER_UNIT),
            np.asarray(skeleton.parents, dtype="<i2").tobytes(),
            np.asarray(skeleton.offsets, dtype="<f8").tobytes(),
            np.asarray(skeleton.rest_rotations, dtype="<f8").tobytes(),
            *(bytes([len(name)]) + name for name in names),
        ]
    )


def skeleton_id(skeleton: Skeleton) -> int:
    """The id frames refer to: CRC-32 of the skeleton payload (it doubles as its checksum)."""
    return zlib.crc32(skeleton_payload(skeleton))


def encode_skeleton(skeleton: Skeleton) -> list[bytes]:
    """The binary skeleton message as datagrams of at most ``MAX_DATAGRAM`` bytes."""
    payload = skeleton_payload(skeleton)
    sid = zlib.crc32(payload)
    chunks = [payload[i : i + _PART_CHUNK] for i in range(0, len(payload), _PART_CHUNK)]
    _check_part_count(len(chunks), len(skeleton.names))
    header = _HEADER.pack(MAGIC, VERSION, KIND_SKELETON, sid)
    return [header + _PART.pack(i, len(chunks)) + chunk for i, chunk in enumerate(chunks)]


def _check_part_count(parts: int, joints: int) -> None:
    if parts > MAX_SKELETON_PARTS:
        raise FormatError(
            f"skeleton: {joints} joints take {parts} parts, over the {MAX_SKELETON_PARTS} a receiver accepts"
        )


def _decode_skeleton_payload(payload: bytes, sid: int) -> SkeletonMessage:
    """A skeleton message from its reassembled payload: CRC-32 equal to ``sid``, this
    protocol's units and axes, unit rest rotations, a valid ``Skeleton``."""
    if zlib.crc32(payload) != sid:
        raise FormatError("skeleton message: checksum does not match its id")
    if len(payload) < _SKELETON_HEAD.size + 8:
        raise FormatError("skeleton message: truncated")
    n, up, hand, _ = _SKELETON_HEAD.unpack_from(payload)
    (metres_per_unit,) = struct.unpack_from("<d", payload, _SKELETON_HEAD.size)
    if (up, hand, metres_per_unit) != (UP_AXIS.encode(), HANDEDNESS.encode(), METRES_PER_UNIT):
        raise FormatError(
            f"skeleton message: up axis {up!r}, handedness {hand!r}, {metres_per_unit} metres "
            f"per unit are not {UP_AXIS}, {HANDEDNESS}, {METRES_PER_UNIT}"
        )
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
    if not _unit_quaternions(rest, _NORM_TOLERANCE):
        raise FormatError("skeleton message: rest rotations must be unit quaternions")
    skeleton = Skeleton(tuple(names), tuple(int(p) for p in parents), offsets, rest)
    return SkeletonMessage(sid, skeleton)


def _unit_quaternions(q: NDArray, tolerance: float) -> bool:
    """Whether every row's norm is within ``tolerance`` of 1 (NaN and infinity are not)."""
    with np.errstate(all="ignore"):  # huge components overflow the norm: refused, not warned about
        return bool(np.all(np.abs(np.linalg.norm(q, axis=-1) - 1.0) <= tolerance))


class SkeletonAssembler:
    """Collects skeleton parts until a whole message is there.

    A message whose parts do not all arrive within ``timeout`` seconds of its first one is
    dropped by ``expire``, as are the oldest beyond ``limit`` incomplete messages; at most
    ``limit`` skeletons are kept. So neither lost parts nor a flood of bogus ones can grow the
    receiver's memory, and every part dropped unused is counted.
    """

    def __init__(self, limit: int = 8, timeout: float = PART_TIMEOUT) -> None:
        self.limit = limit
        self.timeout = timeout
        # (skeleton id, is JSON, part count) -> (arrival of its first part, chunk by index)
        self._pending: dict[tuple[int, bool, int], tuple[float, dict[int, bytes]]] = {}
        self.skeletons: dict[int, SkeletonMessage] = {}

    def add(self, part: SkeletonPart, now: float) -> SkeletonMessage | None:
        """Add a part that arrived at ``now`` (seconds, any monotonic clock).

        Returns the message when this part completes one not known yet; raises
        ``DatagramError`` (``BAD_SKELETON``) when the message it completes is not valid.
        """
        if part.skeleton_id in self.skeletons:
            return None
        key = (part.skeleton_id, part.is_json, part.count)
        _, parts = self._pending.setdefault(key, (now, {}))
        parts[part.index] = part.chunk
        if len(parts) < part.count:
            return None
        del self._pending[key]
        chunks = [parts[i] for i in range(part.count)]
        try:
            payload = _join_json_parts(chunks) if part.is_json else b"".join(chunks)
            message = _decode_skeleton_payload(payload, part.skeleton_id)
        except FormatError as exc:
            raise DatagramError(DropReason.BAD_SKELETON, str(exc)) from exc
        self.skeletons[part.skeleton_id] = message
        _evict(self.skeletons, self.limit)
        return message

    def expire(self, now: float) -> int:
        """Drop incomplete messages older than ``timeout`` or beyond ``limit``; returns their part count."""
        dropped = 0
        while self._pending:
            key, (first_arrival, parts) = next(iter(self._pending.items()))
            if now - first_arrival <= self.timeout and len(self._pending) <= self.limit:
                break
            dropped += len(parts)
            del self._pending[key]
        return dropped

    @property
    def pending_parts(self) -> int:
        """Parts held for messages not complete yet."""
        return sum(len(parts) for _, parts in self._pending.values())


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
        _FRAME.pack(
            sequence & 0xFFFFFFFF,
            pose.frame_index,
            pose.t,
            n,
            flags | (FLAG_FORCES if pose.forces is not None else 0),
            bits,
        ),
        pose.root_position.astype("<f4").tobytes(),
        pose.rotations.astype("<f4").tobytes(),
    ]
    if pose.forces is not None:
        parts.append(pose.forces.astype("<f4").tobytes())
    return b"".join(parts)


def _decode_frame(datagram: bytes, sid: int) -> FrameMessage:
    if len(datagram) < _FRAME_FIXED:
        raise DatagramError(DropReason.BAD_LENGTH, "frame: truncated header")
    sequence, index, t, n, flags, bits = _FRAME.unpack_from(datagram, _HEADER.size)
    forces_bytes = _FORCES_BYTES if flags & FLAG_FORCES else 0
    if len(datagram) != _FRAME_FIXED + 16 * n + forces_bytes:
        raise DatagramError(
            DropReason.BAD_LENGTH,
            f"frame: {len(datagram)} bytes do not match {n} joints and flags {flags:#x}",
        )
    if flags & ~(FLAG_CONTACTS | FLAG_FORCES) or bits & ~(_ALL_CONTACT_BITS if flags & FLAG_CONTACTS else 0):
        raise DatagramError(
            DropReason.BAD_VALUE, f"frame: unknown flags {flags:#x} or contact bits {bits:#x}"
        )
    values = np.frombuffer(datagram, "<f4", offset=_HEADER.size + _FRAME.size).astype(np.float64)
    contacts = (bits & _CONTACT_BITS) != 0 if flags & FLAG_CONTACTS else None
    forces = values[3 + 4 * n :].reshape(-1, 3) if forces_bytes else None
    try:
        pose = StreamPose(t, index, values[:3], values[3 : 3 + 4 * n].reshape(n, 4), contacts, forces)
    except FormatError as exc:  # NaN, infinity, a rotation that is not a unit quaternion
        raise DatagramError(DropReason.BAD_VALUE, f"frame: {exc}") from exc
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
    head = {
        **_json_head("skeleton", skeleton_id(skeleton)),
        "part": 0,
        "parts": 0,
        "joint_count": n,
        "metres_per_unit": METRES_PER_UNIT,
        "up_axis": UP_AXIS,
        "handedness": HANDEDNESS,
    }

    def run(first: int, stop: int) -> dict:
        return {
            **head,
            "first_joint": first,
            "names": list(skeleton.names[first:stop]),
            "parents": list(skeleton.parents[first:stop]),
            "offsets": skeleton.offsets[first:stop].tolist(),
            "rest_rotations": skeleton.rest_rotations[first:stop].tolist(),
        }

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
    _check_part_count(len(runs), n)
    return [_dumps({**run(a, b), "part": i, "parts": len(runs)}) for i, (a, b) in enumerate(runs)]


def encode_frame_json(pose: StreamPose, sid: int, sequence: int) -> bytes:
    """One JSON frame datagram; raises ``FormatError`` when it would exceed ``MAX_DATAGRAM``."""
    datagram = _dumps(
        {
            **_json_head("frame", sid),
            "sequence": sequence & 0xFFFFFFFF,
            "frame_index": pose.frame_index,
            "t": pose.t,
            "root_position": _rounded(pose.root_position),
            "rotations": _rounded(pose.rotations),
            "contacts": None if pose.contacts is None else pose.contacts.tolist(),
            "forces": None if pose.forces is None else np.round(pose.forces, 3).tolist(),
        }
    )
    if len(datagram) > MAX_DATAGRAM:
        raise FormatError(
            f"JSON frame of {pose.rotations.shape[0]} joints is {len(datagram)} bytes, over "
            f"{MAX_DATAGRAM}: use the binary variant"
        )
    return datagram


def _decode_json(datagram: bytes) -> Message:
    try:
        obj = json.loads(datagram, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:  # syntax, UTF-8, NaN or infinity, nesting too deep
        raise DatagramError(DropReason.BAD_JSON, f"JSON datagram: {exc}") from exc
    if not isinstance(obj, dict) or obj.get("magic") != MAGIC.decode():
        raise DatagramError(DropReason.NOT_STREAM, "JSON datagram: not a physcap stream message")
    version = obj.get("version")
    if type(version) is not int or version != VERSION:
        raise DatagramError(
            DropReason.WRONG_VERSION, f"JSON datagram: protocol version {version!r:.20}, expected {VERSION}"
        )
    kind = obj.get("type")
    if kind == "frame":
        return _json_frame(obj)
    if kind == "skeleton":
        return _json_skeleton_part(obj)
    raise DatagramError(DropReason.UNKNOWN_KIND, f"JSON datagram: unknown message type {kind!r:.40}")


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def _json_frame(obj: dict) -> FrameMessage:
    t = _field(obj, "t")
    if not _is_number(t):
        raise _bad_json_value(f"'t' must be a finite number, got {t!r:.40}")
    with np.errstate(all="ignore"):  # huge components: refused below, not warned about
        rotations = np.array(_vectors(obj, "rotations", 4), dtype=np.float64).reshape(-1, 4)
        norms = np.linalg.norm(rotations, axis=1, keepdims=True)
    if not np.all(np.abs(norms - 1.0) <= _JSON_NORM_TOLERANCE):
        raise _bad_json_value(f"rotations must be unit quaternions within {_JSON_NORM_TOLERANCE}")
    contacts = _field(obj, "contacts")
    if contacts is not None and not (
        type(contacts) is list
        and len(contacts) == len(CONTACT_NAMES)
        and all(type(flag) is bool for flag in contacts)
    ):
        raise _bad_json_value(f"'contacts' must be null or {len(CONTACT_NAMES)} booleans")
    forces = None if _field(obj, "forces") is None else _vectors(obj, "forces", 3)
    try:
        pose = StreamPose(
            float(t),
            _uint(obj, "frame_index"),
            _vector(obj, "root_position", 3),
            rotations / norms,
            contacts,
            forces,
        )
    except FormatError as exc:  # the record's shape checks (four force vectors)
        raise _bad_json_value(str(exc)) from exc
    return FrameMessage(_uint(obj, "skeleton_id"), _uint(obj, "sequence"), pose)


def _json_skeleton_part(obj: dict) -> SkeletonPart:
    index, count = obj.get("part"), obj.get("parts")
    if type(index) is not int or type(count) is not int:
        raise DatagramError(DropReason.BAD_PART, "JSON skeleton part: 'part' and 'parts' must be integers")
    units = (obj.get("metres_per_unit"), obj.get("up_axis"), obj.get("handedness"))
    if units != (METRES_PER_UNIT, UP_AXIS, HANDEDNESS) or type(units[0]) is not float:
        raise _bad_json_value(
            f"units and axes {units!r:.60} are not {METRES_PER_UNIT}, {UP_AXIS}, {HANDEDNESS}"
        )
    names, parents = _field(obj, "names"), _field(obj, "parents")
    if type(names) is not list or not all(map(_is_joint_name, names)):
        raise _bad_json_value("'names' must be a list of strings of at most 255 UTF-8 bytes")
    if type(parents) is not list or not all(type(p) is int and -1 <= p <= 0xFFFF for p in parents):
        raise _bad_json_value("'parents' must be a list of joint indices")
    fragment = {
        "joint_count": _uint(obj, "joint_count", 0xFFFF),
        "first_joint": _uint(obj, "first_joint", 0xFFFF),
        "names": names,
        "parents": parents,
        "offsets": _vectors(obj, "offsets", 3),
        "rest_rotations": _vectors(obj, "rest_rotations", 4),
    }
    if not (
        1 <= len(names) == len(parents) == len(fragment["offsets"]) == len(fragment["rest_rotations"])
        and fragment["first_joint"] + len(names) <= fragment["joint_count"]
    ):
        raise _bad_json_value("a skeleton part's joint lists must have one length, within 'joint_count'")
    return SkeletonPart(_uint(obj, "skeleton_id"), index, count, _dumps(fragment), is_json=True)


_JSON_NORM_TOLERANCE = 1e-3  # rounding to 6 decimals moves a quaternion's norm by at most 1e-6
_LARGEST_FLOAT_INT = int(sys.float_info.max)


def _bad_json_value(problem: str) -> DatagramError:
    return DatagramError(DropReason.BAD_VALUE, f"JSON datagram: {problem}")


def _field(obj: dict, key: str) -> object:
    if key not in obj:
        raise _bad_json_value(f"no {key!r}")
    return obj[key]


def _uint(obj: dict, key: str, largest: int = 0xFFFFFFFF) -> int:
    value = _field(obj, key)
    if type(value) is not int or not 0 <= value <= largest:
        raise _bad_json_value(f"{key!r} must be an integer from 0 to {largest}, got {value!r:.40}")
    return value


def _is_number(value: object) -> bool:
    """A finite JSON number (not a boolean, which Python counts as an int)."""
    if type(value) is int:
        return -_LARGEST_FLOAT_INT <= value <= _LARGEST_FLOAT_INT
    return type(value) is float and math.isfinite(value)


def _is_row(row: object, width: int) -> bool:
    return type(row) is list and len(row) == width and all(map(_is_number, row))


def _vector(obj: dict, key: str, width: int) -> list:
    """``obj[key]``: a list of ``width`` finite numbers."""
    row = _field(obj, key)
    if not _is_row(row, width):
        raise _bad_json_value(f"{key!r} must be a list of {width} finite numbers")
    return row


def _vectors(obj: dict, key: str, width: int) -> list[list]:
    """``obj[key]``: a list of lists of ``width`` finite numbers each."""
    rows = _field(obj, key)
    if type(rows) is not list or not all(_is_row(row, width) for row in rows):
        raise _bad_json_value(f"{key!r} must be a list of [{width} finite numbers]")
    return rows


def _is_joint_name(name: object) -> bool:
    try:
        return type(name) is str and len(name.encode()) <= 255
    except UnicodeEncodeError:  # a lone surrogate escaped in the JSON
        return False


def _join_json_parts(chunks: list[bytes]) -> bytes:
    """The binary payload a reassembled JSON skeleton stands for, so both variants check one CRC.

    Each chunk is a fragment ``_json_skeleton_part`` checked; raises ``FormatError`` when they
    do not make one skeleton.
    """
    fragments = [json.loads(chunk) for chunk in chunks]
    joints: dict[str, list] = {"names": [], "parents": [], "offsets": [], "rest_rotations": []}
    for fragment in fragments:
        if (
            fragment["first_joint"] != len(joints["names"])
            or fragment["joint_count"] != fragments[0]["joint_count"]
        ):
            raise FormatError("JSON skeleton parts: joints out of order or counts that differ")
        for key, values in joints.items():
            values += fragment[key]
    if len(joints["names"]) != fragments[0]["joint_count"]:
        raise FormatError("JSON skeleton parts: joint count does not match")
    return skeleton_payload(
        Skeleton(
            tuple(joints["names"]), tuple(joints["parents"]), joints["offsets"], joints["rest_rotations"]
        )
    )


# -- decoding -----------------------------------------------------------------------------


def decode(datagram: bytes) -> Message:
    """A datagram of either variant as a ``SkeletonPart`` or a ``FrameMessage``.

    Raises ``DatagramError``, whose ``reason`` says why, for anything else.
    """
    if len(datagram) > MAX_DATAGRAM:
        raise DatagramError(DropReason.OVERSIZED, f"datagram of {len(datagram)} bytes is over {MAX_DATAGRAM}")
    if datagram[:1] == b"{":
        return _decode_json(datagram)
    if len(datagram) < _HEADER.size or datagram[:4] != MAGIC:
        raise DatagramError(DropReason.NOT_STREAM, "datagram: not a physcap stream message")
    _, version, kind, sid = _HEADER.unpack_from(datagram)
    if version != VERSION:
        raise DatagramError(
            DropReason.WRONG_VERSION, f"datagram: protocol version {version}, expected {VERSION}"
        )
    if kind == KIND_FRAME:
        return _decode_frame(datagram, sid)
    if kind == KIND_SKELETON:
        return _decode_part(datagram, sid)
    raise DatagramError(DropReason.UNKNOWN_KIND, f"datagram: unknown message kind {kind}")


def _decode_part(datagram: bytes, sid: int) -> SkeletonPart:
    chunk_at = _HEADER.size + _PART.size
    if len(datagram) <= chunk_at:
        raise DatagramError(DropReason.BAD_LENGTH, "skeleton part: truncated")
    index, count = _PART.unpack_from(datagram, _HEADER.size)
    part = SkeletonPart(sid, index, count, bytes(datagram[chunk_at:]))
    if index < count - 1 and len(part.chunk) != _PART_CHUNK:  # only the last chunk may be short: a cut part
        raise DatagramError(
            DropReason.BAD_LENGTH,
            f"skeleton part {index} of {count}: {len(part.chunk)} bytes, not {_PART_CHUNK}",
        )
    return part
