"""A receiver no sender can kill: each way a datagram can be malformed is dropped and counted
under its reason; the recorder refuses at add time what a clip could not hold, so saving
never fails; skeleton parts that never complete expire and are counted; ``physcap listen``
(own and VMC) survives all of it, prints its counters, and saves on any stop a recording
that holds exactly the well-formed frames sent."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import threading
import zlib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from stream_fixtures import float32_exact, three_joint_skeleton

from physcap.character import Character
from physcap.errors import FormatError
from physcap.records import Clip, Skeleton
from physcap.stream import protocol, transport, vmc
from physcap.stream.protocol import (
    PART_TIMEOUT,
    DatagramError,
    DropReason,
    FrameMessage,
    SkeletonMessage,
    StreamPose,
)
from physcap.stream.transport import Receiver, Recorder, Streamer, VmcFrame

SMALL = three_joint_skeleton()
SMALL_SID = protocol.skeleton_id(SMALL)
_HEADER = struct.Struct("<4sBBI")


def small_pose(t: float, joints: int = 3) -> StreamPose:
    return StreamPose(t, int(t * 30), [0.25, -0.5, 0.95], np.tile([0.0, 0.0, 0.6, 0.8], (joints, 1)))


def frame(t: float, sequence: int = 0, sid: int = SMALL_SID, joints: int = 3) -> bytes:
    return protocol.encode_frame(small_pose(t, joints), sid, sequence)


def part(sid: int, index: int, count: int, chunk: bytes = b"x") -> bytes:
    return (
        _HEADER.pack(protocol.MAGIC, protocol.VERSION, protocol.KIND_SKELETON, sid)
        + struct.pack("<HH", index, count)
        + chunk
    )


def skeleton_message(payload: bytes) -> bytes:
    """A one-part skeleton message whose id is its payload's CRC-32, whatever the payload says."""
    return part(zlib.crc32(payload), 0, 1, payload)


def own_receiver() -> Receiver:
    """A receiver (its socket closed: datagrams are handed to it) that knows ``SMALL``."""
    receiver = Receiver(0)
    receiver.close()
    for datagram in protocol.encode_skeleton(SMALL):
        receiver.handle(datagram)
    assert receiver.stats.skeletons == 1 and receiver.stats.datagrams == 1
    return receiver


def with_float(datagram: bytes, at: int, value: float) -> bytes:
    return datagram[:at] + struct.pack("<f", value) + datagram[at + 4 :]


_GOOD = frame(1.0)
_ROOT_AT = 30  # the root position's offset in a frame
# One datagram per reason the own protocol drops for, each with its reason.
MALFORMED = [
    (b"x" * 1300, DropReason.OVERSIZED),
    (b"\x00garbage", DropReason.NOT_STREAM),
    (_GOOD[:4] + b"\x02" + _GOOD[5:], DropReason.WRONG_VERSION),
    (_GOOD[:5] + b"\x09" + _GOOD[6:], DropReason.UNKNOWN_KIND),
    (_GOOD[:-5], DropReason.BAD_LENGTH),
    (b'{"magic": "PCST", "version": 1, "type": "fra', DropReason.BAD_JSON),
    (with_float(_GOOD, _ROOT_AT, float("nan")), DropReason.BAD_VALUE),
    (part(SMALL_SID ^ 1, 0, 65535), DropReason.BAD_PART),
    (skeleton_message(b"\x01\x00ZR" + bytes(100)), DropReason.BAD_SKELETON),
    (frame(1.0, sid=0xC0FFEE), DropReason.UNKNOWN_SKELETON),
    (frame(1.0, joints=2), DropReason.JOINT_COUNT),
]


def test_the_catalogue_of_malformed_datagrams_covers_every_own_reason() -> None:
    vmc_or_recorder = {DropReason.BAD_OSC, DropReason.BAD_VMC_ARGS, DropReason.TIME_BACKWARDS}
    assert {reason for _, reason in MALFORMED} == set(DropReason) - vmc_or_recorder
    receiver = own_receiver()
    for datagram, reason in MALFORMED:
        before = receiver.stats.dropped.copy()
        assert receiver.handle(datagram, "a") is None
        assert receiver.stats.dropped - before == {reason: 1}, reason
    assert (receiver.stats.frames, receiver.stats.ignored) == (0, len(MALFORMED))


