"""``physcap capture`` driven as a user would, on real data and on bad input."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from shared_paths import DATA

from physcap import exporters, keypoint_file
from physcap.capture import REPORT_SCHEMA, CaptureOptions, capture
from physcap.detect import MediaPipePose
from physcap.records import Frame, Keypoints
from physcap.sources import open_source

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "assets" / "samples" / "cmu_09_12_keypoints.npz"
VIDEO = DATA / "video" / "pose2sim_balancing_cam01.mp4"
REPORT_VALIDATOR = jsonschema.Draft202012Validator(json.loads(REPORT_SCHEMA.read_text()))


def valid_report(report: dict) -> dict:
    """``report`` (a ``CaptureResult.report`` or a parsed file), checked to be JSON (no NaN or
    Infinity) and to match the report's schema."""
    REPORT_VALIDATOR.validate(json.loads(json.dumps(report, allow_nan=False)))
    return report


def load_report(path: Path) -> dict:
    """The report file, refused if it holds NaN or Infinity (not JSON), checked by its schema."""

    def no_constants(name: str) -> None:
        raise AssertionError(f"{path} holds {name}, which is not JSON")

    return valid_report(json.loads(path.read_text(), parse_constant=no_constants))


def physcap(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "physcap", *args], capture_output=True, text=True, timeout=300, cwd=ROOT
    )


def write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> None:
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames:
        writer.write(frame)
    writer.release()


def test_capture_of_recorded_keypoints_writes_every_output(tmp_path: Path) -> None:
    outputs = [tmp_path / name for name in ("anim.usda", "anim.bvh", "anim.json", "anim.glb")]
    report_path = tmp_path / "report.json"
    args = ["capture", str(SAMPLE), "--report", str(report_path), "--plots", str(tmp_path / "grf.png")]
    for path in outputs:
        args += ["--export", str(path)]
    result = physcap(*args)
    assert result.returncode == 0, result.stderr
    report = load_report(report_path)
    assert report["input"]["frames"] == 480 and report["input"]["frames_without_person"] == 0
    for path in outputs:
        clip = exporters.load(path)
        assert clip.n_frames == 480 and clip.fps == pytest.approx(30.0, rel=1e-3)
    assert set(report["stages_ms"]) == {"fit", "contacts", "physics"}
    final, stage1 = report["plausibility"]["final"], report["plausibility"]["stage1"]
    assert final["pnp"] >= 0.98 and final["pnp"] >= stage1["pnp"]
    assert final["foot_skating_m_per_s"] < stage1["foot_skating_m_per_s"]
    assert report["physics"]["fallback_frames"] == 0
    assert report["physics"]["reference"] == "looked ahead (recorded input)"
    assert (tmp_path / "grf.png").read_bytes()[:4] == b"\x89PNG"
    # The exported motion is the capture's: the root walks where the mocap walked (metres).
    clip = exporters.load(tmp_path / "anim.usda")
    travelled = np.ptp(clip.root_positions[:, :2], axis=0).max()
    assert 1.0 < travelled < 10.0


def test_capture_of_a_real_video_with_a_person_leaving(tmp_path: Path) -> None:
    source = cv2.VideoCapture(str(VIDEO))
    frames = []
    while len(frames) < 50:
        ok, image = source.read()
        assert ok
        frames.append(cv2.resize(image, (360, 640), interpolation=cv2.INTER_AREA))
    for k in range(32, 40):  # the person is gone for eight frames
        frames[k] = np.zeros_like(frames[k])
    video = tmp_path / "balance.mp4"
    write_video(video, frames, fps=60.0)
    report_path, preview = tmp_path / "report.json", tmp_path / "preview.mp4"
    result = physcap(
        "capture",
        str(video),
        "--export",
        str(tmp_path / "anim.usdc"),
        "--report",
        str(report_path),
        "--preview",
        str(preview),
        "--height",
        "1.7",
    )
    assert result.returncode == 0, result.stderr
    report = load_report(report_path)
    assert report["input"]["frames"] == 50
    assert 8 <= report["input"]["frames_without_person"] <= 12
    assert "detect" in report["stages_ms"]
    clip = exporters.load(tmp_path / "anim.usdc")
    assert clip.n_frames == 50 and np.all(np.isfinite(clip.root_positions))
    assert cv2.VideoCapture(str(preview)).read()[0]


