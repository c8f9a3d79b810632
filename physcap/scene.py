"""The camera's up direction and focal length from the straight lines of the scene.

Most footage shows a built world: walls, door and window frames, furniture, posts, buildings.
Their vertical edges meet in the image at one point, the vertical vanishing point; through the
intrinsics its ray is the world's up direction in camera coordinates, camera roll and pitch
included, to within a degree where a person's pose cannot do better than several: a body leans,
a wall does not. Their horizontal edges mostly run along two perpendicular directions (a
"Manhattan" world); only at the right focal length do the edges' directions, turned into the
horizontal plane through the up direction, fall into two clusters 90 degrees apart, so that
is how the focal length is found when nobody gives it.

The steps: line segments (OpenCV's LSD) outside the people's boxes; the vanishing point of the
near-vertical ones by RANSAC over pairs, refined by least squares on its inliers; then a search
over focal lengths for the sharpest 90-degree clustering of the other segments' horizontal
directions. Each result says how many segments support it and is None when too few do, so the
caller falls back on the body's cues or the default focal length.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from .arrays import FloatArray
from .camera import Intrinsics

MAX_SIDE = 1280  # px: larger frames are downscaled before the line detector (its cost grows with area)
MIN_SEGMENT = 0.03  # shortest segment used, as a share of the image diagonal (shorter ones are texture)
# A vertical edge's interpretation plane contains the up direction: within this angle of it
# counts as agreeing. LSD's segments of a 3% diagonal edge are good to a few tenths of a degree.
VERTICAL_TOLERANCE_DEG = 0.5
# The search for the vanishing point starts from near-vertical segments: their planes lie within
# this angle of containing a prior up direction (a level camera's, or the body's estimate).
CANDIDATE_ANGLE_DEG = 40.0
MAX_TILT_FROM_PRIOR_DEG = 45.0  # the vanishing point's ray stays this close to the prior
MIN_VERTICAL_SEGMENTS = 8
# How much of the image the vertical segments must span across their direction, as a share of
# the image diagonal: segments from one narrow object (a single pole) leave the point unfixed.
MIN_VERTICAL_SPREAD = 0.15
RANSAC_PAIRS = 600
# Focal length search: fields of view from 30 to 110 degrees across the longer side; horizontal
# directions are clustered modulo 90 degrees with a 1-degree kernel.
FOCAL_RANGE = (0.35, 1.9)  # focal length / longer image side
FOCAL_STEPS = 64
CLUSTER_WIDTH_DEG = 1.0
MIN_HORIZONTAL_SEGMENTS = 20
# The focal length is kept only when its clustering is this much sharper than the median over
# the searched range (measured on the four calibrated lab views: 1.9-3.1; flat when the scene
# has no two perpendicular horizontal directions).
MIN_FOCAL_PROMINENCE = 1.6


@dataclass(frozen=True, slots=True)
class SceneVertical:
    """The world's up direction in camera coordinates (unit, towards the sky), with its support."""

    up: FloatArray
    segments: int
    spread: float  # the segments' span across their direction, share of the image diagonal
    residual_deg: float  # RMS angle between the segments' planes and the up direction
    point: FloatArray  # the vanishing point, homogeneous pixel coordinates (3,): the same at any focal length

    def for_intrinsics(self, intrinsics: Intrinsics) -> SceneVertical:
        """The same vanishing point's up direction through other intrinsics."""
        up = np.linalg.inv(intrinsics.matrix) @ self.point
        return replace(self, up=up / np.linalg.norm(up))

    def describe(self) -> str:
        return (
            f"{self.segments} vertical edges of the scene (spread over {self.spread:.0%} of the diagonal, "
            f"rms {self.residual_deg:.2f} deg)"
        )


@dataclass(frozen=True, slots=True)
class SceneFocal:
    """A focal length (px) found from the scene's perpendicular horizontal edges."""

    focal: float
    segments: int
    prominence: float  # the clustering's sharpness at the focal length over its median elsewhere


@dataclass(frozen=True, slots=True)
class SceneLines:
    """Line segments of one image: endpoints (N, 2, 2) pixels and lengths (N,)."""

    endpoints: FloatArray
    lengths: FloatArray
    image_size: tuple[int, int]  # (width, height)


