"""Several people in view: each found per frame, kept under one id over time, and the subject
chosen among them.

``detect.MediaPipePose`` (MediaPipe's legacy pose solution) follows one person, whoever its
person detector finds first. MediaPipe's task API (``mediapipe.tasks``' PoseLandmarker) runs the
same two models, the BlazePose person detector and the GHUM "full" landmark model, for up to
``max_people`` people, each landmark run on its own person's region, so one person's landmarks
come from their own image. It loads its models as a task bundle whose ``.tflite`` files carry
TFLite metadata (the input's normalisation), which the wheel's own files lack: ``pose_bundle``
builds that bundle in memory from the files that ship in the wheel (nothing is downloaded),
with the normalisation of the legacy solution's own graphs ([-1, 1] for the detector, [0, 1]
for the landmark model). On the lab take's cam01 (one person) its landmarks lie a median 4 px
from the legacy solution's on the 1080x1920 frames, at the same cost (19.5 ms a frame for one
person here); looking for more people runs the person detector on every frame (32.6 ms).

``PeopleTracker`` gives each detection an id: the track it continues (near where that person
was going, of a similar size, with the same body proportions and clothing colours) or a new
one. A person unseen for a while (hidden, out of the image) keeps their id: they get it back
when they reappear where they could have walked to in the meantime, with their proportions and
colours; anyone else gets a new id.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from .arrays import FloatArray
from .conventions import MEDIAPIPE_33
from .detect import body_centre_and_length, downscale, has_person, no_person
from .errors import ConfigError
from .records import Frame, Keypoints

CONFIDENT = 0.5  # a keypoint at least this visible counts for a person's box and measures
# The bones whose lengths (MediaPipe's metric 3D) describe a body's proportions: each side's
# pair is averaged, and every length is divided by the trunk's (shoulders' to hips' midpoint).
_LIMBS = (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))
_WIDTHS = (("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"))
_TORSO = ("left_shoulder", "right_shoulder", "right_hip", "left_hip")
_HUE_BINS, _SATURATION_BINS = 12, 4
SUBJECT_CHOICES = ("auto", "largest", "center")
SUBJECT_WINDOW_S = 1.0  # the rules but an id choose among the people of the first second
# Seen for less than this, a "person" is left out of the choice and of ``physcap people``'s
# list: on sports2d, a tree trunk and the box's edge were taken for people for 1-9 frames
# (at most 0.27 s).
MIN_VISIBLE_S = 0.5


@functools.cache
def pose_bundle() -> bytes:
    """MediaPipe's pose landmarker task bundle (a zip of the detector and the landmark model,
    with the metadata the task API needs), built from the models in the installed wheel."""
    import io
    import zipfile

    import mediapipe
    from mediapipe.tasks.python.metadata.metadata_writers import metadata_writer, writer_utils

    modules = Path(mediapipe.__file__).parent / "modules"
    models = {
        "pose_detector.tflite": (modules / "pose_detection" / "pose_detection.tflite", 127.5, 127.5),
        "pose_landmarks_detector.tflite": (
            modules / "pose_landmark" / "pose_landmark_full.tflite",
            0.0,
            255.0,
        ),
    }
    bundle = io.BytesIO()
    with zipfile.ZipFile(bundle, "w") as archive:
        for name, (path, mean, std) in models.items():
            model = bytearray(path.read_bytes())
            writer = metadata_writer.MetadataWriter.create(model).add_general_info(path.stem)
            writer.add_image_input([mean], [std])
            for _ in writer_utils.get_output_tensor_types(model):
                writer.add_feature_output()
            archive.writestr(name, bytes(writer.populate()[0]))
    return bundle.getvalue()


class MultiPoseDetector:
    """MediaPipe's pose landmarker for up to ``max_people`` people, in video mode (frames in
    order); ``max_width`` as ``detect.MediaPipePose``'s."""

    convention = MEDIAPIPE_33.name

    def __init__(
        self,
        max_people: int = 4,
        max_width: int | None = 640,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
    ) -> None:
        if max_people < 1:
            raise ConfigError(f"detector: max_people must be at least 1, got {max_people}")
        if max_width is not None and max_width < 64:
            raise ConfigError(f"detector: max_width must be at least 64 pixels, got {max_width}")
        self.max_people, self.max_width = max_people, max_width
        self._confidence = (min_detection_confidence, min_tracking_confidence)
        self._landmarker = self._open()
        self._last_ms = -1

    def _open(self):
        # Imported here: mediapipe is heavy and only this detector needs it.
        from mediapipe.tasks.python import BaseOptions, vision

        detection, tracking = self._confidence
        options = vision.PoseLandmarkerOptions(
            base_options=BaseOptions(model_asset_buffer=pose_bundle()),
            running_mode=vision.RunningMode.VIDEO,
            num_poses=self.max_people,
            min_pose_detection_confidence=detection,
            min_pose_presence_confidence=detection,
            min_tracking_confidence=tracking,
        )
        return vision.PoseLandmarker.create_from_options(options)

    def process(self, frame: Frame) -> list[Keypoints]:
        """Each person's keypoints in ``frame`` (pixels of ``frame``), in no particular order."""
        import mediapipe

        height, width = frame.image.shape[:2]
        image = frame.image
        if self.max_width is not None and width > self.max_width:
            image = downscale(image, (self.max_width, max(1, round(height * self.max_width / width))))
        rgb = mediapipe.Image(
            image_format=mediapipe.ImageFormat.SRGB, data=cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        )
        # The task wants strictly increasing whole milliseconds.
        self._last_ms = max(self._last_ms + 1, round(frame.t * 1000.0))
        result = self._landmarker.detect_for_video(rgb, self._last_ms)
        people = []
        for image_lm, world_lm in zip(result.pose_landmarks, result.pose_world_landmarks, strict=True):
            points = np.array([(p.x, p.y, p.visibility) for p in image_lm])
            people.append(
                Keypoints(
                    t=frame.t,
                    convention=self.convention,
                    image_xy=points[:, :2] * (width, height),
                    positions=np.array([(p.x, p.y, p.z) for p in world_lm]),
                    confidence=np.clip(points[:, 2], 0.0, 1.0),
                    image_size=(width, height),
                    root_relative=True,
                )
            )
        return people

    def reset(self) -> None:
        """Forget the frames seen, for another video (the task keeps no other state)."""
        self._landmarker.close()
        self._landmarker = self._open()
        self._last_ms = -1

    def close(self) -> None:
        self._landmarker.close()

    def __enter__(self) -> MultiPoseDetector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def person_box(keypoints: Keypoints) -> FloatArray:
    """(4,) x0, y0, x1, y1 pixels around the confident keypoints (all of them when under four)."""
    seen = keypoints.confidence >= CONFIDENT
    xy = keypoints.image_xy[seen] if np.count_nonzero(seen) >= 4 else keypoints.image_xy
    return np.concatenate([xy.min(axis=0), xy.max(axis=0)])