# -- VMC ------------------------------------------------------------------------------------


def osc(address: str, *args: tuple[object, str]) -> bytes:
    builder = OscMessageBuilder(address)
    for value, tag in args:
        builder.add_arg(value, tag)
    return builder.build().dgram


def bundle(*messages: bytes) -> bytes:
    from pythonosc.osc_message import OscMessage

    builder = OscBundleBuilder(IMMEDIATELY)
    for message in messages:
        builder.add_content(OscMessage(message))
    return builder.build().dgram


def vmc_receiver() -> Receiver:
    receiver = Receiver(0, fmt="vmc")
    receiver.close()
    return receiver


BAD_TIMES = [
    ("1.5", "s"),
    (b"\x00\x01", "b"),
    (None, "N"),
    (True, "T"),
    (False, "F"),
    ([1.0], ["f"]),
    (float("nan"), "f"),
    (float("inf"), "d"),
    (0x3F800000, "r"),
    ((0, 144, 60, 100), "m"),
]


@pytest.mark.parametrize("argument", BAD_TIMES, ids=lambda argument: str(argument[1]))
def test_a_vmc_time_that_is_no_finite_number_is_dropped_and_counted(argument: tuple) -> None:
    receiver = vmc_receiver()
    assert receiver.handle(osc(vmc.TIME_ADDRESS, argument)) is None  # before: ValueError or TypeError
    assert receiver.stats.dropped == {DropReason.BAD_VMC_ARGS: 1} and receiver.stats.frames == 0
    for value, tag in ((2.5, "f"), (2.5, "d"), (3, "i"), (2**40, "h")):  # what a VMC time may be
        got = receiver.handle(osc(vmc.TIME_ADDRESS, (value, tag)))
        assert isinstance(got, VmcFrame) and got.time == value
    assert receiver.stats.frames == 4 and receiver.stats.ignored == 1


def test_vmc_bone_and_root_arguments_are_checked_and_other_messages_pass() -> None:
    seven = [(0.5, "f")] * 7
    refused = [
        osc(vmc.BONE_ADDRESS, ("Tail", "s"), *seven),  # not a HumanBodyBones name
        osc(vmc.BONE_ADDRESS, ("Hips", "s"), *seven[:6]),
        osc(vmc.BONE_ADDRESS, ("Hips", "s"), *seven, (0.5, "f")),
        osc(vmc.BONE_ADDRESS, ("Hips", "s"), ("0.5", "s"), *seven[1:]),
        osc(vmc.BONE_ADDRESS, ("Hips", "s"), (float("nan"), "f"), *seven[1:]),
        osc(vmc.BONE_ADDRESS, (7, "i"), *seven),
        osc(vmc.ROOT_ADDRESS, ("root", "s"), *seven, (1.0, "f")),  # 8 numbers: neither 7 nor 13
        osc(vmc.ROOT_ADDRESS, ("root", "s"), *seven[:3], ([0.5] * 4, ["f"] * 4)),
        bundle(osc(vmc.TIME_ADDRESS, (1.0, "f")), osc(vmc.TIME_ADDRESS, (2.0, "f"))),  # two frames in one
        osc(vmc.TIME_ADDRESS, (1.0, "f"))[:-4],  # its float cut off (python-osc would read 0.0)
        osc(vmc.ROOT_ADDRESS, ("root", "s"), *seven)[:-4],
    ]
    taken = [
        osc(vmc.ROOT_ADDRESS, ("root", "s"), *seven, *[(1.0, "f")] * 6),  # VMC 2.1: scale and offset
        osc(vmc.OK_ADDRESS, ("loaded", "s"), (None, "N")),  # not used here: passes as it is
        osc("/VMC/Ext/Blend/Val", (b"\x00", "b")),
    ]
    receiver = vmc_receiver()
    assert all(receiver.handle(datagram) is None for datagram in refused + taken)
    assert receiver.stats.dropped == {DropReason.BAD_VMC_ARGS: len(refused)}
    assert receiver.stats.datagrams == len(refused) + len(taken)