def detect_segments(
    image: NDArray[np.uint8], exclude: list[tuple[float, float, float, float]] = ()
) -> SceneLines:
    """Straight segments of an image (BGR or grey) longer than ``MIN_SEGMENT`` of its diagonal,
    leaving out those whose midpoint lies in one of the ``exclude`` boxes (x0, y0, x1, y1, pixels)."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    height, width = grey.shape
    scale = min(1.0, MAX_SIDE / max(width, height))
    if scale < 1.0:
        grey = cv2.resize(grey, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
    found = cv2.createLineSegmentDetector().detect(grey)[0]
    segments = np.zeros((0, 2, 2)) if found is None else found.reshape(-1, 2, 2).astype(np.float64) / scale
    lengths = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    keep = lengths >= MIN_SEGMENT * np.hypot(width, height)
    middle = segments.mean(axis=1)
    for x0, y0, x1, y1 in exclude:
        keep &= ~((middle[:, 0] >= x0) & (middle[:, 0] <= x1) & (middle[:, 1] >= y0) & (middle[:, 1] <= y1))
    return SceneLines(segments[keep], lengths[keep], (width, height))


def _planes(lines: SceneLines, intrinsics: Intrinsics) -> FloatArray:
    """(N, 3) unit normals of the planes through the camera centre and each segment."""
    K_inv = np.linalg.inv(intrinsics.matrix)
    ends = np.concatenate((lines.endpoints, np.ones((*lines.endpoints.shape[:2], 1))), axis=2) @ K_inv.T
    normals = np.cross(ends[:, 0], ends[:, 1])
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _refine(
    normals: FloatArray, weights: FloatArray, direction: FloatArray, tolerance: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The direction best lying in the inliers' planes (weighted least squares), and the inliers."""
    for _ in range(3):
        inliers = np.abs(normals @ direction) < tolerance
        if np.count_nonzero(inliers) < 2:
            break
        _, _, vt = np.linalg.svd(normals[inliers] * np.sqrt(weights[inliers])[:, None])
        direction = vt[2] * np.sign(vt[2] @ direction)
    return direction, np.abs(normals @ direction) < tolerance


def vertical_from_lines(
    lines: SceneLines, intrinsics: Intrinsics, prior_up: FloatArray | None = None, seed: int = 0
) -> SceneVertical | None:
    """The up direction (camera frame) from the vertical vanishing point of ``lines``, or None
    when fewer than ``MIN_VERTICAL_SEGMENTS`` spread over ``MIN_VERTICAL_SPREAD`` agree.
    ``prior_up``: where up roughly is (default: a level camera's, -y)."""
    prior = np.array([0.0, -1.0, 0.0]) if prior_up is None else np.asarray(prior_up, dtype=np.float64)
    prior = prior / np.linalg.norm(prior)
    if len(lines.lengths) < MIN_VERTICAL_SEGMENTS:
        return None
    normals, weights = _planes(lines, intrinsics), lines.lengths
    tolerance = np.sin(np.radians(VERTICAL_TOLERANCE_DEG))
    candidates = np.flatnonzero(np.abs(normals @ prior) < np.sin(np.radians(CANDIDATE_ANGLE_DEG)))
    if candidates.size < MIN_VERTICAL_SEGMENTS:
        return None
    rng = np.random.default_rng(seed)
    pairs = candidates[rng.integers(candidates.size, size=(RANSAC_PAIRS, 2))]
    directions = np.cross(normals[pairs[:, 0]], normals[pairs[:, 1]])
    norms = np.linalg.norm(directions, axis=1)
    valid = norms > 1e-6
    directions = directions[valid] / norms[valid, None]
    directions *= np.sign(directions @ prior)[:, None]
    directions = directions[directions @ prior > np.cos(np.radians(MAX_TILT_FROM_PRIOR_DEG))]
    if not len(directions):
        return None
    support = (np.abs(normals[candidates] @ directions.T) < tolerance) * weights[candidates, None]
    up, inliers = _refine(normals, weights, directions[int(np.argmax(support.sum(axis=0)))], tolerance)
    count = int(np.count_nonzero(inliers))
    if count < MIN_VERTICAL_SEGMENTS:
        return None
    # Span across the edges' common direction in the image (their horizontal spread for an upright camera).
    middle = lines.endpoints[inliers].mean(axis=1)
    along = lines.endpoints[inliers, 1] - lines.endpoints[inliers, 0]
    along = np.median(along * np.sign(along[:, 1:2] + 1e-12), axis=0)
    across = np.array([along[1], -along[0]]) / max(float(np.linalg.norm(along)), 1e-9)
    spread = float(np.ptp(middle @ across)) / float(np.hypot(*lines.image_size))
    if spread < MIN_VERTICAL_SPREAD:
        return None
    residual = float(np.degrees(np.sqrt(np.mean(np.arcsin(np.abs(normals[inliers] @ up)) ** 2))))
    return SceneVertical(up, count, spread, residual, intrinsics.matrix @ up)