def proportions(keypoints: Keypoints) -> FloatArray:
    """(6,) the body's proportions from its metric 3D: upper arm, forearm, thigh, shin (each
    side's mean), shoulder and hip width, each over the trunk's length."""
    names = MEDIAPIPE_33.names
    p = keypoints.positions

    def at(name: str) -> FloatArray:
        return p[names.index(name)]

    trunk = np.linalg.norm(
        0.5 * (at("left_shoulder") + at("right_shoulder")) - 0.5 * (at("left_hip") + at("right_hip"))
    )
    limbs = [
        0.5 * sum(np.linalg.norm(at(f"{side}_{a}") - at(f"{side}_{b}")) for side in ("left", "right"))
        for a, b in _LIMBS
    ]
    widths = [np.linalg.norm(at(a) - at(b)) for a, b in _WIDTHS]
    return np.array([*limbs, *widths]) / max(float(trunk), 1e-6)


def clothing_colours(image: np.ndarray, keypoints: Keypoints) -> FloatArray | None:
    """The trunk's hue-saturation histogram (normalised, flattened), or None when the trunk is
    not confidently seen or covers under 16 pixels."""
    names = MEDIAPIPE_33.names
    corners = np.array([names.index(name) for name in _TORSO])
    if np.any(keypoints.confidence[corners] < CONFIDENT):
        return None
    quad = keypoints.image_xy[corners]
    x0, y0 = np.floor(quad.min(axis=0)).astype(int)
    x1, y1 = np.ceil(quad.max(axis=0)).astype(int)
    height, width = image.shape[:2]
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    patch = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2HSV)
    mask = np.zeros(patch.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad - (x0, y0)).astype(np.int32), 255)
    if np.count_nonzero(mask) < 16:
        return None
    hist = cv2.calcHist([patch], [0, 1], mask, [_HUE_BINS, _SATURATION_BINS], [0, 180, 0, 256]).ravel()
    return hist / max(float(hist.sum()), 1.0)


