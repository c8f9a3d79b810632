"""The fault suite: every way a user can stop a capture or feed it nonsense, run as the CLI.

Each failure case runs ``physcap`` as a process of its own (see ``FORK_SERVER``, as many at a
time as there are cores) and asserts its exit status, a one-line error on stderr without a
traceback (the native libraries' own log lines aside: MediaPipe's, TensorFlow Lite's), that no
file, partial or whole, was left in the output folder and that the outputs already there are
untouched.

The stop cases interrupt captures of a 60 s video (a file, the same file ``--live``, a simulated
camera) and check the take that was saved: every export read back by the exporters' readers and
checked by the independent validators (UsdValidation, the Khronos glTF validator, bvhio, the
FBX-JSON schema), the report against its schema, the stream's datagrams against the report.
They signal ``STOP_AFTER_S`` after the first pose was streamed, or ``PHYSCAP_STOP_AT_S`` after the
process started if that is later; the issue's check, a stop at 30 s, is
``PHYSCAP_STOP_AT_S=30 .venv/bin/python -m pytest tests/test_faults.py -k stopped``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from shared_paths import CMU, DATA
from test_capture import load_report

from physcap import exporters
from physcap.records import Frame
from physcap.sources import VideoSource

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
SAMPLE = ROOT / "assets" / "samples" / "cmu_09_12_keypoints.npz"
BALANCE = DATA / "video" / "pose2sim_balancing_cam01.mp4"
BVH_RIG = DATA / "mocap" / "other" / "fair1_dab.bvh"
STOP_AT_S = float(os.environ.get("PHYSCAP_STOP_AT_S", "0"))
STOP_AFTER_S = 2.0
LONG_VIDEO_S, LONG_VIDEO_FPS = 60.0, 30.0
# Lines the native libraries write to stderr themselves (glog, TensorFlow Lite), not ours.
NATIVE_LOG = re.compile(r"^(INFO: |WARNING: All log messages|[IWEF]\d{4} )")
SENTINEL = b"an earlier take, to be kept\n"
EXPORTS = ("anim.usda", "anim.bvh", "anim.json", "anim.glb")
GLTF_VALIDATOR = ROOT / ".npm-tools" / "node_modules" / "gltf-validator"


def our_stderr(result: subprocess.CompletedProcess[str]) -> list[str]:
    return [line for line in result.stderr.splitlines() if line and not NATIVE_LOG.match(line)]


# --- inputs -------------------------------------------------------------------------------


def write_video(path: Path, images: Iterator[np.ndarray], fps: float, size: tuple[int, int]) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for image in images:
        writer.write(image)
    writer.release()
    return path


def long_video(path: Path) -> Path:
    """60 s at 30 fps, 360x640: the lab's balancing take played back and forth (no jump at the
    turns), slowed to half speed."""
    with VideoSource(BALANCE) as source:
        images = [cv2.resize(f.image, (360, 640), interpolation=cv2.INTER_AREA) for f in source]
    cycle = images + images[-2:0:-1]
    count = round(LONG_VIDEO_S * LONG_VIDEO_FPS)
    return write_video(path, (cycle[i % len(cycle)] for i in range(count)), LONG_VIDEO_FPS, (360, 640))


@dataclass(frozen=True)
class Inputs:
    """The bad (and the long) input files, in ``folder``: ``inputs / name`` is one."""

    folder: Path
    long_video: Path

    def __truediv__(self, name: str) -> Path:
        return self.folder / name


def json_file(path: Path, value: object) -> None:
    path.write_text(json.dumps(value))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Inputs:
    folder = tmp_path_factory.mktemp("fault-inputs")
    (folder / "empty.mp4").write_bytes(b"")
    (folder / "random.mp4").write_bytes(np.random.default_rng(0).bytes(50_000))
    whole = BALANCE.read_bytes()  # its index (moov) comes last: cut, nothing is decodable
    (folder / "cut.mp4").write_bytes(whole[: len(whole) // 3])
    whole = (DATA / "video" / "sports2d_demo.mp4").read_bytes()  # its index first: 29 of 230 frames decode
    (folder / "truncated.mp4").write_bytes(whole[: len(whole) // 6])
    write_video(folder / "blank.mp4", iter([np.full((640, 360, 3), 90, np.uint8)] * 20), 30.0, (360, 640))
    (folder / "random.npz").write_bytes(np.random.default_rng(1).bytes(5_000))
    np.savez(folder / "other.npz", weights=np.zeros(3))
    sample = SAMPLE.read_bytes()
    (folder / "truncated.npz").write_bytes(sample[: len(sample) // 2])
    (folder / "floor.txt").write_text("not json")
    np.save(folder / "floor_3x3.npy", np.eye(3))
    json_file(folder / "floor_sheared.json", [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.5], [0, 0, 0, 1]])
    json_file(folder / "floor_mm.json", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1500.0], [0, 0, 0, 1]])
    (folder / "floor_nan.json").write_text("[[1,0,0,0],[0,1,0,0],[0,0,1,NaN],[0,0,0,1]]")
    (folder / "rig.glb").write_bytes(b"glTF" + bytes(100))
    (folder / "rig.toml").write_text("this = [is not a rig")
    for name, values in {
        "fx_huge": (1e12, 1e12, 320, 240),
        "fx_tiny": (1e-6, 1e-6, 320, 240),
        "centre_far": (554, 554, 1e6, 240),
        "aspect": (554, 2770, 320, 240),
        # a 1.8 degree field of view: possible, but the sample's subject 200 m away
        "far": (20000, 20000, 320, 240),
    }.items():
        json_file(folder / f"{name}.json", dict(zip(("fx", "fy", "cx", "cy"), values, strict=True)))
    json_file(folder / "partial.json", {"fx": 500.0})
    return Inputs(folder, long_video(folder / "long.mp4"))


# --- failure cases ------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One bad command: the arguments after ``physcap`` (given the inputs and the case's
    output folder), the exit status and what the one-line error says. ``outputs``: also ask
    for an export and a report where earlier ones lie (they must survive)."""

    name: str
    args: Callable[[Inputs, Path], list[str]]
    message: str
    code: int = 2
    outputs: bool = True


