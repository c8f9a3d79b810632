"""The physics character: mass, proportions, kinematics and dynamics against known answers."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from physcap.body import BodyDimensions
from physcap.character import Character
from physcap.errors import ConfigError
from physcap.records import CONTACT_NAMES


def random_q(character: Character, rng: np.random.Generator) -> np.ndarray:
    q = rng.uniform(np.maximum(character.q_lower, -1.0), np.minimum(character.q_upper, 1.0))
    q[:3] = rng.normal(0.0, 1.0, 3)
    q[4] = rng.uniform(-1.0, 1.0)  # keep away from the Euler singularity at pitch = 90 deg
    return q


@pytest.mark.parametrize("mass", [45.0, 70.0, 110.0])
def test_total_mass_equals_body_mass(mass: float) -> None:
    character = Character(mass=mass)
    assert sum(inertia.mass for inertia in character.model.inertias) == pytest.approx(mass, rel=1e-12)


@pytest.mark.parametrize("height", [1.55, 1.75, 1.95])
def test_standing_centre_of_mass_between_hips_at_53_to_58_percent(height: float) -> None:
    character = Character.from_height(height)
    q = character.neutral_q()
    com = character.center_of_mass(q)
    points = dict(zip(character.point_names, character.point_positions(q)))
    assert 0.53 * height <= com[2] <= 0.58 * height
    assert points["r_hip"][1] < com[1] < points["l_hip"][1]
    assert abs(com[0]) < 0.05 * height


def test_rest_pose_forward_kinematics_gives_segment_lengths() -> None:
    dims = BodyDimensions.from_height(1.68)
    character = Character(dims)
    points = dict(zip(character.point_names, character.point_positions(character.neutral_q())))

    def distance(a: str, b: str) -> float:
        return float(np.linalg.norm(points[a] - points[b]))

    for side in "lr":
        assert distance(f"{side}_hip", f"{side}_knee") == pytest.approx(dims.thigh, abs=1e-12)
        assert distance(f"{side}_knee", f"{side}_ankle") == pytest.approx(dims.shank, abs=1e-12)
        assert distance(f"{side}_shoulder", f"{side}_elbow") == pytest.approx(dims.upper_arm, abs=1e-12)
        assert distance(f"{side}_elbow", f"{side}_wrist") == pytest.approx(dims.forearm, abs=1e-12)
        assert distance(f"{side}_wrist", f"{side}_hand_tip") == pytest.approx(dims.hand, abs=1e-12)
        assert distance(f"{side}_toe", f"{side}_toe_tip") == pytest.approx(dims.toe_length, abs=1e-12)
    assert distance("l_hip", "r_hip") == pytest.approx(dims.hip_width, abs=1e-12)
    assert distance("pelvis", "lumbar") == pytest.approx(dims.spine_lower, abs=1e-12)
    assert distance("neck", "head_top") == pytest.approx(dims.head, abs=1e-12)
    assert points["head_top"][2] == pytest.approx(dims.height, abs=1e-12)
    # Standing on the floor: every contact point touches z = 0.
    np.testing.assert_allclose(character.contact_points(character.neutral_q())[:, 2], 0.0, atol=1e-12)


def test_joint_positions_constructor_recovers_segment_lengths() -> None:
    truth = Character(BodyDimensions.from_height(1.62))
    rng = np.random.default_rng(3)
    qs = [random_q(truth, rng) for _ in range(5)]
    tracks = np.array([truth.point_positions(q) for q in qs])
    measured = BodyDimensions.from_joint_positions(dict(zip(truth.point_names, tracks.transpose(1, 0, 2))))
    for name in ("thigh", "shank", "upper_arm", "forearm", "hip_width", "head", "spine_upper", "chest"):
        assert getattr(measured, name) == pytest.approx(getattr(truth.dims, name), rel=1e-9), name


def test_frame_jacobians_match_finite_differences(character: Character) -> None:
    rng = np.random.default_rng(7)
    eps = 1e-6
    for _ in range(3):
        q = random_q(character, rng)
        for point in ("l_hand_tip", "r_toe_tip", "head_top", "l_heel"):
            J = character.frame_jacobian(q, point)
            numeric = np.zeros((6, q.size))
            frame = character.point_frame_ids([point])[0]
            pin.framesForwardKinematics(character.model, character.data, q)
            R0 = character.data.oMf[frame].rotation.copy()
            for k in range(q.size):
                dq = np.zeros(q.size)
                dq[k] = eps
                plus = character.point_positions(q + dq)[character.point_names.index(point)]
                minus = character.point_positions(q - dq)[character.point_names.index(point)]
                numeric[:3, k] = (plus - minus) / (2 * eps)
                character.point_positions(q + dq)
                R_plus = character.data.oMf[frame].rotation.copy()
                character.point_positions(q - dq)
                R_minus = character.data.oMf[frame].rotation.copy()
                numeric[3:, k] = Rotation.from_matrix(R_plus @ R_minus.T).as_rotvec() / (2 * eps)
            np.testing.assert_allclose(J, numeric, atol=1e-6)
            del R0


def test_contact_jacobians_match_point_jacobians(character: Character) -> None:
    q = random_q(character, np.random.default_rng(11))
    stacked = character.contact_jacobians(q)
    for i, name in enumerate(CONTACT_NAMES):
        np.testing.assert_allclose(stacked[i], character.frame_jacobian(q, name)[:3], atol=1e-12)


def test_inertia_matrix_is_symmetric_positive_definite(character: Character) -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        M = character.mass_matrix(random_q(character, rng))
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_free_fall_without_contact_accelerates_the_root_at_gravity(character: Character) -> None:
    rng = np.random.default_rng(9)
    for _ in range(3):
        q = random_q(character, rng)
        qdot = np.zeros(q.size)
        qddot = np.linalg.solve(character.mass_matrix(q), -character.nonlinear_effects(q, qdot))
        np.testing.assert_allclose(qddot[:3], [0.0, 0.0, -9.81], atol=1e-9)
        np.testing.assert_allclose(qddot[3:], 0.0, atol=1e-9)


def test_urdf_round_trip_gives_the_same_dynamics(character: Character) -> None:
    model = pin.buildModelFromXML(character.to_urdf())
    assert model.nq == character.model.nq
    order = [model.getJointId(name) - 1 for name in character.dof_names]
    q = random_q(character, np.random.default_rng(13))
    q_urdf = np.zeros(model.nq)
    q_urdf[order] = q
    data = model.createData()
    M_urdf = pin.crba(model, data, q_urdf)
    M_urdf = np.triu(M_urdf) + np.triu(M_urdf, 1).T
    np.testing.assert_allclose(M_urdf[np.ix_(order, order)], character.mass_matrix(q), atol=1e-9)


def test_joint_limits_follow_human_ranges(character: Character) -> None:
    knee = character.dof_index("l_knee_flexion")
    assert np.degrees(character.q_upper[knee]) == pytest.approx(150.0)
    assert np.degrees(character.q_lower[knee]) <= 0.0
    assert len(character.dof_names) == 43
    q = character.clamp(np.full(43, 10.0))
    assert np.all(q <= character.q_upper)


def test_bad_subject_measurements_are_refused() -> None:
    with pytest.raises(ConfigError, match="height"):
        BodyDimensions.from_height(-1.0)
    with pytest.raises(ConfigError, match="mass"):
        Character(mass=float("nan"))
    with pytest.raises(ConfigError, match="no point"):
        Character().frame_jacobian(Character().neutral_q(), "tail")


def test_clip_of_configurations_reproduces_the_model_points(character: Character) -> None:
    rng = np.random.default_rng(17)
    qs = np.array([random_q(character, rng) for _ in range(4)])
    clip = character.clip(np.arange(4) / 30.0, qs)
    joints = clip.world_positions()
    for f, q in enumerate(qs):
        points = dict(zip(character.point_names, character.point_positions(q)))
        for j, link in enumerate(character.links):
            np.testing.assert_allclose(joints[f, j], points[link.point], atol=1e-9)


def test_inertia_matrix_matches_inverse_dynamics_columns(character: Character) -> None:
    q = random_q(character, np.random.default_rng(19))
    zero = np.zeros(q.size)
    gravity = pin.rnea(character.model, character.data, q, zero, zero).copy()
    columns = [pin.rnea(character.model, character.data, q, zero, e) - gravity for e in np.eye(q.size)]
    np.testing.assert_allclose(character.mass_matrix(q), np.array(columns).T, atol=1e-9)