def colour_distance(a: FloatArray | None, b: FloatArray | None) -> float:
    """Bhattacharyya distance in [0, 1] of two ``clothing_colours`` (0 when either is None)."""
    if a is None or b is None:
        return 0.0
    return float(np.sqrt(max(0.0, 1.0 - float(np.sum(np.sqrt(a * b))))))


@dataclass
class Track:
    """One person over time: when and where (box, pixels) first and last seen, how long
    visible, where their trunk is (pixels) and how fast it goes (pixels/s), their body length
    (``body_centre_and_length``, pixels) and their proportions and clothing colours over the
    recent frames (a bounded number: a long take's tracks do not grow)."""

    id: int
    first_t: float
    first_box: FloatArray
    t: float
    box: FloatArray
    keypoints: Keypoints
    centre: FloatArray
    length: float
    frames: int = 1
    visible_s: float = 0.0
    lengths: deque = field(default_factory=lambda: deque(maxlen=300))  # the recent frames'; bounded
    velocity: FloatArray = field(default_factory=lambda: np.zeros(2))
    recent_proportions: deque = field(default_factory=lambda: deque(maxlen=30))
    colours: FloatArray | None = None

    @property
    def median_length(self) -> float:
        return float(np.median(self.lengths)) if self.lengths else self.length

    @property
    def proportions(self) -> FloatArray | None:
        return np.median(np.array(self.recent_proportions), axis=0) if self.recent_proportions else None


@dataclass(frozen=True, slots=True)
class Seen:
    """One frame's detection and the id the tracker gave it."""

    id: int
    keypoints: Keypoints
    box: FloatArray


@dataclass(frozen=True, slots=True)
class _Detection:
    keypoints: Keypoints
    box: FloatArray
    centre: FloatArray
    length: float
    proportions: FloatArray
    colours: FloatArray | None


def distinct_people(
    image: np.ndarray | None, people: Iterable[Keypoints], duplicate: float = 0.25
) -> list[_Detection]:
    """The detections of ``people`` measured, surest first, each person once: two detections
    whose trunks lie within ``duplicate`` body lengths are one person's (the task's tracked
    region and a new detection of the same body), of which the surer is kept."""
    found: list[_Detection] = []
    for person in sorted(
        (p for p in people if has_person(p)), key=lambda p: float(p.confidence.mean()), reverse=True
    ):
        centre, length = body_centre_and_length(person)
        if any(
            float(np.linalg.norm(centre - other.centre)) < duplicate * max(length, other.length)
            for other in found
        ):
            continue
        colours = None if image is None else clothing_colours(image, person)
        found.append(_Detection(person, person_box(person), centre, length, proportions(person), colours))
    return found


