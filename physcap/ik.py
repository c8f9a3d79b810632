"""Inverse kinematics: the character's configuration from target point positions.

A bounded Levenberg-Marquardt solver over residual blocks with analytic Jacobians. The
point block here is Stage I's E_IK term; other stages add their own blocks (reprojection,
smoothness) through the same ``solve_lm``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from .arrays import FloatArray
from .character import Character

ResidualFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]

# _LEVI_CIVITA[k, 3 i + j] = eps_ijk, so (p @ _LEVI_CIVITA).reshape(3, 3) @ w = w x p.
_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0
_LEVI_CIVITA = _LEVI_CIVITA.transpose(2, 0, 1).reshape(3, 9)


def solve_lm(
    q0: FloatArray,
    residuals: ResidualFn,
    lower: FloatArray,
    upper: FloatArray,
    max_iterations: int = 30,
    tolerance: float = 1e-7,
) -> tuple[FloatArray, float]:
    """Minimise ``|r(q)|^2`` within ``[lower, upper]``; returns ``q`` and the final cost.

    ``residuals(q)`` returns ``r`` (N,) and its Jacobian (N, 43). Bounds are kept by
    projecting each step (the joint limits are boxes, so projection is exact).
    """
    q = np.clip(q0, lower, upper)
    r, J = residuals(q)
    cost = float(r @ r)
    damping = 1e-3
    for _ in range(max_iterations):
        JtJ = J.T @ J
        step = np.linalg.solve(JtJ + damping * (np.diag(np.diag(JtJ)) + 1e-6 * np.eye(q.size)), -(J.T @ r))
        q_new = np.clip(q + step, lower, upper)
        r_new, J_new = residuals(q_new)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            converged = cost - cost_new < tolerance * max(cost, 1e-12) or np.abs(q_new - q).max() < 1e-9
            q, r, J, cost = q_new, r_new, J_new, cost_new
            damping = max(damping / 3.0, 1e-9)
            if converged:
                break
        else:
            damping *= 4.0
            if damping > 1e8:
                break
    return q, cost


class PointKinematics:
    """World positions and linear Jacobians of named character points, in one Pinocchio pass.

    The Jacobians come from the joint Jacobian ``data.J`` (spatial, world origin): a point
    ``p`` moved by DoF ``k`` has velocity ``v_k + w_k x p``. One vectorised shift replaces a
    Python-level ``getFrameJacobian`` call per point, which dominated the per-frame cost.
    """

    def __init__(self, character: Character, names: Sequence[str]) -> None:
        model = character.model
        self.character = character
        self.names = tuple(names)
        self._frame_ids = character.point_frame_ids(self.names)
        # support[p, k]: DoF k moves point p (k lies on the chain from the root to it).
        self._support = np.zeros((len(self.names), model.nv))
        for p, frame_id in enumerate(self._frame_ids):
            chain = [j for j in model.supports[model.frames[frame_id].parentJoint] if j > 0]
            self._support[p, [model.idx_vs[j] for j in chain]] = 1.0

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Positions (P, 3) and Jacobians (P, 3, 43) at ``q``."""
        model, data = self.character.model, self.character.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        positions = np.array([data.oMf[i].translation for i in self._frame_ids])
        # (w_k x p)_i = eps_ijk w_kj p_k: one (P, 3, 3) matrix per point times w (3, nv).
        jacobian = (positions @ _LEVI_CIVITA).reshape(-1, 3, 3) @ data.J[3:]
        jacobian += data.J[:3]
        jacobian *= self._support[:, None, :]
        return positions, jacobian


class PointTargets:
    """The residual block ``w_p (x_p(q) - target_p)`` over named character points."""

    def __init__(self, character: Character, names: Sequence[str]) -> None:
        self.kinematics = PointKinematics(character, names)
        self.names = self.kinematics.names
        self.targets = np.zeros((len(names), 3))
        self.weights = np.ones(len(names))

    def set(self, targets: FloatArray, weights: FloatArray | None = None) -> None:
        """Targets (P, 3) world metres and optional weights (P,) for the next solves."""
        self.targets = np.asarray(targets, dtype=np.float64)
        self.weights = np.ones(len(self.names)) if weights is None else np.asarray(weights, dtype=np.float64)

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        positions, jacobian = self.kinematics(q)
        w = self.weights[:, None]
        return ((positions - self.targets) * w).ravel(), (jacobian * w[:, :, None]).reshape(-1, q.size)


def initial_root(character: Character, targets: dict[str, FloatArray]) -> FloatArray:
    """A configuration with the root placed and turned after the pelvis and hip targets."""
    q = character.neutral_q()
    left = targets["l_hip"] - targets["r_hip"]
    q[:3] = targets.get("pelvis", 0.5 * (targets["l_hip"] + targets["r_hip"]))
    q[3] = np.arctan2(left[1], left[0]) - np.pi / 2  # the body's +y axis points to its left
    return q


def fit_points(
    character: Character,
    targets: dict[str, FloatArray],
    q0: FloatArray | None = None,
    max_iterations: int = 30,
) -> FloatArray:
    """Configuration (43,) whose named points best match ``targets`` (name -> (3,) world)."""
    block = PointTargets(character, list(targets))
    block.set(np.array(list(targets.values())))
    start = initial_root(character, targets) if q0 is None else q0
    q, _ = solve_lm(start, block, character.q_lower, character.q_upper, max_iterations)
    return q