def test_a_vmc_datagram_with_one_bad_message_is_dropped_whole() -> None:
    seven = [(0.25, "f")] * 7
    receiver = vmc_receiver()
    bad = bundle(
        osc(vmc.BONE_ADDRESS, ("Spine", "s"), *seven),
        osc(vmc.BONE_ADDRESS, ("Chest", "s"), (None, "N")),
        osc(vmc.TIME_ADDRESS, (1.0, "f")),
    )
    assert receiver.handle(bad) is None
    good = receiver.handle(
        bundle(osc(vmc.BONE_ADDRESS, ("Hips", "s"), *seven), osc(vmc.TIME_ADDRESS, (2.0, "f")))
    )
    assert isinstance(good, VmcFrame) and good.time == 2.0 and list(good.bones) == ["Hips"]  # no Spine
    assert receiver.stats.dropped == {DropReason.BAD_VMC_ARGS: 1} and receiver.stats.frames == 1


def test_a_datagram_that_is_not_osc_is_dropped_as_bad_osc() -> None:
    receiver = vmc_receiver()
    time_message = osc(vmc.TIME_ADDRESS, (1.0, "f"))
    for datagram in (b"", b"hello", time_message[:-2], b"#bundle\0" + bytes(4), b"/VMC/Ext/T\0\0,q\0\0"):
        assert receiver.handle(datagram) is None
    assert receiver.handle(b"/" * 1201) is None
    assert receiver.stats.dropped == {DropReason.BAD_OSC: 5, DropReason.OVERSIZED: 1}


# -- frames and the recorder ------------------------------------------------------------------


def test_frames_of_an_unknown_skeleton_are_dropped_not_counted_as_received() -> None:
    receiver = Receiver(0)
    receiver.close()
    for i in range(3):
        assert receiver.handle(frame(i / 30, i), "a") is None  # SMALL not announced yet
    assert receiver.stats.frames == 0 and receiver.stats.dropped == {DropReason.UNKNOWN_SKELETON: 3}
    for datagram in protocol.encode_skeleton(SMALL):
        receiver.handle(datagram, "a")
    assert isinstance(receiver.handle(frame(0.1, 3), "a"), FrameMessage) and receiver.stats.frames == 1
    assert receiver.stats.lost == 0  # the frames before the skeleton are not losses either


def test_a_frame_with_another_joint_count_is_dropped_by_the_receiver() -> None:
    receiver = own_receiver()
    assert receiver.handle(frame(0.0, 0, joints=4), "a") is None
    assert receiver.handle(protocol.encode_frame_json(small_pose(0.0, 2), SMALL_SID, 1), "a") is None
    assert receiver.stats.dropped == {DropReason.JOINT_COUNT: 2} and receiver.stats.frames == 0


def recorded(*messages: transport.Received) -> Recorder:
    recorder = Recorder()
    recorder.add(SkeletonMessage(SMALL_SID, SMALL))
    for message in messages:
        recorder.add(message)
    return recorder


def test_the_recorder_refuses_a_frame_that_a_clip_could_not_hold_when_it_is_added() -> None:
    frames = [FrameMessage(SMALL_SID, i, small_pose(i / 30)) for i in range(5)]
    wrong_joints = FrameMessage(SMALL_SID, 9, small_pose(0.5, joints=5))
    unknown = FrameMessage(0xC0FFEE, 10, small_pose(0.6))
    recorder = recorded(*frames[:2], wrong_joints, unknown, *frames[2:])
    assert recorder.refused == {DropReason.JOINT_COUNT: 1, DropReason.UNKNOWN_SKELETON: 1}
    clip = recorder.clip()  # before: the joint count crashed here, at save time, losing the take
    assert clip.n_frames == 5 and np.array_equal(clip.times, np.arange(5) / 30)


def test_time_backwards_frames_are_refused_never_sorted_into_the_recording() -> None:
    times = [0.0, 0.1, 0.2, 0.15, 0.3, 0.3, 0.25, 0.4]
    recorder = recorded(*(FrameMessage(SMALL_SID, i, small_pose(t)) for i, t in enumerate(times)))
    assert recorder.refused == {DropReason.TIME_BACKWARDS: 3}  # 0.15, the repeated 0.3, 0.25
    clip = recorder.clip()
    assert clip.times.tolist() == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert [f.sequence for f in recorder.frames] == [0, 1, 2, 4, 7]  # in arrival order