def test_capture_streams_and_retargets_as_it_goes(tmp_path: Path) -> None:
    from physcap.retarget.reference import reference_rig
    from physcap.retarget.rig import description_from_rig

    from physcap.stream.transport import Receiver, Recorder

    rig = tmp_path / "mixamo.json"
    rig.write_text(json.dumps(description_from_rig(reference_rig("mixamo"), up="y", metres_per_unit=0.01)))
    with Receiver(0, "127.0.0.1", "own") as receiver:
        port = receiver.address[1]
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "physcap",
                "capture",
                str(SAMPLE),
                "--stream",
                f"127.0.0.1:{port}",
                "--rig",
                str(rig),
                "--map",
                "mixamo",
                "--export",
                str(tmp_path / "rig.bvh"),
                "--report",
                str(tmp_path / "report.json"),
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        recorder = Recorder()
        while process.poll() is None:
            for message in receiver.receive(timeout=0.2):
                recorder.add(message)
        for message in receiver.receive(timeout=0.5):  # what arrived as the process ended
            recorder.add(message)
        assert process.returncode == 0, process.stderr.read()
    report = load_report(tmp_path / "report.json")
    assert {"retarget", "stream"} <= set(report["stages_ms"]) and report["stream"]["frames"] == 480
    streamed = recorder.clip()
    exported = exporters.load(tmp_path / "rig.bvh")
    assert streamed.skeleton.names == reference_rig("mixamo").names
    # Loopback loses nothing unless this test's reader is starved on a loaded machine: match by time.
    assert streamed.n_frames >= 0.9 * exported.n_frames
    # The stream carries the video's own timestamps (29.99988 fps); the file writes the rate it
    # rounds to (exactly 30), so their times agree to a few parts in a million.
    rows = np.searchsorted(exported.times, streamed.times - 1e-3)
    np.testing.assert_allclose(streamed.times, exported.times[rows], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(streamed.root_positions, exported.root_positions[rows], atol=1e-3)


def test_latency_is_null_when_no_frame_comes_after_the_warm_up(tmp_path: Path) -> None:
    from physcap.capture import CaptureOptions, capture

    report_path = tmp_path / "report.json"
    options = CaptureOptions(exports=(tmp_path / "anim.bvh",), report=report_path, calibration_seconds=60.0)
    capture(str(SAMPLE), options)  # 480 frames, all of them waiting for the calibration
    report = load_report(report_path)
    assert report["latency_ms"] == {"median": None, "p95": None, "frames": 0}
    assert exporters.load(tmp_path / "anim.bvh").n_frames == 480


def test_a_recorded_input_is_followed_without_lag(tmp_path: Path) -> None:
    from physcap.capture import CaptureOptions, capture
    from physcap.metrics import lag

    result = capture(str(SAMPLE), CaptureOptions(report=tmp_path / "report.json"))
    valid_report(result.report)
    character, motion = result.calibration.character, result.motion
    stage1 = np.array([character.point_positions(q) for q in motion.q_kinematic])
    final = np.array([character.point_positions(q) for q in motion.q_final])
    assert lag(final, stage1) == 0
    # The reference is smoothed, not Stage I's own jitter: less of it in the final pose.
    assert (
        result.report["plausibility"]["final"]["jitter_m"]
        < result.report["plausibility"]["stage1"]["jitter_m"]
    )


def test_a_one_frame_take_reports_null_where_it_cannot_measure(tmp_path: Path) -> None:
    from physcap.capture import CaptureOptions, capture

    capture(
        str(SAMPLE),
        CaptureOptions(exports=(tmp_path / "anim.bvh",), report=tmp_path / "report.json", max_frames=1),
    )
    report = load_report(tmp_path / "report.json")
    assert report["input"]["frames"] == 1 and report["end"]["reason"] == "--frames"
    assert report["plausibility"]["final"]["jitter_m"] is None  # a second difference needs three frames
    assert exporters.load(tmp_path / "anim.bvh").n_frames == 1


@pytest.mark.parametrize("limit, frames", [({"max_frames": 45}, 45), ({"max_seconds": 2.0}, 60)])
def test_frames_and_duration_end_the_take_where_asked(tmp_path: Path, limit: dict, frames: int) -> None:
    from physcap.capture import CaptureOptions, capture

    result = capture(str(SAMPLE), CaptureOptions(exports=(tmp_path / "anim.usda",), **limit))
    report = valid_report(result.report)
    reason = "--frames" if "max_frames" in limit else "--duration"
    assert report["end"] == {
        "reason": reason,
        "cut_short": True,
        "frames": frames,
        "last_t_s": pytest.approx((frames - 1) / 30.0, abs=1e-3),
    }
    assert exporters.load(tmp_path / "anim.usda").n_frames == frames


def test_a_stop_keeps_every_frame_read_including_those_the_look_ahead_held(tmp_path: Path) -> None:
    from physcap.capture import CaptureOptions, StopRequest, capture
    from physcap.lookahead import Lookahead

    stop = StopRequest()

    def posed(done: int, total: int | None) -> None:
        if done == 100:
            stop.request("SIGINT")

    result = capture(str(SAMPLE), CaptureOptions(exports=(tmp_path / "anim.bvh",)), posed, stop)
    report = valid_report(result.report)
    frames = report["input"]["frames"]
    # When the 100th frame was posed, Stage I had taken the look-ahead's frames beyond it: they
    # are posed too, and nothing after the stop is.
    held = Lookahead(30.0).lookahead
    assert 100 + held <= frames <= 100 + held + 2
    assert report["end"] == {
        "reason": "SIGINT",
        "cut_short": True,
        "frames": frames,
        "last_t_s": pytest.approx((frames - 1) / 30.0, abs=1e-3),
    }
    assert exporters.load(tmp_path / "anim.bvh").n_frames == frames == len(result.motion.times)


def test_the_first_signal_asks_for_a_stop_and_the_second_aborts() -> None:
    import os
    import signal

    from physcap.capture import StopRequest

    before = signal.getsignal(signal.SIGINT)
    stop = StopRequest()
    with pytest.raises(KeyboardInterrupt), stop.on_signals():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)  # the handler runs between bytecodes of the main thread
        assert stop.reason == "SIGINT" and stop.aborted_by is None
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.0)
    assert stop.aborted_by == "SIGINT" and signal.getsignal(signal.SIGINT) is before
    ignored = StopRequest()
    previous = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        with ignored.on_signals():  # a signal ignored on entry (a background job's) stays ignored
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)
        assert ignored.reason is None and signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGTERM, previous)


