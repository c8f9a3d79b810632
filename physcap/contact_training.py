"""Training and evaluation of the Stage II network on real mocap (``physcap contacts ...``).

The split is by subject: ``HELD_OUT`` subjects never enter training. Per-flag decision
thresholds are chosen on validation views of the training clips (fresh cameras and noise,
``VALIDATION_SEED``; the six training subjects are too few to spare one, and subject 05 is
the only dancer) and folded into the output biases, so 0.5 decides everywhere. The baseline that the
network must beat thresholds the same 2D input: a heel or toe keypoint is in contact when
its image speed and its height above the lowest foot keypoint (both in torso lengths) are
small; the pose is stationary when the hip centre's image speed is small. Its three
thresholds are fitted on the training views and stored beside the weights.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from .arrays import BoolArray, FloatArray
from .contact_data import INPUT_POINTS, MIRROR, View, load_views
from .contacts import (
    FOOT_POINTS,
    MIRRORED_STATES,
    N_FEATURES,
    WINDOW,
    ContactNet,
    causal_windows,
    predict_sequence,
    torso_lengths,
    window_features,
)
from .errors import ConfigError
from .files import write_atomic
from .records import STATE_NAMES

HELD_OUT = frozenset({"02", "09", "49"})  # walk, run, jump, dance and balance clips among them
EVAL_SEED = 1000  # views for evaluation are drawn apart from the training seeds
EVAL_VIEWS = 2
VALIDATION_SEED = 500  # fresh cameras and noise on the training clips, for the decision thresholds
VALIDATION_VIEWS = 2
THRESHOLD_GRID = np.round(np.arange(0.2, 0.81, 0.05), 2)
TOLERANCES = (0, 1, 2)  # frames either side of a label change left out of the scores
# An F1 on fewer scored positive frames is not reported as a score: one stance is 5-15 frames,
# so a single late or missed stance would move it by more than 0.05.
MIN_POSITIVES = 100
_CONTACT_KEYPOINTS = [INPUT_POINTS.index(p) for p in ("l_heel", "l_toe_tip", "r_heel", "r_toe_tip")]
_HIPS = [INPUT_POINTS.index(p) for p in ("l_hip", "r_hip")]


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """Everything that determines the shipped weights."""

    seed: int = 0
    views_per_clip: int = 8
    epochs: int = 8
    batch: int = 512
    learning_rate: float = 3e-3
    hidden: int = 64


@dataclass(frozen=True, slots=True)
class Baseline:
    """Thresholds on 2D speed (torso lengths per second) and height (torso lengths)."""

    foot_speed: float
    foot_height: float
    root_speed: float


class _Samples:
    """All views' frames concatenated, with each frame's causal window as global indices."""

    def __init__(self, views: list[View]) -> None:
        self.xy = np.concatenate([v.image_xy for v in views])
        self.confidence = np.concatenate([v.confidence for v in views])
        self.times = np.concatenate([v.times for v in views])
        self.labels = np.concatenate([v.labels for v in views]).astype(np.float32)
        self.width = np.concatenate([np.full(len(v.times), v.image_size[0], dtype=np.float64) for v in views])
        offsets = np.cumsum([0] + [len(v.times) for v in views[:-1]])
        self.windows = np.concatenate([causal_windows(len(v.times)) + o for v, o in zip(views, offsets)])

    def batch(self, index: NDArray[np.intp], mirror: BoolArray) -> tuple[torch.Tensor, torch.Tensor]:
        """Features and labels of the frames ``index``; ``mirror`` flips those views left-right."""
        window = self.windows[index]
        xy, confidence, labels = self.xy[window], self.confidence[window], self.labels[index].copy()
        flipped = xy[mirror][:, :, list(MIRROR)]
        flipped[..., 0] = self.width[index[mirror], None, None] - flipped[..., 0]
        xy[mirror] = flipped
        confidence[mirror] = confidence[mirror][:, :, list(MIRROR)]
        labels[mirror] = labels[mirror][:, MIRRORED_STATES]
        features = window_features(xy, confidence, self.times[window])
        return torch.from_numpy(features), torch.from_numpy(labels)


def train(
    mocap: Path, config: TrainConfig = TrainConfig(), log: Callable[[str], None] = lambda _: None
) -> tuple[ContactNet, Baseline, dict[str, object]]:
    """Train the network on every clip of ``mocap`` outside ``HELD_OUT``; seeded, one thread."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    started = time.perf_counter()
    views = load_views(mocap, config.views_per_clip, config.seed, set(HELD_OUT), exclude=True)
    samples = _Samples(views)
    log(
        f"{len(views)} views, {len(samples.times)} frames from {len({v.clip for v in views})} clips "
        f"({time.perf_counter() - started:.0f} s)"
    )
    model = ContactNet(config.hidden)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    steps = config.epochs * int(np.ceil(len(samples.times) / config.batch))
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, config.learning_rate, total_steps=steps)
    loss_fn = nn.BCEWithLogitsLoss()
    rng = np.random.default_rng(config.seed)
    for epoch in range(config.epochs):
        order = rng.permutation(len(samples.times))
        mirror = rng.random(len(order)) < 0.5
        total = 0.0
        for start in range(0, len(order), config.batch):
            features, labels = samples.batch(
                order[start : start + config.batch], mirror[start : start + config.batch]
            )
            loss = loss_fn(model(features), labels)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(labels)
        log(
            f"epoch {epoch + 1}/{config.epochs}: loss {total / len(order):.4f} "
            f"({time.perf_counter() - started:.0f} s)"
        )
    model.eval()
    baseline = fit_baseline(views)
    validation = load_views(
        mocap, VALIDATION_VIEWS, config.seed + VALIDATION_SEED, set(HELD_OUT), exclude=True
    )
    thresholds = calibrate_thresholds(model, validation)
    log(
        f"decision thresholds from {len(validation)} validation views: "
        + ", ".join(f"{name} {t:.2f}" for name, t in zip(STATE_NAMES, thresholds))
    )
    info = {
        "config": asdict(config),
        "held_out": sorted(HELD_OUT),
        "train_clips": sorted({v.clip for v in views}),
        "train_frames": len(samples.times),
        "thresholds": [float(t) for t in thresholds],
        "seconds": time.perf_counter() - started,
    }
    return model, baseline, info


