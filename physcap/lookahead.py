"""Stage III's reference for a recorded input: Stage I's motion smoothed without lag.

Live, Stage III sees each frame as it comes and its PD control lags Stage I's motion (16 ms at
2 Hz with the paper's gains, a frame at 60 fps): on the calibrated lab take a one-frame delay
of Stage I alone moved its input-view reprojection 3 px further off the truth's, and Stage
III's lag is the price of the smoothing that removes Stage I's jitter. A recorded input can be
looked ahead: here each frame's reference is a local quadratic fit to Stage I's poses within
``3 sigma`` on both sides (Gaussian weights of ``sigma`` seconds), whose value, slope and
curvature are the reference pose, velocity and acceleration, the two last fed forward in full
(``PhysicsOptimiser.process``'s ``rates``). The smoothing costs no lag and the PD tracks the
smooth reference closely: what Stage III still changes is what the physics asks.

Frames Stage I had no subject for pass as they are and are not fitted over; a fit uses only the
frames of its own run of valid ones (one-sided at a run's ends, where the quadratic fit keeps
the trend). Each frame is released once the frames it needs have arrived, ``lookahead`` frames
later, so a live source is never given one.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from .arrays import FloatArray
from .errors import ConfigError

Item = TypeVar("Item")

# Gaussian width (s): plain averaging would cut off at about 2.7 Hz, like the PD's own
# bandwidth at the paper's gains (kp 300: 2.8 Hz); the quadratic fit keeps curvature, so its
# cutoff is higher. Measured on the calibrated lab take's four views (the calibration's
# intrinsics and floor; Stage I -> final): input-view e_2D +0.8 / +0.6 / +2.2 / +2.2 px and
# PA-MPJPE -1.4 / -4.8 / -2.8 / -0.3 mm, against +3.1 / +4.5 / +3.1 / +2.5 px and +1.8 / +3.9
# / +0.9 / +0.5 mm taken as it comes; 0.02 and 0.033 s were no better (docs/real-footage-card.md).
SIGMA_S = 0.05
WINDOW_SIGMAS = 3.0


@dataclass(frozen=True, slots=True)
class Reference:
    """One frame's reference: the pose (43,), its velocity and acceleration, or None where
    Stage I had no subject (its pose then passes as it is)."""

    q: FloatArray
    qdot: FloatArray | None
    qddot: FloatArray | None


class Lookahead(Generic[Item]):
    """``push`` each frame's time, Stage I pose and validity with the item that goes with it;
    get back the frames whose reference is ready, in order, as (item, ``Reference``);
    ``flush`` at the end of the input for the rest."""

    def __init__(self, fps: float, sigma_s: float = SIGMA_S) -> None:
        if not (np.isfinite(fps) and fps > 0.0 and np.isfinite(sigma_s) and sigma_s > 0.0):
            raise ConfigError(f"look-ahead: frame rate and sigma must be positive, got {fps} and {sigma_s}")
        self.sigma = sigma_s
        self.radius = WINDOW_SIGMAS * sigma_s  # s on each side
        self.lookahead = max(1, int(np.ceil(self.radius * fps - 1e-9)))  # frames held back
        self._times: deque[float] = deque()
        self._poses: deque[FloatArray] = deque()
        self._valid: deque[bool] = deque()
        self._items: deque[Item] = deque()
        self._next = 0  # index into the deques of the next frame to release

    def push(self, t: float, q: FloatArray, valid: bool, item: Item) -> list[tuple[Item, Reference]]:
        self._times.append(float(t))
        self._poses.append(np.asarray(q, dtype=np.float64))
        self._valid.append(bool(valid))
        self._items.append(item)
        ready = []
        while (
            self._next < len(self._times) and self._times[-1] - self._times[self._next] >= self.radius - 1e-9
        ):
            ready.append(self._release())
        return ready

    def flush(self) -> list[tuple[Item, Reference]]:
        """The frames still held back, with what their windows have."""
        return [self._release() for _ in range(len(self._times) - self._next)]

    def _release(self) -> tuple[Item, Reference]:
        i = self._next
        times, poses, valid = self._times, self._poses, self._valid
        reference = self._fit(i) if valid[i] else Reference(poses[i], None, None)
        item = self._items[i]
        self._next += 1
        # A window reaches one radius back from the next frame to release (or the newest one):
        # older frames are no longer needed.
        oldest_needed = times[min(self._next, len(times) - 1)] - self.radius - 1e-9
        while self._next > 0 and times[0] < oldest_needed:
            for queue in (times, poses, valid, self._items):
                queue.popleft()
            self._next -= 1
        return item, reference

    def _fit(self, i: int) -> Reference:
        """The weighted quadratic fit around frame ``i``, over its run of valid frames."""
        times, valid = self._times, self._valid
        t0 = times[i]
        first, last = i, i
        while first > 0 and valid[first - 1] and t0 - times[first - 1] <= self.radius + 1e-9:
            first -= 1
        while last + 1 < len(times) and valid[last + 1] and times[last + 1] - t0 <= self.radius + 1e-9:
            last += 1
        tau = np.array([times[j] - t0 for j in range(first, last + 1)])
        if tau.size < 3:  # too few neighbours to fit a curve: the pose as it is, at rest
            q = self._poses[i]
            return Reference(q, np.zeros_like(q), np.zeros_like(q))
        weights = np.exp(-0.5 * (tau / self.sigma) ** 2)
        basis = np.stack((np.ones_like(tau), tau, 0.5 * tau * tau), axis=1) * np.sqrt(weights)[:, None]
        poses = np.array([self._poses[j] for j in range(first, last + 1)]) * np.sqrt(weights)[:, None]
        coefficients, *_ = np.linalg.lstsq(basis, poses, rcond=None)
        return Reference(coefficients[0], coefficients[1], coefficients[2])
