"""Stage I's pose CNN behind a small interface: a frame in, one person's keypoints out.

The default detector is MediaPipe BlazePose GHUM 3D, "full" model (``model_complexity=1``,
whose weights ship in the mediapipe wheel: nothing is downloaded), in tracking (video) mode.
It gives the 33 ``MEDIAPIPE_33`` landmarks:

- ``image_xy``: the image landmarks, normalised by MediaPipe, scaled back to the pixels of
  the frame given (whatever size the CNN itself was fed);
- ``positions``: the world landmarks, metres, relative to the hips' midpoint. Their axes are
  already the camera's (x towards image right, y down, z away from the camera, as measured
  on real video: left hip at +x for a person facing the camera), i.e. OpenCV's camera
  frame, so they are used as they are;
- ``confidence``: each landmark's visibility in [0, 1].

A frame with no person gives a *flagged record* rather than None: all confidences 0 (and
all coordinates 0), so every later stage and the keypoint file treat it uniformly;
``has_person`` tells them apart.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from typing import Protocol

import cv2
import numpy as np

from .arrays import FloatArray
from .conventions import MEDIAPIPE_33, mirror_indices, other_side
from .errors import ConfigError
from .records import Frame, Keypoints


class Detector(Protocol):
    """A per-frame keypoint detector (tracking state lives inside it, hence ``reset`` for
    another video and ``close``): what ``capture`` runs on images, MediaPipe's or another."""

    convention: str

    def process(self, frame: Frame) -> Keypoints: ...

    def reset(self) -> None: ...

    def close(self) -> None: ...


def has_person(keypoints: Keypoints) -> bool:
    """False for a detector's flagged "no person" record."""
    return bool(np.any(keypoints.confidence > 0.0))


def no_person(t: float, convention: str, n_keypoints: int, image_size: tuple[int, int]) -> Keypoints:
    """The flagged record for a frame in which no person was found."""
    zeros = np.zeros((n_keypoints, 3))
    return Keypoints(t, convention, zeros[:, :2], zeros, zeros[:, 0], image_size, True)


