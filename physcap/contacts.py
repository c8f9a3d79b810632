"""Stage II: foot-contact and motion-state detection from 2D keypoints (paper Sec. 4.2).

A small causal temporal convolutional network reads the 18 body landmarks of ``WINDOW`` = 7
frames, the current one and earlier ones about 1/30 s apart (``window_strides``), and gives
five probabilities in ``STATE_NAMES`` order (heel and forefoot contact of each foot,
stationary). Per frame it sees, in units of the person's torso length
in the image (so the camera's distance and focal length drop out):

- the pose relative to the current hip centre;
- each foot keypoint's track over the window relative to its current position, its velocity
  from the window's previous frame (per 30 fps frame), and its height above the lowest foot keypoint
  of that frame (measured in a prototype: the feet's own motion carries far more than the
  normalised pose);
- each foot's heel -> toe tip and ankle -> heel vectors (the foot's pitch: a heel lifting
  before the toe leaves);
- the hip centre's track relative to its current position and the log change of the torso's
  image length (motion towards or away from the camera), for the stationary flag;
- the confidences, and each frame's time before the current one (frame rates vary).

Each window is scored twice, as seen and mirrored left/right (the network was trained on
both), and the two logits of each flag are averaged (``window_probabilities``). On the
held-out subjects that gained on almost every flag and category (seed 0: walk heels +0.015 /
+0.011, jump left heel +0.012, dance right heel +0.026, stationary +0.016; three seeds in the
model card) for a second forward pass per frame.

A foot whose keypoints moved faster than ``FOOT_SPEED_LIMIT`` from the window's previous frame
is not in contact, whatever the network says (``moving_feet``).

``ContactDetector`` is the live stage (one frame in, earlier frames buffered);
``predict_sequence`` runs whole sequences at once. Training lives in
``physcap.contact_training``; the shipped weights are ``assets/contacts/contacts.pt``,
installed as package data of ``physcap.assets``.
"""

from __future__ import annotations

import pickle
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from .arrays import FloatArray
from .conventions import MEDIAPIPE_33, keypoint_set, other_side
from .errors import ConfigError, FormatError
from .records import STATE_NAMES, ContactState, Keypoints

WINDOW = 7
# The network's input points, as character point names, in MediaPipe-33 order, and for each
# the index of its other side's point (the mirror image's). Defined here, with the network,
# so that the live stage imports nothing of the training data's code (contact_data takes them).
INPUT_POINTS: tuple[str, ...] = tuple(
    MEDIAPIPE_33.points[n] for n in MEDIAPIPE_33.names if n in MEDIAPIPE_33.points
)
MIRROR = tuple(INPUT_POINTS.index(other_side(p)) for p in INPUT_POINTS)
# Package data of physcap.assets (the top-level assets/ folder), so a wheel install has them too.
DEFAULT_WEIGHTS = Path(str(resources.files("physcap.assets").joinpath("contacts", "contacts.pt")))
FOOT_POINTS = tuple(i for i, p in enumerate(INPUT_POINTS) if p[2:] in ("ankle", "heel", "toe_tip"))
_SHOULDERS = [INPUT_POINTS.index(p) for p in ("l_shoulder", "r_shoulder")]
_HIPS = [INPUT_POINTS.index(p) for p in ("l_hip", "r_hip")]
# Foot geometry: heel -> toe tip and ankle -> heel of each foot (the foot's pitch in the image).
_FOOT_VECTORS = [
    (INPUT_POINTS.index(f"{side}_{a}"), INPUT_POINTS.index(f"{side}_{b}"))
    for side in "lr"
    for a, b in (("heel", "toe_tip"), ("ankle", "heel"))
]
_FOOT_MIRROR = tuple(FOOT_POINTS.index(MIRROR[i]) for i in FOOT_POINTS)
_VECTOR_MIRROR = tuple(_FOOT_VECTORS.index((MIRROR[a], MIRROR[b])) for a, b in _FOOT_VECTORS)
# The network input's blocks in their order (``window_features``): name, for each item the
# item of the mirror image that it becomes (left and right swapped), and values per item
# (2: image x and y).
_FEATURE_BLOCKS = (
    ("pose", MIRROR, 2),
    ("track", _FOOT_MIRROR, 2),
    ("velocity", _FOOT_MIRROR, 2),
    ("height", _FOOT_MIRROR, 1),
    ("geometry", _VECTOR_MIRROR, 2),
    ("hip_track", (0,), 2),
    ("depth_change", (0,), 1),
    ("confidence", MIRROR, 1),
    ("dt", (0,), 1),
)
N_FEATURES = sum(len(order) * width for _, order, width in _FEATURE_BLOCKS)
TIME_UNIT = 1.0 / 30.0  # time offsets are given in 30 fps frames


