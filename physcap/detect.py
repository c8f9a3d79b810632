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

from typing import Protocol

import cv2
import numpy as np

from .conventions import MEDIAPIPE_33
from .errors import ConfigError
from .records import Frame, Keypoints


class Detector(Protocol):
    """A per-frame keypoint detector (tracking state lives inside it, hence ``close``)."""

    convention: str

    def process(self, frame: Frame) -> Keypoints: ...

    def close(self) -> None: ...


def has_person(keypoints: Keypoints) -> bool:
    """False for a detector's flagged "no person" record."""
    return bool(np.any(keypoints.confidence > 0.0))


def no_person(t: float, convention: str, n_keypoints: int, image_size: tuple[int, int]) -> Keypoints:
    """The flagged record for a frame in which no person was found."""
    zeros = np.zeros((n_keypoints, 3))
    return Keypoints(t, convention, zeros[:, :2], zeros, zeros[:, 0], image_size, True)


class MediaPipePose:
    """MediaPipe BlazePose GHUM 3D (full) in video mode; frames must come in order.

    ``max_width``: frames wider than this are downscaled before the CNN (the keypoints stay
    in the original frame's pixels); None feeds frames as they are.
    """

    convention = MEDIAPIPE_33.name

    def __init__(self, max_width: int | None = 640, smooth_landmarks: bool = True,
                 min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5) -> None:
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
            scaled = (self.max_width, max(1, round(height * self.max_width / width)))
            image = cv2.resize(image, scaled, interpolation=cv2.INTER_AREA)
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

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> MediaPipePose:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
