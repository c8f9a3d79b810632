"""Foot-contact and stationary labels from 3D motion (paper Sec. 4.2), made robust to real mocap.

The paper labels a heel or forefoot as in contact when it moves slower than 5 cm/s and lies
lower than the mean height of the clip's first ten frames plus 5 cm, and a pose as stationary
when the root moves slower than a threshold phi_v. On the CMU clips (``../shared/data/mocap/
cmu``, 120 fps) these rules, taken literally, fail in two ways (measured on all 191 clips, on
"planted" frames, where a point stays within 1 cm of itself for 0.15 s either side):

- a frame-to-frame speed is mostly marker jitter: on planted points its median is 3.0 cm/s
  and 28 % of planted frames exceed 5 cm/s, so labels flicker many times a second;
- 130 of the 191 clips start mid-stride, so the first ten frames are no floor reference.

So the rules here are:

- speed is horizontal (sliding is; the height test bounds the vertical), from a local
  quadratic fit over ``SPEED_WINDOW`` = 0.1 s (Savitzky-Golay first derivative, at least 5
  frames): on planted points its 99th percentile is 7.4 cm/s and 0.7 % exceed 8 cm/s;
- ``CONTACT_SPEED`` = 8 cm/s: above the smoothed jitter of planted feet, below a slide of
  10 cm/s, which must not count as contact (the physics stage pins contacts in place);
- the floor reference of each point type (heel, forefoot) is the 10th percentile of its
  height over the clip's slow frames, the lower of the two feet (the clip's own contacts,
  wherever they happen); ``HEIGHT_MARGIN`` = 5 cm above it, as in the paper (planted points
  lie within 3 cm of it 81-83 % of the time, within 5 cm 87-90 %);
- a running stance is brief and the CMU toe joint rolls through it (0.1-0.4 m/s except for
  a moment), so a contact whose speed reaches ``TOUCHDOWN_SPEED`` = 6 cm/s (a real stop; with
  1 mm jitter a 10 cm/s slide dips that low on 0.6 % of its frames) is extended over the
  neighbouring low frames
  while the point stays within ``ANCHOR_RADIUS`` = 3 cm of where it stopped, no more than
  ``ANCHOR_RISE`` = 1 cm above it, and its speed keeps rising away from the stop (landing
  and push-off). The rise bound is for heel-off: on the held-out walks the CMU heel peels
  up while the forefoot stays planted (02_01: from 1.7 to 4.9 cm above the stop in 0.1 s at
  10-27 cm/s, all still "low" and inside the radius), and without it those frames of a
  rising heel were labelled in contact; a landing comes down onto the stop, so it is
  unaffected;
- a runner's stance is shorter than the speed fit (0.1-0.15 s) and the CMU toe joint rolls
  at 8-25 cm/s through it (09_01, 3.6 m/s), so most running stances never reached the 8 cm/s
  core and the held-out runs had almost no contacts: a low point whose fitted speed has a
  local minimum under ``STANCE_SPEED`` = 0.3 m/s with a swing over ``SWING_SPEED`` = 1 m/s
  within ``STANCE_CONTEXT`` = 0.3 s before and after (a stop between two swings) is a
  contact too, grown as above. A slide or a foot shuffling in place has no swing around it;
  on all 191 clips this raised the runs' heel contact share from 0.14-0.17 to 0.21-0.24 and
  forefoot from 0.26-0.28 to 0.31-0.34, and moved the other categories' shares by < 0.01;
- contacts shorter than ``MIN_CONTACT`` = 0.05 s are dropped and gaps shorter than
  ``MIN_GAP`` = 0.1 s are filled: a real step lifts a foot for 0.3 s or more;
- stationary (paper: the pose is not part of a locomotion phase, so Stage III may correct its
  balance) unless a foot steps to a new place: a foot's swing (between two contacts of that
  foot) whose landing is more than ``STEP_LENGTH`` = 15 cm from its lift-off is
  locomotion, as is a root whose horizontal speed over ``ROOT_WINDOW`` = 0.5 s exceeds
  ``TRAVEL_SPEED`` = 0.6 m/s; where a swing's lift-off or landing is outside the clip (or no
  foot touches the floor) the root decides as before, slower than ``STATIONARY_SPEED`` =
  phi_v = 0.15 m/s. Stationary spells shorter than ``MIN_STATE`` = 0.5 s are absorbed into
  locomotion, locomotion spells shorter than ``MIN_STEP`` = 0.2 s into stationary. The
  earlier rule (root horizontal speed under phi_v alone) cut through bending over (the
  pelvis moves back 0.1-0.2 m at up to 0.4 m/s: 02_06 switched 21 times in 19 s) and
  hopping in place (49_02-03: the root's speed is 0-0.6 m/s, median 0.13-0.17, right at
  phi_v); on the held-out subjects the network's stationary F1 was 0.68-0.78 with it and
  0.89-0.92 with this rule. A step in place (the foot lands within 15 cm) and a leg
  gesture that returns are not locomotion; the walking and running clips now also show
  their starts and stops (127_17 "run stop run").
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.signal import savgol_filter

from .arrays import BoolArray, FloatArray
from .errors import FormatError

SPEED_WINDOW = 0.10  # s
CONTACT_SPEED = 0.08  # m/s
HEIGHT_MARGIN = 0.05  # m
FLOOR_PERCENTILE = 10.0
ANCHOR_RADIUS = 0.03  # m
TOUCHDOWN_SPEED = 0.06  # m/s
MIN_CONTACT = 0.05  # s
MIN_GAP = 0.10  # s
ANCHOR_RISE = 0.01  # m
STANCE_SPEED = 0.30  # m/s
SWING_SPEED = 1.0  # m/s
STANCE_CONTEXT = 0.30  # s
ROOT_WINDOW = 0.50  # s
STATIONARY_SPEED = 0.15  # m/s, phi_v
TRAVEL_SPEED = 0.60  # m/s
STEP_LENGTH = 0.15  # m
MIN_STEP = 0.20  # s
MIN_STATE = 0.50  # s

# The paper's rules as written, kept to measure what the robust rules change.
PAPER_CONTACT_SPEED = 0.05  # m/s
PAPER_REFERENCE_FRAMES = 10

# A point is "planted" (for the flicker measure) when it stays within this radius of itself
# for this long on either side: a definition that uses no speed threshold.
PLANTED_RADIUS = 0.01  # m
PLANTED_HALF_WINDOW = 0.15  # s


def _check_points(points: FloatArray, fps: float) -> FloatArray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[1:] != (4, 3):
        raise FormatError(f"contact points: expected shape (F, 4, 3), got {points.shape}")
    if points.shape[0] < 2:
        raise FormatError("contact points: need at least 2 frames")
    if not fps > 0:
        raise FormatError(f"contact points: fps must be positive, got {fps}")
    return points


def smoothed_velocity(positions: FloatArray, fps: float, window_s: float) -> FloatArray:
    """Velocity (F, ..., 3) m/s of tracks (F, ..., 3) from a local quadratic fit over ``window_s``."""
    n_frames = positions.shape[0]
    window = max(5, int(round(window_s * fps)) | 1)
    window = min(window, n_frames if n_frames % 2 else n_frames - 1)
    if window < 3:
        return np.gradient(positions, 1.0 / fps, axis=0)
    return savgol_filter(positions, window, min(2, window - 1), deriv=1, delta=1.0 / fps, axis=0)


def runs(flags: BoolArray) -> list[tuple[int, int, bool]]:
    """The runs of equal values in ``flags`` (F,): ``(start, end, value)``, ``end`` exclusive."""
    edges = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
    bounds = np.concatenate(([0], edges, [flags.size]))
    return [(int(start), int(end), bool(flags[start])) for start, end in zip(bounds[:-1], bounds[1:])]


def keep_long_runs(flags: BoolArray, min_true: int, min_false: int) -> BoolArray:
    """``flags`` (F, ...) with True runs shorter than ``min_true`` frames cleared, then False
    runs shorter than ``min_false`` frames between True runs filled."""
    out = np.array(flags, dtype=bool)
    flat = out.reshape(out.shape[0], -1)
    for value, min_len in ((True, min_true), (False, min_false)):
        if min_len <= 1:
            continue
        for column in flat.T:
            for start, end, run_value in runs(column):
                # A short True run is dropped even at the clip's ends (it may be an edge
                # artefact of the speed fit); a short False run only between two True runs.
                between = start > 0 and end < column.size
                if run_value == value and end - start < min_len and (value or between):
                    column[start:end] = not value
    return out


def floor_reference(points: FloatArray, fps: float) -> FloatArray:
    """(4,) resting height of each contact point, from the clip's own slow frames."""
    points = _check_points(points, fps)
    speed = np.linalg.norm(smoothed_velocity(points, fps, SPEED_WINDOW)[..., :2], axis=-1)
    heights = points[..., 2]
    per_point = np.array(
        [
            np.percentile(heights[slow, j], FLOOR_PERCENTILE)
            if (slow := speed[:, j] < CONTACT_SPEED).any()
            else heights[:, j].min()
            for j in range(4)
        ]
    )
    # CONTACT_NAMES order: l_heel, l_forefoot, r_heel, r_forefoot; each type takes the lower side.
    by_type = np.minimum(per_point[:2], per_point[2:])
    return np.concatenate((by_type, by_type))


