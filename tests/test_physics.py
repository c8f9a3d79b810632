"""Stage III step by step, on cases whose answers are known."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import piqp
import pytest
from scipy.optimize import lsq_linear

from physcap.character import Character
from physcap.errors import ConfigError
from physcap.physics import GRAVITY, PhysicsConfig, PhysicsOptimiser, _BoxQP, _offset_outside, nearest_euler
from physcap.records import ContactState, KinematicPose

ALL_CONTACT = ContactState(0.0, np.ones(5))  # four contacts and stationary
MOVING_CONTACT = ContactState(0.0, np.array([1.0, 1.0, 1.0, 1.0, 0.0]))


def pose(t: float, q: np.ndarray) -> KinematicPose:
    return KinematicPose(t, q, np.zeros((0, 2)), np.zeros(0))


def run(optimiser: PhysicsOptimiser, qs: list[np.ndarray], state: ContactState) -> list:
    return [optimiser.process(pose(f / optimiser.fps, q), state) for f, q in enumerate(qs)]


def spine_tilt_deg(character: Character, q: np.ndarray) -> float:
    points = dict(zip(character.point_names, character.point_positions(q)))
    spine = points["neck"] - points["pelvis"]
    return float(np.degrees(np.arctan2(np.linalg.norm(spine[:2]), spine[2])))


def on_floor(character: Character, q: np.ndarray) -> np.ndarray:
    """``q`` moved vertically so that its lowest contact point touches the floor."""
    q = q.copy()
    q[2] -= character.contact_points(q)[:, 2].min()
    return q


def test_steps_per_frame_keep_n_phi_equal_to_the_frame_time(character: Character) -> None:
    for fps, n in ((25.0, 4), (30.0, 3), (50.0, 2), (100.0, 1), (12.5, 8)):
        optimiser = PhysicsOptimiser(character, fps)
        assert optimiser.n_steps == n
        assert optimiser.n_steps * optimiser.dt == pytest.approx(1.0 / fps)
    assert PhysicsOptimiser(character, 25.0).dt == pytest.approx(0.01)


def test_bad_settings_are_refused(character: Character) -> None:
    with pytest.raises(ConfigError, match="joint_kp"):
        PhysicsConfig(joint_kp=-1.0)
    with pytest.raises(ConfigError, match="step"):
        PhysicsConfig(step=0.0)
    with pytest.raises(ConfigError, match="sight_angle"):
        PhysicsConfig(sight_angle=-0.1)
    with pytest.raises(ConfigError, match="floor_height_error must be positive"):
        PhysicsConfig(floor_height_error=0.0)
    with pytest.raises(ConfigError, match="frame rate"):
        PhysicsOptimiser(character, 0.0)


def test_balanced_standing_character_keeps_its_pose_on_its_weight(character: Character) -> None:
    q0 = character.neutral_q()
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, [q0] * 40, ALL_CONTACT)
    assert all(o.status == "ok" for o in out)
    assert np.abs(out[-1].q - q0).max() < 1e-3
    assert out[-1].contacts.all()
    assert out[-1].contact_forces[:, 2].sum() == pytest.approx(character.mass * GRAVITY, rel=0.02)
    assert np.abs(out[-1].residual_wrench[:3]).max() < 0.02 * character.mass * GRAVITY
    assert optimiser.report.corrected_frames == 0


def test_stationary_character_leaning_outside_its_support_is_turned_upright(character: Character) -> None:
    q_lean = character.neutral_q()
    q_lean[4] = np.radians(20.0)  # the whole body pitched forward about the root
    q_lean = on_floor(character, q_lean)
    assert spine_tilt_deg(character, q_lean) == pytest.approx(20.0, abs=0.5)
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, [q_lean] * 100, ALL_CONTACT)
    assert optimiser.report.corrected_frames > 0
    assert all(o.status == "ok" for o in out)
    tilts = [spine_tilt_deg(character, o.q) for o in out]
    # Turned back until balanced (the paper's stop rule), so by how much depends on the margin.
    assert tilts[0] > 15.0 and tilts[-1] < 0.7 * tilts[0]
    assert optimiser.report.corrected_frames < 10  # in steps of a tenth of the remaining angle
    com = character.center_of_mass(out[-1].q)
    feet = character.contact_points(out[-1].q)
    # The corrected target is balanced; the simulated feet, held by friction, follow it within 1 cm.
    assert np.linalg.norm(_offset_outside(com[:2], feet[:, :2])) <= optimiser.config.support_margin + 0.01


def test_non_stationary_leaning_character_is_left_leaning(character: Character) -> None:
    q_lean = character.neutral_q()
    q_lean[4] = np.radians(20.0)
    q_lean = on_floor(character, q_lean)
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, [q_lean] * 30, MOVING_CONTACT)
    assert optimiser.report.corrected_frames == 0
    assert spine_tilt_deg(character, out[-1].q) == pytest.approx(20.0, abs=2.0)


def test_contact_forces_lie_in_their_friction_cones(character: Character) -> None:
    rng = np.random.default_rng(7)
    q0 = character.neutral_q()
    qs = [q0 + np.r_[rng.normal(0.0, 0.01, 3), rng.normal(0.0, 0.03, 40)] for _ in range(60)]
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, qs, MOVING_CONTACT)
    mu_bar = optimiser.config.friction / np.sqrt(2.0)
    forces = np.array([o.contact_forces for o in out])
    assert (forces[..., 2] > 1.0).sum() > 40  # the cones were exercised
    slack = 1e-6 * character.mass * GRAVITY
    assert np.all(forces[..., 2] >= -slack)
    assert np.all(np.abs(forces[..., 0]) <= mu_bar * forces[..., 2] + slack)
    assert np.all(np.abs(forces[..., 1]) <= mu_bar * forces[..., 2] + slack)
    unused = ~np.array([o.contacts for o in out])
    assert np.all(forces[unused] == 0.0)


def test_foot_in_contact_slides_at_most_sigma_per_time(character: Character) -> None:
    q0 = character.neutral_q()
    fps = 25.0
    slide = [q0 + np.r_[0.012 * f, np.zeros(42)] for f in range(12)]  # the input glides at 0.3 m/s
    optimiser = PhysicsOptimiser(character, fps)
    out = run(optimiser, slide, MOVING_CONTACT)
    feet = np.array([character.contact_points(o.q) for o in out])
    in_contact = np.array([o.contacts for o in out])
    step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    both = in_contact[1:] & in_contact[:-1]
    sigma = optimiser.config.tangential_speed
    assert both.sum() > 30
    # n steps of at most sigma * phi each; the bound holds to first order in phi.
    assert step[both].max() <= 1.05 * optimiser.n_steps * sigma * optimiser.dt
    assert out[-1].q[0] > 0.05  # the body still followed (leaning), not held
    lag = np.linalg.norm(feet[-1, :, :2] - character.contact_points(slide[-1])[:, :2], axis=1)
    assert np.all(lag < optimiser.config.release_distance)


def test_foot_flagged_while_still_moving_is_held_from_its_next_frame(character: Character) -> None:
    # Stage II's flag often comes on a frame before the foot stops: the input glides at
    # 1 m/s unflagged, then is flagged and stops.
    q0 = character.neutral_q()
    glide = [q0 + np.r_[0.04 * min(f, 10), np.zeros(42)] for f in range(16)]
    states = [ContactState(f / 25.0, np.zeros(5)) for f in range(10)] + [MOVING_CONTACT] * 6
    steps = {}
    for delay in (0, 1):
        optimiser = PhysicsOptimiser(character, 25.0, PhysicsConfig(hold_delay=delay))
        out = [optimiser.process(pose(f / 25.0, q), s) for f, (q, s) in enumerate(zip(glide, states))]
        assert all(o.status == "ok" for o in out)
        feet = np.array([character.contact_points(o.q)[:, :2] for o in out])
        steps[delay] = np.linalg.norm(np.diff(feet, axis=0), axis=-1)  # steps[d][f - 1]: frame f's
        bound = 1.05 * optimiser.n_steps * optimiser.config.tangential_speed * optimiser.dt
    assert steps[0][9:].max() <= bound  # held from the flag on
    assert steps[1][9].max() > 2.0 * bound  # the first flagged frame slows the foot, not stops it
    assert steps[1][10:].max() <= bound


def test_box_qp_that_piqp_scales_into_infeasibility_is_solved_unscaled() -> None:
    # Eq. 10's condensed QP from a frame of the bench's 49_02 (condition number 4e6).
    problem = np.load(Path(__file__).parent / "data" / "ill_conditioned_box_qp.npz")
    P, c, lower, upper = (problem[k] for k in ("P", "c", "lower", "upper"))
    scaled = piqp.DenseSolver()
    scaled.settings.verbose = False
    scaled.setup(P, c, None, None, None, None, None, lower, upper)
    assert scaled.solve() == piqp.PIQP_PRIMAL_INFEASIBLE  # what piqp 0.6.4 reports
    x = _BoxQP().solve(P, c, lower, upper)
    L = np.linalg.cholesky(P)
    reference = lsq_linear(L.T, -np.linalg.solve(L, c), bounds=(lower, upper), method="bvls").x
    np.testing.assert_allclose(x, reference, atol=1e-4 * np.abs(reference).max())
    assert np.all(x >= lower - 1e-9) and np.all(x <= upper + 1e-9)


def test_nearest_euler_is_the_same_rotation_nearest_the_reference() -> None:
    from scipy.spatial.transform import Rotation

    angles = np.radians([-26.0, -528.0, 542.0])  # Stage I's unbounded angles from a real video
    reference = np.radians([-204.0, -13.0, 362.0])
    near = nearest_euler(angles, reference)
    same = Rotation.from_euler("ZYX", near).inv() * Rotation.from_euler("ZYX", angles)
    assert same.magnitude() < 1e-9
    assert np.abs(near - reference).max() < np.radians(30.0)


def test_input_on_the_other_euler_branch_is_followed_without_a_spin(character: Character) -> None:
    q0 = on_floor(character, character.neutral_q())
    flipped = q0.copy()
    flipped[3:6] += [np.pi, np.pi - 2.0 * q0[4], np.pi + 2.0 * np.pi]  # the same pose, other angles
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, [q0] * 5 + [flipped] * 10, MOVING_CONTACT)
    moved = max(np.abs(character.point_positions(o.q) - character.point_positions(q0)).max() for o in out)
    assert moved < 0.01
    assert all(o.status == "ok" for o in out)


def test_a_toe_first_landing_pitches_the_foot_flat_instead_of_lifting_the_body(character: Character) -> None:
    fps = 25.0
    q0 = character.neutral_q()
    ankles = [character.dof_index(f"{s}_ankle_dorsiflexion") for s in "lr"]
    q0[ankles] = np.radians(-25.0)  # toes down
    q0[2] -= character.contact_points(q0)[:, 2].min()
    times = np.arange(8) / fps
    falling = [q0 + np.r_[0.0, 0.0, 0.12 - 1.0 * t, np.zeros(40)] for t in times]  # 1 m/s, lands at frame 3
    optimiser = PhysicsOptimiser(character, fps)
    out = [optimiser.process(pose(t, q), ContactState(0.0, np.zeros(5))) for t, q in zip(times, falling)]
    assert all(o.qdot[2] < 0.0 for o in out)  # no bounce
    flattened = np.degrees(out[-1].q[ankles] - q0[ankles])
    assert np.all(flattened > 10.0)  # at the full acceleration weight the ankles moved 1.6 degrees
    assert all(o.status == "ok" for o in out)


def test_airborne_body_keeps_flying_through_dropped_frames(character: Character) -> None:
    fps, v0 = 25.0, 1.5
    q0 = character.neutral_q()
    q0[2] += 0.3
    times = np.arange(12) / fps
    truth = [q0 + np.r_[0.0, 0.0, v0 * t - 0.5 * GRAVITY * t * t, np.zeros(40)] for t in times]
    optimiser = PhysicsOptimiser(character, fps)
    airborne = ContactState(0.0, np.zeros(5))
    dropped = range(7, 10)  # Stage I loses the person near the apex; its last pose is held
    out = [
        optimiser.process(
            KinematicPose(
                t, truth[6] if f in dropped else q, np.zeros((0, 2)), np.zeros(0), valid=f not in dropped
            ),
            airborne,
        )
        for f, (t, q) in enumerate(zip(times, truth))
    ]
    error = [abs(out[f].q[2] - truth[f][2]) for f in dropped]
    held = abs(truth[6][2] - truth[9][2])
    assert held > 0.05
    assert max(error) < 0.2 * held  # the root followed its ballistic path, not the held pose


def test_flagged_foot_left_far_behind_by_the_input_is_let_go(character: Character) -> None:
    q0 = character.neutral_q()
    slide = [q0 + np.r_[0.04 * f, np.zeros(42)] for f in range(25)]  # 1 m/s: no foot could be planted
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, slide, MOVING_CONTACT)
    assert all(o.status == "ok" for o in out)
    lag = np.linalg.norm(
        character.contact_points(out[-1].q)[:, :2] - character.contact_points(slide[-1])[:, :2], axis=1
    )
    assert np.all(lag < optimiser.config.release_distance + 0.05)  # it follows instead of being held


def foot_speeds(character: Character, out: list) -> np.ndarray:
    feet = np.array([character.contact_points(o.q)[:, :2] for o in out])
    return np.linalg.norm(np.diff(feet, axis=0), axis=-1) * 25.0


def test_flagged_feet_are_held_while_the_input_swings_along_the_line_of_sight(character: Character) -> None:
    # How a monocular Stage I errs: the whole body shifts in depth (here +-0.2 m at 1.5 Hz
    # along x, the line of sight of a camera 6 m away on the -x side).
    q0 = character.neutral_q()
    swing = [q0 + np.r_[0.2 * np.sin(2 * np.pi * 1.5 * f / 25), np.zeros(42)] for f in range(50)]
    along = np.array([-6.0, 0.0, 1.5])
    across = np.array([0.0, -3.0, 1.5])  # the same motion seen side on is a real one
    held, unknown, seen = (
        run(PhysicsOptimiser(character, 25.0, camera_position=camera), swing, MOVING_CONTACT)
        for camera in (along, None, across)
    )
    assert all(o.status == "ok" for o in held)
    assert foot_speeds(character, held)[10:].mean() < 0.5 * foot_speeds(character, unknown)[10:].mean()
    # Side on, a flagged foot is let go once it is sight_angle off the input's line of sight
    # (13 cm at 3.3 m), as it is without a camera once release_distance (0.12 m) away: it follows.
    followed = foot_speeds(character, seen)[10:].mean()
    assert followed > 3.0 * foot_speeds(character, held)[10:].mean()
    assert followed > 0.6 * foot_speeds(character, unknown)[10:].mean()


def test_held_feet_keep_the_body_from_swinging_with_the_inputs_depth(character: Character) -> None:
    # The same swing along the line of sight, with the feet held: following it, the root
    # swings between held feet and the legs fold and stretch; following the held feet along
    # the line of sight instead, the body stays in place, in the input's (unchanging) pose.
    q0 = on_floor(character, character.neutral_q())
    swing = [q0 + np.r_[0.2 * np.sin(2 * np.pi * 1.5 * f / 25), np.zeros(42)] for f in range(75)]
    camera = np.array([-6.0, 0.0, 1.5])
    out = {
        time: run(
            PhysicsOptimiser(character, 25.0, PhysicsConfig(planted_depth_time=time), camera_position=camera),
            swing,
            MOVING_CONTACT,
        )[25:]
        for time in (0.0, 0.1)
    }
    assert all(o.status == "ok" for run_out in out.values() for o in run_out)
    root_swing = {time: np.ptp([o.q[0] for o in run_out]) for time, run_out in out.items()}
    assert root_swing[0.0] > 0.15
    assert root_swing[0.1] < 0.3 * root_swing[0.0]
    legs = {time: max(np.abs(o.q[6:] - q0[6:]).max() for o in run_out) for time, run_out in out.items()}
    assert legs[0.1] < 0.5 * legs[0.0]


def test_a_depth_step_of_the_input_is_held_only_where_the_image_cannot_show_it(character: Character) -> None:
    # Stage I's feet jump 0.3 m in x. A camera 6 m away on the -x side sees that along its
    # lines of sight (the feet keep their place in its image): held, the feet only slide (at
    # sigma) towards their anchor. One 4 m above them looking down sees them move: they jump
    # with the input, as they do within the anchor window of the start, while Stage I's depth
    # is still converging.
    q0 = character.neutral_q()
    low, steep = np.array([-6.0, 0.0, 1.5]), np.array([-1.5, 0.0, 4.0])

    def feet_moved(step_frame: int, camera: np.ndarray) -> np.ndarray:
        step = [q0 + np.r_[0.3 if f >= step_frame else 0.0, np.zeros(42)] for f in range(step_frame + 3)]
        out = run(PhysicsOptimiser(character, 25.0, camera_position=camera), step, MOVING_CONTACT)
        assert all(o.status == "ok" for o in out)
        return character.contact_points(out[-1].q)[:, 0] - character.contact_points(q0)[:, 0]

    late = PhysicsConfig().anchor_frames + 5
    assert np.all(np.abs(feet_moved(late, low)) < 0.05)
    assert np.all(feet_moved(late, steep) > 0.1)
    assert np.all(feet_moved(3, low) > 0.1)


def test_feet_below_the_floor_are_brought_back_up(character: Character) -> None:
    q_sunk = character.neutral_q()
    q_sunk[2] -= 0.03
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, [q_sunk] * 10, ALL_CONTACT)
    depth = [-character.contact_points(o.q)[:, 2].min() for o in out]
    assert depth[0] < 1e-3  # within the PNP tolerance after the first frame
    assert depth[-1] < 1e-4
    assert all(o.status == "ok" for o in out)


def test_a_first_pose_in_the_floor_does_not_launch_the_body(character: Character) -> None:
    # A recorded input (its rates given, here standing still) that stands 0.1 m into the floor:
    # a state started there left the floor at the contact constraint's speed (its whole depth
    # in one step) and flew (a real video, cam02: 0.13 m over the input).
    q0 = on_floor(character, character.neutral_q())
    sunk = q0.copy()
    sunk[2] -= 0.1
    optimiser = PhysicsOptimiser(character, 25.0)
    still = (np.zeros(43), np.zeros(43))
    out = [optimiser.process(pose(f / 25.0, sunk), MOVING_CONTACT, still) for f in range(15)]
    assert all(o.status == "ok" for o in out)
    assert max(o.q[2] for o in out) < q0[2] + 0.01
    assert all(-character.contact_points(o.q)[:, 2].min() < 1e-3 for o in out)


DEPTH_ERROR = 0.05  # sight_depth_error as tried on the lab take (off by default)


def across_sight(camera: np.ndarray, reference: np.ndarray, point: np.ndarray) -> float:
    """How far ``point`` lies from the line of sight through ``reference``, m."""
    sight = (reference - camera) / np.linalg.norm(reference - camera)
    return float(np.linalg.norm(np.cross(point - camera, sight)))


def test_a_depth_drift_into_the_floor_is_undone_along_the_line_of_sight(character: Character) -> None:
    # A camera 4 m away, 1.6 m up (the lab take's cam02). After a second on the floor, Stage I's
    # whole body drifts 0.8 m away along the root's line of sight within 0.4 s, as a monocular
    # depth does (cam02: 0.3-0.5 m too far), so its feet sink 0.13 m into the floor. Without
    # the correction Stage III keeps the feet up by bending the body; with it, the body comes
    # back towards the camera along the line of sight, in the input's pose.
    camera = np.array([-4.0, 0.0, 1.6])
    q0 = on_floor(character, character.neutral_q())
    sight = (q0[:3] - camera) / np.linalg.norm(q0[:3] - camera)
    drift = np.clip((np.arange(60) - 25) / 10.0, 0.0, 1.0) * 0.8
    qs = [q0 + np.r_[d * sight, np.zeros(40)] for d in drift]
    assert -character.contact_points(qs[-1])[:, 2].min() > 0.12
    final = {}
    for depth_error in (0.0, DEPTH_ERROR):
        config = PhysicsConfig(sight_depth_error=depth_error)
        out = run(PhysicsOptimiser(character, 25.0, config, camera_position=camera), qs, MOVING_CONTACT)
        assert all(o.status == "ok" for o in out)
        assert -character.contact_points(out[-1].q)[:, 2].min() < 1e-3
        final[depth_error] = out[-1].q
    bent, along = final[0.0], final[DEPTH_ERROR]
    distance = {key: np.linalg.norm(q[:3] - camera) for key, q in (("bent", bent), ("along", along))}
    assert distance["along"] < distance["bent"] - 0.1
    # Across the line of sight it moves by no more than Stage I's error there may be.
    assert across_sight(camera, qs[-1][:3], along[:3]) < 2.0 * PhysicsConfig().floor_height_error
    joints = {key: np.abs(q[6:] - qs[-1][6:]).max() for key, q in (("bent", bent), ("along", along))}
    assert joints["along"] < 0.75 * joints["bent"]


def test_a_floor_that_is_off_all_along_is_left_to_the_contacts(character: Character) -> None:
    # The input stands 5 cm into the floor from the start: the floor's height is wrong, not
    # Stage I's depth. The body is lifted, not moved in depth.
    camera = np.array([-4.0, 0.0, 1.6])
    q_sunk = on_floor(character, character.neutral_q())
    q_sunk[2] -= 0.05
    config = PhysicsConfig(sight_depth_error=DEPTH_ERROR)
    out = run(
        PhysicsOptimiser(character, 25.0, config, camera_position=camera), [q_sunk] * 60, MOVING_CONTACT
    )
    assert all(o.status == "ok" for o in out)
    assert abs(out[-1].q[0] - q_sunk[0]) < 0.01
    assert -character.contact_points(out[-1].q)[:, 2].min() < 1e-3


def test_failed_qp_falls_back_to_the_kinematic_pose_logged_once(
    character: Character, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(_BoxQP, "solve", lambda self, *args, **kwargs: None)
    q0 = character.neutral_q()
    qs = [q0 + np.r_[0.0, 0.0, 0.0, 0.01 * f, np.zeros(39)] for f in range(5)]
    optimiser = PhysicsOptimiser(character, 25.0)
    with caplog.at_level(logging.WARNING, logger="physcap.physics"):
        out = run(optimiser, qs, ALL_CONTACT)
    assert all(o.status.startswith("fallback: the ground reaction force QP") for o in out)
    for o, q in zip(out, qs):
        np.testing.assert_allclose(o.q, q, atol=1e-12)
        assert np.all(np.isfinite(o.qdot)) and not o.contacts.any()
    assert len(caplog.records) == 1
    assert optimiser.report.fallback_frames == 5 and optimiser.report.frames == 5


def test_diverging_state_falls_back_and_recovers(character: Character) -> None:
    q0 = character.neutral_q()
    jump = [q0, q0] + [q0 + np.r_[3.0, np.zeros(42)]] * 8  # a lost track: the input teleports
    optimiser = PhysicsOptimiser(character, 25.0)
    out = run(optimiser, jump, MOVING_CONTACT)
    assert out[2].status.startswith("fallback: the simulated root drifted")
    np.testing.assert_allclose(out[2].q, jump[2], atol=1e-12)
    # After the fallbacks the gap peaks at 55-60 mm (the state restarts at the jump's velocity) and closes.
    assert out[-1].status == "ok" and np.abs(out[-1].q - jump[-1]).max() < 0.03
    assert 1 <= optimiser.report.fallback_frames <= 2


def test_reset_forgets_the_motion(character: Character) -> None:
    q0 = character.neutral_q()
    optimiser = PhysicsOptimiser(character, 25.0)
    run(optimiser, [q0 + np.r_[0.04 * f, np.zeros(42)] for f in range(10)], MOVING_CONTACT)
    optimiser.reset()
    first = optimiser.process(pose(0.0, q0), ALL_CONTACT)
    assert np.abs(first.q - q0).max() < 1e-4 and optimiser.report.frames == 1


def test_offset_outside_points_from_the_nearest_hull_point() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])
    np.testing.assert_allclose(_offset_outside(np.array([2.0, 0.25]), square), [1.0, 0.0])
    np.testing.assert_allclose(_offset_outside(np.array([-0.3, -0.4]), square), [-0.3, -0.4])
    np.testing.assert_allclose(_offset_outside(np.array([0.4, 0.6]), square), [0.0, 0.0])
    line = np.array([[0.0, 0.0], [0.0, 0.2]])  # one foot: its heel and forefoot
    np.testing.assert_allclose(_offset_outside(np.array([0.1, 0.1]), line), [0.1, 0.0])