class ReplayDetector:
    """A detector that is not MediaPipe (``physcap.detect.Detector``): keypoints recorded
    earlier, handed out frame by frame."""

    def __init__(self, recording: keypoint_file.KeypointRecording) -> None:
        self.convention = recording.convention
        self._keypoints = list(recording)
        self.calls = 0

    def process(self, frame: Frame) -> Keypoints:
        keypoints = self._keypoints[self.calls]
        self.calls += 1
        assert keypoints.t == pytest.approx(frame.t)
        return keypoints

    def reset(self) -> None:
        self.calls = 0

    def close(self) -> None:
        raise AssertionError("the capture closes only a detector of its own")


def test_another_detector_than_mediapipe_drives_the_capture(tmp_path: Path) -> None:
    with open_source(VIDEO) as frames, MediaPipePose() as mediapipe:
        recording = keypoint_file.record(frames, mediapipe.process, frames.fps, source=VIDEO.stem)
    replay = ReplayDetector(recording)
    replay.calls = 7  # reset first: a detector left mid-video by an earlier take
    ours = capture(str(VIDEO), CaptureOptions(report=tmp_path / "replay.json"), detector=replay)
    theirs = capture(str(VIDEO), CaptureOptions(report=tmp_path / "mediapipe.json"))
    assert replay.calls == recording.n_frames
    assert np.array_equal(ours.motion.q_final, theirs.motion.q_final)
    assert np.array_equal(ours.motion.q_kinematic, theirs.motion.q_kinematic)


class FramesInMemory:
    """A frame source that is not a file (``physcap.sources.FrameSource``): frames an
    application already holds, e.g. rendered or received ones."""

    def __init__(self, frames: list[Frame], fps: float) -> None:
        self.fps, self.frame_count = fps, len(frames)
        self.size = frames[0].image.shape[1::-1]
        self._frames = frames
        self.closed = False

    def __iter__(self) -> Iterator[Frame]:
        return iter(self._frames)

    def close(self) -> None:
        self.closed = True


def test_frames_from_another_source_than_a_file_are_captured_alike(tmp_path: Path) -> None:
    frames = 40  # 1080 x 1920 images: 250 MB held
    with open_source(VIDEO) as video:
        source = FramesInMemory(list(itertools.islice(video, frames)), video.fps)
    ours = capture(source, CaptureOptions(report=tmp_path / "memory.json"))
    theirs = capture(str(VIDEO), CaptureOptions(report=tmp_path / "file.json", max_frames=frames))
    assert len(ours.motion.times) == frames
    assert np.array_equal(ours.motion.q_final, theirs.motion.q_final)
    assert valid_report(ours.report)["input"]["kind"] == "frame source"
    assert not source.closed  # the caller's source is left open, as a given detector is