def calibrate_thresholds(model: ContactNet, views: list[View]) -> FloatArray:
    """Per-flag decision thresholds with the best F1 on ``views`` (frames next to a label change
    left out), folded into the output biases; returns them. The network's output averages a
    flag's logit with its mirror twin's (``window_probabilities``), so a flag and its twin
    decide at one threshold, the logit mean of theirs (``effective_thresholds``), and 0.5
    decides everywhere."""
    probabilities = np.concatenate(
        [predict_sequence(model, v.image_xy, v.confidence, v.times) for v in views]
    )
    labels = np.concatenate([v.labels for v in views])
    keep = np.concatenate([scoring_mask(v.labels, TOLERANCES[-1]) for v in views])
    thresholds = np.array(
        [
            max(THRESHOLD_GRID, key=lambda t: _f1(probabilities[keep[:, i], i] >= t, labels[keep[:, i], i]))
            for i in range(len(STATE_NAMES))
        ]
    )
    with torch.no_grad():
        model.head.bias -= torch.from_numpy(np.log(thresholds / (1.0 - thresholds))).float()
    return thresholds


def effective_thresholds(thresholds: FloatArray) -> FloatArray:
    """The thresholds the mirror-averaged network decides at, given per-flag folded ones."""
    logits = np.log(thresholds / (1.0 - thresholds))
    return 1.0 / (1.0 + np.exp(-0.5 * (logits + logits[MIRRORED_STATES])))


def save_weights(path: Path, model: ContactNet, baseline: Baseline, info: dict[str, object]) -> None:
    """Write the weights and the baseline thresholds as a tensor-only file (atomic)."""
    import io

    buffer = io.BytesIO()
    torch.save(
        {
            "state_dict": model.state_dict(),
            "hidden": model.hidden,
            "n_features": N_FEATURES,
            "window": WINDOW,
            "baseline": asdict(baseline),
            "held_out": info["held_out"],
            "config": info["config"],
        },
        buffer,
    )
    write_atomic(path, buffer.getvalue())


def load_baseline(path: Path) -> Baseline:
    """The baseline thresholds stored beside the weights."""
    return Baseline(**torch.load(Path(path), map_location="cpu", weights_only=True)["baseline"])


def _baseline_signals(view: View) -> tuple[FloatArray, FloatArray, FloatArray]:
    """2D speeds (F, 4) and heights (F, 4) of the contact keypoints, hip speed (F,), in torso lengths."""
    xy = view.image_xy
    torso = torso_lengths(xy)
    scale = np.maximum(np.median(torso), 1.0)
    dt = np.maximum(np.diff(view.times, prepend=view.times[0] - 1.0 / 30.0), 1e-3)
    velocity = np.diff(xy, axis=0, prepend=xy[:1]) / (scale * dt[:, None, None])
    speed = np.linalg.norm(velocity[:, _CONTACT_KEYPOINTS], axis=-1)
    height = (xy[:, FOOT_POINTS, 1].max(axis=1, keepdims=True) - xy[:, _CONTACT_KEYPOINTS, 1]) / scale
    root = np.linalg.norm(velocity[:, _HIPS].mean(axis=1), axis=-1)
    return speed, height, root


def predict_baseline(baseline: Baseline, view: View) -> BoolArray:
    """(F, 5) flags of the threshold baseline."""
    speed, height, root = _baseline_signals(view)
    contact = (speed < baseline.foot_speed) & (height < baseline.foot_height)
    return np.concatenate((contact, (root < baseline.root_speed)[:, None]), axis=1)


def _f1(predicted: BoolArray, truth: BoolArray) -> float:
    tp = np.sum(predicted & truth)
    return float(2 * tp / max(np.sum(predicted) + np.sum(truth), 1))