def downscale(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``image`` resized down to ``size`` (width, height): halved by 2x2 averaging while that
    stays at least as large, then interpolated. INTER_AREA straight to the size costs 4-8 ms
    a frame on the shared videos, this 0.6-1.2 ms (its keypoints differ by a median 0.5-0.9 px)."""
    while image.shape[1] >= 2 * size[0] and image.shape[0] >= 2 * size[1]:
        image = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
    return cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)


class MediaPipePose:
    """MediaPipe BlazePose GHUM 3D (full) in video mode; frames must come in order.

    ``max_width``: frames wider than this are downscaled before the CNN (the keypoints stay
    in the original frame's pixels); None feeds frames as they are.
    """

    convention = MEDIAPIPE_33.name

    def __init__(
        self,
        max_width: int | None = 640,
        smooth_landmarks: bool = True,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
    ) -> None:
        if max_width is not None and max_width < 64:
            raise ConfigError(f"detector: max_width must be at least 64 pixels, got {max_width}")
        # Imported here: mediapipe is heavy and only this detector needs it.
        from mediapipe.python.solutions import pose as mp_pose

        self.max_width = max_width
        self._pose = mp_pose.Pose(
            static_image_mode=False,
            model_complexity=1,  # 0 and 2 would download their models: only "full" ships
            smooth_landmarks=smooth_landmarks,
            enable_segmentation=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def process(self, frame: Frame) -> Keypoints:
        """One person's keypoints in ``frame`` (the flagged record when there is none)."""
        height, width = frame.image.shape[:2]
        image = frame.image
        if self.max_width is not None and width > self.max_width:
            image = downscale(image, (self.max_width, max(1, round(height * self.max_width / width))))
        result = self._pose.process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        n = len(MEDIAPIPE_33.names)
        if result.pose_landmarks is None or result.pose_world_landmarks is None:
            return no_person(frame.t, self.convention, n, (width, height))
        image_lm = np.array([(p.x, p.y, p.visibility) for p in result.pose_landmarks.landmark])
        world_lm = np.array([(p.x, p.y, p.z) for p in result.pose_world_landmarks.landmark])
        return Keypoints(
            t=frame.t,
            convention=self.convention,
            image_xy=image_lm[:, :2] * (width, height),
            positions=world_lm,
            confidence=np.clip(image_lm[:, 2], 0.0, 1.0),
            image_size=(width, height),
            root_relative=True,
        )

    def reset(self) -> None:
        """Forget the frames seen (their tracking and smoothing), for another video; a quarter
        of the cost of a new detector (0.5 against 2 s measured here)."""
        self._pose.reset()

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> MediaPipePose:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def body_centre_and_length(keypoints: Keypoints) -> tuple[FloatArray, float]:
    """Where a person is in the image, the trunk's centre (2,) pixels, and how large: the
    trunk, thigh and shin lengths added (about 0.8 of a standing body's height), pixels (at
    least 1). Unlike a box around every keypoint, neither moves with the arms (a jumping
    jack's box changed by 50 % on sports2d) nor with a leg raised."""
    xy = keypoints.image_xy
    names = MEDIAPIPE_33.names

    def mid(a: str, b: str) -> FloatArray:
        return 0.5 * (xy[names.index(a)] + xy[names.index(b)])

    shoulders, hips = mid("left_shoulder", "right_shoulder"), mid("left_hip", "right_hip")
    knees, ankles = mid("left_knee", "right_knee"), mid("left_ankle", "right_ankle")
    length = sum(float(np.linalg.norm(a - b)) for a, b in ((shoulders, hips), (hips, knees), (knees, ankles)))
    return 0.5 * (shoulders + hips), max(length, 1.0)


LIMBS = tuple(
    (f"{side}_{a}", f"{side}_{b}")
    for side in ("left", "right")
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))
)

_OTHER_SIDE = np.array([LIMBS.index((other_side(a), other_side(b))) for a, b in LIMBS])