def test_a_skeleton_announced_again_becomes_the_recordings_again(character: Character) -> None:
    recorder = recorded(FrameMessage(SMALL_SID, 0, small_pose(0.0)))
    recorder.add(SkeletonMessage(protocol.skeleton_id(character.skeleton), character.skeleton))
    with pytest.raises(FormatError, match="no frame of the announced skeleton"):  # the character's now
        recorder.clip()
    recorder.add(SkeletonMessage(SMALL_SID, SMALL))  # the receiver forgot it, then heard it again
    assert recorder.clip().skeleton.names == SMALL.names and recorder.clip().n_frames == 1


# -- skeleton parts -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "index, count", [(0, 65535), (0, protocol.MAX_SKELETON_PARTS + 1), (0, 0), (3, 3), (65535, 65535)]
)
def test_an_absurd_part_count_or_index_is_refused(index: int, count: int) -> None:
    receiver = own_receiver()
    assert receiver.handle(part(SMALL_SID ^ 1, index, count, bytes(protocol.MAX_DATAGRAM - 14)), "a") is None
    json_part = json.loads(protocol.encode_skeleton_json(SMALL)[0])
    json_part.update(part=index, parts=count, skeleton_id=SMALL_SID ^ 1)
    assert receiver.handle(json.dumps(json_part).encode(), "a") is None
    assert receiver.stats.dropped == {DropReason.BAD_PART: 2}
    assert receiver.skeletons.pending_parts == 0  # nothing left waiting


def test_the_largest_part_count_a_streamable_skeleton_needs_is_accepted() -> None:
    joints = protocol.MAX_FRAME_JOINTS
    names = tuple(f"j{j:03d}" + "\u00e9" * 125 for j in range(joints))  # 254-byte names: one per JSON part
    skeleton = Skeleton(names, (-1, *range(joints - 1)), np.zeros((joints, 3)))
    assert len(protocol.encode_skeleton_json(skeleton)) == protocol.MAX_SKELETON_PARTS
    for encode in (protocol.encode_skeleton, protocol.encode_skeleton_json):
        assembler = protocol.SkeletonAssembler()
        datagrams = encode(skeleton)
        assert len(datagrams) <= protocol.MAX_SKELETON_PARTS
        messages = [assembler.add(protocol.decode(datagram), 0.0) for datagram in datagrams]
        assert messages[-1] is not None and messages[-1].skeleton.names == names


def test_a_cut_skeleton_part_is_refused_at_once_or_by_the_checksum(character: Character) -> None:
    parts = protocol.encode_skeleton(character.skeleton)  # two parts, the first a full one
    receiver = Receiver(0)
    receiver.close()
    assert receiver.handle(parts[0][:-100], "a") is None  # a short part before the last: cut
    assert receiver.stats.dropped == {DropReason.BAD_LENGTH: 1} and receiver.skeletons.pending_parts == 0
    receiver.handle(parts[0], "a")
    assert receiver.handle(parts[1][:-7], "a") is None  # the last part cut: its message fails the checksum
    assert receiver.stats.dropped[DropReason.BAD_SKELETON] == 1 and receiver.stats.skeletons == 0
    json_parts = protocol.encode_skeleton_json(character.skeleton)
    assert receiver.handle(json_parts[0][:-10], "a") is None
    assert receiver.stats.dropped[DropReason.BAD_JSON] == 1
    for datagram in parts:  # the next repeat is whole
        message = receiver.handle(datagram, "a")
    assert isinstance(message, SkeletonMessage) and receiver.stats.skeletons == 1