def _feature_mirror() -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Channel index and sign that turn a window's features into its mirror image's (x negated,
    left and right swapped): every feature is relative, so the mirror image's are the same
    numbers, reordered, with x negated."""
    index, sign, start = [], [], 0
    for _, order, width in _FEATURE_BLOCKS:
        for item in order:
            index += [start + width * item + axis for axis in range(width)]
            sign += [-1.0 if width == 2 and axis == 0 else 1.0 for axis in range(width)]
        start += width * len(order)
    return np.array(index), np.array(sign, dtype=np.float32)


_MIRROR_FEATURES, _MIRROR_SIGNS = _feature_mirror()
# Above about 45 fps the window's frames are taken 2 (or more) apart, about TIME_UNIT, so a
# window spans 0.2 s at any rate (``window_strides``); training still reads consecutive frames
# of its 25, 30 and 60 fps views (trained on every 2nd frame at 60 fps, the network gained
# nothing: model card). Measured on the held-out subjects, the same weights with the stride
# (thresholds recalibrated with it), 3 seeds on the evaluation's views and on 6 others: jump
# left heel +0.002 to +0.014, dance right forefoot +0.012 to +0.059, stationary +0.007 to
# +0.010, dance right heel -0.006 to -0.031, walk heels -0.011 to +0.012.
MAX_STRIDE = 4  # 120 fps
# The live stage buffers the frames the widest window reaches back over; each stride's window
# are its newest frame and every stride-th one before it.
_LIVE_SPAN = (WINDOW - 1) * MAX_STRIDE + 1
_LIVE_WINDOWS = {
    stride: np.arange(_LIVE_SPAN - 1 - stride * (WINDOW - 1), _LIVE_SPAN, stride)
    for stride in range(1, MAX_STRIDE + 1)
}
# The flags of the mirror image in STATE_NAMES order: its left foot is the right one.
MIRRORED_STATES = [STATE_NAMES.index(other_side(name)) for name in STATE_NAMES]
# A planted foot stands still in a static camera's image. The network reads each foot
# keypoint's velocity, but the detector model it was trained on makes planted feet jump too
# (outliers, leg swaps: 1.2 % of planted frames of the validation views move faster than
# 4 torso lengths per second), and on real video it flagged feet moving at 5-30 torso lengths
# per second (sports2d's jumping jacks, at take-off and landing, with probabilities of
# 0.5-0.65), which Stage III cannot hold and which then count as skating. So a foot whose
# keypoints (the median of its three) moved faster than this from the previous frame is not
# in contact, whatever the network says. Chosen on the validation views: the lowest limit
# that costs no flag of any category more than 0.005 F1 (4: at most 0.003; 3.5: 0.006 on the
# walks' right forefoot; 2: 0.05).
FOOT_SPEED_LIMIT = 4.0  # torso lengths per second
_SIDE_FEET = np.array(
    [[INPUT_POINTS.index(f"{side}_{p}") for p in ("ankle", "heel", "toe_tip")] for side in "lr"]
)
_SIDE_CONTACTS = np.array([[STATE_NAMES.index(f"{side}_{p}") for p in ("heel", "forefoot")] for side in "lr"])


def torso_lengths(image_xy: FloatArray) -> FloatArray:
    """Pixels (..., 18, 2) -> (...): the shoulder centre's distance from the hip centre, the
    unit Stage II measures the image in."""
    return np.linalg.norm(
        image_xy[..., _SHOULDERS, :].mean(axis=-2) - image_xy[..., _HIPS, :].mean(axis=-2), axis=-1
    )


def window_features(image_xy: FloatArray, confidence: FloatArray, times: FloatArray) -> FloatArray:
    """Network input (N, N_FEATURES, T) from windows of pixels (N, T, 18, 2), confidences
    (N, T, 18) and times (N, T); the last frame of each window is the current one."""
    hip_centre = image_xy[:, :, _HIPS].mean(axis=2)  # (N, T, 2)
    torso = torso_lengths(image_xy)
    scale = np.maximum(np.median(torso, axis=1), 1.0)[:, None, None, None]  # pixels
    pose = (image_xy - hip_centre[:, -1:, None]) / scale
    feet = image_xy[:, :, FOOT_POINTS]
    track = (feet - feet[:, -1:]) / scale
    # Per-frame velocity in torso lengths per 30 fps frame (the first frame repeats the second).
    steps = np.maximum(np.diff(times, axis=1), 1e-3)[..., None, None] / TIME_UNIT
    velocity = np.diff(feet, axis=1) / (scale * steps)
    velocity = np.concatenate((velocity[:, :1], velocity), axis=1)
    ends = np.array(_FOOT_VECTORS)
    geometry = (image_xy[:, :, ends[:, 1]] - image_xy[:, :, ends[:, 0]]) / scale
    height = (feet[..., 1].max(axis=2, keepdims=True) - feet[..., 1]) / scale[..., 0]
    hip_track = (hip_centre - hip_centre[:, -1:]) / scale[..., 0]
    depth_change = np.log(np.maximum(torso, 1.0) / scale[:, :, 0, 0])[..., None]  # ~ -log(depth ratio)
    dt = (times - times[:, -1:])[..., None] / TIME_UNIT
    n, t = image_xy.shape[:2]
    blocks = {
        "pose": pose,
        "track": track,
        "velocity": velocity,
        "height": height,
        "geometry": geometry,
        "hip_track": hip_track,
        "depth_change": depth_change,
        "confidence": confidence,
        "dt": dt,
    }
    features = np.concatenate([blocks[name].reshape(n, t, -1) for name, _, _ in _FEATURE_BLOCKS], axis=2)
    return np.ascontiguousarray(features.transpose(0, 2, 1), dtype=np.float32)


def window_strides(times: FloatArray) -> NDArray[np.intp]:
    """(F,) frames between the frames of each frame's window, from the frame rate over its last
    ``WINDOW - 1`` intervals (a mean: one dropped frame does not change it), so that they lie
    about ``TIME_UNIT`` apart."""
    frames = np.arange(len(times))
    lookback = np.minimum(frames, WINDOW - 1)
    interval = (times - times[frames - lookback]) / np.maximum(lookback, 1)
    stride = np.rint(TIME_UNIT / np.maximum(interval, 1e-6))
    return np.where(lookback > 0, np.clip(stride, 1, MAX_STRIDE), 1).astype(np.intp)


def causal_windows(n_frames: int, strides: NDArray[np.intp] | int = 1) -> NDArray[np.intp]:
    """(F, WINDOW) frame indices of each frame's window, its frames ``strides`` (per frame, or
    one for all) apart; the first frames repeat frame 0."""
    return np.maximum(
        np.arange(n_frames)[:, None] + np.reshape(strides, (-1, 1)) * np.arange(1 - WINDOW, 1), 0
    )


class ContactNet(nn.Module):
    """Temporal convolutions over a 7-frame window, then one fully connected layer: 5 logits."""

    def __init__(self, hidden: int = 64) -> None:
        super().__init__()
        self.hidden = hidden
        self.temporal = nn.Sequential(
            nn.Conv1d(N_FEATURES, hidden, 3),
            nn.ReLU(),
            nn.Dropout(0.2),
            nn.Conv1d(hidden, hidden, 3),
            nn.ReLU(),
            nn.Conv1d(hidden, hidden, 3),
            nn.ReLU(),
        )
        self.head = nn.Linear(hidden, len(STATE_NAMES))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Logits (N, 5) from features (N, N_FEATURES, WINDOW)."""
        return self.head(self.temporal(features).flatten(1))