class PeopleTracker:
    """Ids for the people detected frame after frame (``update``).

    A detection continues a track when its trunk lies within the reach of where the track was
    going (``slack`` body lengths plus ``max_speed`` body lengths a second since it was last
    seen: ``detect.SameSubject``'s rule), its body length within ``max_size_ratio`` of the
    track's and its clothing colours within ``colour_tolerance`` (Bhattacharyya distance);
    a track unseen for over ``reidentify_after`` seconds takes it back only with proportions
    (``proportions``: mean absolute log ratio to the track's recent median) within
    ``proportion_tolerance`` and colours within ``reidentify_colour_tolerance``. Among those
    the nearest, the most alike, are paired (one detection per track, Hungarian assignment).
    A track unseen for ``forget_after`` seconds is forgotten; until then its person gets its
    id back. Anyone else gets a new id. Each person counts once (``distinct_people``).
    """

    def __init__(
        self,
        max_speed: float = 1.5,
        slack: float = 0.5,
        max_size_ratio: float = 1.6,
        colour_tolerance: float = 0.7,
        reidentify_after: float = 0.3,
        proportion_tolerance: float = 0.35,
        reidentify_colour_tolerance: float = 0.5,
        forget_after: float = 10.0,
        duplicate: float = 0.25,
    ) -> None:
        self.max_speed, self.slack, self.max_size_ratio = max_speed, slack, max_size_ratio
        self.colour_tolerance, self.reidentify_after = colour_tolerance, reidentify_after
        self.proportion_tolerance, self.reidentify_colour_tolerance = (
            proportion_tolerance,
            reidentify_colour_tolerance,
        )
        self.forget_after, self.duplicate = forget_after, duplicate
        # Every track, the forgotten too (``summaries``), but for those never seen long enough.
        self.tracks: dict[int, Track] = {}
        self._next_id = 1
        self._last_t: float | None = None

    def update(self, image: np.ndarray | None, people: Iterable[Keypoints], t: float) -> list[Seen]:
        """The ids of this frame's ``people`` (each a detection's keypoints), at time ``t``."""
        detections = distinct_people(image, people, self.duplicate)
        interval = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        # A track forgotten before it was ever listed (a tree taken for a person for a few
        # frames) goes, so that a long take's ghosts do not pile up.
        for gone in [
            i
            for i, track in self.tracks.items()
            if t - track.t > self.forget_after and track.visible_s < MIN_VISIBLE_S
        ]:
            del self.tracks[gone]
        live = [track for track in self.tracks.values() if 0.0 < t - track.t <= self.forget_after]
        cost = np.array([[self._cost(track, d, t) for track in live] for d in detections]).reshape(
            len(detections), len(live)
        )
        pairs: dict[int, Track] = {}
        if detections and live:
            rows, columns = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
            pairs = {i: live[j] for i, j in zip(rows, columns, strict=True) if np.isfinite(cost[i, j])}
        seen = []
        for i, d in enumerate(detections):
            track = pairs.get(i)
            if track is None:
                track = Track(self._next_id, t, d.box, t, d.box, d.keypoints, d.centre, d.length)
                self.tracks[track.id] = track
                self._next_id += 1
            else:
                gap = t - track.t
                # A velocity over a long gap says nothing of the next frame.
                track.velocity = (
                    0.5 * track.velocity + 0.5 * (d.centre - track.centre) / gap
                    if gap <= 0.25
                    else np.zeros(2)
                )
                track.visible_s += min(interval, gap)
                track.frames += 1
                track.t, track.box, track.keypoints, track.centre, track.length = (
                    t,
                    d.box,
                    d.keypoints,
                    d.centre,
                    d.length,
                )
            track.lengths.append(d.length)
            track.recent_proportions.append(d.proportions)
            if d.colours is not None:
                track.colours = d.colours if track.colours is None else 0.9 * track.colours + 0.1 * d.colours
            seen.append(Seen(track.id, d.keypoints, d.box))
        return seen

    def _cost(self, track: Track, detection: _Detection, t: float) -> float:
        """How unlike ``track``'s person a detection is (inf: not them)."""
        elapsed = t - track.t
        length = track.median_length
        predicted = track.centre + track.velocity * min(elapsed, 0.25)
        distance = float(np.linalg.norm(detection.centre - predicted)) / length
        if distance > self.slack + self.max_speed * elapsed:
            return math.inf
        size_change = abs(math.log(detection.length / length))
        if size_change > math.log(self.max_size_ratio):
            return math.inf
        colours_apart = colour_distance(track.colours, detection.colours)
        if colours_apart > self.colour_tolerance:
            return math.inf
        if elapsed <= self.reidentify_after:
            return distance + size_change + colours_apart
        # Someone back after a while: their body and clothes must be the track's. A single
        # frame's proportions vary by 5-30 % (mean log ratio against the recent median), more
        # in a fast motion, so they are compared only here, against a loose tolerance.
        reference = track.proportions
        unlike = float(np.mean(np.abs(np.log(np.maximum(detection.proportions, 1e-6) / reference))))
        if unlike > self.proportion_tolerance or colours_apart > self.reidentify_colour_tolerance:
            return math.inf
        return distance + size_change + colours_apart + unlike