def _towards_point(lines: SceneLines, point: FloatArray) -> FloatArray:
    """(N,) sine of the angle between each segment and the line from its middle to an image
    point (homogeneous, possibly at infinity): 0 for a segment pointing at it."""
    middle = lines.endpoints.mean(axis=1)
    along = lines.endpoints[:, 1] - lines.endpoints[:, 0]
    towards = point[:2] - point[2] * middle
    cross = along[:, 0] * towards[:, 1] - along[:, 1] * towards[:, 0]
    return np.abs(cross) / np.maximum(np.linalg.norm(along, axis=1) * np.linalg.norm(towards, axis=1), 1e-12)


def _square_clustering(
    lines: SceneLines,
    intrinsics: Intrinsics,
    vertical_point: FloatArray,
    horizontal_candidates: NDArray[np.bool_],
) -> float:
    """How sharply the candidates' horizontal directions cluster modulo 90 degrees for these
    intrinsics: the peak's share of the candidates' length. Each segment weighs its length times
    how well its plane fixes a horizontal direction (|n x up|: none for a plane that is level)."""
    up = np.linalg.inv(intrinsics.matrix) @ vertical_point
    up /= np.linalg.norm(up)
    normals = _planes(lines, intrinsics)[horizontal_candidates]
    horizontal = np.cross(normals, up)
    size = np.linalg.norm(horizontal, axis=1)
    horizontal /= np.maximum(size, 1e-12)[:, None]
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    angles = np.degrees(np.arctan2(horizontal @ e2, horizontal @ e1)) % 90.0
    lengths = lines.lengths[horizontal_candidates]
    weights = lengths * size
    grid = np.arange(0.0, 90.0, 0.25)
    offsets = (grid[:, None] - angles[None, :] + 45.0) % 90.0 - 45.0
    density = (weights * np.exp(-0.5 * (offsets / CLUSTER_WIDTH_DEG) ** 2)).sum(axis=1)
    return float(density.max() / lengths.sum())


def focal_from_lines(lines: SceneLines, intrinsics: Intrinsics, vertical: SceneVertical) -> SceneFocal | None:
    """The focal length at which the scene's horizontal edges are most clearly perpendicular
    pairs, keeping ``intrinsics``' principal point and the vertical vanishing point found with
    them; None when no focal length stands out (``MIN_FOCAL_PROMINENCE``)."""
    long_side = max(intrinsics.width, intrinsics.height)
    # The edges not pointing at the vertical vanishing point (the same ones at any focal length).
    candidates = _towards_point(lines, vertical.point) > np.sin(np.radians(3.0))
    if np.count_nonzero(candidates) < MIN_HORIZONTAL_SEGMENTS:
        return None

    def score(f: float) -> float:
        found = Intrinsics(f, f, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height)
        return _square_clustering(lines, found, vertical.point, candidates)

    coarse = np.geomspace(FOCAL_RANGE[0], FOCAL_RANGE[1], FOCAL_STEPS) * long_side
    scores = np.array([score(f) for f in coarse])
    best = int(np.argmax(scores))
    if best in (0, len(coarse) - 1) or scores[best] <= 0.0:
        return None
    prominence = float(scores[best] / max(np.median(scores), 1e-9))
    if prominence < MIN_FOCAL_PROMINENCE:
        return None
    fine = np.linspace(coarse[best - 1], coarse[best + 1], 21)
    index = int(np.argmax([score(f) for f in fine]))
    return SceneFocal(float(fine[index]), int(np.count_nonzero(candidates)), prominence)


def scene_geometry(
    image: NDArray[np.uint8], intrinsics: Intrinsics, people: list[FloatArray], find_focal: bool
) -> tuple[SceneVertical | None, SceneFocal | None]:
    """The scene's up direction and, when ``find_focal``, its focal length, from one image.

    ``people``: each person's image points (N, 2), whose boxes (with a margin of a tenth of
    their size) are left out: limbs are straight edges too. ``intrinsics`` are the ones to use
    or, with ``find_focal``, the guess whose principal point is kept; the up direction is for
    the focal length found, if one is.
    """
    boxes = []
    for points in people:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(points):
            low, high = points.min(axis=0), points.max(axis=0)
            margin = 0.1 * (high - low)
            boxes.append((*(low - margin), *(high + margin)))
    lines = detect_segments(image, boxes)
    vertical = vertical_from_lines(lines, intrinsics)
    if vertical is None or not find_focal:
        return vertical, None
    focal = focal_from_lines(lines, intrinsics, vertical)
    if focal is None:
        return vertical, None
    found = Intrinsics(
        focal.focal, focal.focal, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height
    )
    return vertical.for_intrinsics(found), focal
