"""Accuracy and plausibility metrics (paper Sec. 6, plus skating, jitter, forces and lag).

Pure numpy functions. Shapes: joint positions ``(F, J, 3)`` world metres, Z up, floor at
z = 0; contact points ``(F, C, 3)``; contact labels ``(F, C)`` booleans; forces ``(F, C, 3)``
newtons. Results are in SI units (metres, metres per second, ratios); reports convert.
"""

from __future__ import annotations

import numpy as np

from .arrays import BoolArray, FloatArray
from .errors import FormatError


def _pair(pred: FloatArray, gt: FloatArray) -> tuple[FloatArray, FloatArray]:
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[-1] != 3:
        raise FormatError(f"metrics need two (F, J, 3) arrays of one shape, got {pred.shape} and {gt.shape}")
    return pred, gt


def joint_errors(pred: FloatArray, gt: FloatArray, root: int | None = None) -> FloatArray:
    """(F, J) Euclidean errors; with ``root``, of positions relative to that joint."""
    pred, gt = _pair(pred, gt)
    if root is not None:
        pred = pred - pred[:, root : root + 1]
        gt = gt - gt[:, root : root + 1]
    return np.linalg.norm(pred - gt, axis=-1)


def procrustes_align(pred: FloatArray, gt: FloatArray) -> FloatArray:
    """``pred`` moved per frame by the similarity (scale, rotation, translation) best fitting ``gt``."""
    pred, gt = _pair(pred, gt)
    mu_p, mu_g = pred.mean(axis=1, keepdims=True), gt.mean(axis=1, keepdims=True)
    p, g = pred - mu_p, gt - mu_g
    U, s, Vt = np.linalg.svd(np.swapaxes(p, 1, 2) @ g)  # (F, 3, 3) cross-covariance
    d = np.sign(np.linalg.det(U @ Vt))  # no reflections
    s[:, -1] *= d
    U[:, :, -1] *= d[:, None]
    R = U @ Vt
    scale = s.sum(axis=1) / np.maximum((p**2).sum(axis=(1, 2)), 1e-12)
    return scale[:, None, None] * (p @ R) + mu_g


def mpjpe(pred: FloatArray, gt: FloatArray, root: int | None = None, procrustes: bool = False) -> float:
    """Mean per-joint position error (m): global, root-relative (``root``), or after Procrustes."""
    if procrustes:
        pred = procrustes_align(pred, gt)
    return float(joint_errors(pred, gt, root).mean())


def pck(
    pred: FloatArray,
    gt: FloatArray,
    threshold: float = 0.15,
    root: int | None = None,
    procrustes: bool = False,
) -> float:
    """Share of joints within ``threshold`` metres (PCK@150 mm by default)."""
    if procrustes:
        pred = procrustes_align(pred, gt)
    return float((joint_errors(pred, gt, root) <= threshold).mean())


def auc(
    pred: FloatArray,
    gt: FloatArray,
    max_threshold: float = 0.15,
    steps: int = 31,
    root: int | None = None,
    procrustes: bool = False,
) -> float:
    """Area under the PCK curve over thresholds 0..``max_threshold``, normalised to [0, 1]."""
    if procrustes:
        pred = procrustes_align(pred, gt)
    errors = joint_errors(pred, gt, root)
    thresholds = np.linspace(0.0, max_threshold, steps)
    return float(np.mean([(errors <= t).mean() for t in thresholds]))


def root_error(pred_root: FloatArray, gt_root: FloatArray) -> float:
    """Mean global root position error (m) of (F, 3) trajectories."""
    return float(np.linalg.norm(np.asarray(pred_root) - np.asarray(gt_root), axis=-1).mean())


def e_smooth(pred: FloatArray, gt: FloatArray) -> float:
    """Paper's e_smooth (m): mean |frame-to-frame joint displacement of gt - of pred|."""
    pred, gt = _pair(pred, gt)
    jit_pred = np.linalg.norm(np.diff(pred, axis=0), axis=-1)
    jit_gt = np.linalg.norm(np.diff(gt, axis=0), axis=-1)
    return float(np.abs(jit_gt - jit_pred).mean())


def jitter(positions: FloatArray) -> float:
    """Mean norm of the second difference of joint positions (m per frame^2)."""
    positions = np.asarray(positions, dtype=np.float64)
    return float(np.linalg.norm(np.diff(positions, n=2, axis=0), axis=-1).mean())


def penetration(heights: FloatArray, contact: BoolArray) -> float:
    """MPE (m): mean depth below the floor of contact points while labelled in contact."""
    heights, contact = np.asarray(heights, dtype=np.float64), np.asarray(contact, dtype=bool)
    if not contact.any():
        return 0.0
    return float(np.maximum(-heights[contact], 0.0).mean())


def non_penetration(heights: FloatArray, tolerance: float = 0.001) -> float:
    """PNP: share of frames with no contact point deeper than ``tolerance`` below the floor."""
    heights = np.asarray(heights, dtype=np.float64)
    return float((heights.min(axis=1) >= -tolerance).mean())


def foot_skating(points: FloatArray, contact: BoolArray, fps: float) -> float:
    """Mean horizontal speed (m/s) of contact points labelled in contact in two successive frames."""
    points, contact = np.asarray(points, dtype=np.float64), np.asarray(contact, dtype=bool)
    speed = np.linalg.norm(np.diff(points[..., :2], axis=0), axis=-1) * fps
    both = contact[1:] & contact[:-1]
    return float(speed[both].mean()) if both.any() else 0.0


def vertical_force_ratio(forces: FloatArray, body_weight: float) -> FloatArray:
    """(F,) total vertical contact force per frame, in body weights."""
    return np.asarray(forces, dtype=np.float64)[..., 2].sum(axis=-1) / body_weight


def step_peaks(force_ratio: FloatArray, stance: BoolArray, min_frames: int = 3) -> FloatArray:
    """Per-step peaks: the maximum of ``force_ratio`` (F,) over each run of ``stance`` (F,) frames.

    Runs shorter than ``min_frames`` (label flicker, not a step) are left out.
    """
    force_ratio, stance = np.asarray(force_ratio, dtype=np.float64), np.asarray(stance, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(np.int8), [0]])))
    runs = edges.reshape(-1, 2)
    return np.array([force_ratio[a:b].max() for a, b in runs if b - a >= min_frames])


def lag(pred: FloatArray, gt: FloatArray, max_delay: int = 8) -> int:
    """The delay d (frames) minimising the error of ``pred[t]`` against ``gt[t - d]``; > 0: pred trails."""
    pred, gt = _pair(pred, gt)
    n = pred.shape[0]
    if n <= 2 * max_delay:
        raise FormatError(f"lag needs more than {2 * max_delay} frames, got {n}")
    errors = {
        d: joint_errors(pred[max_delay + d : n - max_delay + d], gt[max_delay : n - max_delay]).mean()
        for d in range(-max_delay, max_delay + 1)
    }
    return min(errors, key=errors.get)