@dataclass(frozen=True, slots=True)
class PersonSummary:
    """One person seen in the first seconds: their id, when and where first seen (box, pixels),
    for how long visible (seconds and frames), and their median body length (pixels,
    ``body_centre_and_length``)."""

    id: int
    first_t: float
    first_box: tuple[float, float, float, float]
    visible_s: float
    frames: int
    length: float


def summaries(tracker: PeopleTracker, min_visible_s: float = MIN_VISIBLE_S) -> list[PersonSummary]:
    """The tracker's people visible for at least ``min_visible_s`` seconds, by id."""
    return [
        PersonSummary(
            track.id,
            track.first_t,
            tuple(float(v) for v in track.first_box),
            track.visible_s,
            track.frames,
            track.median_length,
        )
        for track in sorted(tracker.tracks.values(), key=lambda track: track.id)
        if track.visible_s >= min_visible_s
    ]


@dataclass(frozen=True, slots=True)
class SubjectChoice:
    """Who the capture follows: ``rule`` is "auto" (the person seen longest and largest over
    the first second), "largest", "center" (nearest the image's centre), "id" (``person``) or
    "point" (the person at ``point``, pixels)."""

    rule: str = "auto"
    person: int | None = None
    point: tuple[float, float] | None = None

    @classmethod
    def parse(cls, text: str) -> SubjectChoice:
        """``--subject``'s value: ID, X,Y (pixels), largest, center or auto."""
        value = text.strip().lower()
        if value in SUBJECT_CHOICES:
            return cls(value)
        if value.isdigit() and int(value) >= 1:
            return cls("id", person=int(value))
        parts = value.split(",")
        if len(parts) == 2:
            try:
                x, y = float(parts[0]), float(parts[1])
            except ValueError:
                x = y = math.nan
            if math.isfinite(x) and math.isfinite(y):
                return cls("point", point=(x, y))
        raise ConfigError(
            f"--subject must be a person's id (1, 2, ... as `physcap people` lists them), X,Y in "
            f"pixels, largest, center or auto; got {text!r}"
        )

    def describe(self) -> str:
        if self.rule == "id":
            return "chosen by id"
        if self.rule == "point":
            return f"the person at {self.point[0]:g},{self.point[1]:g}"
        return {
            "auto": "the person seen longest and largest over the first second",
            "largest": "the largest person over the first second",
            "center": "the person nearest the image's centre over the first second",
        }[self.rule]

    def check_image(self, size: tuple[int, int]) -> None:
        """Refuse a point outside an image of ``size`` (width, height)."""
        if self.point is not None:
            x, y = self.point
            if not (0.0 <= x < size[0] and 0.0 <= y < size[1]):
                raise ConfigError(
                    f"--subject {x:g},{y:g} lies outside the {size[0]}x{size[1]} image (X,Y are pixels)"
                )

    def choose(self, tracker: PeopleTracker, size: tuple[int, int], window_s: float) -> int:
        """The id chosen among the people the tracker saw (those first seen in the first
        ``window_s`` seconds, for every rule but "id"); a ConfigError names who was seen when
        nobody fits."""
        self.check_image(size)
        tracks = sorted(tracker.tracks.values(), key=lambda track: track.id)
        if not tracks:
            raise ConfigError("no person found to choose the subject from")
        seen = ", ".join(
            f"{track.id} (first at {track.first_t:.2f} s near {_at(track.first_box)})" for track in tracks
        )
        if self.rule == "id":
            if self.person not in tracker.tracks:
                raise ConfigError(
                    f"--subject {self.person}: no such person in the frames looked at; seen: {seen}"
                )
            return self.person
        start = min(track.first_t for track in tracks)
        early = [track for track in tracks if track.first_t <= start + window_s]
        # A detection of a few frames (a tree trunk taken for a person) is nobody's choice.
        early = [track for track in early if track.visible_s >= MIN_VISIBLE_S] or early
        if self.rule == "point":
            point = np.array(self.point)
            inside = [
                track
                for track in early
                if np.all(track.first_box[:2] <= point)
                and np.all(point <= track.first_box[2:])
                or np.all(track.box[:2] <= point)
                and np.all(point <= track.box[2:])
            ]
            if not inside:
                raise ConfigError(
                    f"--subject {self.point[0]:g},{self.point[1]:g}: nobody's box holds that point "
                    f"in the first {window_s:g} s; seen: {seen}"
                )
            return min(inside, key=lambda track: float(np.linalg.norm(track.centre - point))).id
        if self.rule == "largest":
            return max(early, key=lambda track: track.median_length).id
        if self.rule == "center":
            middle = np.array(size, dtype=float) / 2.0
            return min(
                early,
                key=lambda track: np.linalg.norm(0.5 * (track.first_box[:2] + track.first_box[2:]) - middle),
            ).id
        return max(early, key=lambda track: (track.visible_s + 1.0 / 30.0) * track.median_length).id


