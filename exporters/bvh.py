"""BVH (Biovision hierarchy) motion files.

On writing, the clip is turned into the file's up axis and units (Y up and centimetres by
default); each joint gets three rotation channels in ``rotation_order`` (intrinsic Euler
angles, degrees) and the root three position channels first. A leaf joint named
``<parent>_end`` becomes an End Site; every other leaf gets an End Site of its own, its bone
continued by a quarter of its length (``added_end_site``), since a joint without one is a
bone without a tail (Blender makes it zero-length). The root's OFFSET is written as zero, because
readers disagree on whether it adds to the root's position channels (those hold the root
position). BVH has one frame interval and no key times: ``Frame Time`` is the interval of the
rate ``timing.frame_timing`` gives, as the shortest decimal that reads back as its double
(1/60: 0.016666666666666666; 30000/1001: 0.03336666666666667), and frames follow one another
(a gap in the clip's times is not kept).

On reading, the file's up axis is turned into our Z-up world and its units into metres
(``metres_per_unit``: 0.01 for centimetres, 0.056444 for CMU's ASF units). End sites
become joints named ``<parent>_end`` with identity rotations, except one where this writer
puts it on a leaf (``added_end_site``, to the six decimals written), so our files read back
with the joints they were written from. Translation channels on joints other than the root
are read as that joint's rest offset (their median): a Clip animates rotations and the root
position only.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from physcap.arrays import FloatArray
from physcap.errors import ConfigError, FormatError
from physcap.geometry import quat_multiply
from physcap.records import Clip, Skeleton

from .axes import R_WORLD_FILE, check_units, euler_degrees, rotate_quats, to_file
from .timing import frame_timing

_ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_AXIS_CHANNELS = {"X": "Xrotation", "Y": "Yrotation", "Z": "Zrotation"}
_AXES = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
# Of the leaf's bone. Not a half or a whole: other tools write End Sites at those (Rokoko's
# fingertips, some of the shared mocap), and our reader must not take theirs for ours.
END_SITE_FRACTION = 0.25
LONE_END_SITE_M = 0.1  # along the up axis, for a leaf with no bone of any length above it
_DECIMALS = 6  # of lengths and angles in the file
_END_SITE_MATCH = 1e-6  # file units: a fraction of a length written to six decimals, written again


def added_end_site(
    offsets: FloatArray, parents: Sequence[int], leaf: int, up: str, metres_per_unit: float
) -> FloatArray:
    """The End Site this writer gives ``leaf`` (file units; ``offsets`` as written): its bone
    continued by ``END_SITE_FRACTION`` of its length; for a joint at its parent's place, the
    nearest bone above it with a length; for a lone root, ``LONE_END_SITE_M`` up."""
    bone = leaf
    while bone > 0 and not np.any(offsets[bone]):
        bone = parents[bone]
    if bone > 0:
        return END_SITE_FRACTION * np.asarray(offsets[bone], dtype=np.float64)
    return R_WORLD_FILE[up].T[:, 2] * (LONE_END_SITE_M / metres_per_unit)


@dataclass
class _Joint:
    name: str
    parent: int
    offset: list[float]
    channels: list[str] = field(default_factory=list)
    first_channel: int = 0
    end_site: bool = False


def _parse_hierarchy(tokens: list[str], lines: list[int]) -> tuple[list[_Joint], int]:
    """Joints in file order and the index of the token after the hierarchy."""
    joints: list[_Joint] = []
    stack: list[int] = []
    n_channels = 0
    i = 1  # after "HIERARCHY"

    def expect(word: str) -> None:
        if i >= len(tokens) or tokens[i] != word:
            found = tokens[i] if i < len(tokens) else "end of file"
            raise FormatError(f"line {lines[min(i, len(lines) - 1)]}: expected {word!r}, found {found!r}")

    while i < len(tokens) and tokens[i] != "MOTION":
        word = tokens[i]
        if word in ("ROOT", "JOINT") or (word == "End" and tokens[i + 1 : i + 2] == ["Site"]):
            if word == "ROOT" and joints:
                raise FormatError(f"line {lines[i]}: this reader takes one ROOT per file")
            if word != "ROOT" and not stack:
                raise FormatError(f"line {lines[i]}: {word} outside a ROOT")
            parent = stack[-1] if stack else -1
            name = f"{joints[parent].name}_end" if word == "End" else tokens[i + 1]
            i += 2
            expect("{")
            i += 1
            expect("OFFSET")
            try:
                offset = [float(v) for v in tokens[i + 1 : i + 4]]
            except ValueError as exc:
                raise FormatError(f"line {lines[i]}: OFFSET needs three numbers") from exc
            if len(offset) != 3:
                raise FormatError(f"line {lines[i]}: OFFSET needs three numbers")
            joint = _Joint(name, parent, offset, first_channel=n_channels, end_site=word == "End")
            i += 4
            if word == "End":  # an End Site holds its OFFSET only
                expect("}")
                joints.append(joint)
                i += 1
                continue
            expect("CHANNELS")
            try:
                count = int(tokens[i + 1])
            except (ValueError, IndexError) as exc:
                raise FormatError(f"line {lines[i]}: CHANNELS needs a count") from exc
            joint.channels = tokens[i + 2 : i + 2 + count]
            unknown = set(joint.channels) - set(_ROTATION_CHANNELS) - set(_POSITION_CHANNELS)
            if unknown or len(joint.channels) != count:
                raise FormatError(f"line {lines[i]}: bad CHANNELS for joint {name!r}")
            n_channels += count
            i += 2 + count
            joints.append(joint)
            stack.append(len(joints) - 1)
        elif word == "}":
            if not stack:
                raise FormatError(f"line {lines[i]}: unbalanced '}}'")
            stack.pop()
            i += 1
        else:
            raise FormatError(f"line {lines[i]}: unexpected {word!r} in HIERARCHY")
    if stack:
        raise FormatError("HIERARCHY: a joint block is not closed")
    if not joints:
        raise FormatError("HIERARCHY: no ROOT joint")
    if i >= len(tokens):
        raise FormatError("no MOTION section")
    return joints, i


def _without_added_end_sites(joints: list[_Joint], up: str, metres_per_unit: float) -> list[_Joint]:
    """``joints`` less the End Sites that ``added_end_site`` accounts for, parents renumbered."""
    offsets = np.array([joint.offset for joint in joints])
    parents = [joint.parent for joint in joints]
    added = {
        k
        for k, joint in enumerate(joints)
        if joint.end_site
        and np.abs(offsets[k] - added_end_site(offsets, parents, joint.parent, up, metres_per_unit)).max()
        <= _END_SITE_MATCH
    }
    kept = [k for k in range(len(joints)) if k not in added]
    renumbered = {old: new for new, old in enumerate(kept)}
    return [replace(joints[k], parent=renumbered.get(joints[k].parent, -1)) for k in kept]


def _intrinsic_euler(channels: tuple[str, ...], degrees: FloatArray) -> FloatArray:
    """Quaternions (..., 4), w >= 0, of intrinsic rotations about the ``channels``' axes in
    turn by ``degrees`` (..., len(channels)): the product of one half-angle quaternion per
    channel (a few array operations; scipy's ``from_euler`` and matrices cost 20x more)."""
    half = np.radians(degrees) / 2.0
    sin, cos = np.sin(half), np.cos(half)
    quats = np.zeros(degrees.shape[:-1] + (4,))
    quats[..., 3] = 1.0
    for k, channel in enumerate(channels):
        turn = np.zeros_like(quats)
        turn[..., _AXES[channel]] = sin[..., k]
        turn[..., 3] = cos[..., k]
        quats = quat_multiply(quats, turn)
    return np.where(quats[..., 3:] < 0.0, -quats, quats)


def loads(text: str, *, metres_per_unit: float = 0.01, up: str = "y") -> Clip:
    """Parse BVH text into a Clip in the Z-up, metre world frame."""
    if up not in R_WORLD_FILE:
        raise FormatError(f"up axis must be one of {sorted(R_WORLD_FILE)}, got {up!r}")
    tokens: list[str] = []
    lines: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        words = line.split()
        tokens += words
        lines += [number] * len(words)
    if not tokens or tokens[0] != "HIERARCHY":
        raise FormatError("not a BVH file: it does not start with HIERARCHY")
    joints, i = _parse_hierarchy(tokens, lines)
    joints = _without_added_end_sites(joints, up, metres_per_unit)
    header = " ".join(tokens[i : i + 6])
    match = re.fullmatch(r"MOTION Frames: (\d+) Frame Time: (\S+)", header)
    if not match:
        raise FormatError(f"line {lines[i]}: expected 'MOTION Frames: N Frame Time: T'")
    n_frames, frame_time = int(match[1]), float(match[2])
    if n_frames == 0:
        raise FormatError("BVH has no frames")
    if not frame_time > 0.0:
        raise FormatError(f"line {lines[i]}: Frame Time must be positive")
    n_channels = sum(len(j.channels) for j in joints)
    values = tokens[i + 6 :]
    if len(values) != n_frames * n_channels:
        raise FormatError(
            f"MOTION: {n_frames} frames of {n_channels} channels need {n_frames * n_channels} values,"
            f" found {len(values)}"
        )
    try:
        motion = np.array(values, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError as exc:
        raise FormatError("MOTION: a value is not a number") from exc

    R_world_file = R_WORLD_FILE[up]
    offsets = np.array([j.offset for j in joints]) * metres_per_unit
    rotations = np.zeros((n_frames, len(joints), 4))
    rotations[..., 3] = 1.0
    root_positions = np.zeros((n_frames, 3))
    by_order: dict[tuple[str, ...], tuple[list[int], list[list[int]]]] = {}  # joints sharing an order
    for index, joint in enumerate(joints):
        columns = {name: joint.first_channel + k for k, name in enumerate(joint.channels)}
        if all(c in columns for c in _POSITION_CHANNELS):
            translation = motion[:, [columns[c] for c in _POSITION_CHANNELS]] * metres_per_unit
            if index == 0:
                root_positions = translation
            else:
                offsets[index] = np.median(translation, axis=0)
        order = tuple(c for c in joint.channels if c in _ROTATION_CHANNELS)
        if order:
            indices, angle_columns = by_order.setdefault(order, ([], []))
            indices.append(index)
            angle_columns.append([columns[c] for c in order])
    for order, (indices, angle_columns) in by_order.items():
        rotations[:, indices] = _intrinsic_euler(order, motion[:, angle_columns])
    if not any(c in _POSITION_CHANNELS for c in joints[0].channels):
        root_positions = np.broadcast_to(offsets[0], (n_frames, 3)).copy()
    skeleton = Skeleton(
        names=tuple(j.name for j in joints),
        parents=tuple(j.parent for j in joints),
        offsets=offsets @ R_world_file.T,
    )
    return Clip(
        skeleton=skeleton,
        times=np.arange(n_frames) * frame_time,
        root_positions=root_positions @ R_world_file.T,
        rotations=rotate_quats(R_world_file, rotations),
    )


def read(path: Path, *, metres_per_unit: float = 0.01, up: str = "y") -> Clip:
    """Read a BVH file (options as ``loads``)."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"cannot read {path}: {exc}") from exc
    try:
        return loads(text, metres_per_unit=metres_per_unit, up=up)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from exc


def _orders(skeleton: Skeleton, rotation_order: str | Mapping[str, str]) -> list[str]:
    """Each joint's rotation order, checked: one order for all, or one per joint name."""
    per_joint = {} if isinstance(rotation_order, str) else dict(rotation_order)
    default = rotation_order if isinstance(rotation_order, str) else "ZXY"
    unknown = sorted(set(per_joint) - set(skeleton.names))
    if unknown:
        raise ConfigError(f"rotation orders for joints the skeleton lacks: {', '.join(unknown)}")
    orders = [per_joint.get(name, default).upper() for name in skeleton.names]
    for name, order in zip(skeleton.names, orders):
        if sorted(order) != ["X", "Y", "Z"]:
            raise ConfigError(f"joint {name!r}: rotation order must be a permutation of XYZ, got {order!r}")
    return orders


def dumps(
    clip: Clip,
    *,
    metres_per_unit: float = 0.01,
    up: str = "y",
    rotation_order: str | Mapping[str, str] = "ZXY",
) -> str:
    """The clip as BVH text; ``rotation_order``: e.g. "ZXY", or a dict of joint name -> order."""
    check_units(up, metres_per_unit)
    skeleton = clip.skeleton
    for name in skeleton.names:
        if not name or any(c.isspace() for c in name) or name in ("{", "}"):
            raise FormatError(f"joint name {name!r} cannot be written to BVH (empty, a brace or has spaces)")
    orders = _orders(skeleton, rotation_order)
    file_clip = to_file(clip, up, metres_per_unit)
    children: list[list[int]] = [[] for _ in skeleton.names]
    for j, parent in enumerate(skeleton.parents[1:], start=1):
        children[parent].append(j)
    end_site = [
        parent >= 0 and not children[j] and name == f"{skeleton.names[parent]}_end"
        for j, (name, parent) in enumerate(zip(skeleton.names, skeleton.parents))
    ]
    written_offsets = np.round(file_clip.skeleton.offsets, _DECIMALS)
    written_offsets[0] = 0.0

    lines = ["HIERARCHY"]
    channel_joints: list[int] = []  # joints with channels, in file order

    def write_end_site(offset: FloatArray, pad: str) -> None:
        lines.extend([f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {_numbers(offset)}", f"{pad}}}"])

    def write(j: int, depth: int) -> None:
        pad = "  " * depth
        if end_site[j]:
            write_end_site(written_offsets[j], pad)
            return
        channels = [_AXIS_CHANNELS[axis] for axis in orders[j]]
        if j == 0:
            channels = list(_POSITION_CHANNELS) + channels
        lines.extend(
            [
                f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skeleton.names[j]}",
                f"{pad}{{",
                f"{pad}  OFFSET {_numbers(written_offsets[j])}",
                f"{pad}  CHANNELS {len(channels)} {' '.join(channels)}",
            ]
        )
        channel_joints.append(j)
        for child in children[j]:
            write(child, depth + 1)
        if not children[j]:
            end = added_end_site(written_offsets, skeleton.parents, j, up, metres_per_unit)
            write_end_site(end, pad + "  ")
        lines.append(f"{pad}}}")

    write(0, 0)
    angles = np.zeros((clip.n_frames, len(skeleton.names), 3))
    for order in set(orders):
        joints = [j for j in channel_joints if orders[j] == order]
        quats = file_clip.rotations[:, joints].reshape(-1, 4)
        euler = euler_degrees(Rotation.from_quat(quats), order)
        angles[:, joints] = euler.reshape(clip.n_frames, len(joints), 3)
    motion = np.concatenate(
        [file_clip.root_positions, angles[:, channel_joints].reshape(clip.n_frames, -1)], axis=1
    )
    lines += ["MOTION", f"Frames: {clip.n_frames}", f"Frame Time: {frame_timing(clip.times).frame_time!r}"]
    # One format call over every value: no Python-level loop over frames.
    row = " ".join([f"%.{_DECIMALS}f"] * motion.shape[1]) + "\n"
    return "\n".join(lines) + "\n" + (row * clip.n_frames) % tuple(motion.ravel().tolist())


def _numbers(values: np.ndarray) -> str:
    return " ".join(f"{v:.{_DECIMALS}f}" for v in values)
