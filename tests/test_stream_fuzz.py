"""Property-based fuzzing of the receivers: random and mutated datagrams never make an
exception escape; the own decoder raises nothing but FormatError."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stream_fixtures import CMU_BONES, CMU_TPOSE

from shared_paths import CMU, load_cmu
from physcap.errors import FormatError
from physcap.stream import protocol
from physcap.stream.protocol import StreamPose
from physcap.stream.transport import Receiver
from physcap.stream.vmc import VmcEncoder, VmcMapping

CLIP = load_cmu(CMU / "02_01.bvh")
SID = protocol.skeleton_id(CLIP.skeleton)
_POSES = [StreamPose.from_clip(CLIP, 10, np.ones((4, 3))), StreamPose.from_clip(CLIP, 11)]
_SMALL = StreamPose(1.0, 3, [0.0, 0.0, 1.0], CLIP.rotations[10, :12], [True, False, False, True],
                    np.ones((4, 3)))
OWN = [
    *protocol.encode_skeleton(CLIP.skeleton),
    *protocol.encode_skeleton_json(CLIP.skeleton),
    *(protocol.encode_frame(pose, SID, 5) for pose in _POSES),
    protocol.encode_frame_json(_SMALL, SID, 6),
]
VMC = VmcEncoder(VmcMapping(CLIP.skeleton, CMU_BONES, CMU_TPOSE)).encode(_POSES[0], 1.0)
DATAGRAMS_PER_EXAMPLE = 8


@st.composite
def mutated(draw: st.DrawFn, valid: list[bytes]) -> bytes:
    """A valid datagram with bytes replaced, inserted or cut, or random bytes after a valid header."""
    data = bytearray(draw(st.sampled_from(valid)))
    how = draw(st.sampled_from(["flip", "replace", "truncate", "extend", "header", "splice"]))
    if how == "flip":
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "replace":
        at = draw(st.integers(0, len(data) - 1))
        data[at : at + 4] = draw(st.binary(min_size=1, max_size=4))
    elif how == "truncate":
        del data[draw(st.integers(0, len(data) - 1)) :]
    elif how == "extend":
        data += draw(st.binary(min_size=1, max_size=64))
    elif how == "header":
        data[draw(st.integers(0, 24)) :] = draw(st.binary(max_size=1300))
    else:
        other = draw(st.sampled_from(valid))
        data[draw(st.integers(0, len(data))) :] = other[draw(st.integers(0, len(other) - 1)) :]
    return bytes(data)


def fuzz(valid: list[bytes]) -> st.SearchStrategy[list[bytes]]:
    one = st.one_of(st.binary(max_size=1400), mutated(valid), mutated(valid), mutated(valid),
                    st.sampled_from(valid))
    return st.lists(one, min_size=DATAGRAMS_PER_EXAMPLE, max_size=DATAGRAMS_PER_EXAMPLE)


FUZZ = settings(max_examples=1300, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def test_own_decoder_and_receiver_survive_random_and_mutated_datagrams(
    caplog: pytest.LogCaptureFixture,
) -> None:
    receiver = Receiver(0)
    receiver.close()  # only its decoding is exercised
    seen = {"datagrams": 0, "decoded": 0}

    @FUZZ
    @given(fuzz(OWN))
    def check(datagrams: list[bytes]) -> None:
        for datagram in datagrams:
            try:
                protocol.decode(datagram)
                seen["decoded"] += 1
            except FormatError:
                pass
            receiver.handle(datagram, "fuzzer")  # raises nothing at all
            seen["datagrams"] += 1

    with caplog.at_level(logging.DEBUG):
        check()
    assert not caplog.records  # ignoring is silent: no log storm from a hostile sender
    assert seen["datagrams"] >= 10_000
    stats = receiver.stats
    assert stats.datagrams == seen["datagrams"] and stats.ignored > 0.3 * stats.datagrams
    assert seen["decoded"] > 0.1 * seen["datagrams"]  # the valid and mildly mutated ones still decode


def test_vmc_receiver_survives_random_and_mutated_datagrams(caplog: pytest.LogCaptureFixture) -> None:
    receiver = Receiver(0, fmt="vmc")
    receiver.close()
    seen = [0]

    @settings(FUZZ, max_examples=300)
    @given(fuzz(VMC))
    def check(datagrams: list[bytes]) -> None:
        for datagram in datagrams:
            receiver.handle(datagram)
            seen[0] += 1

    with caplog.at_level(logging.DEBUG):
        check()
    assert not caplog.records  # python-osc never gets to log a warning
    assert seen[0] >= 2000 and receiver.stats.malformed > 0 and receiver.stats.frames > 0