class TrackedPeople:
    """The people of each frame with their ids: ``MultiPoseDetector`` then ``PeopleTracker``."""

    def __init__(self, detector: MultiPoseDetector | None = None) -> None:
        self._own = detector is None
        self.detector = MultiPoseDetector() if detector is None else detector
        self.tracker = PeopleTracker()

    def process(self, frame: Frame) -> list[Seen]:
        return self.tracker.update(frame.image, self.detector.process(frame), frame.t)

    def reset(self) -> None:
        self.detector.reset()
        self.tracker = PeopleTracker()

    def close(self) -> None:
        if self._own:
            self.detector.close()

    def __enter__(self) -> TrackedPeople:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _at(box: FloatArray) -> str:
    """A box's centre as X,Y pixels."""
    return f"{(box[0] + box[2]) / 2:.0f},{(box[1] + box[3]) / 2:.0f}"


def several_in_view(frames: Iterable[Frame], seconds: float = SUBJECT_WINDOW_S, every: float = 0.2) -> bool:
    """Whether more than one person is seen in any frame ``every`` seconds over the first
    ``seconds`` (a cheap look: the capture keeps its single-person detector otherwise)."""
    with MultiPoseDetector() as detector:
        first: float | None = None
        due = -math.inf
        for frame in frames:
            first = frame.t if first is None else first
            if frame.t - first > seconds:
                break
            if frame.t < due:
                continue
            due = frame.t + every
            if len(distinct_people(None, detector.process(frame))) > 1:
                return True
    return False


_Item = tuple  # (frame, people or keypoints, arrival, detected), as the capture passes them


class SubjectFollower:
    """Turns each frame's people (``TrackedPeople``) into the subject's keypoints (the flagged
    no-person record where the subject is not seen), the subject chosen by ``choice``.

    An id is followed from the first frame. Every other rule looks at the first
    ``window_s`` seconds from the first frame with anybody: those frames are held back until
    the choice is made (the capture holds them anyway, for its calibration) and then given
    with the subject's keypoints; frames before anybody is seen go through at once.
    """

    def __init__(
        self, choice: SubjectChoice, image_size: tuple[int, int], window_s: float = SUBJECT_WINDOW_S
    ) -> None:
        choice.check_image(image_size)
        self.choice, self.image_size, self.window_s = choice, image_size, window_s
        self.subject: int | None = choice.person
        self.ids_seen: set[int] = set()

    def follow(self, items: Iterable[_Item], tracker: Callable[[], PeopleTracker]) -> Iterator[_Item]:
        """``items`` (frame, people, ...) as (frame, the subject's keypoints, ...); ``tracker``
        gives the tracker's state when the choice is made."""
        held: list[_Item] = []
        first: float | None = None
        for item in items:
            frame, people = item[0], item[1]
            self.ids_seen.update(person.id for person in people)
            if self.subject is None:
                first = frame.t if first is None and people else first
                if first is None:
                    yield self._as_subject(item)
                    continue
                held.append(item)
                if frame.t - first < self.window_s:
                    continue
                self.subject = self.choice.choose(tracker(), self.image_size, self.window_s)
                yield from (self._as_subject(each) for each in held)
                held = []
                continue
            yield self._as_subject(item)
        if held:  # the input ended within the window
            self.subject = self.choice.choose(tracker(), self.image_size, self.window_s)
            yield from (self._as_subject(each) for each in held)

    def _as_subject(self, item: _Item) -> _Item:
        frame, people = item[0], item[1]
        keypoints = next((person.keypoints for person in people if person.id == self.subject), None)
        if keypoints is None:
            height, width = frame.image.shape[:2]
            keypoints = no_person(frame.t, MEDIAPIPE_33.name, len(MEDIAPIPE_33.names), (width, height))
        return (frame, keypoints, *item[2:])