def test_parts_of_a_message_that_never_completes_expire_and_are_counted(
    character: Character, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = [100.0]
    monkeypatch.setattr(transport.time, "monotonic", lambda: clock[0])
    parts = protocol.encode_skeleton(character.skeleton)
    with Receiver(0) as receiver:
        receiver.handle(parts[0], "a")  # the last part never comes
        clock[0] += PART_TIMEOUT
        assert list(receiver.receive(0.0)) == []
        assert receiver.skeletons.pending_parts == 1 and receiver.stats.expired_parts == 0
        clock[0] += 0.01
        assert list(receiver.receive(0.0)) == []  # an idle receiver expires them too
        assert receiver.skeletons.pending_parts == 0 and receiver.stats.expired_parts == 1
        receiver.handle(parts[1], "a")  # a late last part starts a message of its own
        assert receiver.stats.skeletons == 0 and receiver.skeletons.pending_parts == 1
        assert isinstance(receiver.handle(parts[0], "a"), SkeletonMessage)
        clock[0] += 2 * PART_TIMEOUT
        receiver.handle(parts[0], "a")  # a repeat of a known skeleton waits for nothing
        assert receiver.skeletons.pending_parts == 0 and receiver.stats.expired_parts == 1


def test_more_incomplete_messages_than_the_limit_push_out_the_oldest_counted() -> None:
    receiver = Receiver(0)
    receiver.close()
    limit = receiver.skeletons.limit
    for sid in range(limit + 3):
        receiver.handle(part(sid, 0, 2, bytes(protocol.MAX_DATAGRAM - 14)), "a")
    assert receiver.stats.expired_parts == 3 and receiver.skeletons.pending_parts == limit
    assert receiver.stats.ignored == 0


@pytest.mark.parametrize(
    "payload, problem",
    [
        (
            protocol.skeleton_payload(SMALL)[:8]
            + struct.pack("<d", 0.01)
            + protocol.skeleton_payload(SMALL)[16:],
            "metres per unit",
        ),
        (
            protocol.skeleton_payload(SMALL).replace(
                struct.pack("<4d", 0, 0, 0.6, 0.8), struct.pack("<4d", 0, 0, 1.2, 1.6)
            ),
            "unit quaternions",
        ),
        (protocol.skeleton_payload(SMALL).replace(b"upper", b"lower"), "not unique"),
        (protocol.skeleton_payload(SMALL) + b"\0", "trailing"),
    ],
)
def test_a_skeleton_in_other_units_or_with_bad_content_is_refused(payload: bytes, problem: str) -> None:
    receiver = Receiver(0)
    receiver.close()
    assert receiver.handle(skeleton_message(payload), "a") is None
    assert receiver.stats.dropped == {DropReason.BAD_SKELETON: 1} and receiver.stats.skeletons == 0
    assembler = protocol.SkeletonAssembler()
    with pytest.raises(DatagramError, match=problem):
        assembler.add(protocol.decode(skeleton_message(payload)), 0.0)


# -- field values ---------------------------------------------------------------------------


def json_frame(**changes: object) -> bytes:
    obj = json.loads(protocol.encode_frame_json(small_pose(1.0), SMALL_SID, 4))
    obj.update(changes)
    return json.dumps(obj).encode()


@pytest.mark.parametrize(
    "datagram, reason",
    [
        (json_frame(sequence=1.5), DropReason.BAD_VALUE),
        (json_frame(sequence=2**32), DropReason.BAD_VALUE),
        (json_frame(skeleton_id=str(SMALL_SID)), DropReason.BAD_VALUE),
        (json_frame(frame_index=-1), DropReason.BAD_VALUE),
        (json_frame(t="1.0"), DropReason.BAD_VALUE),
        (json_frame(t=True), DropReason.BAD_VALUE),
        (json_frame(t=10**400), DropReason.BAD_VALUE),
        (json_frame(root_position=["0.25", 0, 0]), DropReason.BAD_VALUE),
        (json_frame(root_position=[0, 0]), DropReason.BAD_VALUE),
        (json_frame(rotations=[[0, 0, 0, "1"]] * 3), DropReason.BAD_VALUE),
        (json_frame(rotations=[[0, 0, 0, 0]] * 3), DropReason.BAD_VALUE),  # before: a NumPy warning, then NaN
        (json_frame(rotations=[[0, 0, 0, 1e308]] * 3), DropReason.BAD_VALUE),
        (json_frame(rotations=[[0, 0, 0, 1, 0]] * 3), DropReason.BAD_VALUE),
        (json_frame(contacts=["no", 0, 1, 0]), DropReason.BAD_VALUE),  # before: [True, False, True, False]
        (json_frame(contacts=[True, False]), DropReason.BAD_VALUE),
        (json_frame(forces=[[0, 0, 1]] * 3), DropReason.BAD_VALUE),
        (json_frame(version=True), DropReason.WRONG_VERSION),
        (json_frame(type="pose"), DropReason.UNKNOWN_KIND),
        (json_frame(magic="PCSX"), DropReason.NOT_STREAM),
        (json_frame(t=1.0).replace(b'"t": 1.0', b'"t": NaN'), DropReason.BAD_JSON),
        (json_frame(t=1.0).replace(b'"t": 1.0', b'"t": 1e400'), DropReason.BAD_VALUE),
        (b'{"a":' + b"[" * 1100, DropReason.BAD_JSON),  # before: RecursionError
        (b'{"magic": "PCST", "version": 1, "type": "frame"}', DropReason.BAD_VALUE),
        (b"{\xff}", DropReason.BAD_JSON),
    ],
    ids=lambda value: value.name if isinstance(value, DropReason) else None,
)
def test_json_fields_of_the_wrong_type_or_range_are_refused(datagram: bytes, reason: DropReason) -> None:
    receiver = own_receiver()
    assert receiver.handle(datagram, "a") is None
    assert receiver.stats.dropped == {reason: 1}
    assert isinstance(receiver.handle(json_frame(), "a"), FrameMessage)  # the untouched frame is taken


def test_json_skeleton_parts_of_the_wrong_type_are_refused() -> None:
    good = json.loads(protocol.encode_skeleton_json(SMALL)[0])
    receiver = Receiver(0)
    receiver.close()
    changes = [
        {"names": ["root", 1, "lower"]},
        {"names": ["root", "upper", "\ud800"]},
        {"parents": [-1, "0", 1]},
        {"offsets": [[0, 0, 1]] * 2},
        {"rest_rotations": [[0, 0, 0]] * 3},
        {"first_joint": 1},
        {"joint_count": -3},
        {"part": "0"},
    ]
    for change in changes:
        receiver.handle(json.dumps({**good, **change}).encode(), "a")
    assert receiver.stats.dropped == {DropReason.BAD_VALUE: 7, DropReason.BAD_PART: 1}
    assert isinstance(receiver.handle(json.dumps(good).encode(), "a"), SkeletonMessage)


def test_binary_frame_values_and_flags_are_checked() -> None:
    good = frame(1.0)
    t_at, flags_at = 18, 28
    cases = [
        with_float(good, _ROOT_AT + 4, float("inf")),
        good[:t_at] + struct.pack("<d", float("nan")) + good[t_at + 8 :],
        good[:flags_at] + b"\x04" + good[flags_at + 1 :],  # a flag bit no version defines
        good[: flags_at + 1] + b"\x01" + good[flags_at + 2 :],  # contact bits without the contacts flag
        good[:flags_at] + b"\x01\x10" + good[flags_at + 2 :],  # a fifth contact
        with_float(good, 42, 0.9),  # a rotation off unit length
    ]
    receiver = own_receiver()
    for datagram in cases:
        assert receiver.handle(datagram, "a") is None
    assert receiver.stats.dropped == {DropReason.BAD_VALUE: len(cases)} and receiver.stats.frames == 0


# -- a recording among malformed datagrams --------------------------------------------------


def first_frames(clip: Clip, n: int) -> Clip:
    return Clip(clip.skeleton, clip.times[:n], clip.root_positions[:n], clip.rotations[:n])


def test_a_recording_among_malformed_datagrams_holds_exactly_the_frames_sent(cmu_clip: Clip) -> None:
    """Over loopback: 60 frames of the CMU walk, each followed by one of the malformed datagrams,
    and one frame sent twice."""
    source = first_frames(cmu_clip, 60)
    sid = protocol.skeleton_id(source.skeleton)
    malformed = [(datagram, reason) for datagram, reason in MALFORMED if reason is not DropReason.JOINT_COUNT]
    malformed.append((protocol.encode_frame(small_pose(0.5), sid, 999), DropReason.JOINT_COUNT))
    frames = [protocol.encode_frame(StreamPose.from_clip(source, i), sid, i) for i in range(60)]
    expected = Counter(malformed[i % len(malformed)][1] for i in range(60))
    recorder = Recorder()
    with Receiver(0) as receiver, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        for datagram in protocol.encode_skeleton(source.skeleton):
            sender.sendto(datagram, receiver.address)
        for i, datagram in enumerate(frames):
            sender.sendto(datagram, receiver.address)
            sender.sendto(malformed[i % len(malformed)][0], receiver.address)
        sender.sendto(frames[30], receiver.address)  # a duplicate: late, and not later than the last kept
        for _ in range(50):
            for message in receiver.receive(0.1):
                recorder.add(message)
            if receiver.stats.datagrams == 3 + 2 * 60 + 1:
                break
    stats = receiver.stats
    assert (stats.datagrams, stats.frames, stats.late, stats.lost) == (124, 61, 1, 0)
    assert stats.dropped == expected and recorder.refused == {DropReason.TIME_BACKWARDS: 1}
    clip = recorder.clip()
    assert clip.n_frames == 60 and np.array_equal(clip.times, source.times)
    assert np.array_equal(clip.root_positions, float32_exact(source.root_positions))
    assert np.abs(clip.rotations - float32_exact(source.rotations)).max() < 2e-7


# -- physcap listen -------------------------------------------------------------------------


class Listener:
    """``physcap listen`` on a free port in a subprocess, its output lines read as they come."""

    def __init__(self, *args: str) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "physcap", "listen", "--port", "0", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.out: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        banner = self.wait_for("listening on ")  # bound once this line is out
        self.address = ("127.0.0.1", int(banner.split()[2].rsplit(":", 1)[1]))

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_for(self, text: str, timeout: float = 60.0) -> str:
        while True:
            line = self.lines.get(timeout=timeout)
            if line is None:
                raise AssertionError(f"no line with {text!r} in {self.out}: {self.process.stderr.read()}")
            self.out.append(line)
            if text in line:
                return line

    def finish(self) -> tuple[int, list[str], str]:
        """Exit code, every line printed, standard error."""
        code = self.process.wait(timeout=60)
        self._reader.join(timeout=10)
        while (line := self.lines.get_nowait()) is not None:
            self.out.append(line)
        return code, self.out, self.process.stderr.read()


@pytest.mark.slow
def test_listen_vmc_survives_times_of_every_wrong_type(character: Character) -> None:
    listener = Listener("--format", "vmc", "--duration", "3")
    clip = character.clip(np.arange(20) / 30.0, np.tile(character.neutral_q(), (20, 1)))
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk,
        Streamer(clip.skeleton, *listener.address, "vmc") as streamer,
    ):
        for i in range(clip.n_frames):
            streamer.send_pose(StreamPose.from_clip(clip, i))
            if i < len(BAD_TIMES):
                junk.sendto(osc(vmc.TIME_ADDRESS, BAD_TIMES[i]), listener.address)
    code, out, err = listener.finish()
    assert code == 0 and "Traceback" not in err, err
    last = out[-1]
    assert "frames 20 " in last and f"ignored {len(BAD_TIMES)} (bad_vmc_args {len(BAD_TIMES)})" in last, out