def capture_of(
    source: Path | Callable[[Inputs], Path], *extra: str | Callable[[Inputs, Path], str]
) -> Callable[[Inputs, Path], list[str]]:
    def args(inputs: Inputs, out: Path) -> list[str]:
        given = source(inputs) if callable(source) else source
        return ["capture", str(given), *(e(inputs, out) if callable(e) else e for e in extra)]

    return args


def file(name: str) -> Callable[[Inputs], Path]:
    """An input file, as the source."""
    return lambda inputs: inputs / name


def given(name: str) -> Callable[[Inputs, Path], str]:
    """An input file's path, as an argument."""
    return lambda inputs, out: str(inputs / name)


def output(name: str) -> Callable[[Inputs, Path], str]:
    """A path in the case's output folder, as an argument."""
    return lambda inputs, out: str(out / name)


def retarget_of(*extra: str | Callable[[Inputs, Path], str]) -> Callable[[Inputs, Path], list[str]]:
    def args(inputs: Inputs, out: Path) -> list[str]:
        return ["retarget", str(CMU / "02_01.bvh"), *(e(inputs, out) if callable(e) else e for e in extra)]

    return args


CASES = [
    # bad videos
    Case("missing video", capture_of(file("absent.mp4")), "no such video file"),
    Case("empty video", capture_of(file("empty.mp4")), "cannot decode any frame"),
    Case("random video", capture_of(file("random.mp4")), "cannot decode any frame"),
    Case("video cut before its index", capture_of(file("cut.mp4")), "cannot decode any frame"),
    Case("truncated video", capture_of(file("truncated.mp4")), "truncated or damaged"),
    Case("blank video", capture_of(file("blank.mp4")), "no person found in any of the 20 frames"),
    Case("missing webcam", lambda inputs, out: ["capture", "--camera", "57"], "no webcam at index 57"),
    Case("source and camera", capture_of(SAMPLE, "--camera", "0"), "either a SOURCE file or --camera"),
    # bad keypoint files
    Case("random keypoints", capture_of(file("random.npz")), "random.npz"),
    Case("other npz", capture_of(file("other.npz")), "other.npz"),
    Case("truncated keypoints", capture_of(file("truncated.npz")), "truncated.npz"),
    # bad floors
    Case("missing floor", capture_of(SAMPLE, "--floor", given("absent.json")), "floor file"),
    Case("floor not json", capture_of(SAMPLE, "--floor", given("floor.txt")), "expected a 4x4"),
    Case("floor 3x3", capture_of(SAMPLE, "--floor", given("floor_3x3.npy")), "got shape (3, 3)"),
    Case("floor sheared", capture_of(SAMPLE, "--floor", given("floor_sheared.json")), "must be a rotation"),
    Case("floor NaN", capture_of(SAMPLE, "--floor", given("floor_nan.json")), "finite 4x4"),
    Case(
        "floor in mm",
        capture_of(SAMPLE, "--floor", given("floor_mm.json")),
        "camera would be 1500 m from the floor",
    ),
    # bad rigs and maps
    Case("missing rig", capture_of(SAMPLE, "--rig", given("absent.glb")), "absent.glb"),
    Case("garbage glb rig", capture_of(SAMPLE, "--rig", given("rig.glb")), "rig.glb"),
    Case("garbage toml rig", capture_of(SAMPLE, "--rig", given("rig.toml")), "rig.toml"),
    Case(
        "unknown map preset",
        capture_of(SAMPLE, "--rig", str(BVH_RIG), "--map", "no-such-preset"),
        "no-such-preset",
    ),
    Case("map without rig", capture_of(SAMPLE, "--map", "mixamo"), "--map needs --rig"),
    # absurd cameras and subjects
    Case("fx 1e12", capture_of(SAMPLE, "--intrinsics", given("fx_huge.json")), "fx=1e+12 px gives a"),
    Case("fx 1e-6", capture_of(SAMPLE, "--intrinsics", given("fx_tiny.json")), "fx=1e-06 px gives a"),
    Case(
        "principal point far off",
        capture_of(SAMPLE, "--intrinsics", given("centre_far.json")),
        "principal point (1000000.0, 240.0) lies outside",
    ),
    Case("pixels 5:1", capture_of(SAMPLE, "--intrinsics", given("aspect.json")), "beyond 1:2"),
    Case("subject 200 m away", capture_of(SAMPLE, "--intrinsics", given("far.json")), "puts the subject 2"),
    Case(
        "intrinsics missing keys",
        capture_of(SAMPLE, "--intrinsics", given("partial.json")),
        "expected JSON with fx, fy, cx, cy",
    ),
    Case("fov 200", capture_of(SAMPLE, "--fov", "200"), "field of view must be between"),
    Case(
        "fov and intrinsics", capture_of(SAMPLE, "--fov", "60", "--intrinsics", given("far.json")), "not both"
    ),
    Case("height 7 m", capture_of(SAMPLE, "--height", "7"), "height must be between 0.5 and 2.5 m, got 7"),
    Case("mass -5 kg", capture_of(SAMPLE, "--mass", "-5"), "mass must be between 10 and 300 kg, got -5"),
    # bad subjects (several people in view)
    Case(
        "subject not a choice", capture_of(SAMPLE, "--subject", "tallest"), "--subject must be a person's id"
    ),
    Case("subject on keypoints", capture_of(SAMPLE, "--subject", "largest"), "a keypoint file holds one"),
    Case("subject off the image", capture_of(BALANCE, "--subject", "5000,10"), "lies outside the 1080x1920"),
    Case("subject id nobody has", capture_of(file("blank.mp4"), "--subject", "7"), "no person had that id"),
    Case(
        "people sheet not png",
        lambda inputs, out: ["people", str(BALANCE), "--sheet", str(out / "p.jpg")],
        "expected a .png file",
        outputs=False,
    ),
    # bad settings
    Case(
        "unknown setting",
        capture_of(SAMPLE, "--set", "physics.tangential_sped=0.1"),
        "did you mean 'tangential_speed'?",
    ),
    Case("settings file missing", capture_of(SAMPLE, "--config", given("absent.toml")), "cannot read it"),
    # bad limits and stream
    Case("frames 0", capture_of(SAMPLE, "--frames", "0"), "--frames must be at least 1, got 0"),
    Case("duration -1", capture_of(SAMPLE, "--duration", "-1"), "--duration must be a positive"),
    Case("stream port 99999", capture_of(SAMPLE, "--stream", "127.0.0.1:99999"), "port of 1-65535"),
    Case(
        "stream format",
        capture_of(SAMPLE, "--stream", "127.0.0.1:9", "--stream-format", "osc"),
        "--stream-format must be one of",
    ),
    # unwritable outputs
    Case(
        "export folder missing", capture_of(SAMPLE, "--export", output("missing/anim.usda")), "does not exist"
    ),
    Case(
        "export format unknown", capture_of(SAMPLE, "--export", output("anim.abc")), "unknown file extension"
    ),
    Case("export is a folder", capture_of(SAMPLE, "--export", output("folder.bvh")), "it is a folder"),
    Case("report not json", capture_of(SAMPLE, "--report", output("report.txt")), "expected a .json file"),
    Case("same output twice", capture_of(SAMPLE, "--export", output("anim.bvh")), "output given twice"),
    Case("nothing to do", capture_of(SAMPLE), "nothing to do", outputs=False),
    # retarget
    Case(
        "retarget out is a file",
        retarget_of("--rig", str(BVH_RIG), "--out", output("anim.bvh")),
        "is a file; give a folder",
    ),
    Case(
        "retarget out under a file",
        retarget_of("--rig", str(BVH_RIG), "--out", output("anim.bvh/clips")),
        "cannot create the folder",
    ),
    Case(
        "retarget missing rig",
        retarget_of("--rig", given("absent.glb"), "--out", output("clips")),
        "absent.glb",
    ),
]