class SameBody:
    """Refuses a detection whose limbs do not belong to one body: the CNN, given two people
    close together, can put some limbs on the other person.

    Measured per frame in the image, against ``body_centre_and_length``'s body length L (the
    trunk, thigh and shin): a confident limb bone (upper arm, forearm, thigh, shin) longer
    than ``max_bone`` L, which no body has (the longest seen on the shared videos, one person
    each: 0.45 L, a shin on sports2d); or a confident limb end (elbow, wrist, knee, ankle)
    that moved, relative to the trunk, further from the last accepted frame (from its own
    place and from its other side's) than ``slack`` L plus ``max_limb_speed`` L a second
    (the fastest seen with one subject: 3-15 L/s on the lab take's four views, 21 on sports2d;
    26 on cam02, where MediaPipe's limbs jumped about between frames 60 and 83, within the
    slack at 60 fps; a swap of sides counts as none); or, once ``history_s`` / 2 seconds of
    accepted frames are at hand, a confident bone longer than ``own_stretch`` times the
    longest that bone (either side's) was in the last ``history_s`` seconds: not this person's
    (with one subject the most seen against the last second's was 1.29 times, sports2d's man
    leaping off the box; 1.03-1.09 on the lab views). Each rule blames a limb's end point. Two
    or more blamed points are another body's limbs: the frame is refused (counted in
    ``refused``) and flagged as no person. One alone is the detector's glitch on this body (a
    joint flung off for a frame): that point is dropped, its confidence set to 0, and the frame
    kept (counted in ``dropped``); refusing the whole frame for it cost Stage III 0.5 px of
    input-view e_2D and 1.9 mm of root-relative MPJPE (median over 28 views of
    ``physcap eval simulated``, whose detections fling a joint off in 0.4 % of points). Only
    the jumps of a few frames are caught by the second rule: its reach grows with the time
    since the last accepted frame, and the first after a gap of ``max_gap`` seconds starts
    afresh.
    """

    def __init__(
        self,
        max_bone: float = 0.6,
        max_limb_speed: float = 15.0,
        slack: float = 0.2,
        max_gap: float = 0.2,
        min_confidence: float = 0.5,
        own_stretch: float = 1.5,
        history_s: float = 1.0,
    ) -> None:
        if (
            not (
                max_bone > 0.0
                and max_limb_speed > 0.0
                and slack >= 0.0
                and max_gap > 0.0
                and own_stretch > 1.0
            )
            or not history_s > 0.0
        ):
            raise ConfigError(
                "body consistency: max_bone, max_limb_speed, max_gap and history_s must be positive, "
                "slack non-negative, own_stretch over 1"
            )
        self.max_bone, self.max_limb_speed, self.slack = max_bone, max_limb_speed, slack
        self.max_gap, self.min_confidence = max_gap, min_confidence
        self.own_stretch, self.history_s = own_stretch, history_s
        self.refused = 0
        self.dropped = 0  # frames in which one limb point astray was dropped
        self._last: tuple[float, np.ndarray] | None = None  # time, limb ends relative to the trunk (px)
        # Accepted frames' times and bone lengths over L per kind of bone (either side's; NaN
        # where not sure), the last ``history_s`` seconds.
        self._bones: deque[tuple[float, np.ndarray]] = deque()

    def check(self, keypoints: Keypoints) -> Keypoints:
        """``keypoints``, or the flagged no-person record when their limbs are not one body's."""
        if not has_person(keypoints) or keypoints.convention != MEDIAPIPE_33.name:
            return keypoints
        names = MEDIAPIPE_33.names
        starts = np.array([names.index(a) for a, _ in LIMBS])
        ends = np.array([names.index(b) for _, b in LIMBS])
        xy, sure = keypoints.image_xy, keypoints.confidence >= self.min_confidence
        centre, length = body_centre_and_length(keypoints)
        bones = np.linalg.norm(xy[ends] - xy[starts], axis=1) / length
        both_sure = sure[starts] & sure[ends]
        # Each rule blames a limb's end point (elbow, wrist, knee, ankle).
        blamed = (bones > self.max_bone) & both_sure
        while self._bones and keypoints.t - self._bones[0][0] > self.history_s:
            self._bones.popleft()
        if self._bones and keypoints.t - self._bones[0][0] >= 0.5 * self.history_s:
            longest = np.fmax.reduce(np.array([kinds for _, kinds in self._bones]), axis=0)
            limit = self.own_stretch * np.tile(longest, 2)
            blamed |= (bones > limit) & both_sure & np.isfinite(limit)
        relative = xy[ends] - centre
        if self._last is not None and keypoints.t - self._last[0] <= self.max_gap:
            t, last = self._last
            reach = (self.slack + self.max_limb_speed * (keypoints.t - t)) * length
            # Each end against its own last place and its other side's: a left/right swap moves
            # every limb at once, and is undone later (``ConsistentSides``), not refused.
            jump = np.minimum(
                np.linalg.norm(relative - last, axis=1), np.linalg.norm(relative - last[_OTHER_SIDE], axis=1)
            )
            blamed |= (jump > reach) & sure[ends]
        if np.count_nonzero(blamed) > 1:
            self.refused += 1
            return no_person(
                keypoints.t, keypoints.convention, len(keypoints.confidence), keypoints.image_size
            )
        if blamed.any():
            # One point astray is the detector's glitch on this body, not another body's limb:
            # that point is dropped (confidence 0), the rest kept.
            self.dropped += 1
            confidence = keypoints.confidence.copy()
            confidence[ends[blamed]] = 0.0
            keypoints = replace(keypoints, confidence=confidence)
            both_sure &= ~np.isin(ends, ends[blamed]) & ~np.isin(starts, ends[blamed])
            relative[blamed] = self._last[1][blamed] if self._last is not None else relative[blamed]
        self._last = (keypoints.t, relative)
        kinds = np.where(both_sure, bones, np.nan).reshape(2, -1)  # left's, right's
        self._bones.append((keypoints.t, np.fmax(kinds[0], kinds[1])))
        return keypoints