SHEET_TILE_WIDTH = 480  # pixels of each tile of ``contact_sheet``


@dataclass(frozen=True, slots=True)
class FirstSight:
    """The frame (scaled to ``SHEET_TILE_WIDTH``) in which a person was first seen, with the
    boxes (in that image's pixels) of everyone seen in it by id."""

    image: np.ndarray
    boxes: dict[int, FloatArray]


def list_people(
    spec: str, seconds: float, keep_images: bool = False
) -> tuple[list[PersonSummary], dict[int, FirstSight]]:
    """The people seen in the first ``seconds`` of a video or image folder (visible at least
    ``MIN_VISIBLE_S``), by id; with ``keep_images``, the frame each was first seen in."""
    from .sources import open_source

    if not (math.isfinite(seconds) and seconds > 0.0):
        raise ConfigError(f"--seconds must be a positive number, got {seconds}")
    if spec.startswith("webcam:"):
        raise ConfigError(f"{spec}: people are listed from a video or images (ids for capture --subject)")
    sights: dict[int, FirstSight] = {}
    with open_source(spec) as frames, TrackedPeople() as people:
        first: float | None = None
        for frame in frames:
            first = frame.t if first is None else first
            if frame.t - first > seconds:
                break
            seen = people.process(frame)
            if keep_images and any(person.id not in sights for person in seen):
                height, width = frame.image.shape[:2]
                scale = SHEET_TILE_WIDTH / width
                image = cv2.resize(frame.image, (SHEET_TILE_WIDTH, max(1, round(height * scale))))
                boxes = {person.id: person.box * scale for person in seen}
                for person in seen:
                    sights.setdefault(person.id, FirstSight(image, boxes))
        listed = summaries(people.tracker)
    return listed, {person.id: sights[person.id] for person in listed if person.id in sights}


def check_sheet(path: Path) -> None:
    """Refuse a contact sheet path that cannot be written (before any frame is read)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ConfigError(f"{path}: expected a .png file")
    if not path.parent.is_dir():
        raise ConfigError(f"cannot write {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise ConfigError(f"cannot write {path}: it is a folder")


def contact_sheet(path: Path, sights: dict[int, FirstSight], listed: list[PersonSummary]) -> None:
    """Write a PNG of one tile per listed person: the frame they were first seen in, every
    listed person's box there drawn with their id, theirs in green, the others' in grey."""
    from .files import write_atomic

    check_sheet(path)
    ids = {person.id for person in listed}
    tiles = []
    for person in listed:
        sight = sights[person.id]
        tile = sight.image.copy()
        for other, box in sight.boxes.items():
            if other not in ids:
                continue
            own = other == person.id
            colour = (0, 200, 0) if own else (160, 160, 160)
            x0, y0, x1, y1 = (int(round(v)) for v in box)
            cv2.rectangle(tile, (x0, y0), (x1, y1), colour, 3 if own else 1)
            cv2.putText(tile, str(other), (x0, max(y0 - 6, 14)), cv2.FONT_HERSHEY_SIMPLEX, 0.7, colour, 2)
        cv2.putText(
            tile,
            f"person {person.id} at {person.first_t:.2f} s",
            (8, 24),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.7,
            (0, 200, 0),
            2,
        )
        tiles.append(tile)
    if not tiles:
        raise ConfigError(f"{path}: nobody to draw (no person seen)")
    height = max(tile.shape[0] for tile in tiles)
    columns = min(len(tiles), 4)
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * height, columns * SHEET_TILE_WIDTH, 3), np.uint8)
    for index, tile in enumerate(tiles):
        row, column = divmod(index, columns)
        sheet[
            row * height : row * height + tile.shape[0],
            column * SHEET_TILE_WIDTH : (column + 1) * SHEET_TILE_WIDTH,
        ] = tile
    ok, png = cv2.imencode(".png", sheet)
    if not ok:
        raise ConfigError(f"{path}: the image could not be encoded as PNG")
    write_atomic(path, png.tobytes())
