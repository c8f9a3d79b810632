"""Stage III: physics-based pose optimisation (paper Sec. 3 and 4.3).

Per input frame, ``PhysicsOptimiser.process`` runs:

1. pose correction: while the subject is stationary and the centre of gravity projects
   outside the base of support, the kinematic pose is turned about the horizontal axis that
   brings it back (accumulating steps of theta/10, theta the spine's tilt), then its knees and
   hips are straightened the same way;
2. ``n`` times (``n * step = 1 / fps``; 4 x 0.01 s at 25 fps):
   (a) PD desired accelerations (Eq. 5) towards the kinematic pose, sampled at the step's time
       on the line between the previous and the current input frame (causal: no future frame,
       so the output does not lag);
   (b) contact states (Eq. 6): the Stage II flag and a height under psi, or the contact sphere
       touching the floor, or about to within the step (also once the step's accelerations
       are known: a point they would drive into the floor joins the contacts and the step is
       solved again);
   (c) ground reaction forces (Eq. 7): least squares on the root rows of the equation of
       motion, one force per contact point inside its linearised friction cone (piqp), fitted
       to a low-passed demand with softer root position gains (see ``PhysicsConfig``);
   (d) the QP of Eq. 10 over qddot, with tau = M qddot + c - J^T lambda eliminated:
       ``|qddot - qddot_des|^2 + tau^T W tau`` (the ankles' pitch rows of the first term
       weighed less: the foot is light) under the contact velocity constraints on the
       next step's velocity (normal >= 0, or positive to lift a point out of the floor;
       |tangential| <= sigma). Without contact it is solved in closed form; with contacts it
       is condensed onto the constraint rows (Cholesky of the 43 x 43 Hessian, then a box QP
       of at most 12 variables in piqp);
   (e) semi-implicit Euler (Eq. 1).

Frames that Stage I marks invalid (no person; pose held) are replaced by a prediction at the
smoothed input velocity, so the body does not stop and then jump (a one-frame velocity
extrapolates Stage I's jitter: measured 0.16 m errors after three dropped frames); while no
foot is flagged, the root's reference is the simulated root's ballistic path instead (the
smoothed velocity lags: a jump's apex overshot by 43 mm).

A flagged contact point is held (|tangential velocity| <= sigma) from its second flagged
frame on, only near its kinematic position (or, when the camera is known, near the line of
sight through it, within an angle: a shift in depth does not show in the image, one across
it does), and slides within that bound towards an anchor, the median of its recent kinematic
positions since it was planted; points that only graze the floor are kept out of it but not held.

Measured on the development machine (2 shared cores): the condensed solve costs about 55 us
where a dense 43-variable piqp solve costs 115 us; a frame (4 steps) 1.1-1.8 ms.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import piqp
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrf, dpotrs
from scipy.spatial.transform import Rotation

from .arrays import FloatArray
from .character import Character
from .errors import ConfigError, SolverError
from .records import CONTACT_NAMES, N_Q, ContactState, KinematicPose, PhysicsPose

logger = logging.getLogger(__name__)

GRAVITY = 9.81
_N_CONTACTS = len(CONTACT_NAMES)


@dataclass(frozen=True, slots=True)
class PhysicsConfig:
    """Stage III settings; the defaults are the paper's where it gives them (Sec. 4.1). What was
    tried for the others, on which clips, with what result: docs/physics-tuning.md."""

    joint_kp: float = 300.0  # PD gains of the 37 joint angles, 1/s^2 and 1/s
    joint_kd: float = 20.0
    root_angular_kp: float = 340.0  # root orientation
    root_angular_kd: float = 30.0
    root_linear_kp: float = 1000.0  # root position
    root_linear_kd: float = 80.0
    friction: float = 0.8  # mu; the pyramid's half-width is mu / sqrt(2) (inner approximation)
    contact_height: float = 0.1  # psi, m: a flagged contact point counts only below this height
    # sigma, m/s: sliding allowed to a held contact point (not in the paper): lower stills the
    # feet, higher lets a landed foot leave Stage I's noise without bending the leg.
    tangential_speed: float = 0.12
    # A planted point's anchor is the median of its kinematic positions over the plant's last
    # anchor_frames frames; it slides towards it at anchor_gain * distance (1/s), within sigma,
    # so that a foot does not stay where noise landed it.
    anchor_frames: int = 10
    anchor_gain: float = 3.0
    # Frames after its first flagged frame before a point is held to sigma (it bears load at
    # once): Stage II's flag can come before the foot stops, and a dead stop leaves the leg behind.
    hold_delay: int = 1
    # m, horizontal: a flagged point farther than this from its kinematic position is not held
    # (a wrong flag: a spin on the ball of the foot; holding it twists the leg apart).
    release_distance: float = 0.12
    # rad: given the camera's position, a flagged point is held while within this angle of the
    # line of sight through Stage I's point, however far along it, since a monocular Stage I
    # errs along its lines of sight and a point moved along one keeps its place in the image.
    sight_angle: float = 0.04
    # Given the camera's position, a planted foot sinking into the floor is lifted by moving the
    # whole body by the likeliest offset of Stage I's root: Stage I's root errs along its line of
    # sight with this standard deviation, a share of the distance (monocular depth follows the
    # detection's size), and across it by floor_height_error m (the floor's height and tilt, the
    # image). A floor conflict then moves the body in depth, where the camera cannot see it, not
    # off its image; seen along a grazing line of sight it stays mostly vertical. 0 (the default):
    # vertical only, since 0.05 helped the real lab take but cost held-out bench clips up to 1.32
    # of their MPJPE (docs/physics-tuning.md).
    sight_depth_error: float = 0.0
    floor_height_error: float = 0.03
    # s: the offset follows each frame's conflict with this time constant; conflicts are judged
    # against their running mean over floor_conflict_time s, beyond sight_conflict_band m.
    sight_correction_time: float = 0.1
    floor_conflict_time: float = 2.0
    sight_conflict_band: float = 0.03
    # s: given the camera's position, the reference body follows its held points along its
    # root's line of sight with this time constant: a planted foot stays where its anchor says,
    # so Stage I's depth noise (its body sliding along its lines of sight) is Stage I's error,
    # not motion, and following it would stretch and fold the legs between the held feet and
    # the tracked root. 0: off (docs/physics-tuning.md: 0.1 against off on the bench's
    # validation split, simulated footage and the lab take).
    planted_depth_time: float = 0.1
    step: float = 0.01  # phi at 25 fps, s; at other rates n = round(1 / (fps * step)) steps of 1 / (fps * n)
    # Eq. 5's feed-forward qddot_kin: this gain times the change of the input velocity,
    # exponentially smoothed with each frame weighing velocity_smoothing (the raw causal
    # second difference is a frame late and the noisiest term).
    kinematic_acceleration_gain: float = 0.5
    velocity_smoothing: float = 0.7
    acceleration_weight: float = 1.0  # weight of |qddot - qddot_des|^2
    # The ankles' dorsiflexion rows of that term weigh this share: a light foot landing
    # toe-first must pitch flat within a step instead of the QP lifting the whole body.
    ankle_acceleration_share: float = 0.07
    # Eq. 10's weights (the paper gives none), per unit of |qddot - qddot_des|^2 in
    # (rad/s^2 per N m)^2: the joint torques and the residual root wrench, whose horizontal
    # force is dearer (Stage I's depth jitter goes to momentum and the feet) and vertical force
    # cheaper (a runner's landing and take-off follow the input).
    joint_torque_weight: float = 1e-4
    root_horizontal_force_weight: float = 7e-4
    root_vertical_force_weight: float = 2.2e-4
    root_torque_weight: float = 3.5e-4
    force_regularisation: float = 1e-4  # ridge on |lambda|^2 in Eq. 7 (spreads load over the points)
    # Eq. 7's horizontal force and torque rows weigh these shares of the vertical force row's 1:
    # met fully, the friction pyramid inflates normal forces and the fit leans on one foot.
    grf_horizontal_weight: float = 0.3
    grf_torque_weight: float = 0.3
    # Eq. 7 fits forces to a softer root demand than the motion tracks (these gains, 1/s^2 and
    # 1/s, low-passed over force_smoothing_time s; 0: each step's demand as it is), so that root
    # height noise and catches do not become body weights of force; the residual carries the rest.
    force_root_linear_kp: float = 100.0
    force_root_linear_kd: float = 20.0
    force_smoothing_time: float = 0.02
    penetration_recovery: float = 1.0  # share of a point's depth below the floor undone per step
    # m the base of support reaches beyond the contact points (they lie on the feet's centre
    # line and soles are wider; on one foot the base is otherwise a line).
    support_margin: float = 0.08
    correction_rate: float = 0.1  # each correction step adds this share of the remaining angle
    upright_tolerance_deg: float = 3.0  # below this spine tilt, knees and hips are straightened instead
    max_root_deviation: float = 1.0  # m from the kinematic root: beyond it the state has diverged
    # m: a first pose at most this far into the floor starts on it (Stage I's cold start is off
    # by centimetres: 0.10 m on the lab take's cam02); deeper, the floor is wrong, not the pose.
    max_start_depth: float = 0.25

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ConfigError(f"physics setting {name} must be a finite non-negative number, got {value}")
        for name in (
            "step",
            "acceleration_weight",
            "max_root_deviation",
            "velocity_smoothing",
            "anchor_frames",
            "ankle_acceleration_share",
            "floor_height_error",
            "sight_correction_time",
            "floor_conflict_time",
        ):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"physics setting {name} must be positive, got {getattr(self, name)}")
        shares = ("correction_rate", "penetration_recovery", "velocity_smoothing")
        if any(getattr(self, name) > 1.0 for name in shares):
            raise ConfigError(f"{', '.join(shares)} must lie in [0, 1]")


@dataclass(slots=True)
class PhysicsReport:
    """What happened over a run: frames, frames whose pose was corrected, fallbacks by reason."""

    frames: int = 0
    corrected_frames: int = 0
    fallbacks: Counter[str] = field(default_factory=Counter)

    @property
    def fallback_frames(self) -> int:
        return sum(self.fallbacks.values())


class _BoxQP:
    """piqp solvers for ``min 1/2 x^T P x + c^T x`` over boxes, one per size, reused (warm)."""

    def __init__(self) -> None:
        self._solvers: dict[int, piqp.DenseSolver] = {}

    def solve(
        self, P: FloatArray, c: FloatArray, lower: FloatArray, upper: FloatArray, G: FloatArray | None = None
    ) -> FloatArray | None:
        """The minimiser, or None when piqp does not report it solved. ``G x <= 0`` if given."""
        n = c.shape[0]
        solver = self._solvers.get(n)
        if solver is None:
            solver = self._solvers[n] = _setup_solver(P, c, lower, upper, G)
        else:
            solver.update(P=P, c=c, x_l=lower, x_u=upper)
        if solver.solve() == piqp.PIQP_SOLVED:
            return solver.result.x
        # These problems are always feasible (a box, a cone through 0), yet with Eq. 10's
        # ill-conditioned P (condition 4e6: a foot's two points share a body) piqp's Ruiz
        # scaling can report a box infeasible (measured: 1 frame in 49_02 with sigma 0.12);
        # unscaled, the same problem solves, and agrees with scipy's BVLS.
        unscaled = _setup_solver(P, c, lower, upper, G, preconditioner_iter=0)
        return unscaled.result.x if unscaled.solve() == piqp.PIQP_SOLVED else None


def _setup_solver(
    P: FloatArray, c: FloatArray, lower: FloatArray, upper: FloatArray, G: FloatArray | None, **settings: int
) -> piqp.DenseSolver:
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    for name, value in settings.items():
        setattr(solver.settings, name, value)
    h_u = None if G is None else np.zeros(G.shape[0])
    solver.setup(P, c, None, None, G, None, h_u, lower, upper)
    return solver


def _friction_pyramid(n_points: int, mu_bar: float) -> FloatArray:
    """Rows G with ``G lambda <= 0`` iff every 3D force lies in its pyramid (floor normal +z)."""
    G = np.zeros((4 * n_points, 3 * n_points), order="F")
    block = np.array([[1.0, 0.0, -mu_bar], [-1.0, 0.0, -mu_bar], [0.0, 1.0, -mu_bar], [0.0, -1.0, -mu_bar]])
    for j in range(n_points):
        G[4 * j : 4 * j + 4, 3 * j : 3 * j + 3] = block
    return G


def _offset_outside(point: FloatArray, vertices: FloatArray) -> FloatArray:
    """2D vector to a point from the nearest point of the convex hull of a few 2D vertices; 0 inside."""
    hull = _convex_hull(vertices)
    if len(hull) >= 3 and all(
        (b[0] - a[0]) * (point[1] - a[1]) - (b[1] - a[1]) * (point[0] - a[0]) >= 0.0
        for a, b in zip(hull, np.roll(hull, -1, axis=0))
    ):
        return np.zeros(2)
    if len(hull) == 1:
        return point - hull[0]
    best = point - hull[0]
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        ab = b - a
        s = np.clip(np.dot(point - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
        offset = point - (a + s * ab)
        if np.dot(offset, offset) < np.dot(best, best):
            best = offset
    return best


def _convex_hull(points: FloatArray) -> FloatArray:
    """Counter-clockwise convex hull of 2D points (monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) <= 2:
        return np.array(pts)

    def half(sequence: list[tuple[float, float]]) -> list[tuple[float, float]]:
        chain: list[tuple[float, float]] = []
        for p in sequence:
            while (
                len(chain) >= 2
                and (
                    (chain[-1][0] - chain[-2][0]) * (p[1] - chain[-2][1])
                    - (chain[-1][1] - chain[-2][1]) * (p[0] - chain[-2][0])
                )
                <= 0.0
            ):
                chain.pop()
            chain.append(p)
        return chain

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