class SameSubject:
    """Keeps the capture on one subject: a detection that jumps from the last accepted one
    further than a person moves is another person, and is flagged as no person.

    MediaPipe tracks one person; once it loses the subject (hidden, out of frame) it takes
    whoever it finds next. On the real sports2d clip it switched from the man on the box
    (hidden behind it as he jumped down) to a woman walking 550 px away, two frames later, and
    the fit followed her for 41 frames. The allowed jump grows with the time since the last
    accepted detection: ``slack`` body heights plus ``max_speed`` body heights per second
    (in the image; a walk seen side-on is about 0.8). After ``forget_after`` seconds of
    refusals the subject is taken as gone and the next detection is accepted.
    """

    def __init__(
        self,
        max_speed: float = 1.5,
        slack: float = 0.5,
        forget_after: float = 2.0,
        min_confidence: float = 0.5,
    ) -> None:
        if not (max_speed > 0.0 and slack >= 0.0 and forget_after > 0.0):
            raise ConfigError(
                "subject tracking: max_speed and forget_after must be positive, slack non-negative"
            )
        self.max_speed, self.slack, self.forget_after = max_speed, slack, forget_after
        self.min_confidence = min_confidence
        self._last: tuple[float, np.ndarray, float] | None = None  # time, centre (px), body height (px)
        self.refused = 0

    def select(self, keypoints: Keypoints) -> Keypoints:
        """``keypoints``, or the flagged no-person record when they are another person's."""
        if not has_person(keypoints):
            return keypoints
        seen = keypoints.confidence >= self.min_confidence
        xy = keypoints.image_xy[seen] if np.count_nonzero(seen) >= 4 else keypoints.image_xy
        centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
        size = max(float(np.ptp(xy[:, 1])), float(np.ptp(xy[:, 0])), 1.0)
        if self._last is not None:
            t, last_centre, last_size = self._last
            elapsed = keypoints.t - t
            reach = (self.slack + self.max_speed * elapsed) * last_size
            if np.linalg.norm(centre - last_centre) > reach and elapsed < self.forget_after:
                self.refused += 1
                return no_person(
                    keypoints.t, keypoints.convention, len(keypoints.confidence), keypoints.image_size
                )
        self._last = (keypoints.t, centre, size)
        return keypoints


