"""The real-time capture pipeline: frames (or recorded keypoints) to exported animation.

Per frame: Stage I (a file decoded ahead in one background thread, the CNN in another,
overlapped with everything else on the second core; then the kinematic fit), Stage II
(contacts), Stage III (physics), optional retargeting, the UDP stream and the preview. A
recorded input (not ``--live``, not a camera) is looked ahead: Stage III and what follows it
run ``physcap.lookahead``'s 0.15 s behind Stage I, on a reference smoothed without lag.
Memory stays bounded: frames are dropped as soon as they are processed; per frame only the
43 coordinates and the contact data are kept, for the exported clip and the report.

A take ends at the end of its input, at ``CaptureOptions.max_frames`` or ``max_seconds``, or
when a ``StopRequest`` is made (``StopRequest.on_signals``: Ctrl-C); however it ends, the
frames read so far are posed (those the look-ahead holds back too) and everything asked for
is written. Live (``--live``, a camera), the first second with the subject calibrates the
skeleton and the floor; frames that waited for it (or for anything else) longer than
``LIVE_MAX_WAIT_S`` are dropped as late, as a camera drops the frames nobody takes, so the
poses and the stream resume at the camera's pace, never in a burst.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from physcap import exporters
from physcap.exporters import fbx

from . import keypoint_file
from .arrays import FloatArray
from .body import DEFAULT_HEIGHT, DEFAULT_MASS, BodyDimensions
from .calibration import Calibration, calibrate
from .camera import Intrinsics, invert_transform, world_from_transform
from .character import Character
from .contacts import ContactDetector
from .detect import ConsistentSides, Detector, MediaPipePose, SameBody, SameSubject, has_person
from .errors import ConfigError, FormatError
from .files import write_atomic
from .geometry import matrix_to_quat
from .kinematic_fit import KinematicFitter
from .lookahead import Lookahead, Reference
from .metrics import foot_skating, jitter, non_penetration
from .people import SubjectChoice, SubjectFollower, TrackedPeople, several_in_view, summaries
from .physics import PhysicsOptimiser, PhysicsReport
from .preview import PreviewWriter, SkeletonPainter, plot_contacts_and_forces
from .records import CONTACT_NAMES, N_Q, Clip, ContactState, Frame, Keypoints, KinematicPose, PhysicsPose
from .scene import SceneVertical, scene_geometry
from .settings import Settings
from .sources import FrameSource, open_source
from .support import SupportHeight
from .timing import StageStats, Timed, in_background

log = logging.getLogger(__name__)

KEYPOINT_SUFFIX = ".npz"
# The calibration needs at least this many frames with the subject, whatever the frame rate.
MIN_CALIBRATION_FRAMES = 10
TRUNCATED_SHARE = 0.98  # fewer decoded frames than this share of the container's count: truncated
# Live, a frame that waited longer than this between the CNN and the rest of the pipeline is
# dropped as late: its pose would no longer be current. The calibration's frames wait a second
# or more; in steady running a frame waits for a fraction of a frame interval (the stages after
# the CNN take 10-15 ms a frame, under the CNN's own time).
LIVE_MAX_WAIT_S = 0.1
# Over this distance from the camera a subject is no capture's: a person there spans a few
# pixels of any real lens, so intrinsics or a floor that put one there are wrong (a focal length
# in other units, a floor in millimetres).
MAX_SUBJECT_DISTANCE_M = 100.0
END_OF_INPUT = "end of input"
# The report's JSON Schema (shipped with the package; the tests validate every report against it).
REPORT_SCHEMA = Path(__file__).with_name("report.schema.json")


@dataclass(frozen=True, slots=True)
class CaptureOptions:
    """Everything a capture run is told; paths are validated before any frame is read."""

    exports: tuple[Path, ...] = ()
    stream: str | None = None  # "HOST:PORT"
    stream_format: str = "own"
    height: float | None = None  # m; None: the body's size from the detector's metric 3D
    mass: float = DEFAULT_MASS
    fov_deg: float | None = None
    intrinsics: Path | None = None  # JSON: {"fx", "fy", "cx", "cy"} (image size from the input)
    floor: str | Path = "auto"  # "auto" (estimate, else assume), "unknown", or a JSON/NPY 4x4 T_world_camera
    preview: Path | None = None
    plots: Path | None = None
    report: Path | None = None
    live: bool = False  # pace a file at its frame rate and drop late frames, like a camera
    calibration_seconds: float = 1.0  # of frames with the subject, for the skeleton and the floor
    rig: Path | None = None  # retarget every frame onto this rig (BVH, USD, glTF or a rig description)
    rig_map: str | None = None  # a preset name or a map file; None: suggested from the rig's joint names
    max_frames: int | None = None  # end the take after this many frames (live: posed ones; any source)
    max_seconds: float | None = None  # end the take this many seconds (source time) after the first frame
    settings: Settings = field(default_factory=Settings)  # the stages' settings (--config, --set)
    # Exports that hold a mesh (``exporters.holds_mesh``) carry the calibrated subject's body,
    # its proxies skinned to the skeleton; never with ``rig`` (the physics body is not the rig's).
    body: bool = True
    fbx_target: str = "unity"  # axes and units of .fbx exports (``exporters.fbx.TARGETS``)
    # Who to capture among several people (``physcap.people.SubjectChoice.parse``): auto,
    # largest, center, an id (as ``physcap people`` lists them) or X,Y pixels.
    subject: str = "auto"


class StopRequest:
    """Ends a take early and keeps it: once ``reason`` is set (``request``; from a signal
    handler, another thread or the capture's own limits), the capture reads no more frames,
    poses those it holds and writes everything for the frames so far. The capture reads
    ``reason`` once per frame."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self.aborted_by: str | None = None  # the signal that aborted the take (``on_signals``)
        self._signals = 0

    def request(self, reason: str) -> None:
        """Ask the take to end, for ``reason`` (the first reason given is kept)."""
        if self.reason is None:
            self.reason = reason

    @contextmanager
    def on_signals(
        self, signals: Sequence[signal.Signals] = (signal.SIGINT, signal.SIGTERM)
    ) -> Iterator[None]:
        """Within the block (main thread only), the first of ``signals`` requests a stop, its
        name the reason; a second aborts the take: it raises ``KeyboardInterrupt`` wherever the
        main thread is, so nothing not yet written is (every file is written whole or not at
        all), and puts the default handlers back, so that a third ends the process at once. A
        signal ignored on entry (a background job's SIGINT) stays ignored."""

        def handle(number: int, _frame: object) -> None:
            self._signals += 1
            name = signal.Signals(number).name
            if self._signals == 1:
                self.request(name)
                return
            for each in previous:
                signal.signal(each, signal.SIG_DFL)
            self.aborted_by = name
            raise KeyboardInterrupt(name)

        previous = {
            each: signal.getsignal(each) for each in signals if signal.getsignal(each) is not signal.SIG_IGN
        }
        for each in previous:
            signal.signal(each, handle)
        try:
            yield
        finally:
            for each, handler in previous.items():
                signal.signal(each, signal.SIG_DFL if handler is None else handler)


@dataclass(frozen=True)
class CapturedMotion:
    """Per frame of a run: ``times`` (F,) s, Stage I's and the final ``q`` (F, 43), world frame,
    whether Stage I had the subject (F,) and the support height (F,) world z."""

    times: FloatArray
    q_kinematic: FloatArray
    q_final: FloatArray
    valid: NDArray[np.bool_]
    support: FloatArray


@dataclass
class CaptureResult:
    """What a run produced: the report (also written as JSON when asked), the files, the
    calibration used (character, intrinsics, floor), the motion and the clip exported."""

    report: dict[str, object]
    written: list[Path] = field(default_factory=list)
    calibration: Calibration | None = None
    motion: CapturedMotion | None = None
    clip: Clip | None = None


@dataclass
class _Track:
    """Per-frame data kept for the clip and the report (a few hundred bytes a frame)."""

    times: list[float] = field(default_factory=list)
    q_kin: list[FloatArray] = field(default_factory=list)
    q_phys: list[FloatArray] = field(default_factory=list)
    probabilities: list[FloatArray] = field(default_factory=list)
    contacts: list[NDArray[np.bool_]] = field(default_factory=list)
    forces: list[FloatArray] = field(default_factory=list)
    rig_roots: list[FloatArray] = field(default_factory=list)
    rig_rotations: list[FloatArray] = field(default_factory=list)
    support: list[float] = field(default_factory=list)  # the support height (world z) per frame
    valid: list[bool] = field(default_factory=list)  # whether Stage I had the subject
    latencies: list[float] = field(default_factory=list)  # frame arrival -> pose out
    latencies_after_detect: list[float] = field(default_factory=list)  # CNN done -> pose out
    no_person: int = 0
    dropped: int = 0  # live: frames dropped late, at the source or waiting for the pipeline
    dropped_while_calibrating: int = 0  # of those, frames that came before the pipeline was ready
    ready_at: float = math.inf  # perf_counter time at which the set-up was done
    looked_ahead: bool = False  # Stage III's reference smoothed over the frames around each one


class _Physics:
    """Stage III over a whole run, where the subject can be lost and found again and the
    support height can move (``physcap.support``).

    Stage III works on a floor at z = 0: it is given each pose relative to the support height
    and its result is put back. It starts afresh (``PhysicsOptimiser.reset``) at the first
    frame with a person, when the subject comes back after ``lost_after`` seconds away and when
    the support moves: its state belongs to a motion that is over. Frames without the subject
    for longer than that hold the last pose: Stage III's own prediction, at the smoothed
    velocity, bridges a few dropped frames, but over longer gaps it carries the body off (on
    the real sports2d clip, 8.7 m in the half second after the subject vanished mid-jump).
    Before the first person, Stage I's placeholder pose is used.

    A frame where Stage III fell back to Stage I's pose is raised so that no contact point is
    under the support (Stage I's feet can be anywhere); Stage III's own state is left as its
    fallback set it. Not while Stage I's feet are more than the support's ``drop`` under it:
    the support is about to follow them down, and a body held up there would fall the whole
    step in one frame when it does (2 m on sports2d).

    The root moves at most ``max_root_speed`` (m/s, a running person's: Stage I's own limit,
    ``FitConfig.max_root_speed``) from one output to the next unless the subject was lost:
    Stage III's PD overshoots a reference that moves fast (up to 13 m/s following Stage I at
    8 m/s on sports2d) and a restart can start it a little off the last pose.
    """

    def __init__(
        self,
        character,
        fps: float,
        camera_position: FloatArray,
        lost_after: float = 0.1,
        settings: Settings | None = None,
    ) -> None:
        settings = Settings() if settings is None else settings
        self.character = character
        self.stage = PhysicsOptimiser(character, fps, settings.physics, camera_position=camera_position)
        self.support = SupportHeight(fps)
        self.lost_after = lost_after
        self.max_root_speed = settings.fit.max_root_speed
        self.report = PhysicsReport()  # over the whole run, across restarts
        self.restarts = 0
        self._last_seen = -np.inf
        self._tracking = False
        self._last: PhysicsPose | None = None

    def process(
        self,
        kinematic: KinematicPose,
        state: ContactState,
        rates: tuple[FloatArray, FloatArray] | None = None,
    ) -> PhysicsPose:
        """The final pose for one frame (world frame); ``rates``: the velocity and acceleration
        of ``kinematic.q`` when known (``PhysicsOptimiser.process``)."""
        found = False
        if kinematic.valid:
            found = not self._tracking or kinematic.t - self._last_seen > self.lost_after
            if found:
                self.support.forget()
            points = self.character.contact_points(kinematic.q)
            moved = self.support.update(kinematic.t, points, state.contacts)
            if found or moved:
                self._restart()
            self._last_seen = kinematic.t
        elif kinematic.t - self._last_seen > self.lost_after:
            self._tracking = False
        if not self._tracking:
            q = kinematic.q if self._last is None else self._last.q
            return PhysicsPose(
                kinematic.t,
                q,
                np.zeros(N_Q),
                np.zeros(len(CONTACT_NAMES), bool),
                np.zeros((len(CONTACT_NAMES), 3)),
                np.zeros(6),
                "held: no subject",
            )
        height = self.support.height
        q = kinematic.q.copy()
        q[2] -= height
        pose = self.stage.process(replace(kinematic, q=q), state, rates)
        q = pose.q.copy()
        if pose.status.startswith("fallback") and not self.support.below:
            q[2] -= min(float(self.character.contact_points(q)[:, 2].min()), 0.0)
        q[2] += height
        if self._last is not None and not found:
            self._limit_root_speed(q, kinematic.t - self._last.t)
        self._last = replace(pose, q=q)
        return self._last

    def _limit_root_speed(self, q: FloatArray, dt: float) -> None:
        """Move ``q``'s root (in place) at most ``max_root_speed`` from the last output's over
        ``dt`` seconds: up or down first, as Stage III's contacts hold the feet on the floor,
        then across with what is left of the reach (scaling the whole step would sink them)."""
        step = q[:3] - self._last.q[:3]
        reach = self.max_root_speed * dt
        if float(step @ step) <= reach * reach:
            return
        rise = float(np.clip(step[2], -reach, reach))
        along = float(np.hypot(step[0], step[1]))
        scale = np.sqrt(reach * reach - rise * rise) / along if along > 0.0 else 0.0
        q[:2] = self._last.q[:2] + step[:2] * min(scale, 1.0)
        q[2] = self._last.q[2] + rise

    def _restart(self) -> None:
        if self._tracking or self.stage.report.frames:
            self.restarts += 1
        self._add(self.stage.report)
        self.stage.reset()
        self._tracking = True

    def _add(self, part: PhysicsReport) -> None:
        self.report.frames += part.frames
        self.report.corrected_frames += part.corrected_frames
        self.report.fallbacks.update(part.fallbacks)

    def finish(self) -> PhysicsReport:
        """The whole run's report (call once, after the last frame)."""
        self._add(self.stage.report)
        self.stage.reset()
        return self.report


def check_options(options: CaptureOptions) -> None:
    """Refuse unusable output paths and values out of any physical range before any work is done."""
    for path in options.exports:
        exporters.check_writable(path)
    if options.fbx_target not in fbx.TARGETS:
        raise ConfigError(f"--fbx-target must be one of {', '.join(fbx.TARGETS)}, got {options.fbx_target!r}")
    for path, suffixes in (
        (options.preview, (".mp4",)),
        (options.plots, (".png",)),
        (options.report, (".json",)),
    ):
        if path is None:
            continue
        if path.suffix.lower() not in suffixes:
            raise ConfigError(f"{path}: expected a {' or '.join(suffixes)} file")
        if not path.parent.is_dir():
            raise ConfigError(f"cannot write {path}: folder {path.parent} does not exist")
    others = (options.preview, options.plots, options.report)
    outputs = [*options.exports, *(path for path in others if path is not None)]
    for path in outputs:
        if path.is_dir():
            raise ConfigError(f"cannot write {path}: it is a folder")
    resolved = [path.resolve() for path in outputs]
    twice = sorted({str(path) for path in outputs if resolved.count(path.resolve()) > 1})
    if twice:
        raise ConfigError(f"output given twice: {', '.join(twice)}")
    if not outputs and options.stream is None:
        raise ConfigError("nothing to do: give --export, --stream, --preview, --plots or --report")
    if options.stream is not None:
        _stream_address(options.stream)
        from .stream.transport import FORMATS

        if options.stream_format not in FORMATS:
            raise ConfigError(
                f"--stream-format must be one of {', '.join(FORMATS)}, got {options.stream_format!r}"
            )
    SubjectChoice.parse(options.subject)
    if options.max_frames is not None and options.max_frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {options.max_frames}")
    seconds = options.max_seconds
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0.0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {options.max_seconds}")
    if not (math.isfinite(options.calibration_seconds) and options.calibration_seconds > 0.0):
        raise ConfigError(
            f"calibration must last a positive number of seconds, got {options.calibration_seconds}"
        )
    if options.fov_deg is not None and options.intrinsics is not None:
        raise ConfigError("give --fov or --intrinsics, not both")
    if options.rig_map is not None and options.rig is None:
        raise ConfigError("--map needs --rig (the joint map is the rig's)")
    # The subject's measurements are checked where the character is built, after the first
    # second of frames; these raise the same errors before any frame is read.
    body = BodyDimensions.from_height(DEFAULT_HEIGHT if options.height is None else options.height)
    Character(body, options.mass)


def _load_intrinsics(
    options: CaptureOptions, size: tuple[int, int], recorded: Intrinsics | None
) -> tuple[Intrinsics, str, bool]:
    """The intrinsics to use, where they came from, and whether they are the default guess."""
    width, height = size
    if options.intrinsics is not None:
        try:
            values = json.loads(options.intrinsics.read_text())
            fx, fy, cx, cy = (float(values[key]) for key in ("fx", "fy", "cx", "cy"))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{options.intrinsics}: expected JSON with fx, fy, cx, cy ({exc})") from exc
        try:
            return Intrinsics(fx, fy, cx, cy, width, height), f"given ({options.intrinsics})", False
        except ConfigError as exc:
            raise ConfigError(f"{options.intrinsics}: {exc}") from exc
    if options.fov_deg is not None:
        return (
            Intrinsics.from_fov(width, height, options.fov_deg),
            f"from a {options.fov_deg:g} degree field of view",
            False,
        )
    if recorded is not None:
        return recorded, "recorded with the keypoints", False
    return Intrinsics.default(width, height), "default (focal length = the longer image side)", True


def _scene(
    warmup: list[_Item], intrinsics: Intrinsics, guessed: bool, camera_source: str, floor: str | FloatArray
) -> tuple[SceneVertical | None, Intrinsics, str, bool]:
    """The scene's vertical edges in the first image with the subject (none for recorded
    keypoints), when the floor is to be estimated or the intrinsics are the default guess, and
    in that case the focal length they give. Returns the vertical, the intrinsics to use, their
    source and whether they are a guess."""
    item = next((item for item in warmup if item[0] is not None and has_person(item[1])), None)
    if item is None or not (guessed or (isinstance(floor, str) and floor == "estimate")):
        return None, intrinsics, camera_source, guessed
    frame, keypoints = item[0], item[1]
    vertical, focal = scene_geometry(
        frame.image, intrinsics, [keypoints.image_xy[keypoints.confidence > 0.0]], find_focal=guessed
    )
    if focal is None:
        return vertical, intrinsics, camera_source, guessed
    found = replace(intrinsics, fx=focal.focal, fy=focal.focal)
    return vertical, found, f"estimated from {focal.segments} horizontal edges of the scene", False


def _floor_spec(floor: str | Path) -> str | FloatArray:
    if isinstance(floor, str) and floor in ("auto", "estimate"):
        return "estimate"
    if isinstance(floor, str) and floor == "unknown":
        return "unknown"
    path = Path(floor)
    try:
        T = (
            np.load(path)
            if path.suffix == ".npy"
            else np.array(json.loads(path.read_text()), dtype=np.float64)
        )
    except (OSError, ValueError) as exc:
        raise ConfigError(
            f"floor file {path}: expected a 4x4 T_world_camera as JSON or .npy ({exc})"
        ) from exc
    if T.shape != (4, 4):
        raise ConfigError(f"floor file {path}: expected a 4x4 T_world_camera, got shape {T.shape}")
    try:
        T = world_from_transform(T)
    except ConfigError as exc:
        raise ConfigError(f"floor file {path}: {exc}") from exc
    camera_height = float(T[2, 3])
    if abs(camera_height) > MAX_SUBJECT_DISTANCE_M:
        raise ConfigError(
            f"floor file {path}: the camera would be {camera_height:g} m from the floor, "
            f"over the {MAX_SUBJECT_DISTANCE_M:g} m of any capture "
            "(T_world_camera is in metres)"
        )
    return T


def _subject_distance(keypoints: list[Keypoints], intrinsics: Intrinsics, height: float) -> float:
    """Where the intrinsics put the subject (m from the camera, by the pinhole model): a body of
    ``height`` spanning the widest angle its confident keypoints span in any frame (the most
    stretched pose of the calibration frames, so a crouch does not push the estimate away)."""
    widest = 0.0
    for frame in keypoints:
        seen = frame.image_xy[frame.confidence > 0.5]
        if len(seen) < 2:
            continue
        span = np.ptp(seen, axis=0) / (intrinsics.fx, intrinsics.fy)
        widest = max(widest, float(np.hypot(*span)))
    return height / widest if widest > 0.0 else 0.0


def _check_subject_distance(
    keypoints: list[Keypoints], intrinsics: Intrinsics, camera_source: str, height: float
) -> None:
    distance = _subject_distance(keypoints, intrinsics, height)
    if distance > MAX_SUBJECT_DISTANCE_M:
        raise ConfigError(
            f"the camera ({camera_source}: fx={intrinsics.fx:g}, fy={intrinsics.fy:g} px "
            f"on the {intrinsics.width}x{intrinsics.height} image) puts the subject "
            f"{distance:.0f} m away, over the {MAX_SUBJECT_DISTANCE_M:g} m of any capture: "
            "check --fov or --intrinsics"
        )


def _paced(frames: Iterator[Frame], fps: float, track: _Track) -> Iterator[tuple[Frame, float]]:
    """Frames at their timestamps on the wall clock, as a camera delivers them: a frame whose
    successor is already due when it is asked for is dropped and counted."""
    start = time.perf_counter()
    interval = 1.0 / fps
    for frame in frames:
        due = start + frame.t
        now = time.perf_counter()
        if now > due + interval:
            track.dropped += 1
            track.dropped_while_calibrating += due < track.ready_at
            continue
        if now < due:
            time.sleep(due - now)  # the source thread waits, never the processing thread
        yield frame, max(due, now)


# Per frame: the image (None for recorded keypoints), its keypoints, when it arrived and
# when the CNN was done with it (perf_counter seconds).
_Item = tuple[Frame | None, Keypoints, float, float]


def _recorded(recording: keypoint_file.KeypointRecording) -> Iterator[_Item]:
    for keypoints in recording:
        now = time.perf_counter()
        yield None, keypoints, now, now


def _arrivals(frames: Iterator[Frame]) -> Iterator[tuple[Frame, float]]:
    for frame in frames:
        yield frame, time.perf_counter()


def _several_in_view(spec: str) -> bool:
    with open_source(spec) as frames:
        return several_in_view(frames)


class _Inputs:
    """The run's input: keypoints per frame (and the frame image when there is one)."""

    def __init__(
        self,
        spec: str | FrameSource,
        options: CaptureOptions,
        track: _Track,
        detector: Detector | None = None,
    ) -> None:
        self.detector: Detector | None = None
        self._own_detector = detector is None
        self._own_source = isinstance(spec, str)
        self.source: FrameSource | None = None
        self._closed = False
        self._frames: Iterator[Frame] | None = None
        self.subject = SameSubject()
        self.body = SameBody()
        self.sides = ConsistentSides()
        choice = SubjectChoice.parse(options.subject)
        self.choice_rule = choice.rule
        self.follower: SubjectFollower | None = None
        self.tracked: TrackedPeople | None = None
        self.people: dict[str, object] = {
            "choice": options.subject,
            "description": choice.describe(),
            "detector": "one person (MediaPipe's pose solution)",
            "subject_id": None,
            "people_seen": None,
            "look_s": None,
        }
        if isinstance(spec, str) and spec.endswith(KEYPOINT_SUFFIX):
            if choice.rule != "auto":
                raise ConfigError(
                    f"--subject {options.subject}: a keypoint file holds one person's keypoints; "
                    "the subject is chosen among the people of a video or images"
                )
            recording = keypoint_file.load(Path(spec))
            self.fps, self.size, self.frame_count = recording.fps, recording.image_size, recording.n_frames
            self.recorded_intrinsics = recording.intrinsics
            self.description = {"kind": "keypoint file", "path": spec, "keypoint_set": recording.convention}
            self.people["detector"] = "recorded keypoints"
            self.people["description"] = "the person of the recorded keypoints"
            self._items: Iterator[_Item] = _recorded(recording)
            return
        if detector is not None and choice.rule != "auto":
            raise ConfigError(
                f"--subject {options.subject}: the subject is chosen by physcap's own detector of "
                "several people, and capture() was given a detector of its own"
            )
        webcam = isinstance(spec, str) and spec.startswith("webcam:")
        # The default finds out first whether anyone else is in view: with one person, the
        # single-person detector runs as it always did (the same poses, at its cost).
        several = choice.rule != "auto"
        if not several and detector is None and isinstance(spec, str) and not webcam:
            looked = time.perf_counter()
            several = _several_in_view(spec)
            self.people["look_s"] = time.perf_counter() - looked
            if not several:
                self.people["description"] = "the only person in view over the first second"
        elif not several:
            self.people["description"] = (
                "whoever the single-person detector finds (others not looked for: --subject chooses)"
            )
        self.source = open_source(spec) if isinstance(spec, str) else spec
        self.fps, self.size, self.frame_count = self.source.fps, self.source.size, self.source.frame_count
        self.recorded_intrinsics = None
        if isinstance(spec, str):
            self.description = {"kind": "webcam" if webcam else "video or images", "path": spec}
        else:
            self.description = {"kind": "frame source", "path": type(spec).__name__}
        if detector is not None:
            detector.reset()
            self.people["detector"] = f"given ({type(detector).__name__})"
        if several:
            try:
                self.follower = SubjectFollower(choice, self.size)
            except ConfigError:
                if self._own_source:
                    self.source.close()
                raise
            self.tracked = TrackedPeople()
            self.detector = self.tracked
            self.detect = Timed("detect", self.tracked.process)
            self.people["detector"] = "several people (MediaPipe's pose landmarker, tracked)"
        else:
            self.detector = MediaPipePose() if detector is None else detector
            self.detect = Timed("detect", self.detector.process)
        # A file is decoded a frame or two ahead of the CNN, in a thread of its own: decoding
        # costs 3-19 ms a frame on the shared videos, which would otherwise add to the CNN's time
        # in one thread. Live, frames are read only when the CNN is ready, as from a camera:
        # decoding ahead competes with the CNN and the rest for the 2 cores, and every frame is
        # decoded, kept or not (sports2d played live, three runs each: arrival -> pose median
        # 41-47 ms decoding ahead, 36-40 ms without).
        live = options.live or webcam
        self._frames = (
            iter(self.source) if live else in_background(self.source, maxsize=2, name="physcap-decoder")
        )
        timed = (
            _paced(self._frames, self.fps, track) if options.live and not webcam else _arrivals(self._frames)
        )
        detected = ((frame, self.detect(frame), arrival, time.perf_counter()) for frame, arrival in timed)
        if self.follower is not None:
            # In the CNN's thread, with the tracker: the choice sees exactly the window's frames.
            tracked = self.tracked
            detected = self.follower.follow(detected, lambda: tracked.tracker)
        self._items = in_background(detected, name="physcap-cnn")

    def __iter__(self) -> Iterator[_Item]:
        return (
            (frame, self.sides.correct(self.body.check(self.subject.select(keypoints))), arrival, detected)
            for frame, keypoints, arrival, detected in self._items
        )

    def check_subject_seen(self) -> None:
        """Refuse an id (``--subject ID``) that nobody had in the frames read."""
        follower = self.follower
        if follower is None or self.choice_rule != "id" or follower.subject in follower.ids_seen:
            return
        seen = ", ".join(str(each) for each in sorted(follower.ids_seen)) or "nobody"
        raise ConfigError(
            f"--subject {follower.subject}: no person had that id in the frames read "
            f"(ids seen: {seen}; `physcap people` lists them)"
        )

    def finish_people(self) -> None:
        """The subject and the people seen, for the report (after the take)."""
        if self.follower is not None and self.tracked is not None:
            self.people["subject_id"] = self.follower.subject
            self.people["people_seen"] = len(summaries(self.tracked.tracker))

    def close(self) -> None:
        """Stop the threads and release the source and the CNN (again: nothing more)."""
        if self._closed:
            return
        self._closed = True
        for stream in (
            self._items,
            self._frames,
        ):  # the CNN's thread, then the decoder's, before their resources go
            close = getattr(stream, "close", None)
            if close is not None:
                close()
        if self.detector is not None and self._own_detector:
            self.detector.close()
        if self.source is not None and self._own_source:
            self.source.close()


def capture(
    spec: str | FrameSource,
    options: CaptureOptions,
    on_frame: Callable[[int, int | None], None] | None = None,
    stop: StopRequest | None = None,
    detector: Detector | None = None,
) -> CaptureResult:
    """Run the whole pipeline over ``spec`` (a video, an image folder, ``webcam:N``, a
    recorded keypoint file, or any ``physcap.sources.FrameSource``: frames from elsewhere,
    left open) and write what ``options`` asks for; ``stop`` ends the take
    early, written for the frames so far (the report's ``end`` says why and where).
    ``detector``: the keypoint detector to use on images (``physcap.detect.Detector``: reset
    first, left open), so that a batch loads the CNN once per process rather than once per
    take, or to run another detector than MediaPipe; None: a MediaPipe one of the run's own."""
    check_options(options)
    stop = StopRequest() if stop is None else stop
    track = _Track()
    inputs = _Inputs(spec, options, track, detector)
    live = options.live or inputs.description["kind"] == "webcam"
    preview: PreviewWriter | None = None
    streamer = None
    started = time.perf_counter()
    try:
        intrinsics, camera_source, camera_guessed = _load_intrinsics(
            options, inputs.size, inputs.recorded_intrinsics
        )
        floor = _floor_spec(options.floor)
        retarget = _retargeter(options, inputs.fps)
        items = _until_stopped(iter(inputs), stop, options.max_seconds, inputs.fps)
        # Live, frames come as fast as the CNN keeps them, not at the source's rate: the
        # calibration waits for a second of them, not for a second's worth of frames.
        count = (
            MIN_CALIBRATION_FRAMES
            if live
            else max(MIN_CALIBRATION_FRAMES, round(options.calibration_seconds * inputs.fps))
        )
        try:
            warmup = _first_frames(
                items,
                count,
                options.calibration_seconds if live else 0.0,
                None if live else options.max_frames,
                stop,
            )
        except FormatError:
            inputs.check_subject_seen()
            raise
        setup_started = time.perf_counter()
        vertical, intrinsics, camera_source, camera_guessed = _scene(
            warmup, intrinsics, camera_guessed, camera_source, floor
        )
        people = [item[1] for item in warmup if has_person(item[1])]
        calibration = calibrate(
            people,
            intrinsics,
            inputs.fps,
            options.height,
            floor,
            config=options.settings.fit,
            mass=options.mass,
            scene=vertical,
        )
        character = calibration.character
        _check_subject_distance(people, intrinsics, camera_source, character.dims.height)
        # Stage II's network is tiny: more intra-op threads only add synchronisation stalls
        # (p95 24 ms with 2 threads against 0.35 ms with one, measured here).
        torch.set_num_threads(1)
        fitter = Timed(
            "fit",
            KinematicFitter(
                character, intrinsics, calibration.T_world_camera, inputs.fps, options.settings.fit
            ).process,
        )
        contacts = Timed("contacts", ContactDetector().process)
        physics_stage = _Physics(
            character, inputs.fps, calibration.T_world_camera[:3, 3], settings=options.settings
        )
        physics = Timed("physics", physics_stage.process)
        output_skeleton = character.skeleton if retarget is None else retarget.target.rig.skeleton
        retarget_stage = None if retarget is None else Timed("retarget", retarget.process_frame)
        if options.stream is not None:
            streamer = _open_streamer(options, output_skeleton)
        painter = SkeletonPainter(character)
        if options.preview is not None:
            preview = PreviewWriter(options.preview, inputs.fps, inputs.size)
        T_camera_world = invert_transform(calibration.T_world_camera)
        setup = time.perf_counter() - setup_started
        track.ready_at = time.perf_counter()
        stream_stats = StageStats("stream")
        # A recorded input is looked ahead (Stage III's reference smoothed without lag); a live
        # one is taken as it comes.
        lookahead = None if live else Lookahead(inputs.fps)
        track.looked_ahead = lookahead is not None

        def finish(
            frame: Frame | None,
            kinematic: KinematicPose,
            state: ContactState,
            arrival: float,
            detected: float,
            reference: Reference | None,
        ) -> None:
            """Stage III and everything after it, for one frame."""
            if reference is None or reference.qdot is None:
                pose = physics(kinematic, state)
            else:
                pose = physics(replace(kinematic, q=reference.q), state, (reference.qdot, reference.qddot))
            if retarget_stage is not None or streamer is not None:
                root, rotations = pose.q[:3], matrix_to_quat(character.local_rotations(pose.q)[0])
            if retarget_stage is not None:
                root, rotations = retarget_stage(root, rotations, pose.contacts)
                track.rig_roots.append(root)
                track.rig_rotations.append(rotations)
            if streamer is not None:
                sent = time.perf_counter()
                streamer.send(pose.t, len(track.times), root, rotations, pose.contacts, pose.contact_forces)
                stream_stats.add(time.perf_counter() - sent)
            # A recorded input's warm-up frames wait for the calibration once; live, a frame that
            # waited is dropped before it gets here, so every frame posed counts.
            if live or len(track.times) >= len(warmup):
                done = time.perf_counter()
                track.latencies.append(done - arrival)
                track.latencies_after_detect.append(done - detected)
            _keep(track, kinematic.q, pose, state.probabilities)
            track.support.append(physics_stage.support.height)
            track.valid.append(kinematic.valid)
            if preview is not None:
                _preview_frame(
                    preview,
                    painter,
                    character,
                    intrinsics,
                    T_camera_world,
                    frame,
                    kinematic.q,
                    pose,
                    physics_stage.support.height,
                )
            if on_frame is not None:
                on_frame(len(track.times), inputs.frame_count)

        taken = 0  # frames given to Stage I, each posed (some once the look-ahead releases them)
        for frame, keypoints, arrival, detected in _chain(warmup, items):
            if live and time.perf_counter() - detected > LIVE_MAX_WAIT_S:
                track.dropped += 1
                track.dropped_while_calibrating += arrival < track.ready_at
                continue
            if not has_person(keypoints):
                track.no_person += 1
            state = contacts(keypoints)  # from the 2D keypoints alone; Stage I's optional E_planted uses it
            kinematic = fitter(keypoints, state.contacts)
            kept = (frame if preview is not None else None, kinematic, state, arrival, detected)
            taken += 1
            if lookahead is None:
                finish(*kept, None)
            else:
                for held, reference in lookahead.push(kinematic.t, kinematic.q, kinematic.valid, kept):
                    finish(*held, reference)
            if options.max_frames is not None and taken >= options.max_frames:
                stop.request("--frames")
                break
        for held, reference in lookahead.flush() if lookahead is not None else ():
            finish(*held, reference)
        inputs.close()  # the take is over: the camera and the threads go now, not after the writing
        if not track.times:
            ended = "the input ended" if stop.reason is None else f"stopped ({stop.reason})"
            raise FormatError(
                f"{ended} before a frame was posed (live, the first second with the subject "
                "calibrates, and its frames are not posed): nothing was written"
            )
        if stop.reason is None:
            _check_complete(spec, inputs, track)
        wall = time.perf_counter() - started - setup
        times, contacts_used = np.array(track.times), np.array(track.contacts)
        clip = (
            character.clip(times, np.array(track.q_phys), contacts_used)
            if retarget is None
            else Clip(
                output_skeleton,
                times,
                np.array(track.rig_roots),
                np.array(track.rig_rotations),
                contacts_used,
            )
        )
        stages = [
            s
            for s in (getattr(inputs, "detect", None), fitter, contacts, physics, retarget_stage)
            if s is not None
        ]
        inputs.finish_people()
        report = _json_ready(
            _report(
                inputs,
                options,
                calibration,
                camera_source,
                camera_guessed,
                track,
                stages,
                stream_stats,
                streamer,
                stop.reason or END_OF_INPUT,
                physics_stage.finish(),
                physics_stage,
                character,
                wall,
                setup,
            )
        )
        written: list[Path] = []
        body = {"proxies": character.proxies()} if options.body and retarget is None else {}
        for path in options.exports:
            if retarget is not None:  # the rig's own character, where the export's format can hold it
                extra = exporters.rig_option(path, options.rig)
            else:
                extra = body if exporters.holds_mesh(path) else {}
            if path.suffix.lower() == ".fbx":
                extra = {**extra, "target": options.fbx_target}
            written += exporters.save(clip, path, **extra)
        if preview is not None:
            preview.close()
            written.append(options.preview)
            preview = None
        if options.plots is not None:
            plot_contacts_and_forces(
                options.plots,
                clip.times,
                np.array(track.probabilities),
                np.array(track.contacts),
                np.array(track.forces),
                character.mass * 9.81,
            )
            written.append(options.plots)
        if options.report is not None:
            write_atomic(options.report, json.dumps(report, indent=2, allow_nan=False).encode())
            written.append(options.report)
        motion = CapturedMotion(
            times,
            np.array(track.q_kin),
            np.array(track.q_phys),
            np.array(track.valid),
            np.array(track.support),
        )
        return CaptureResult(report, written, calibration, motion, clip)
    finally:
        if preview is not None:
            preview.abort()
        if streamer is not None:
            streamer.close()
        inputs.close()


def _until_stopped(
    items: Iterator[_Item], stop: StopRequest, max_seconds: float | None, fps: float
) -> Iterator[_Item]:
    """``items`` until a stop is requested (looked at before each frame is asked for) or, with
    ``max_seconds``, until the first frame that many seconds of source time after the first
    (within half a frame: stamps carry rounding, 1.999992 s for the 61st frame at 30 fps)."""
    first_t: float | None = None
    end = None if max_seconds is None else max_seconds - 0.5 / fps
    while stop.reason is None:
        item = next(items, None)
        if item is None:
            return
        t = item[1].t
        first_t = t if first_t is None else first_t
        if end is not None and t - first_t >= end:
            stop.request("--duration")
            return
        yield item


def _first_frames(
    items: Iterator[_Item], count: int, span_s: float, limit: int | None, stop: StopRequest
) -> list[_Item]:
    """Frames up to the ``count``-th with a person that is also ``span_s`` seconds after the
    first with one (calibration needs them), at most ``limit`` frames; the run fails when no
    frame read has anybody in it."""
    warmup, seen, first_seen = [], 0, None
    for item in items:
        warmup.append(item)
        if has_person(item[1]):
            seen += 1
            first_seen = item[1].t if first_seen is None else first_seen
            if seen >= count and item[1].t - first_seen >= span_s:
                break
        if limit is not None and len(warmup) >= limit:
            break
    if not warmup:
        raise FormatError(
            "the input has no frames"
            if stop.reason is None
            else f"stopped ({stop.reason}) before the first frame: nothing to capture"
        )
    if seen == 0:
        before = "" if stop.reason is None else f" before the stop ({stop.reason})"
        raise FormatError(f"no person found in any of the {len(warmup)} frames{before}: nothing to capture")
    return warmup


def _chain(first: list, rest: Iterator) -> Iterator:
    yield from first
    yield from rest


def _check_complete(spec: str | FrameSource, inputs: _Inputs, track: _Track) -> None:
    expected = inputs.frame_count
    got = len(track.times) + track.dropped
    if inputs.description["kind"] == "video or images" and expected and got < TRUNCATED_SHARE * expected:
        raise FormatError(
            f"{spec}: decoded {got} of the {expected} frames its container declares: "
            "the file is truncated or damaged; nothing was written"
        )


def _json_ready(value: object) -> object:
    """``value`` with every NaN or infinity replaced by None (JSON's null): a metric that needs
    more frames than a take has (a 1-frame take's skating) is unknown, and JSON has no NaN."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _json_ready(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(item) for item in value]
    return value


def _keep(track: _Track, q_kin: FloatArray, pose, probabilities: FloatArray) -> None:
    track.times.append(pose.t)
    track.q_kin.append(q_kin)
    track.q_phys.append(pose.q)
    track.probabilities.append(probabilities)
    track.contacts.append(pose.contacts)
    track.forces.append(pose.contact_forces)


def _retargeter(options: CaptureOptions, fps: float):
    """The live retargeter onto ``options.rig``, or None."""
    if options.rig is None:
        return None
    from physcap.retarget.mapping import load_mapping
    from physcap.retarget.rig import load_rig
    from physcap.retarget.solve import Retargeter

    rig_map = load_mapping(options.rig_map) if options.rig_map else None
    return Retargeter(load_rig(options.rig), rig_map, fps=fps)


def _stream_address(stream: str) -> tuple[str, int]:
    host, _, port = stream.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"--stream must be HOST:PORT with a port of 1-65535, got {stream!r}")
    return host, int(port)


def _open_streamer(options: CaptureOptions, skeleton):
    from .stream.transport import Streamer

    host, port = _stream_address(options.stream)
    return Streamer(skeleton, host, port, fmt=options.stream_format).__enter__()


def _preview_frame(
    preview: PreviewWriter,
    painter: SkeletonPainter,
    character,
    intrinsics: Intrinsics,
    T_camera_world: FloatArray,
    frame: Frame | None,
    q_kin: FloatArray,
    pose,
    support_height: float,
) -> None:
    def pixels(q: FloatArray) -> tuple[FloatArray, FloatArray]:
        world = character.point_positions(q)
        camera = world @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
        return intrinsics.project(camera), world

    kinematic_px, _ = pixels(q_kin)
    physics_px, world = pixels(pose.q)
    image = frame.image if frame is not None else np.zeros((intrinsics.height, intrinsics.width, 3), np.uint8)
    preview.write(image, painter, kinematic_px, physics_px, world, pose.contacts, support_height)


def plausibility(
    character, qs: FloatArray, contacts: NDArray[np.bool_], fps: float, support: FloatArray | None = None
) -> dict[str, float | None]:
    """The metrics that need no ground truth, for a pose sequence (F, 43); PNP against the
    support height per frame (F,) (world z; the floor, z = 0, when None)."""
    feet = np.array([character.contact_points(q) for q in qs])  # (F, 4, 3)
    points = np.array([character.point_positions(q) for q in qs])
    heights = feet[..., 2] if support is None else feet[..., 2] - np.asarray(support)[:, None]
    return {
        "pnp": non_penetration(heights),
        "foot_skating_m_per_s": foot_skating(feet, contacts, fps),
        "jitter_m": jitter(points) if len(points) >= 3 else None,  # a second difference needs three frames
    }


def _report(
    inputs: _Inputs,
    options: CaptureOptions,
    calibration: Calibration,
    camera_source: str,
    camera_guessed: bool,
    track: _Track,
    stages: list[Timed],
    stream_stats: StageStats,
    streamer,
    end_reason: str,
    physics_report: PhysicsReport,
    physics_stage: _Physics,
    character,
    wall: float,
    setup: float,
) -> dict[str, object]:
    n = len(track.times)
    contacts = np.array(track.contacts)
    # Skating is judged where Stage II says a foot is planted, the same frames for both poses
    # (the physics' own contact set also holds feet that merely graze the floor), in frames
    # with the subject (Stage II's flags mean nothing without one).
    planted = (np.array(track.probabilities)[:, :4] >= 0.5) & np.array(track.valid)[:, None]
    support = np.array(track.support)
    k = calibration.intrinsics
    stats = [s.stats for s in stages] + ([stream_stats] if stream_stats.samples else [])

    def spread(seconds: list[float]) -> dict[str, float | None]:
        # None (JSON null) when no frame came after the warm-up: a short clip, or a live
        # source faster than the CNN that dropped most frames.
        ms = np.array(seconds) * 1e3
        return {
            "median": float(np.median(ms)) if ms.size else None,
            "p95": float(np.percentile(ms, 95)) if ms.size else None,
            "frames": int(ms.size),
        }

    return {
        "input": {
            **inputs.description,
            "frames": n,
            "fps": inputs.fps,
            "image_size": list(inputs.size),
            "frames_without_person": track.no_person,
            "frames_of_another_person": inputs.subject.refused,
            "frames_with_sides_swapped_back": inputs.sides.corrected,
            "frames_of_mixed_bodies": inputs.body.refused,
            "frames_with_a_limb_point_dropped": inputs.body.dropped,
            "frames_dropped_late": track.dropped,
            "frames_dropped_late_while_calibrating": track.dropped_while_calibrating,
        },
        "end": {
            "reason": end_reason,
            "cut_short": end_reason != END_OF_INPUT,
            "frames": n,
            "last_t_s": track.times[-1] if track.times else None,
        },
        "people": inputs.people,
        "subject": {
            "height_m": character.dims.height,
            "mass_kg": character.mass,
            "height_source": "given" if options.height is not None else "measured from the detector's 3D",
        },
        "camera": {
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "source": camera_source,
            "guessed": camera_guessed,
        },
        "floor": {
            "method": calibration.floor.method,
            "source": calibration.floor.source,
            "guessed": calibration.floor.guessed,
            "tilt_uncertainty_deg": calibration.floor.uncertainty_deg,
            "description": calibration.floor.describe(),
            "T_world_camera": calibration.T_world_camera.tolist(),
        },
        "stages_ms": {s.name: s.summary() for s in stats},
        # Throughput of the frames, less the one-off set-up (calibration, building the stages).
        "fps": n / wall if wall > 0 else 0.0,
        "setup_s": setup,
        "latency_ms": spread(track.latencies),
        "latency_after_cnn_ms": spread(track.latencies_after_detect),
        "stream": None
        if streamer is None
        else {
            "address": options.stream,
            "format": options.stream_format,
            "frames": streamer.stats.frames,
            "datagrams": streamer.stats.datagrams,
            "datagrams_dropped": streamer.stats.dropped,
            "send_buffer_full": streamer.stats.full,
            "refused": streamer.stats.refused,
            "failed": streamer.stats.failed,
        },
        "physics": {
            "reference": "looked ahead (recorded input)" if track.looked_ahead else "as it comes (live)",
            "frames": physics_report.frames,
            "corrected_frames": physics_report.corrected_frames,
            "fallback_frames": physics_report.fallback_frames,
            "fallbacks": dict(physics_report.fallbacks),
            "restarts": physics_stage.restarts,
        },
        "support": {"changes": [{"t": t, "height_m": h} for t, h in physics_stage.support.changes]},
        "plausibility": {
            "stage1": plausibility(character, np.array(track.q_kin), planted, inputs.fps, support),
            "final": plausibility(character, np.array(track.q_phys), planted, inputs.fps, support),
        },
        "contact_share": dict(zip(CONTACT_NAMES, contacts.mean(axis=0).tolist())),
        "settings": options.settings.changed(),
    }
