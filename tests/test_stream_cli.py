"""``physcap listen`` driven as a user would, with a real sender on loopback."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shared_paths import load_cmu
from test_stream_transport import free_port

from physcap.stream.protocol import StreamPose
from physcap.stream.transport import Streamer

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow


def listen(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "physcap", "listen", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def stream_into(process: subprocess.Popen[str], port: int, cmu_walk: Path, frames: int) -> tuple[str, str]:
    banner = process.stdout.readline()  # bound and listening once this line is out
    assert banner.startswith("listening on 127.0.0.1:"), banner + process.stderr.read()
    clip = load_cmu(cmu_walk)
    with Streamer(clip.skeleton, "127.0.0.1", port) as streamer:
        for i in range(frames):
            streamer.send_pose(StreamPose.from_clip(clip, i))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:  # one datagram to be ignored
        junk.sendto(b"\x00garbage", ("127.0.0.1", port))
    out, err = process.communicate(timeout=60)
    return banner + out, err


def test_listen_prints_rate_loss_and_ignored(cmu_walk: Path) -> None:
    port = free_port()
    out, err = stream_into(listen("--port", str(port), "--duration", "3"), port, cmu_walk, 40)
    last = out.strip().splitlines()[-1]
    assert "frames 40 " in last and "lost 0 (0.00 %)" in last, out + err
    assert "ignored 1 (not_stream 1)" in last, out + err
    assert "skeletons 1" in last


def test_listen_records_a_clip_file(cmu_walk: Path, tmp_path: Path) -> None:
    from physcap.exporters import bvh

    port, path = free_port(), tmp_path / "streamed.bvh"
    process = listen("--port", str(port), "--duration", "3", "--record", str(path))
    out, err = stream_into(process, port, cmu_walk, 40)
    assert f"wrote {path}: 40 frames" in out, err
    recorded = bvh.loads(path.read_text())  # BVH as DCCs expect it: Y up, centimetres
    source = load_cmu(cmu_walk)
    assert recorded.n_frames == 40
    assert np.abs(recorded.world_positions()[:, 0] - source.world_positions()[:40, 0]).max() < 1e-3


def test_listen_refuses_bad_options_before_listening(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "physcap",
            "listen",
            "--format",
            "vmc",
            "--record",
            str(tmp_path / "x.bvh"),
            "--duration",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "--record needs --format own" in result.stderr
    result = subprocess.run(
        [sys.executable, "-m", "physcap", "listen", "--format", "fbx", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "listen format must be" in result.stderr
    assert list(tmp_path.iterdir()) == []