class PhysicsOptimiser:
    """Stage III as a stage: ``process(pose, contacts) -> PhysicsPose`` per frame, ``reset()``.

    The instance owns its state (the simulated ``q``, ``qdot``, the previous kinematic input
    and the correction accumulators) and uses the character's Pinocchio model and data
    directly; give each thread its own character and optimiser. ``camera_position`` (3,) is
    the camera's centre in the world, when known: along its lines of sight Stage I is least
    sure (``PhysicsConfig.sight_angle``).
    """

    def __init__(
        self,
        character: Character,
        fps: float,
        config: PhysicsConfig | None = None,
        camera_position: FloatArray | None = None,
    ) -> None:
        if not (np.isfinite(fps) and fps > 0.0):
            raise ConfigError(f"frame rate must be positive, got {fps}")
        self.character = character
        self.config = config if config is not None else PhysicsConfig()
        cfg = self.config
        self.fps = float(fps)
        self.n_steps = max(1, round(1.0 / (self.fps * cfg.step)))
        self.dt = 1.0 / (self.fps * self.n_steps)
        self.body_weight = character.mass * GRAVITY
        self._model, self._data = character.model, character.data
        self._contact_ids = character.point_frame_ids(CONTACT_NAMES)
        self._radius = character.contact_radius
        self._kp = np.full(N_Q, cfg.joint_kp)
        self._kd = np.full(N_Q, cfg.joint_kd)
        self._kp[:3], self._kd[:3] = cfg.root_linear_kp, cfg.root_linear_kd
        self._kp[3:6], self._kd[3:6] = cfg.root_angular_kp, cfg.root_angular_kd
        self._tau_weight = np.full(N_Q, cfg.joint_torque_weight / cfg.acceleration_weight)
        self._tau_weight[:2] = cfg.root_horizontal_force_weight / cfg.acceleration_weight
        self._tau_weight[2] = cfg.root_vertical_force_weight / cfg.acceleration_weight
        self._tau_weight[3:6] = cfg.root_torque_weight / cfg.acceleration_weight
        self._root_row_weights = np.array(
            [cfg.grf_horizontal_weight, cfg.grf_horizontal_weight, 1.0, *(3 * [cfg.grf_torque_weight])]
        )
        self._demand_rate = self.dt / (cfg.force_smoothing_time + self.dt)
        self._mu_bar = cfg.friction / np.sqrt(2.0)
        self._pyramids = {k: _friction_pyramid(k, self._mu_bar) for k in range(1, _N_CONTACTS + 1)}
        self._grf_qp = _BoxQP()
        self._contact_qp = _BoxQP()
        self._lower_triangle = np.tril_indices(N_Q, -1)
        self._acceleration_weight = np.ones(N_Q)
        self._acceleration_weight[[character.dof_index(f"{s}_ankle_dorsiflexion") for s in "lr"]] = (
            cfg.ankle_acceleration_share
        )
        self._zero = np.zeros(N_Q)
        self._neck, self._pelvis = character.point_frame_ids(("neck", "pelvis"))
        self._knees = [character.dof_index(f"{s}_knee_flexion") for s in "lr"]
        self._hips = [character.dof_index(f"{s}_hip_flexion") for s in "lr"]
        self._logged: set[str] = set()
        self._camera = (
            None if camera_position is None else np.asarray(camera_position, dtype=np.float64).copy()
        )
        self.report = PhysicsReport()
        self.reset()

    def reset(self) -> None:
        """Forget the motion so far (a new clip or a lost track)."""
        self._q: FloatArray | None = None
        self._qdot = np.zeros(N_Q)
        self._q_kin_prev = np.zeros(N_Q)  # the previous frame's kinematic pose, corrected
        self._q_raw_prev = np.zeros(N_Q)  # and as Stage I gave it (or as predicted)
        self._qdot_kin_prev = np.zeros(N_Q)  # its velocity and acceleration (as fed forward)
        self._qddot_kin_prev = np.zeros(N_Q)
        self._qdot_kin_smooth = np.zeros(N_Q)
        self._tilt = np.zeros(3)  # accumulated upright correction, rotation vector (rad)
        self._straighten = np.zeros(4)  # accumulated knee (l, r) and hip (l, r) straightening, rad
        self._anchor = np.zeros((_N_CONTACTS, 2))  # planted points' horizontal targets, m
        self._recent = np.zeros(
            (self.config.anchor_frames, _N_CONTACTS, 2)
        )  # the points' last kinematic positions
        self._planted_frames = np.zeros(_N_CONTACTS)  # frames each point has been flagged, 0 if not
        self._demand: FloatArray | None = None  # Eq. 7's low-passed root wrench demand, N and N m
        self._sight_rise = 0.0  # m, how far the root's offset along its line of sight lifts planted feet
        self._floor_conflict: float | None = None  # m, planted points under the floor, running mean
        self._planted_shift = 0.0  # m, the reference body's offset along its root's line of sight
        self.report = PhysicsReport()

    # -- per frame ------------------------------------------------------------------------------

    def process(
        self, pose: KinematicPose, contacts: ContactState, rates: tuple[FloatArray, FloatArray] | None = None
    ) -> PhysicsPose:
        """The physically plausible pose for one frame of Stage I and Stage II results.

        ``rates``: the velocity and acceleration (43,) of ``pose.q`` when they are known, as
        for a smoothed recorded input (``physcap.lookahead``): then the PD tracks them with the
        acceleration fed forward in full, instead of the rates estimated from the frames so far.
        """
        self.report.frames += 1
        q_kin = np.array(pose.q)
        first = self._q is None
        if not first and not pose.valid:
            # Stage I had no person (its pose is held or guessed): predict at the smoothed velocity,
            # from the uncorrected pose (the correction is applied once, below, not compounded).
            q_kin = self._q_raw_prev + self._qdot_kin_smooth / self.fps
            if not contacts.contacts.any():
                # Airborne: the root's reference is the simulated root's ballistic path.
                dt = 1.0 / self.fps
                q_kin[:3] = self._q[:3] + dt * self._qdot[:3]
                q_kin[2] -= 0.5 * GRAVITY * dt * dt
        elif not first:  # the PD acts on Euler angles: compare like with like
            q_kin[3:6] = nearest_euler(q_kin[3:6], self._q[3:6])
        other_branch = (
            abs(_wrap(q_kin[4] - pose.q[4])) > 1e-6
        )  # (y + pi, pi - p, r + pi): the pitch runs backwards
        self._q_raw_prev = q_kin
        q_kin = self._on_floor(self._correct_pose(q_kin, contacts), contacts.contacts)
        if first:  # the state starts at the first pose; its velocity is known one frame later
            self._q, self._q_kin_prev = self._out_of_floor(q_kin), q_kin.copy()
        held, kinematic_points = self._update_anchors(q_kin, contacts.contacts)
        q_kin = self._follow_planted_depth(q_kin, held, kinematic_points)
        given = rates is not None and pose.valid
        if given:
            qdot_kin, qddot_kin = (np.array(rate) for rate in rates)
            if other_branch:
                qdot_kin[4], qddot_kin[4] = -qdot_kin[4], -qddot_kin[4]
            self._qdot_kin_smooth = qdot_kin.copy()  # what predicts the frames Stage I drops
        else:
            qdot_kin = (q_kin - self._q_kin_prev) * self.fps
            if self.report.frames == 2:
                self._qdot = qdot_kin.copy()
                self._qdot_kin_prev = qdot_kin
                self._qdot_kin_smooth = qdot_kin.copy()
            smooth = self._qdot_kin_smooth + self.config.velocity_smoothing * (
                qdot_kin - self._qdot_kin_smooth
            )
            qddot_kin = self.config.kinematic_acceleration_gain * (
                (smooth - self._qdot_kin_smooth) * self.fps
            )
            self._qdot_kin_smooth = smooth
        if first and given:
            # The state is this frame's pose and velocity: nothing to simulate yet. Semi-implicit
            # Euler's velocities lie half a step before its positions (q += dt * qdot after qdot
            # += dt * qddot), hence the velocity half a step back.
            self._qdot = qdot_kin - 0.5 * self.dt * qddot_kin
            self._q_kin_prev, self._qdot_kin_prev, self._qddot_kin_prev = q_kin, qdot_kin, qddot_kin
            return PhysicsPose(
                pose.t,
                self._q.copy(),
                qdot_kin,
                np.zeros(_N_CONTACTS, bool),
                np.zeros((_N_CONTACTS, 3)),
                np.zeros(6),
                "ok",
            )
        velocities, accelerations = self._step_targets(qdot_kin, qddot_kin, given)
        try:
            result = self._simulate(q_kin, velocities, accelerations, held)
        except SolverError as error:
            result = self._fall_back(q_kin, qdot_kin, str(error), pose.t)
        self._q_kin_prev, self._qdot_kin_prev, self._qddot_kin_prev = q_kin, qdot_kin, qddot_kin
        q, qdot, used, forces, wrench, status = result
        return PhysicsPose(pose.t, q, qdot, used, forces, wrench, status)

    def _step_targets(
        self, qdot_kin: FloatArray, qddot_kin: FloatArray, given: bool
    ) -> tuple[FloatArray, FloatArray]:
        """Each step's velocity target and acceleration fed forward, (n, 43) each. Given rates
        are this frame's, the last frame's are known too: each step's targets at its own time,
        the velocity half a step back (semi-implicit Euler's velocities lie half a step before
        its positions), so a smooth reference is tracked without lag. Estimated ones are the
        interval's mean velocity and the smoothed velocity's change, the same for every step."""
        if not given:
            return np.tile(qdot_kin, (self.n_steps, 1)), np.tile(qddot_kin, (self.n_steps, 1))
        steps = np.arange(self.n_steps)[:, None] / self.n_steps
        velocities = self._qdot_kin_prev + (steps - 0.5 / self.n_steps) * (qdot_kin - self._qdot_kin_prev)
        return velocities, self._qddot_kin_prev + steps * (qddot_kin - self._qddot_kin_prev)

    def _update_anchors(
        self, q_kin: FloatArray, flags: NDArray[np.bool_]
    ) -> tuple[NDArray[np.bool_], FloatArray]:
        """The points held this frame (flagged, and near their kinematic position or its line of
        sight), with the kinematic contact frames' positions (4, 3); their anchors."""
        model, data = self._model, self._data
        pin.framesForwardKinematics(model, data, self._q)
        simulated = np.array([data.oMf[i].translation for i in self._contact_ids])
        pin.framesForwardKinematics(model, data, q_kin)
        kinematic = np.array([data.oMf[i].translation for i in self._contact_ids])
        held = flags & self._within_release(simulated, kinematic)
        self._planted_frames = np.where(held, self._planted_frames + 1.0, 0.0)
        frames = self._recent.shape[0]
        self._recent[self.report.frames % frames] = kinematic[:, :2]
        for point in np.flatnonzero(held):
            count = int(min(self._planted_frames[point], frames))
            rows = (self.report.frames - np.arange(count)) % frames
            self._anchor[point] = np.median(self._recent[rows, point], axis=0)
        return held, kinematic

    def _within_release(self, simulated: FloatArray, kinematic: FloatArray) -> NDArray[np.bool_]:
        """Whether each simulated point (4, 3) is close enough to its kinematic one (4, 3) to hold it:
        horizontally, or with the camera known, across the kinematic point's line of sight."""
        cfg = self.config
        near = np.linalg.norm(simulated[:, :2] - kinematic[:, :2], axis=1) < cfg.release_distance
        # Stage I's first frames converge (its depth starts unsure): anchors laid from them are
        # not trusted along the line of sight until the anchor window has filled. Measured: a
        # jump of the bench whose input's feet start 0.13 m off (16_01) was held where it
        # started from its 6th frame on (MPJPE 1.006 of the input's; 0.9995 with the wait).
        if self._camera is None or self.report.frames <= cfg.anchor_frames:
            return near
        sight = kinematic - self._camera
        distance = np.linalg.norm(sight, axis=1)
        sight /= distance[:, None]
        return np.linalg.norm(np.cross(simulated - self._camera, sight), axis=1) < cfg.sight_angle * distance

    def _out_of_floor(self, q: FloatArray) -> FloatArray:
        """``q`` raised until no contact point is under the floor, when it is in it by at most
        ``max_start_depth``: a state started in the floor would leave it at the contact
        constraint's speed (its whole depth in one step) and fly. Deeper, the floor is what is
        wrong (a step down the support has not followed yet), and the state starts as it is."""
        depth = -float(self.character.contact_points(q)[:, 2].min())
        lifted = q.copy()
        if 0.0 < depth <= self.config.max_start_depth:
            lifted[2] += depth
        return lifted

    def _fall_back(self, q_kin: FloatArray, qdot_kin: FloatArray, reason: str, t: float) -> tuple:
        """Use the kinematic pose for this frame: log the first time per reason, count it."""
        self.report.fallbacks[reason] += 1
        if reason not in self._logged:
            self._logged.add(reason)
            logger.warning(
                "physics fell back to the kinematic pose at t=%.3fs: %s "
                "(further occurrences are counted in the report)",
                t,
                reason,
            )
        self._q, self._qdot = q_kin.copy(), qdot_kin.copy()
        return (
            q_kin,
            qdot_kin,
            np.zeros(_N_CONTACTS, bool),
            np.zeros((_N_CONTACTS, 3)),
            np.zeros(6),
            f"fallback: {reason}",
        )

    def _simulate(
        self, q_kin: FloatArray, velocities: FloatArray, accelerations: FloatArray, flags: NDArray[np.bool_]
    ) -> tuple:
        """Steps (a)-(e) ``n`` times from the current state towards the line from the last
        frame's kinematic pose to ``q_kin``, each step with its velocity target and its
        acceleration fed forward (``velocities``, ``accelerations``: (n, 43)); raises
        SolverError on failure."""
        q, qdot = self._q.copy(), self._qdot.copy()
        q_from = self._q_kin_prev
        forces = np.zeros((_N_CONTACTS, 3))
        wrench = np.zeros(6)
        used = np.zeros(_N_CONTACTS, bool)
        cfg = self.config
        for i in range(self.n_steps):
            alpha = i / self.n_steps  # the reference at the step's start time, where q and qdot are
            q_ref = q_from + alpha * (q_kin - q_from)
            error, rate, feed_forward = q_ref - q, velocities[i] - qdot, accelerations[i]
            qddot_des = feed_forward + self._kp * error + self._kd * rate
            root_des = (
                feed_forward[:3] + cfg.force_root_linear_kp * error[:3] + cfg.force_root_linear_kd * rate[:3]
            )
            qddot, lam, tau, in_contact = self._step(q, qdot, qddot_des, root_des, flags)
            used |= in_contact
            qdot += self.dt * qddot
            q += self.dt * qdot
            forces += lam
            wrench += tau[:6]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))):
            raise SolverError("the simulated state is not finite")
        if np.linalg.norm(q[:3] - q_kin[:3]) > self.config.max_root_deviation:
            raise SolverError(
                f"the simulated root drifted over {self.config.max_root_deviation} m from the kinematic one"
            )
        self._q, self._qdot = q, qdot
        return q.copy(), qdot.copy(), used, forces / self.n_steps, wrench / self.n_steps, "ok"

    def dynamics(self, q: FloatArray, qdot: FloatArray) -> tuple[FloatArray, ...]:
        """The rigid-body terms a step needs, from Pinocchio: the contact points' Jacobians
        (4, 3, 43, linear, world-aligned), positions (4, 3) and velocity-product accelerations
        (4, 3), the mass matrix (CRBA: its upper triangle) and the bias forces (43,). Public so
        that the bench can time these calls alone against the whole step."""
        model, data = self._model, self._data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = np.array(
            [pin.getFrameJacobian(model, data, i, pin.LOCAL_WORLD_ALIGNED)[:3] for i in self._contact_ids]
        )
        points = np.array([data.oMf[i].translation for i in self._contact_ids])
        pin.forwardKinematics(model, data, q, qdot, self._zero)
        drift = np.array(
            [
                pin.getFrameClassicalAcceleration(model, data, i, pin.LOCAL_WORLD_ALIGNED).linear
                for i in self._contact_ids
            ]
        )
        return J, points, drift, pin.crba(model, data, q), pin.nonLinearEffects(model, data, q, qdot)

    def _step(
        self,
        q: FloatArray,
        qdot: FloatArray,
        qddot_des: FloatArray,
        root_des: FloatArray,
        flags: NDArray[np.bool_],
    ) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
        """One step: contacts, forces, the QP; returns qddot, lambda (4, 3), tau and the contacts."""
        cfg, dt = self.config, self.dt
        J, points, drift, M, c = self.dynamics(q, qdot)
        heights = points[:, 2] - self._radius
        velocity = J @ qdot  # (4, 3) contact point velocities
        # Height after the step if the accelerations were zero: the points' velocity-product
        # acceleration (dJ/dt qdot, ``drift``) matters when a leg swings fast (about 5 mm in running).
        coasting = heights + dt * velocity[:, 2] + 0.5 * dt * dt * drift[:, 2]
        touching = np.minimum(heights, coasting) <= 0.0
        planted = flags & (heights < cfg.contact_height)
        held_to_sigma = planted & (self._planted_frames > cfg.hold_delay)  # bears load either way
        in_contact = planted | touching
        M[self._lower_triangle] = M.T[self._lower_triangle]
        MW = M * self._tau_weight
        H = MW @ M
        H.flat[:: N_Q + 1] += self._acceleration_weight
        factor, info = dpotrf(H, lower=1, clean=0)  # LAPACK directly: scipy's wrappers cost more
        if info != 0:
            raise SolverError("the accelerations' Hessian is not positive definite")
        force_des = qddot_des.copy()
        force_des[:3] = root_des
        demand = M[:6] @ force_des + c[:6]
        if self._demand is None:
            self._demand = demand
        self._demand = self._demand + self._demand_rate * (demand - self._demand)
        while True:
            lam = np.zeros((_N_CONTACTS, 3))
            h = c.copy()  # tau = M qddot + h, h = c - J^T lambda
            k = int(np.count_nonzero(in_contact))
            if k:
                Jc = J[in_contact].reshape(3 * k, N_Q)
                lam[in_contact] = self._ground_forces(Jc, self._demand).reshape(k, 3)
                h -= Jc.T @ lam[in_contact].ravel()
            qddot = dpotrs(factor, self._acceleration_weight * qddot_des - MW @ h, lower=1)[0]
            if k:
                qddot = self._constrain_contacts(
                    factor,
                    qddot,
                    Jc,
                    velocity[in_contact],
                    heights[in_contact],
                    drift[in_contact],
                    held_to_sigma[in_contact],
                    self._anchor[in_contact] - points[in_contact, :2],
                )
            # A free point that these accelerations would drive into the floor is a contact too.
            landing = ~in_contact & (coasting + dt * dt * (J[:, 2] @ qddot) < 0.0)
            if not landing.any():
                break
            in_contact |= landing
        tau = M @ qddot + h
        return qddot, lam, tau, in_contact

    def _ground_forces(self, Jc: FloatArray, root_rows: FloatArray) -> FloatArray:
        """Eq. 7: forces (3k,) whose root wrench best matches ``M_1 qddot_des + c_1`` in their cones."""
        A = Jc[:, :6].T * self._root_row_weights[:, None]  # (6, 3k): J_1^T, rows weighted
        P = np.asfortranarray(A.T @ A + self.config.force_regularisation * np.eye(A.shape[1]))
        unbounded = np.full(A.shape[1], np.inf)
        b = root_rows * self._root_row_weights
        lam = self._grf_qp.solve(P, -(A.T @ b), -unbounded, unbounded, self._pyramids[A.shape[1] // 3])
        if lam is None:
            raise SolverError("the ground reaction force QP (Eq. 7) did not converge")
        return lam

    def _constrain_contacts(
        self,
        factor: FloatArray,
        qddot_free: FloatArray,
        Jc: FloatArray,
        velocity: FloatArray,
        heights: FloatArray,
        drift: FloatArray,
        planted: NDArray[np.bool_],
        to_anchor: FloatArray,
    ) -> FloatArray:
        """Eq. 10's contact constraints on the next step's velocity, condensed onto their rows.

        With A = Jc and Y = H^-1 A^T, S = A Y, every qddot = qddot_free + Y S^-1 (v - v_free)
        is optimal for given constraint values v = A qddot, at cost 1/2 (v - v_free)^T S^-1
        (v - v_free): the QP reduces to that box QP over v (at most 12 variables).
        """
        cfg, dt = self.config, self.dt
        k = heights.shape[0]
        lower_speed = np.empty((k, 3))
        upper_speed = np.empty((k, 3))
        # Only points Stage II flags are held to sigma: a swinging foot that grazes the floor
        # must not be dragged to a stop by it (measured: ankles left 0.3 m behind on a walk).
        # A planted point's box is [-sigma, sigma] shifted towards its anchor, and kept in it.
        sigma = cfg.tangential_speed
        towards = np.clip(cfg.anchor_gain * to_anchor, -sigma, sigma)
        lower_speed[:, :2] = np.where(planted[:, None], np.maximum(2.0 * towards - sigma, -sigma), -np.inf)
        upper_speed[:, :2] = np.where(planted[:, None], np.minimum(2.0 * towards + sigma, sigma), np.inf)
        # Above the floor: do not cross it within the step; below: come back up by a share of the depth.
        target = np.where(heights >= 0.0, 0.0, (1.0 - cfg.penetration_recovery) * heights)
        lower_speed[:, 2] = (target - heights) / dt
        upper_speed[:, 2] = np.inf
        # Bounds on the step's mean velocity, J (qdot + dt qddot) + dt/2 dJ/dt qdot, as bounds on J qddot.
        coasting = velocity + 0.5 * dt * drift
        lower = ((lower_speed - coasting) / dt).ravel()
        upper = ((upper_speed - coasting) / dt).ravel()
        v_free = Jc @ qddot_free
        if np.all(v_free >= lower) and np.all(v_free <= upper):
            return qddot_free
        Y = dpotrs(factor, Jc.T, lower=1)[0]
        S = Jc @ Y
        # A foot's heel and forefoot points lie on one rigid body, so their velocities along
        # the line joining them are equal and S is singular. The ridge makes that direction
        # costly rather than impossible; Y maps it to zero, so the solution is unchanged.
        S[np.diag_indices_from(S)] += 1e-6 * np.trace(S) / S.shape[0]
        P = np.linalg.inv(S)
        P = np.asfortranarray(0.5 * (P + P.T))
        v = self._contact_qp.solve(P, -(P @ v_free), lower, upper)
        if v is None:
            raise SolverError("the contact-constrained QP (Eq. 10) did not converge")
        return qddot_free + Y @ (P @ (v - v_free))

    # -- pose correction ------------------------------------------------------------------------

    def _on_floor(self, q_kin: FloatArray, flags: NDArray[np.bool_]) -> FloatArray:
        """``q_kin`` moved along its root's line of sight where a planted point sinks into the floor.

        A floor conflict that persists is the floor's error (its height or tilt): that part is
        left to the contacts. One that changes is Stage I's depth drifting along its line of
        sight, and lowers or raises the feet with it: the lowest planted point's depth under
        the floor beyond its running mean (over ``floor_conflict_time``) and beyond
        ``sight_conflict_band`` (Stage I's noise) is taken out by moving the whole body by the
        likeliest offset of its root that lifts the point by as much. Stage I's root errs along
        its line of sight with a standard deviation of ``sight_depth_error`` times the distance,
        across it ``floor_height_error``; with that covariance C, a lift r costs least with the
        offset d = r C e_z / C_zz. The lift follows at ``sight_correction_time`` and fades at
        that rate while no point is planted. Stage I's first frames converge and are left out
        (as in ``_within_release``).
        """
        cfg = self.config
        if self._camera is None or cfg.sight_depth_error == 0.0:
            return q_kin
        rate = min(1.0, 1.0 / (self.fps * cfg.sight_correction_time))
        target = 0.0
        if self.report.frames > cfg.anchor_frames:
            points = self.character.contact_points(q_kin)
            planted = flags & (points[:, 2] < cfg.contact_height)
            if planted.any():
                under = -float(points[planted, 2].min())
                if self._floor_conflict is None:
                    self._floor_conflict = under
                self._floor_conflict += min(1.0, 1.0 / (self.fps * cfg.floor_conflict_time)) * (
                    under - self._floor_conflict
                )
                target = max(0.0, under - self._floor_conflict - cfg.sight_conflict_band)
        self._sight_rise += rate * (target - self._sight_rise)
        if self._sight_rise < 1e-4:
            return q_kin
        sight = q_kin[:3] - self._camera
        distance = float(np.linalg.norm(sight))
        sight /= distance
        along, across = (cfg.sight_depth_error * distance) ** 2, cfg.floor_height_error**2
        covariance_z = (along - across) * sight[2] * sight
        covariance_z[2] += across
        q = q_kin.copy()
        q[:3] += self._sight_rise * covariance_z / covariance_z[2]
        return q

    def _follow_planted_depth(
        self, q_kin: FloatArray, held: NDArray[np.bool_], kinematic: FloatArray
    ) -> FloatArray:
        """``q_kin`` (its contact frames at ``kinematic``, (4, 3)) moved along its root's line of
        sight by as much as its held points lie off their anchors along it (least squares over
        the held points, horizontally: an anchor is horizontal), followed at
        ``planted_depth_time``; with no point held the offset fades at that rate. A shift along
        the line of sight keeps the body's place in the image."""
        cfg = self.config
        if self._camera is None or cfg.planted_depth_time == 0.0:
            return q_kin
        rate = min(1.0, 1.0 / (self.fps * cfg.planted_depth_time))
        sight = q_kin[:3] - self._camera
        sight /= np.linalg.norm(sight)
        target = 0.0
        if held.any():
            off_anchor = self._anchor[held] - kinematic[held, :2]
            target = float(
                np.sum(off_anchor @ sight[:2]) / (np.count_nonzero(held) * (sight[:2] @ sight[:2]))
            )
        self._planted_shift += rate * (target - self._planted_shift)
        q = q_kin.copy()
        q[:3] += self._planted_shift * sight
        return q

    def _correct_pose(self, q_kin: FloatArray, contacts: ContactState) -> FloatArray:
        """Step 1: turn a stationary, unbalanced pose upright, then straighten its legs.

        The criteria are checked on Stage I's own pose: once it is balanced, not stationary or
        has no foot on the floor (a hop), the accumulated correction fades out (a tenth per
        frame) instead of staying as an offset (measured on a one-leg balance, 49_18: knees
        and hips left 10-20 degrees straighter than the input for the rest of the clip, MPJPE
        1.24 of the input's). While the corrected pose is balanced, it is held, not increased.
        """
        cfg = self.config
        if contacts.stationary and self._unbalanced(q_kin, contacts.contacts):
            q = self._apply_correction(q_kin)
            if self._unbalanced(q, contacts.contacts):
                self._increase_correction(q, contacts.contacts)
        else:
            self._tilt *= 1.0 - cfg.correction_rate
            self._straighten *= 1.0 - cfg.correction_rate
        return self._apply_correction(q_kin) if np.any(self._tilt) or np.any(self._straighten) else q_kin

    def _unbalanced(self, q: FloatArray, flags: NDArray[np.bool_]) -> bool:
        """Whether a foot is on the floor and the CoM projects outside the support (by the margin)."""
        points, support, com = self._support(q, flags)
        return (
            bool(support.any())
            and float(np.linalg.norm(_offset_outside(com[:2], points[support, :2])))
            > self.config.support_margin
        )

    def _increase_correction(self, q: FloatArray, flags: NDArray[np.bool_]) -> None:
        """One correction step from the unbalanced pose ``q``: a tenth of its tilt, else of its bent legs.

        The tilt turns the body about the horizontal axis that moves its CoM back towards the
        base of support (the paper: "towards a posture for which CoG projects inside BoS"),
        by a tenth of the spine's angle to the vertical. Turning the spine itself upright
        moved the CoM sideways or further out where the lean and the imbalance differ (a
        one-leg balance, 49_18: the tilt grew to 4.3 degrees and was held, MPJPE 1.035 of the
        input's; turned towards the support: 0.916, e_smooth median 0.596 -> 0.584).
        """
        cfg = self.config
        self.report.corrected_frames += 1
        pin.framesForwardKinematics(self._model, self._data, q)
        spine = self._data.oMf[self._neck].translation - self._data.oMf[self._pelvis].translation
        theta = float(np.arctan2(np.linalg.norm(spine[:2]), spine[2]))
        points, support, com = self._support(q, flags)
        if np.degrees(theta) > cfg.upright_tolerance_deg:
            outside = _offset_outside(com[:2], points[support, :2])  # nonzero: q is unbalanced
            axis = np.array([outside[1], -outside[0], 0.0])  # outside x z: turns the CoM back
            self._tilt += cfg.correction_rate * theta * axis / np.linalg.norm(axis)
        else:
            standing = np.tile([support[:2].any(), support[2:].any()], 2)  # only legs that carry weight
            bent = np.maximum(q[self._knees + self._hips], 0.0)
            self._straighten += cfg.correction_rate * bent * standing

    def _support(
        self, q: FloatArray, flags: NDArray[np.bool_]
    ) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
        """Contact points (4, 3), which of them form the base of support, and the CoM."""
        com = pin.centerOfMass(self._model, self._data, q, False).copy()
        pin.updateFramePlacements(self._model, self._data)
        points = np.array([self._data.oMf[i].translation for i in self._contact_ids])
        points[:, 2] -= self._radius
        support = (flags & (points[:, 2] < self.config.contact_height)) | (points[:, 2] <= 0.0)
        return points, support, com

    def _apply_correction(self, q_kin: FloatArray) -> FloatArray:
        """``q_kin`` turned about its root by the accumulated tilt, knees and hips straightened."""
        q = q_kin.copy()
        legs = self._knees + self._hips
        q[legs] -= np.minimum(self._straighten, np.maximum(q[legs], 0.0))
        if np.any(self._tilt):
            turned = (Rotation.from_rotvec(self._tilt) * Rotation.from_euler("ZYX", q[3:6])).as_euler("ZYX")
            q[3:6] = nearest_euler(turned, q_kin[3:6])
        return q


def _wrap(angles: FloatArray) -> FloatArray:
    """Angles mapped to [-pi, pi)."""
    return (angles + np.pi) % (2.0 * np.pi) - np.pi


def nearest_euler(angles: FloatArray, reference: FloatArray) -> FloatArray:
    """The Z-Y-X Euler angles of the same rotation as ``angles`` nearest to ``reference``.

    Every rotation has two Euler triples, (y, p, r) and (y + pi, pi - p, r + pi), each up to
    turns of 2 pi. Stage I's root angles are unbounded and can sit on the other branch from
    the simulated root's (measured on a real video: pitch -168 and roll 182 degrees against
    -13 and 2 for nearly the same orientation), and a PD on their difference spins the body.
    """
    best = None
    for candidate in (angles, angles + np.array([np.pi, np.pi - 2.0 * angles[1], np.pi])):
        near = reference + _wrap(candidate - reference)
        if best is None or np.sum((near - reference) ** 2) < np.sum((best - reference) ** 2):
            best = near
    return best