# Each case is a process of its own, forked from one that imported the toolkit once: a fresh
# interpreter spends 3-4 s of CPU importing it (torch, scipy, pinocchio, USD), which over the
# table's cases would take minutes. A child runs the console script's own entry point
# (``physcap.cli:app``) on the case's arguments, with its own stdout, stderr and exit status;
# what Python does with an exception nobody caught (print it, exit 1), it does too.
FORK_SERVER = """
import json, os, sys, traceback
import physcap.capture, physcap.cli, retarget.batch
jobs, cases = json.load(sys.stdin)

def run(case):
    for fd, name in ((1, "stdout"), (2, "stderr")):
        os.dup2(os.open(case[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
    code = 1
    try:
        physcap.cli.app(case["args"], prog_name="physcap")
        code = 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 0 if stop.code is None else 1
    except BaseException:
        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)

running = {}
def reap():
    pid, status = os.wait()
    print(json.dumps([running.pop(pid), os.waitstatus_to_exitcode(status)]), flush=True)
for case in cases:
    while len(running) >= jobs:
        reap()
    sys.stdout.flush()
    pid = os.fork()
    if pid == 0:
        run(case)
    running[pid] = case["name"]
while running:
    reap()
"""


def prepare(case: Case, inputs: Inputs, out: Path) -> list[str]:
    """``case``'s arguments, with earlier outputs (and a folder named like an export) in ``out``.
    The standard outputs go first, so that a case's own --export or --report comes last and wins."""
    out.mkdir(parents=True)
    (out / "anim.bvh").write_bytes(SENTINEL)
    (out / "report.json").write_bytes(SENTINEL)
    (out / "folder.bvh").mkdir()
    args = case.args(inputs, out)
    if case.outputs and args[0] == "capture":
        args[1:1] = ["--export", str(out / "anim.bvh"), "--report", str(out / "report.json")]
    return args