def stance_stops(speed: FloatArray, low: BoolArray, fps: float) -> BoolArray:
    """(F, ...) frames where a ``low`` point's speed (F, ...) has a local minimum under
    ``STANCE_SPEED`` between two swings: over ``SWING_SPEED`` within ``STANCE_CONTEXT`` before
    and after (a running stance; a slide or a foot shuffling in place has no swing around it)."""
    n_frames = speed.shape[0]
    half = max(1, int(round(STANCE_CONTEXT * fps)))
    padded = np.pad(speed, [(half, half)] + [(0, 0)] * (speed.ndim - 1))  # no swing past the ends
    windows = sliding_window_view(padded, half + 1, axis=0)  # (F + half, ..., half + 1)
    before, after = windows[:n_frames].max(axis=-1), windows[half : half + n_frames].max(axis=-1)
    minimum = np.zeros(speed.shape, dtype=bool)
    minimum[1:-1] = (speed[1:-1] <= speed[:-2]) & (speed[1:-1] <= speed[2:])
    return minimum & low & (speed < STANCE_SPEED) & (before > SWING_SPEED) & (after > SWING_SPEED)


def _grow_anchored(
    core: BoolArray, low: BoolArray, position: FloatArray, speed: FloatArray, stops: BoolArray
) -> BoolArray:
    """Extend each run of ``core`` (F,) that reaches ``TOUCHDOWN_SPEED`` or holds one of the
    ``stops`` (F,) of a running stance over neighbouring ``low``
    frames whose horizontal position (``position`` (F, 3)) stays within ``ANCHOR_RADIUS`` of the
    run's end point, and whose height stays within ``ANCHOR_RISE`` above it, while the ``speed``
    (F,) keeps rising away from the run (the foot landing or taking off)."""
    grown = core.copy()
    for start, end, in_core in runs(core):
        if not in_core or (speed[start:end].min() >= TOUCHDOWN_SPEED and not stops[start:end].any()):
            continue
        for anchor, step, stop in ((start, -1, -1), (end - 1, 1, core.size)):
            t = anchor + step
            while (
                t != stop
                and low[t]
                and speed[t] >= speed[t - step]
                and np.hypot(*(position[t, :2] - position[anchor, :2])) < ANCHOR_RADIUS
                and position[t, 2] - position[anchor, 2] < ANCHOR_RISE
            ):
                grown[t] = True
                t += step
    return grown