@pytest.mark.slow
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_listen_records_every_well_formed_frame_and_saves_when_stopped(
    stop: signal.Signals, cmu_clip: Clip, tmp_path: Path
) -> None:
    from physcap import exporters

    path = tmp_path / "take.json"
    listener = Listener("--record", str(path))
    source = first_frames(cmu_clip, 40)
    sid = protocol.skeleton_id(source.skeleton)
    backwards = protocol.encode_frame(StreamPose.from_clip(source, 5), sid, 40)
    wrong_joints = protocol.encode_frame(small_pose(9.0), sid, 41)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        address = listener.address
        for datagram in protocol.encode_skeleton(source.skeleton):
            sender.sendto(datagram, address)
        for i in range(source.n_frames):
            sender.sendto(protocol.encode_frame(StreamPose.from_clip(source, i), sid, i), address)
            sender.sendto(MALFORMED[i % 9][0], address)  # the nine that need no known skeleton id
        for datagram in (backwards, wrong_joints, frame(9.5)):
            sender.sendto(datagram, address)
    listener.wait_for("frames 41 ")  # a per-second line: everything has arrived
    listener.process.send_signal(stop)
    code, out, err = listener.finish()
    assert code == 0 and "Traceback" not in err, err
    final = out[next(i for i, line in enumerate(out) if line.startswith("stopped")) - 1]  # the stop's line
    assert "frames 41 " in final and "recorded 40  refused 1 (time_backwards 1)" in final, out
    assert "joint_count 1" in final and "unknown_skeleton 1" in final and "ignored 42 " in final, out
    assert f"wrote {path}: 40 frames" in out[-1], out
    saved = exporters.load(path)
    assert saved.n_frames == 40 and np.allclose(saved.times, source.times, atol=1e-9)
    assert np.abs(saved.world_positions() - source.world_positions()).max() < 1e-4