@pytest.fixture(scope="module")
def outcomes(
    inputs: Inputs, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, tuple[Path, subprocess.CompletedProcess[str]]]:
    """Every case's run: its output folder and how its process ended."""
    folder = tmp_path_factory.mktemp("fault-outputs")
    runs = []
    for k, case in enumerate(CASES):
        out = folder / f"case{k}"
        runs.append(
            {
                "name": case.name,
                "args": prepare(case, inputs, out),
                "out": str(out),
                "stdout": str(folder / f"case{k}.out"),
                "stderr": str(folder / f"case{k}.err"),
            }
        )
    jobs = os.cpu_count() or 1
    server = subprocess.run(
        [sys.executable, "-c", FORK_SERVER],
        input=json.dumps([jobs, runs]),
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert server.returncode == 0, server.stderr
    codes = dict(json.loads(line) for line in server.stdout.splitlines())
    return {
        run["name"]: (
            Path(run["out"]),
            subprocess.CompletedProcess(
                run["args"],
                codes[run["name"]],
                Path(run["stdout"]).read_text(),
                Path(run["stderr"]).read_text(),
            ),
        )
        for run in runs
    }


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_a_bad_command_fails_in_one_line_and_keeps_what_was_there(
    case: Case, outcomes: dict[str, tuple[Path, subprocess.CompletedProcess[str]]]
) -> None:
    out, result = outcomes[case.name]
    lines = our_stderr(result)
    assert result.returncode == case.code, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert case.message in lines[0]
    assert sorted(p.name for p in out.iterdir()) == ["anim.bvh", "folder.bvh", "report.json"]
    assert (out / "anim.bvh").read_bytes() == SENTINEL and (out / "report.json").read_bytes() == SENTINEL
    assert list((out / "folder.bvh").iterdir()) == []


# --- stopping is saving -------------------------------------------------------------------


class SimulatedCamera:
    """A webcam for the tests, filming ``video``: each frame comes at its time on the clock and
    is stamped with the clock, as ``WebcamSource`` stamps a camera's; a frame whose successor is
    already due is gone, as a camera overwrites the frames nobody reads."""

    frame_count = None

    def __init__(self, video: Path) -> None:
        self._video = VideoSource(video)
        self.fps, self.size = self._video.fps, self._video.size

    def __iter__(self) -> Iterator[Frame]:
        start = time.monotonic()
        for frame in self._video:
            wait = start + frame.t - time.monotonic()
            if wait < -1.0 / self.fps:
                continue
            time.sleep(max(wait, 0.0))
            yield Frame(time.monotonic() - start, frame.index, frame.image)

    def close(self) -> None:
        self._video.close()


def main_with_simulated_camera(video: str) -> None:
    """``physcap`` with every webcam filming ``video`` (what a subprocess runs)."""
    from physcap import cli, sources

    sources.WebcamSource = lambda index: SimulatedCamera(Path(video))
    cli.app(prog_name="physcap")


def camera_boot(video: Path) -> str:
    return (
        f"import sys; sys.path.insert(0, {str(TESTS)!r}); import test_faults; "
        f"test_faults.main_with_simulated_camera({str(video)!r})"
    )


@dataclass
class Stopped:
    """A capture sent signals while it streamed: how it ended, when each datagram arrived and
    when the first signal went (monotonic seconds)."""

    result: subprocess.CompletedProcess[str]
    arrivals: np.ndarray
    signalled: float


def stop_capture(
    args: list[str],
    signals: list[signal.Signals],
    after_s: float = STOP_AFTER_S,
    boot: str | None = None,
    gap_s: float = 0.2,
) -> Stopped:
    """Run ``physcap args`` streaming to a socket here, and send ``signals`` (``gap_s`` apart)
    ``after_s`` after the first pose arrives, or ``STOP_AT_S`` after the start if later."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.02)
        command = [
            sys.executable,
            *(["-c", boot] if boot else ["-m", "physcap"]),
            *args,
            "--stream",
            f"127.0.0.1:{sock.getsockname()[1]}",
        ]
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
        )
        started, arrivals, pending = time.monotonic(), [], list(signals)
        signal_at = signalled = None
        try:
            while process.poll() is None:
                try:
                    sock.recv(65536)
                    arrivals.append(time.monotonic())
                except TimeoutError:
                    pass
                if arrivals and signal_at is None:
                    signal_at = max(started + STOP_AT_S, arrivals[0] + after_s)
                if pending and signal_at is not None and time.monotonic() >= signal_at:
                    process.send_signal(pending.pop(0))
                    signalled = signalled or time.monotonic()
                    signal_at = time.monotonic() + gap_s
                assert time.monotonic() - started < 400, "the capture neither streamed nor ended"
            while True:  # what was still on its way as the process ended
                try:
                    sock.recv(65536)
                    arrivals.append(time.monotonic())
                except TimeoutError:
                    break
            stdout, stderr = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
    assert signalled is not None and not pending, f"the capture ended before it was signalled: {stderr}"
    ended = subprocess.CompletedProcess(command, process.returncode, stdout, stderr)
    return Stopped(ended, np.array(arrivals), signalled)


def export_args(out: Path) -> list[str]:
    exports = [arg for name in EXPORTS for arg in ("--export", str(out / name))]
    return [*exports, "--report", str(out / "report.json")]


def khronos_errors(path: Path) -> int | None:
    """The Khronos glTF validator's error count for ``path`` (None where it is not installed)."""
    if not GLTF_VALIDATOR.is_dir() or shutil.which("node") is None:
        return None
    result = subprocess.run(
        ["node", str(TESTS / "exporters" / "validate_gltf.js"), str(path)],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
        env={**os.environ, "GLTF_VALIDATOR": str(GLTF_VALIDATOR)},
    )
    return json.loads(result.stdout)["issues"]["numErrors"]


def usd_errors(path: Path) -> list[str]:
    from pxr import Usd, UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    issues = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    error = UsdValidation.ValidationErrorType.Error
    return [issue.GetMessage() for issue in issues if issue.GetType() == error]


def check_saved_take(out: Path, stopped: Stopped, code: int, reason: str = "SIGINT") -> dict:
    """The take a stop saved: exit ``code``, the summary line, and every export and the report
    whole, readable and valid, holding the same frames, each one streamed."""
    result = stopped.result
    assert result.returncode == code, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr and our_stderr(result) == [], result.stderr
    report = load_report(out / "report.json")
    frames = report["input"]["frames"]
    assert report["end"] == {
        "reason": reason,
        "cut_short": True,
        "frames": frames,
        "last_t_s": report["end"]["last_t_s"],
    }
    assert 0 < frames and report["end"]["last_t_s"] < LONG_VIDEO_S - 1.0
    assert f"stopped by {reason} after {frames} frames" in result.stdout
    assert "the take so far was saved" in result.stdout
    for name in EXPORTS:
        assert f"wrote {out / name}" in result.stdout
        assert exporters.load(out / name).n_frames == frames, name
    bvhio = pytest.importorskip("bvhio")
    assert bvhio.readAsBvh(str(out / "anim.bvh"), loadKeyFrames=False).FrameCount == frames
    assert usd_errors(out / "anim.usda") == []
    assert khronos_errors(out / "anim.glb") in (0, None)
    schema = json.loads(exporters.json_.SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator(schema).validate(json.loads((out / "anim.json").read_text()))
    assert sorted(p.name for p in out.iterdir()) == sorted([*EXPORTS, "report.json"])  # nothing half-written
    # Every pose of the take was streamed, and the stream stopped with the take.
    assert report["stream"]["frames"] == frames and report["stream"]["datagrams_dropped"] == 0
    assert len(stopped.arrivals) >= 0.9 * report["stream"]["datagrams"]
    assert np.count_nonzero(stopped.arrivals > stopped.signalled) <= 12
    return report


def check_live(report: dict, stopped: Stopped) -> None:
    """Live: every pose in the latency, frames that waited for the calibration dropped, and
    after it no burst: at most a second's frames (and the skeleton's) in any second."""
    frames = report["input"]["frames"]
    assert report["latency_ms"]["frames"] == frames and report["latency_ms"]["median"] is not None
    assert report["input"]["frames_dropped_late_while_calibrating"] >= 1
    assert report["physics"]["reference"] == "as it comes (live)"
    arrivals = stopped.arrivals
    busiest = max(np.count_nonzero((arrivals >= t) & (arrivals < t + 1.0)) for t in arrivals)
    assert busiest <= LONG_VIDEO_FPS + 8, busiest


def test_a_file_stopped_by_sigint_is_saved_and_exits_130(inputs: Inputs, tmp_path: Path) -> None:
    stopped = stop_capture(["capture", str(inputs.long_video), *export_args(tmp_path)], [signal.SIGINT])
    report = check_saved_take(tmp_path, stopped, 130)
    # A recorded input is read whole up to the stop: its frames are the first ones, every one posed.
    frames = report["input"]["frames"]
    assert report["end"]["last_t_s"] == pytest.approx((frames - 1) / LONG_VIDEO_FPS, abs=1e-3)
    assert report["input"]["frames_dropped_late"] == 0


def test_a_live_file_stopped_by_sigint_is_saved_and_exits_130(inputs: Inputs, tmp_path: Path) -> None:
    stopped = stop_capture(
        ["capture", str(inputs.long_video), "--live", *export_args(tmp_path)], [signal.SIGINT]
    )
    check_live(check_saved_take(tmp_path, stopped, 130), stopped)


def test_a_camera_stopped_by_sigint_is_saved_and_exits_0(inputs: Inputs, tmp_path: Path) -> None:
    stopped = stop_capture(
        ["capture", "--camera", "0", *export_args(tmp_path)],
        [signal.SIGINT],
        boot=camera_boot(inputs.long_video),
    )
    report = check_saved_take(tmp_path, stopped, 0)
    assert report["input"]["kind"] == "webcam" and "capturing webcam 0 until Ctrl-C" in stopped.result.stdout
    check_live(report, stopped)


def test_sigterm_ends_a_take_as_sigint_does_and_exits_143(inputs: Inputs, tmp_path: Path) -> None:
    stopped = stop_capture(
        ["capture", str(inputs.long_video), *export_args(tmp_path)], [signal.SIGTERM], after_s=0.5
    )
    check_saved_take(tmp_path, stopped, 143, "SIGTERM")


def test_a_second_sigint_aborts_without_writing(inputs: Inputs, tmp_path: Path) -> None:
    (tmp_path / "anim.bvh").write_bytes(SENTINEL)
    # At the first pose of a recorded input, a second's frames wait for Stage III: the second
    # signal comes while the take is still being posed.
    stopped = stop_capture(
        ["capture", str(inputs.long_video), *export_args(tmp_path)],
        [signal.SIGINT, signal.SIGINT],
        after_s=0.0,
        gap_s=0.1,
    )
    result = stopped.result
    assert result.returncode == 130, (result.stdout, result.stderr)
    assert our_stderr(result) == [
        "error: aborted by a second SIGINT; what was not yet written was not written"
    ]
    assert "Traceback" not in result.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["anim.bvh"]
    assert (tmp_path / "anim.bvh").read_bytes() == SENTINEL