def label_contacts(points: np.ndarray, fps: float) -> np.ndarray:
    """(F, 4) contact flags of heel/forefoot points (F, 4, 3) (world, Z up, metres) at ``fps``."""
    points = _check_points(points, fps)
    speed = np.linalg.norm(smoothed_velocity(points, fps, SPEED_WINDOW)[..., :2], axis=-1)
    low = points[..., 2] < floor_reference(points, fps) + HEIGHT_MARGIN
    stops = stance_stops(speed, low, fps)
    core = ((speed < CONTACT_SPEED) & low) | stops
    grown = np.stack(
        [_grow_anchored(core[:, j], low[:, j], points[:, j], speed[:, j], stops[:, j]) for j in range(4)],
        axis=1,
    )
    return keep_long_runs(grown, int(round(MIN_CONTACT * fps)), int(round(MIN_GAP * fps)))


def label_stationary(root: np.ndarray, points: np.ndarray, contacts: np.ndarray, fps: float) -> np.ndarray:
    """(F,) stationary flags from the root (pelvis) track (F, 3) and the heel/forefoot points
    (F, 4, 3) with their contact flags (F, 4), world metres, at ``fps``: no foot steps to a new
    place and the root is not travelling."""
    root = np.asarray(root, dtype=np.float64)
    if root.ndim != 2 or root.shape[1] != 3 or root.shape[0] < 2:
        raise FormatError(f"root track: expected shape (F >= 2, 3), got {root.shape}")
    points = _check_points(points, fps)
    contacts = np.asarray(contacts, dtype=bool)
    if points.shape[0] != root.shape[0] or contacts.shape != points.shape[:2]:
        raise FormatError(
            f"stationary: root {root.shape}, points {points.shape}, contacts {contacts.shape} disagree"
        )
    n_frames = root.shape[0]
    speed = np.linalg.norm(smoothed_velocity(root, fps, ROOT_WINDOW)[:, :2], axis=-1)
    moving = speed > TRAVEL_SPEED
    for side in (slice(0, 2), slice(2, 4)):
        on_floor = contacts[:, side].any(axis=1)
        anchor = points[:, side, :2].mean(axis=1)
        for start, end, planted in runs(on_floor):
            if planted:
                continue
            if start == 0 or end == n_frames:  # lift-off or landing unseen: judged by the root
                moving[start:end] |= speed[start:end] >= STATIONARY_SPEED
            elif np.linalg.norm(anchor[end] - anchor[start - 1]) > STEP_LENGTH:
                moving[start:end] = True
    return keep_long_runs(~moving, int(round(MIN_STATE * fps)), int(round(MIN_STEP * fps)))


