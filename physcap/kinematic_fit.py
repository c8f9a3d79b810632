"""Stage I's space-time kinematic fit (paper Sec. 4.1, Eq. 3, after VNect).

Per frame, the character's configuration ``q`` minimises

    E_kin = E_IK + E_proj + E_smooth + E_depth (+ E_anchor + a weak posture prior)

- E_IK: character points, relative to the root, against the detector's root-relative 3D
  keypoints (turned into the world frame and rescaled to the character's bone lengths);
- E_proj: the points projected through the intrinsics against the 2D keypoints; with fixed
  bone lengths this is what places the root in depth;
- E_smooth: the root's acceleration; E_depth: the root's velocity along the camera axis;
- two additions of ours: E_anchor ties the root's depth to the translation that best lays the
  detection's own 3D over its 2D (closed form, linear in the translation). Without it the
  depth drifts by a few centimetres whenever the character's fixed proportions cannot
  reproduce a pose exactly, since a 1-pixel size error at 5 m is 25 mm of depth. And a weak
  prior pulls joint angles towards the rest pose, to settle DoFs no keypoint observes (the
  neck for MediaPipe, the split of a trunk bend between the lumbar and thoracic joints).

It is solved by bounded Levenberg-Marquardt (``physcap.ik.solve_lm``) with analytic Jacobians,
warm-started from the previous frame, inside the joint limits; then the 1-euro filter smooths
``q``. Every residual is in metres: reprojection errors are scaled by depth / focal length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .arrays import FloatArray
from .camera import Intrinsics, invert_transform
from .character import Character
from .conventions import keypoint_set
from .errors import ConfigError
from .ik import PointKinematics, solve_lm
from .records import CONTACT_NAMES, Keypoints, KinematicPose

# Rigid bones whose lengths rescale each frame's 3D detection to the character (both ends
# must be seen). Distances a bending trunk or moving clavicles change are left out.
SCALE_BONES: tuple[tuple[str, str], ...] = tuple(
    (f"{s}_{a}", f"{s}_{b}")
    for s in "lr"
    for a, b in (("hip", "knee"), ("knee", "ankle"), ("shoulder", "elbow"), ("elbow", "wrist"))
) + (("l_hip", "r_hip"),)
_DT_REF = 1.0 / 30.0  # E_smooth and E_depth weights are stated for 30 fps


@dataclass(frozen=True, slots=True)
class FitConfig:
    """Weights of the energy terms and the solver's and filter's settings."""

    w_ik: float = 1.0
    w_proj: float = 1.5
    w_smooth: float = 0.3
    w_depth: float = 0.3
    w_anchor: float = 3.0
    w_prior: float = 0.02
    # E_planted (ours, off by default; see the README): a contact point Stage II flags planted
    # keeps its horizontal position. It stills Stage I's own feet, so the report's Stage I
    # skating no longer measures a physics-free baseline.
    w_planted: float = 0.0
    planted_release: float = 0.15  # m: a planted point pulled further than this by the rest follows
    min_confidence: float = 0.5  # keypoints below it are ignored
    min_keypoints: int = 8  # fewer usable keypoints: the frame is flagged and the pose held
    iterations: int = 6  # warm-started frames
    tolerance: float = 1e-3  # stop once an iteration lowers the cost by less than this share
    cold_iterations: int = 60  # the first frame, and after a gap
    reinit_after: float = 0.5  # seconds without a person before a cold restart
    # The output root moves at most this fast (m/s) between frames with the subject: a running
    # person's (running is 3-6 m/s, a fall from 2 m lands at 6.3 m/s; only a sprinter is
    # faster). Faster steps are Stage I's errors: a cold start's depth settling over the first
    # frames, a depth jump of a far subject. A cold start (after ``reinit_after``) is free.
    max_root_speed: float = 8.0
    # E_anchor's depth is tracked (``DepthTracker``): the root's acceleration along the view
    # axis (m/s^2, standard deviation), the measurement noise's estimate window (frames) and
    # the innovation, in standard deviations, beyond which a measurement is clamped.
    depth_acceleration: float = 4.0
    depth_noise_window: int = 15
    depth_gate: float = 2.5
    # 1-euro filter on q: cutoff (Hz) = min_cutoff + beta * |speed|, speed in rad/s for
    # angles and m/s for the root position (hence its own, larger beta).
    filter_min_cutoff: float = 5.0
    filter_beta: float = 5.0
    filter_beta_root: float = 10.0
    filter_d_cutoff: float = 4.0

    def __post_init__(self) -> None:
        for name in (
            "w_ik",
            "w_proj",
            "w_smooth",
            "w_depth",
            "w_anchor",
            "w_prior",
            "w_planted",
            "planted_release",
            "filter_beta",
            "filter_beta_root",
            "tolerance",
            "depth_acceleration",
            "depth_gate",
        ):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ConfigError(f"fit: {name} must be a non-negative number, got {getattr(self, name)}")
        if self.iterations < 1 or self.cold_iterations < 1 or self.min_keypoints < 3:
            raise ConfigError("fit: iterations must be >= 1 and min_keypoints >= 3")
        if self.depth_noise_window < 3:
            raise ConfigError("fit: depth_noise_window must be >= 3 frames")
        if not self.max_root_speed > 0.0:  # inf: no limit (a batch fit that wants the raw root)
            raise ConfigError(f"fit: max_root_speed must be positive, got {self.max_root_speed}")


class OneEuroFilter:
    """The 1-euro adaptive low-pass filter (Casiez, Roussel, Vogel, CHI 2012), per component."""

    def __init__(self, min_cutoff: float, beta: FloatArray | float, d_cutoff: float) -> None:
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff
        self.reset()

    def reset(self) -> None:
        self._x: FloatArray | None = None
        self._dx: FloatArray | None = None
        self._t = 0.0

    @staticmethod
    def _alpha(cutoff: FloatArray | float, dt: float) -> FloatArray | float:
        tau = 1.0 / (2.0 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x: FloatArray, t: float, default_dt: float) -> FloatArray:
        """The filtered value of ``x`` observed at time ``t`` seconds."""
        if self._x is None or self._dx is None:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), t
            return x.copy()
        dt = t - self._t if t > self._t else default_dt
        dx = (x - self._x) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self._dx = self._dx + a_d * (dx - self._dx)
        a = self._alpha(self.min_cutoff + self.beta * np.abs(self._dx), dt)
        self._x = self._x + a * (x - self._x)
        self._t = t
        return self._x.copy()


class DepthTracker:
    """Robust constant-velocity Kalman filter of the root's depth along the camera axis.

    A monocular detection's depth is its 3D size over its 2D size: for a small, far subject a
    few per cent of error in the detector's 3D (a hip width collapsing for one frame, an arm
    swung towards the camera) is tens of centimetres, from one frame to the next (on the real
    sports2d clip, 8 m away, single-frame jumps of 0.9 m). A person's root cannot do that: its
    depth follows a constant-velocity model driven by an acceleration of standard deviation
    ``acceleration`` (m/s^2). The measurement noise is estimated from the data (the robust
    spread of the measurements' second differences over the last ``window`` frames), so
    clean 3D (mocap) is followed closely and a jittery detector is smoothed hard; an
    innovation beyond ``gate`` standard deviations is clamped to it, so a single outlier
    frame moves the estimate by a bounded step.
    """

    def __init__(self, acceleration: float, window: int, gate: float) -> None:
        self.acceleration, self.window, self.gate = acceleration, window, gate
        self.reset()

    def reset(self) -> None:
        self._x: FloatArray | None = None  # depth (m), its rate (m/s)
        self._P = np.zeros((2, 2))
        self._t = 0.0
        self._measured: list[float] = []

    def _noise(self) -> float:
        """Standard deviation (m) of one measurement, from the recent second differences."""
        z = np.asarray(self._measured)
        if z.size < 5:  # a few per cent of the depth until three second differences are seen
            return 0.05 * abs(float(z[-1]))
        second = np.abs(z[2:] - 2.0 * z[1:-1] + z[:-2])
        # Median absolute second difference of white noise is 0.6745 * sqrt(6) sigma.
        return max(float(np.median(second)) / (0.6745 * np.sqrt(6.0)), 1e-3)

    def __call__(self, depth: float, t: float, default_dt: float) -> float:
        """The tracked depth after the measurement ``depth`` (m) at time ``t`` (s)."""
        self._measured = [*self._measured[1 - self.window :], depth]
        if self._x is None:
            # A cold start's depth can be metres off (a detector's first frames): start unsure.
            self._x, self._t = np.array([depth, 0.0]), t
            self._P = np.diag([(0.25 * depth) ** 2, 1.0])
            return depth
        dt = t - self._t if t > self._t else default_dt
        self._t = t
        F = np.array([[1.0, dt], [0.0, 1.0]])
        G = np.array([0.5 * dt * dt, dt])
        x = F @ self._x
        P = F @ self._P @ F.T + self.acceleration**2 * np.outer(G, G)
        r = self._noise() ** 2
        s = P[0, 0] + r
        innovation = depth - x[0]
        bound = self.gate * np.sqrt(s)
        innovation = float(np.clip(innovation, -bound, bound))
        k = P[:, 0] / s
        self._x = x + k * innovation
        self._P = P - np.outer(k, P[0])
        return float(self._x[0])


class KinematicEnergy:
    """Residuals (N,) and Jacobian (N, 43) of E_kin for one frame's targets (set by ``set_frame``)."""

    def __init__(
        self,
        character: Character,
        points: tuple[str, ...],
        intrinsics: Intrinsics,
        T_world_camera: FloatArray,
        config: FitConfig,
    ) -> None:
        # E_planted's contact points are tracked only when the term is on: off (the default),
        # they would cost the solver four more points and eight zero rows every iteration.
        planted_points = CONTACT_NAMES if config.w_planted > 0.0 else ()
        self.kinematics = PointKinematics(character, (*points, *planted_points))
        self.intrinsics, self.config = intrinsics, config
        T_camera_world = invert_transform(T_world_camera)
        self.R_cw, self.t_cw = T_camera_world[:3, :3].copy(), T_camera_world[:3, 3].copy()
        self.view_axis = T_world_camera[:3, 2].copy()  # camera z in world coordinates
        n, nv = len(points), character.model.nv
        self._ik, self._proj = slice(0, 3 * n), slice(3 * n, 5 * n)
        self._smooth, self._depth, self._anchor = slice(5 * n, 5 * n + 3), 5 * n + 3, 5 * n + 4
        self._prior = slice(5 * n + 5, 5 * n + nv - 1)
        self._planted = slice(5 * n + nv - 1, 5 * n + nv - 1 + 2 * len(planted_points))
        self._n = n
        self._r = np.zeros(self._planted.stop)
        self._J = np.zeros((self._r.size, nv))
        self._J[self._prior, 6:] = config.w_prior * np.eye(nv - 6)
        self._focal = np.array([intrinsics.fx, intrinsics.fy])
        self._centre = np.array([intrinsics.cx, intrinsics.cy])
        self.set_frame(np.zeros((n, 3)), np.zeros((n, 2)), np.zeros(n), [], np.zeros(3), 1.0)
        self.set_planted(np.zeros((len(CONTACT_NAMES), 2)), np.zeros(len(CONTACT_NAMES), dtype=bool))

    def set_planted(self, locks: FloatArray, planted: NDArray[np.bool_]) -> None:
        """E_planted: the horizontal world positions (4, 2) the ``planted`` (4,) contact points
        (``CONTACT_NAMES``) are held at; the others are free."""
        self._locks = locks
        weights = np.repeat(np.where(planted, self.config.w_planted, 0.0), 2)
        self._w_planted = weights if self.config.w_planted > 0.0 else np.zeros(0)

    def set_frame(
        self,
        targets: FloatArray,
        pixels: FloatArray,
        weights: FloatArray,
        previous_roots: list[FloatArray],
        aligned_root: FloatArray,
        depth: float,
    ) -> None:
        """Root-relative world targets (P, 3), pixels (P, 2), weights (P,), the roots of the
        last frames (oldest first; E_smooth needs two, E_depth one), the root that aligns the
        detection's 3D with its 2D (E_anchor) and the subject's depth (m, scales E_proj)."""
        c = self.config
        self._targets, self._pixels = targets, pixels
        self._w_ik = c.w_ik * weights
        self._w_proj = (c.w_proj * depth / self._focal) * weights[:, None]
        self._root_prev = previous_roots[-1] if previous_roots else np.zeros(3)
        self._root_prev2 = previous_roots[-2] if len(previous_roots) >= 2 else self._root_prev
        self._w_smooth = c.w_smooth if len(previous_roots) >= 2 else 0.0
        self._w_depth = c.w_depth if previous_roots else 0.0
        self._J[self._smooth, :3] = self._w_smooth * np.eye(3)
        self._J[self._depth, :3] = self._w_depth * self.view_axis
        self._aligned_root = aligned_root
        self._J[self._anchor, :3] = c.w_anchor * self.view_axis

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        every, every_jacobian = self.kinematics(q)
        positions, jacobian = every[: self._n], every_jacobian[: self._n]
        r, J, nv = self._r, self._J, q.size
        # E_IK: the prismatic root columns cancel against the root in "x_p - root".
        w = self._w_ik[:, None]
        r[self._ik] = ((positions - q[:3] - self._targets) * w).ravel()
        J_ik = jacobian * w[:, :, None]
        J_ik[:, :, :3] = 0.0
        J[self._ik] = J_ik.reshape(-1, nv)
        # E_proj: pinhole projection of the camera-frame points.
        p_cam = positions @ self.R_cw.T + self.t_cw
        z = np.maximum(p_cam[:, 2], 0.05)
        inv_z = 1.0 / z
        uv = self._focal * p_cam[:, :2] * inv_z[:, None] + self._centre
        r[self._proj] = ((uv - self._pixels) * self._w_proj).ravel()
        d_uv = np.zeros((len(z), 2, 3))  # d(uv)/d(p_cam), weighted
        d_uv[:, 0, 0] = self._focal[0] * inv_z
        d_uv[:, 1, 1] = self._focal[1] * inv_z
        d_uv[:, :, 2] = -(uv - self._centre) * inv_z[:, None]
        d_uv *= self._w_proj[:, :, None]
        J[self._proj] = ((d_uv @ self.R_cw) @ jacobian).reshape(-1, nv)
        # E_smooth, E_depth: root acceleration and depth velocity, stated per 30-fps frame.
        root = q[:3]
        r[self._smooth] = self._w_smooth * (root - 2.0 * self._root_prev + self._root_prev2)
        r[self._depth] = self._w_depth * (self.view_axis @ (root - self._root_prev))
        r[self._anchor] = self.config.w_anchor * (self.view_axis @ (root - self._aligned_root))
        r[self._prior] = self.config.w_prior * q[6:]
        if self._w_planted.size:  # E_planted: the contact points' horizontal offsets from their locks
            r[self._planted] = self._w_planted * (every[self._n :, :2] - self._locks).ravel()
            J[self._planted] = self._w_planted[:, None] * every_jacobian[self._n :, :2].reshape(-1, nv)
        return r.copy(), J.copy()  # the solver keeps the last accepted pair while it tries another


@dataclass(frozen=True, slots=True)
class _Mapping:
    keypoint_indices: NDArray[np.int64]
    points: tuple[str, ...]
    root_indices: NDArray[np.int64]  # keypoints whose mean is the detection's root
    bones: NDArray[np.int64]  # (B, 2) rows into ``points``
    bone_lengths: FloatArray  # (B,) the character's


class KinematicFitter:
    """Stage I fit: ``process(keypoints) -> KinematicPose`` per frame, in order; ``reset()``.

    ``T_world_camera`` (4, 4) fixes the world frame (``physcap.camera``); ``fps`` is the
    nominal frame rate (the records' timestamps drive the filter). Frames whose keypoints are
    too few or too unsure are returned with ``valid=False`` and the last pose held.
    """

    def __init__(
        self,
        character: Character,
        intrinsics: Intrinsics,
        T_world_camera: FloatArray,
        fps: float,
        config: FitConfig | None = None,
    ) -> None:
        if not (np.isfinite(fps) and fps > 0.0):
            raise ConfigError(f"fit: frame rate must be positive, got {fps}")
        self.character, self.intrinsics, self.fps = character, intrinsics, float(fps)
        self.config = config if config is not None else FitConfig()
        self.T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
        self.R_wc = self.T_world_camera[:3, :3]
        self._energies: dict[str, tuple[_Mapping, KinematicEnergy]] = {}
        c = self.config
        beta = np.full(character.model.nq, c.filter_beta)
        beta[:3] = c.filter_beta_root
        self._filter = OneEuroFilter(c.filter_min_cutoff, beta, c.filter_d_cutoff)
        self._depth = DepthTracker(c.depth_acceleration, c.depth_noise_window, c.depth_gate)
        self.reset()

    def reset(self) -> None:
        """Forget the motion so far (the next frame starts cold)."""
        self._filter.reset()
        self._depth.reset()
        self._q_fit: FloatArray | None = None
        self._roots: list[FloatArray] = []
        self._locks = np.zeros((len(CONTACT_NAMES), 2))
        self._locked = np.zeros(len(CONTACT_NAMES), dtype=bool)
        self._q_out: FloatArray | None = None
        self._last_valid_t = -np.inf

    def _energy(self, convention: str) -> tuple[_Mapping, KinematicEnergy]:
        if convention not in self._energies:
            kp_set = keypoint_set(convention)
            pairs = [
                (kp_set.index(k), p) for k, p in kp_set.points.items() if p in self.character.point_names
            ]
            points = tuple(p for _, p in pairs)
            roots = ["pelvis"] if "pelvis" in points else ["l_hip", "r_hip"]
            rest = dict(
                zip(self.character.point_names, self.character.point_positions(self.character.neutral_q()))
            )
            bones = [(a, b) for a, b in SCALE_BONES if a in points and b in points]
            mapping = _Mapping(
                np.array([i for i, _ in pairs]),
                points,
                np.array([points.index(r) for r in roots if r in points]),
                np.array([(points.index(a), points.index(b)) for a, b in bones]).reshape(-1, 2),
                np.array([np.linalg.norm(rest[a] - rest[b]) for a, b in bones]),
            )
            if mapping.root_indices.size == 0:
                raise ConfigError(
                    f"keypoint set {convention!r} has no pelvis or hips: the root cannot be placed"
                )
            energy = KinematicEnergy(
                self.character, points, self.intrinsics, self.T_world_camera, self.config
            )
            self._energies[convention] = (mapping, energy)
        return self._energies[convention]

    def process(self, keypoints: Keypoints, planted: NDArray[np.bool_] | None = None) -> KinematicPose:
        """The kinematic pose for the next frame's keypoints; ``planted`` (4,): Stage II's flags
        of the contact points (``CONTACT_NAMES``) on this frame, which E_planted keeps still."""
        if keypoints.image_size != (self.intrinsics.width, self.intrinsics.height):
            raise ConfigError(
                f"t={keypoints.t:.3f}s: keypoints of a {keypoints.image_size[0]}x{keypoints.image_size[1]} "
                f"image, but the intrinsics are for {self.intrinsics.width}x{self.intrinsics.height}"
            )
        mapping, energy = self._energy(keypoints.convention)
        c = self.config
        conf = keypoints.confidence[mapping.keypoint_indices]
        weights = np.where(conf >= c.min_confidence, conf, 0.0)
        usable = int(np.count_nonzero(weights))
        if usable < c.min_keypoints or not np.all(weights[mapping.root_indices] > 0.0):
            return self._held(keypoints)
        pixels = keypoints.image_xy[mapping.keypoint_indices]
        relative = self._relative_targets(keypoints, mapping, weights)
        cold = self._q_fit is None or keypoints.t - self._last_valid_t > c.reinit_after
        if cold:
            self._roots.clear()
            q0 = self._initial_q(relative, pixels, weights, mapping)
        else:
            q0 = self._q_fit
        aligned = q0[:3] if cold else self._aligned_root(relative, pixels, weights)
        if cold:
            self._depth.reset()
        view = self.R_wc[:, 2]
        measured = float(view @ (aligned - self.T_world_camera[:3, 3]))
        depth = self._depth(measured, keypoints.t, 1.0 / self.fps)
        aligned = aligned + (depth - measured) * view
        energy.set_frame(relative, pixels, weights, self._roots, aligned, max(depth, 0.1))
        self._lock_planted(energy, None if cold or c.w_planted == 0.0 else planted, q0)
        iterations = c.cold_iterations if cold else c.iterations
        q, _ = solve_lm(q0, energy, self.character.q_lower, self.character.q_upper, iterations, c.tolerance)
        self._release_planted(q)
        if cold:
            self._filter.reset()
        self._q_fit = q
        self._roots = [*self._roots[-1:], q[:3].copy()]
        q_out = self._filter(q, keypoints.t, 1.0 / self.fps)
        if not cold:
            self._limit_root_speed(q_out, keypoints.t - self._last_valid_t)
        self._last_valid_t = keypoints.t
        self._q_out = q_out
        return KinematicPose(keypoints.t, self._q_out, keypoints.image_xy, keypoints.confidence, True)

    def _limit_root_speed(self, q: FloatArray, dt: float) -> None:
        """Move ``q``'s root (in place) at most ``max_root_speed`` from the last output root
        over ``dt`` seconds. The fit itself keeps the root the image gives, so the output
        catches up with it at that speed; the limit is applied after the filter, whose
        adaptive cutoff can release a lag in one faster step."""
        step = q[:3] - self._q_out[:3]
        length = float(np.linalg.norm(step))
        reach = self.config.max_root_speed * max(dt, 0.0)
        if length > reach:
            q[:3] = self._q_out[:3] + step * (reach / length)

    def _lock_planted(
        self, energy: KinematicEnergy, planted: NDArray[np.bool_] | None, q_previous: FloatArray
    ) -> None:
        """Lock a newly planted contact point where the previous frame had it; free lifted ones."""
        flags = (
            np.zeros(len(CONTACT_NAMES), dtype=bool) if planted is None else np.asarray(planted, dtype=bool)
        )
        new = flags & ~self._locked
        if new.any():
            self._locks[new] = self.character.contact_points(q_previous)[new, :2]
        self._locked = flags
        energy.set_planted(self._locks, self._locked)

    def _release_planted(self, q: FloatArray) -> None:
        """A locked point the other terms pulled beyond ``planted_release`` is re-locked where
        it is: the foot really moved (or Stage II was wrong), so the lock follows it."""
        if not self._locked.any():
            return
        now = self.character.contact_points(q)[:, :2]
        moved = self._locked & (np.linalg.norm(now - self._locks, axis=1) > self.config.planted_release)
        self._locks[moved] = now[moved]

    def _held(self, keypoints: Keypoints) -> KinematicPose:
        q = self._q_out if self._q_out is not None else self._standing_q()
        return KinematicPose(keypoints.t, q, keypoints.image_xy, keypoints.confidence, False)

    def _standing_q(self) -> FloatArray:
        """Before anyone was seen: the rest pose 3 m in front of the camera, on the floor."""
        q = self.character.neutral_q()
        ahead = self.T_world_camera[:3, 3] + 3.0 * self.T_world_camera[:3, 2]
        q[:2] = ahead[:2]
        return q

    def _relative_targets(self, keypoints: Keypoints, mapping: _Mapping, weights: FloatArray) -> FloatArray:
        """Root-relative world-frame targets (P, 3), rescaled to the character's bone lengths."""
        positions = keypoints.positions[mapping.keypoint_indices]
        relative = positions - positions[mapping.root_indices].mean(axis=0)
        a, b = mapping.bones[:, 0], mapping.bones[:, 1]
        seen = (weights[a] > 0.0) & (weights[b] > 0.0)
        measured = np.linalg.norm(relative[a[seen]] - relative[b[seen]], axis=1).sum()
        scale = mapping.bone_lengths[seen].sum() / measured if measured > 1e-6 else 1.0
        return scale * relative @ self.R_wc.T

    def _initial_q(
        self, relative: FloatArray, pixels: FloatArray, weights: FloatArray, mapping: _Mapping
    ) -> FloatArray:
        """A cold start: root orientation from the 3D hips and trunk, position from the 2D."""
        points = {p: i for i, p in enumerate(mapping.points)}
        q = self.character.neutral_q()
        left = (
            relative[points["l_hip"]] - relative[points["r_hip"]]
            if {"l_hip", "r_hip"} <= points.keys()
            else None
        )
        upper = [
            points[p] for p in ("neck", "l_shoulder", "r_shoulder") if p in points and weights[points[p]] > 0
        ]
        if left is not None and upper:
            up = relative[upper].mean(axis=0)
            up /= np.linalg.norm(up)
            left = left - (left @ up) * up
            left /= np.linalg.norm(left)
            q[3:6] = Rotation.from_matrix(np.column_stack((np.cross(left, up), left, up))).as_euler("ZYX")
            if self._q_fit is not None:  # keep the yaw continuous across a restart
                q[3] += 2.0 * np.pi * np.round((self._q_fit[3] - q[3]) / (2.0 * np.pi))
        q[:3] = self._aligned_root(relative, pixels, weights)
        return q

    def _aligned_root(self, relative: FloatArray, pixels: FloatArray, weights: FloatArray) -> FloatArray:
        """World root placing the detection's own 3D (root-relative, world axes) over its 2D.

        With ``(X, Y, Z)`` a point relative to the root in camera axes and ``t`` the root in the
        camera frame, ``u (Z + t_z) = X + t_x`` (normalised image coordinates) is linear in t.
        """
        rel_cam = relative @ self.R_wc
        k = self.intrinsics
        uv = (pixels - [k.cx, k.cy]) / [k.fx, k.fy]
        w = np.repeat(weights, 2)
        A = np.zeros((2 * len(uv), 3))
        A[0::2, 0], A[1::2, 1] = 1.0, 1.0
        A[:, 2] = -uv.ravel()
        b = (uv * rel_cam[:, 2:3] - rel_cam[:, :2]).ravel()
        t_cam, *_ = np.linalg.lstsq(A * w[:, None], b * w, rcond=None)
        if t_cam[2] < 0.3:  # degenerate 2D: fall back to 3 m ahead
            t_cam = np.array([0.0, 0.0, 3.0])
        return self.R_wc @ t_cam + self.T_world_camera[:3, 3]


def interpolate_invalid(poses: list[KinematicPose]) -> list[KinematicPose]:
    """Offline: held poses of flagged frames replaced by linear interpolation between the
    nearest valid frames (still flagged); frames before the first or after the last valid
    one keep the nearest valid pose."""
    times = np.array([p.t for p in poses])
    valid = np.array([p.valid for p in poses])
    if not valid.any() or valid.all():
        return list(poses)
    qs = np.array([p.q for p in poses])
    filled = np.column_stack([np.interp(times, times[valid], qs[valid, k]) for k in range(qs.shape[1])])
    return [
        p if p.valid else KinematicPose(p.t, filled[i], p.keypoints_2d, p.confidence, False)
        for i, p in enumerate(poses)
    ]