def fit_baseline(views: list[View]) -> Baseline:
    """Baseline thresholds with the best F1 on ``views`` (grid search)."""
    signals = [_baseline_signals(v) for v in views]
    speed = np.concatenate([s[0] for s in signals]).ravel()
    height = np.concatenate([s[1] for s in signals]).ravel()
    root = np.concatenate([s[2] for s in signals])
    labels = np.concatenate([v.labels for v in views])
    contact, stationary = labels[:, :4].ravel(), labels[:, 4]
    grid = np.geomspace(0.02, 5.0, 40)
    best = max(
        ((_f1((speed < s) & (height < h), contact), s, h) for s in grid for h in np.geomspace(0.01, 1.0, 25)),
    )
    root_best = max((_f1(root < r, stationary), r) for r in grid)
    return Baseline(float(best[1]), float(best[2]), float(root_best[1]))


def scoring_mask(labels: BoolArray, tolerance: int) -> BoolArray:
    """(F, 5): False on the ``tolerance`` frames either side of each change of that label."""
    keep = np.ones(labels.shape, dtype=bool)
    rows, cols = np.nonzero(labels[1:] != labels[:-1])  # the label changes between rows and rows + 1
    for offset in range(1 - tolerance, tolerance + 1):
        shifted = rows + offset
        inside = (shifted >= 0) & (shifted < len(labels))
        keep[shifted[inside], cols[inside]] = False
    return keep


def evaluate(
    views: Iterable[View], model: ContactNet, baseline: Baseline
) -> dict[str, dict[str, dict[str, dict[str, dict[str, float]]]]]:
    """Scores[category][method][tolerance][flag] = precision, recall, f1, frames; categories
    include "all"."""
    counts: dict[tuple[str, str, int], NDArray[np.int64]] = {}
    for view in views:
        flags = {
            "network": predict_sequence(model, view.image_xy, view.confidence, view.times) >= 0.5,
            "baseline": predict_baseline(baseline, view),
        }
        for tolerance in TOLERANCES:
            keep = scoring_mask(view.labels, tolerance)
            for method, predicted in flags.items():
                tp = np.sum(predicted & view.labels & keep, axis=0)
                fp = np.sum(predicted & ~view.labels & keep, axis=0)
                fn = np.sum(~predicted & view.labels & keep, axis=0)
                for category in (view.category, "all"):
                    key = (category, method, tolerance)
                    counts[key] = counts.get(key, 0) + np.stack((tp, fp, fn, keep.sum(axis=0)))
    scores: dict = {}
    for (category, method, tolerance), (tp, fp, fn, frames) in sorted(counts.items()):
        per_flag = {}
        for i, name in enumerate(STATE_NAMES):
            precision = tp[i] / max(tp[i] + fp[i], 1)
            recall = tp[i] / max(tp[i] + fn[i], 1)
            f1 = 2 * tp[i] / max(2 * tp[i] + fp[i] + fn[i], 1)
            per_flag[name] = {
                "precision": round(float(precision), 4),
                "recall": round(float(recall), 4),
                "f1": round(float(f1), 4),
                "frames": int(frames[i]),
                "positives": int(tp[i] + fn[i]),
                "supported": bool(tp[i] + fn[i] >= MIN_POSITIVES),
            }
        scores.setdefault(category, {}).setdefault(method, {})[f"+-{tolerance}"] = per_flag
    return scores


def format_scores(scores: dict) -> str:
    """A plain-text table of ``evaluate``'s scores: F1 (precision/recall) per flag, or the count
    of positive frames where there are fewer than ``MIN_POSITIVES``."""
    lines = [f"{'category':9} {'method':8} {'left out':8} " + " ".join(f"{n:>18}" for n in STATE_NAMES)]
    for category, methods in scores.items():
        for method, tolerances in methods.items():
            for tolerance, flags in tolerances.items():
                cells = [
                    f"{f['f1']:.3f} ({f['precision']:.2f}/{f['recall']:.2f})"
                    if f["supported"]
                    else f"only {f['positives']} pos"
                    for f in flags.values()
                ]
                frames = next(iter(flags.values()))["frames"]
                lines.append(
                    f"{category:9} {method:8} {tolerance:>8} "
                    + " ".join(f"{c:>18}" for c in cells)
                    + f"  ({frames} frames)"
                )
    return "\n".join(lines)


def evaluate_folder(mocap: Path, weights: Path | None = None, subjects: set[str] | None = None) -> dict:
    """``evaluate`` on ``EVAL_VIEWS`` seeded views of each clip in ``mocap`` (optionally only
    the CMU ``subjects``), with the network and baseline from ``weights``."""
    from .contacts import DEFAULT_WEIGHTS, load_model

    path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
    views = load_views(Path(mocap), EVAL_VIEWS, EVAL_SEED, subjects)
    if not views:
        raise ConfigError(f"no clips of subjects {sorted(subjects or ())} in {mocap}")
    return evaluate(views, load_model(path), load_baseline(path))