def load_model(path: Path = DEFAULT_WEIGHTS) -> ContactNet:
    """The network with weights from ``path`` (a tensor-only file: no code runs on load)."""
    try:
        saved = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ConfigError(f"contact weights not found: {path}") from None
    except (RuntimeError, OSError, EOFError, pickle.UnpicklingError) as exc:
        raise FormatError(f"{path}: not a contact-network weight file ({exc})") from exc
    if not isinstance(saved, dict) or saved.get("n_features") != N_FEATURES or "state_dict" not in saved:
        raise FormatError(f"{path}: weights for another network layout (expected {N_FEATURES} features)")
    model = ContactNet(int(saved["hidden"]))
    model.load_state_dict(saved["state_dict"])
    return model.eval()


def moving_feet(image_xy: FloatArray, times: FloatArray) -> NDArray[np.bool_]:
    """(N, 2): whether the left and right foot of each window (pixels (N, T, 18, 2), times
    (N, T)) moved faster than ``FOOT_SPEED_LIMIT`` from its previous frame to its last."""
    # Sorting rather than np.median (T is WINDOW, odd: the middle value is the median), and
    # squared lengths for the feet: the live path calls this every frame (measured 62 -> 28 us).
    scale = np.maximum(np.sort(torso_lengths(image_xy), axis=1)[:, WINDOW // 2], 1.0)  # the features' unit
    step = image_xy[:, -1, _SIDE_FEET] - image_xy[:, -2, _SIDE_FEET]  # (N, 2, 3, 2) pixels
    median_step = np.sort(np.einsum("nsfc,nsfc->nsf", step, step), axis=2)[:, :, 1]  # squared
    limit = FOOT_SPEED_LIMIT * scale * np.maximum(times[:, -1] - times[:, -2], 1e-3)
    return median_step > (limit * limit)[:, None]


def window_probabilities(
    model: ContactNet, image_xy: FloatArray, confidence: FloatArray, times: FloatArray
) -> FloatArray:
    """Probabilities (N, 5) of windows of pixels (N, T, 18, 2), confidences (N, T, 18) and
    times (N, T): the mean logit of each window and its mirror image; 0 for the contacts of a
    foot that moved too fast (``moving_feet``)."""
    features = window_features(image_xy, confidence, times)
    # The mirror image's features reordered from these rather than computed from mirrored
    # keypoints: the same numbers (a test checks), and one window's call 0.375 -> 0.337 ms.
    mirrored = features[:, _MIRROR_FEATURES] * _MIRROR_SIGNS[:, None]
    # Two calls, not one on both: oneDNN's convolution of a batch of 2 costs 3.5 times a
    # batch of 1 (measured 0.24 vs 0.07 ms), which a live frame would pay.
    with torch.inference_mode():
        seen, mirror = model(torch.from_numpy(features)), model(torch.from_numpy(mirrored))
        probabilities = torch.sigmoid(0.5 * (seen + mirror[:, MIRRORED_STATES])).numpy().astype(np.float64)
    probabilities[:, _SIDE_CONTACTS] *= ~moving_feet(image_xy, times)[:, :, None]
    return probabilities


def predict_sequence(
    model: ContactNet, image_xy: FloatArray, confidence: FloatArray, times: FloatArray
) -> FloatArray:
    """Probabilities (F, 5) for a whole sequence of pixels (F, 18, 2), confidences (F, 18),
    times (F,), each frame from itself and its past only (as live)."""
    windows = causal_windows(len(times), window_strides(times))
    return window_probabilities(model, image_xy[windows], confidence[windows], times[windows])


class ContactDetector:
    """Live Stage II: ``process`` one frame's keypoints, get its ``ContactState``."""

    def __init__(self, weights_path: Path = DEFAULT_WEIGHTS, threshold: float = 0.5) -> None:
        self.model = load_model(weights_path)
        self.threshold = threshold
        self._convention: str | None = None
        self._index: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self.reset()

    def reset(self) -> None:
        """Forget the buffered frames (a new shot or a new person)."""
        self._xy = np.zeros((_LIVE_SPAN, len(INPUT_POINTS), 2))
        self._confidence = np.zeros((_LIVE_SPAN, len(INPUT_POINTS)))
        self._times = np.zeros(_LIVE_SPAN)
        self._count = 0

    def _input_index(self, convention: str, n_keypoints: int) -> NDArray[np.intp]:
        if convention != self._convention:
            keypoints = keypoint_set(convention)
            if n_keypoints != len(keypoints.names):
                raise FormatError(
                    f"{n_keypoints} keypoints given, set {convention!r} has {len(keypoints.names)}"
                )
            by_point = {point: name for name, point in keypoints.points.items()}
            missing = [p for p in INPUT_POINTS if p not in by_point]
            if missing:
                raise FormatError(
                    f"keypoint set {convention!r} lacks {', '.join(missing)} for contact detection"
                )
            self._index = np.array([keypoints.index(by_point[p]) for p in INPUT_POINTS])
            self._convention = convention
        return self._index

    def process(self, keypoints: Keypoints) -> ContactState:
        """Contact and stationary probabilities of the newest frame."""
        index = self._input_index(keypoints.convention, keypoints.image_xy.shape[0])
        if self._count and keypoints.t <= self._times[-1]:
            raise FormatError(f"keypoints at t={keypoints.t} do not follow t={self._times[-1]}")
        if self._count == 0:  # the first frame fills the whole buffer, as in training
            self._xy[:] = keypoints.image_xy[index]
            self._confidence[:] = keypoints.confidence[index]
            self._times[:] = keypoints.t
        else:
            self._xy[:-1] = self._xy[1:]
            self._confidence[:-1] = self._confidence[1:]
            self._times[:-1] = self._times[1:]
            self._xy[-1] = keypoints.image_xy[index]
            self._confidence[-1] = keypoints.confidence[index]
            self._times[-1] = keypoints.t
        self._count += 1
        # The newest frame's stride from the frames received so far (the buffer's older slots
        # repeat the first frame, as causal_windows repeats frame 0).
        received = self._times[-min(self._count, WINDOW) :]
        window = _LIVE_WINDOWS[int(window_strides(received)[-1])]
        probabilities = window_probabilities(
            self.model, self._xy[None, window], self._confidence[None, window], self._times[None, window]
        )[0]
        return ContactState(keypoints.t, probabilities, self.threshold)