class ConsistentSides:
    """Undoes the CNN's left/right swaps, which no body can make between two frames.

    A monocular detector can exchange a person's left and right limbs: it labels the left
    limbs right in the image, and its 3D likewise. On the real sports2d clip (a backlit man
    doing jumping jacks 8 m away) MediaPipe did so for 5 frames in a row (68-72); Stage I
    turned the body 150 degrees and back within a quarter of a second. Its 3D keeps the
    geometry and exchanges the labels too: on the calibrated lab take's cam02 (frames 41-59
    swapped against the truth) its 3D with the labels exchanged back lay 0.12-0.18 m (mean
    per point) from the truth's, with the depth also reflected about the hips 0.29-0.35 m.
    Per frame, the 2D keypoints are compared with the reference's as labelled and with left
    and right exchanged, and so are the 3D ones; a frame is swapped back when both fit at
    least ``ratio`` times better exchanged. One view alone is not enough: in the 640x480
    version of sports2d, where the man is a third of the size, the 2D labels and the 3D
    disagreed for 15 frames, and following either alone swapped 0.5-1.6 s. The reference is
    the last frame whose sides were clear (both fit one way ``ratio`` times better), as
    output: the frames where the detector changes its mind fit neither labelling, are left
    as they are and are not compared against (lab cam02 at 60 fps: swapped in frames 41-59,
    61, 65 and 67-73 against the truth, frames 60 and 74 neither; compared with the last frame,
    61, 65 and 67-73 were taken as given after frame 60 had been; with the last clear one,
    every swapped frame is undone). A swap is undone only once the sides have been
    consistent for ``settle`` seconds (a first detection can be the swapped one), and one
    held for ``accept_after`` seconds is taken as the detector's truth (the mistakes seen
    last 1-19 frames); a reference older than ``max_gap`` seconds (the subject unseen, or
    sides unclear that long) is not trusted, and the next frame starts afresh.
    """

    def __init__(
        self, ratio: float = 0.5, settle: float = 0.15, accept_after: float = 0.5, max_gap: float = 0.2
    ) -> None:
        if not (0.0 < ratio < 1.0 and 0.0 <= settle < accept_after and max_gap > 0.0):
            raise ConfigError(
                "side consistency: ratio must lie in (0, 1), settle in [0, accept_after), max_gap be positive"
            )
        self.ratio, self.settle, self.accept_after, self.max_gap = ratio, settle, accept_after, max_gap
        self.corrected = 0  # frames swapped back
        self._reference: Keypoints | None = None  # the last frame whose sides were clear, as output
        self._consistent_since = -np.inf
        self._swapped_since = np.inf

    def correct(self, keypoints: Keypoints) -> Keypoints:
        """``keypoints``, or their sides exchanged back when they swapped from the reference's."""
        if not has_person(keypoints):
            return keypoints
        reference, t = self._reference, keypoints.t
        if (
            reference is None
            or t - reference.t > self.max_gap
            or reference.convention != keypoints.convention
        ):
            return self._start(keypoints)
        mirror = mirror_indices(keypoints.convention)
        # Paired keypoints only, each as sure as its least sure pair member in either frame.
        weight = np.minimum(
            np.minimum(keypoints.confidence, keypoints.confidence[mirror]), reference.confidence
        )
        weight[mirror == np.arange(len(mirror))] = 0.0
        exchanged = keypoints.positions[mirror]

        def centred(points: np.ndarray) -> np.ndarray:
            return points - points.mean(axis=0)

        verdicts = {
            self._verdict(weight, keypoints.image_xy[mirror], keypoints.image_xy, reference.image_xy),
            self._verdict(
                weight, centred(exchanged), centred(keypoints.positions), centred(reference.positions)
            ),
        }
        if verdicts != {1}:
            self._swapped_since = np.inf
            if verdicts == {-1}:
                self._reference = keypoints
            return keypoints
        self._swapped_since = min(self._swapped_since, t)
        if t - self._consistent_since < self.settle or t - self._swapped_since >= self.accept_after:
            # Too little history to trust the last frames over this one, or a swap held too long
            # to be the detector's mistake: the given sides start a new consistent run.
            return self._start(keypoints)
        self.corrected += 1
        self._reference = replace(
            keypoints,
            image_xy=keypoints.image_xy[mirror],
            positions=exchanged,
            confidence=keypoints.confidence[mirror],
        )
        return self._reference

    def _start(self, keypoints: Keypoints) -> Keypoints:
        """``keypoints`` as given, the reference of a new consistent run."""
        self._reference = keypoints
        self._consistent_since, self._swapped_since = keypoints.t, np.inf
        return keypoints

    def _verdict(
        self, weight: np.ndarray, exchanged: np.ndarray, given: np.ndarray, reference: np.ndarray
    ) -> int:
        """1 when ``exchanged`` is at least ``ratio`` times nearer ``reference`` than ``given`` is,
        -1 when ``given`` is so much nearer, 0 when neither is."""
        to_exchanged = float(weight @ np.linalg.norm(exchanged - reference, axis=1))
        to_given = float(weight @ np.linalg.norm(given - reference, axis=1))
        if to_exchanged < self.ratio * to_given:
            return 1
        return -1 if to_given < self.ratio * to_exchanged else 0
