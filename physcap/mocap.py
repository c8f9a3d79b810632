"""Real motion capture as tracks of the character's points, for training and benchmarks.

``load_points`` reads a BVH clip and names its joints after ``Character.point_names``
(pelvis, l_hip, l_knee, ...), in the Z-up metre world frame. The heel, which the CMU
skeleton lacks, is a point fixed to the foot: behind the ankle by the character's
heel-to-ball proportion, at the height of the toe joint in the rest pose.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physcap.exporters import bvh

from .arrays import FloatArray
from .body import _HEIGHT_FRACTIONS
from .camera import Intrinsics, invert_transform
from .conventions import PHYSCAP_POINTS
from .errors import FormatError
from .geometry import forward_kinematics
from .records import Clip, Keypoints

CMU_METRES_PER_UNIT = 0.056444  # CMU's ASF length unit (shared/data/README.md)

# Our point -> CMU joint ("Motionbuilder-friendly" names). The pelvis is the midpoint of
# the hip joints, the heels are derived (module docstring).
CMU_POINTS: dict[str, str] = {
    "lumbar": "Spine",
    "thoracic": "Spine1",
    "neck": "Neck",
    "head_top": "Head_end",
    **{
        f"{side}_{point}": f"{long}{joint}"
        for side, long in (("l", "Left"), ("r", "Right"))
        for point, joint in (
            ("hip", "UpLeg"),
            ("knee", "Leg"),
            ("ankle", "Foot"),
            ("toe", "ToeBase"),
            ("toe_tip", "ToeBase_end"),
            ("shoulder", "Arm"),
            ("elbow", "ForeArm"),
            ("wrist", "Hand"),
            ("hand_tip", "HandIndex1_end"),
        )
    },
}
_HEEL_PER_BALL = _HEIGHT_FRACTIONS["heel_length"] / _HEIGHT_FRACTIONS["ball_length"]


@dataclass(frozen=True, slots=True)
class MocapPoints:
    """Point tracks: ``positions`` (F, P, 3) world metres for ``names`` at ``times`` (F,)."""

    times: FloatArray
    names: tuple[str, ...]
    positions: FloatArray

    @property
    def fps(self) -> float:
        return float(1.0 / np.median(np.diff(self.times)))

    def track(self, name: str) -> FloatArray:
        """(F, 3) positions of one point."""
        try:
            return self.positions[:, self.names.index(name)]
        except ValueError:
            raise FormatError(f"mocap has no point {name!r}") from None

    def as_dict(self) -> dict[str, FloatArray]:
        return {name: self.positions[:, i] for i, name in enumerate(self.names)}


def points_from_clip(clip: Clip, mapping: Mapping[str, str] = CMU_POINTS) -> MocapPoints:
    """Tracks of the character's points from a clip whose joints ``mapping`` names."""
    skeleton = clip.skeleton
    missing = sorted(j for j in mapping.values() if j not in skeleton.names)
    if missing:
        raise FormatError(f"clip lacks the joints {', '.join(missing)} that the point mapping needs")
    world_p, world_R = clip.world_transforms()
    tracks = {point: world_p[:, skeleton.index(joint)] for point, joint in mapping.items()}
    tracks["pelvis"] = 0.5 * (tracks["l_hip"] + tracks["r_hip"])
    rest_p, _ = forward_kinematics(
        skeleton.parents,
        skeleton.offsets,
        skeleton.offsets[:1],
        np.eye(3)[None, None].repeat(len(skeleton.names), 1),
    )
    for side in "lr":
        ankle, toe = skeleton.index(mapping[f"{side}_ankle"]), skeleton.index(mapping[f"{side}_toe"])
        foot = rest_p[0, toe] - rest_p[0, ankle]
        heel_rest = -_HEEL_PER_BALL * np.array([foot[0], foot[1], 0.0]) + np.array([0.0, 0.0, foot[2]])
        tracks[f"{side}_heel"] = world_p[:, ankle] + world_R[:, ankle] @ heel_rest
    names = tuple(tracks)
    return MocapPoints(clip.times, names, np.stack([tracks[n] for n in names], axis=1))


def load_points(path: Path, metres_per_unit: float = CMU_METRES_PER_UNIT) -> MocapPoints:
    """Point tracks from a CMU-named BVH file."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise FormatError(f"cannot read {path}: {exc.strerror}") from exc
    try:
        return points_from_clip(bvh.loads(text, metres_per_unit=metres_per_unit))
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from exc


def keypoints_from_mocap(
    points: MocapPoints, intrinsics: Intrinsics, T_world_camera: FloatArray
) -> list[Keypoints]:
    """Per frame, the mocap seen by a known camera as ``physcap``-set keypoints: 2D by
    projection, 3D root-relative (pelvis) in the camera frame; points the mocap lacks get
    confidence 0."""
    T_camera_world = invert_transform(T_world_camera)
    world = points.positions @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]  # (F, P, 3) camera frame
    names = PHYSCAP_POINTS.names
    seen = np.array([n in points.names for n in names])
    cam = np.zeros((len(points.times), len(names), 3))
    cam[:, seen] = world[:, [points.names.index(n) for n in np.array(names)[seen]]]
    cam[:, ~seen] = world[:, [points.names.index("pelvis")]]  # unseen: anything finite
    pixels = intrinsics.project(cam)
    relative = cam - world[:, [points.names.index("pelvis")]]
    confidence = seen.astype(np.float64)
    size = (intrinsics.width, intrinsics.height)
    return [
        Keypoints(float(t), PHYSCAP_POINTS.name, pixels[f], relative[f], confidence, size, True)
        for f, t in enumerate(points.times)
    ]