def paper_contact_labels(points: FloatArray, fps: float) -> BoolArray:
    """(F, 4) contact flags by the paper's rules as written (frame-to-frame speed, first frames)."""
    points = _check_points(points, fps)
    speed = np.linalg.norm(np.gradient(points, 1.0 / fps, axis=0), axis=-1)
    reference = points[:PAPER_REFERENCE_FRAMES, :, 2].mean(axis=0)
    return (speed < PAPER_CONTACT_SPEED) & (points[..., 2] < reference + HEIGHT_MARGIN)


def planted_mask(points: FloatArray, fps: float) -> BoolArray:
    """(F, 4): the point stays within ``PLANTED_RADIUS`` of itself for ``PLANTED_HALF_WINDOW``
    either side and lies within ``HEIGHT_MARGIN`` of its floor reference."""
    points = _check_points(points, fps)
    half = max(1, int(round(PLANTED_HALF_WINDOW * fps)))
    padded = np.pad(points, ((half, half), (0, 0), (0, 0)), mode="edge")
    windows = sliding_window_view(padded, 2 * half + 1, axis=0)  # (F, 4, 3, W)
    spread = np.linalg.norm(windows - points[..., None], axis=2).max(axis=-1)
    return (spread < PLANTED_RADIUS) & (points[..., 2] < floor_reference(points, fps) + HEIGHT_MARGIN)


def flicker_rate(labels: BoolArray, planted: BoolArray, fps: float) -> float:
    """Label switches per second of planted time (both (F, 4)); 0 when nothing is planted."""
    switches = (labels[1:] != labels[:-1]) & planted[1:] & planted[:-1]
    planted_s = planted.sum() / fps
    return float(switches.sum() / planted_s) if planted_s > 0 else 0.0
