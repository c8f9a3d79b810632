"""The frame rate a file states and where its keys lie: one rule for every writer.

A clip's times carry the noise of whatever made them: sums of 1/60, a BVH ``Frame Time``
printed as 0.0083333 (CMU: 120.00048 fps), float32 glTF keys, millisecond container
timestamps. Written as measured, a file says 60.000000000000014 fps and its keys fall a hair
off whole frames, which a DCC then shows as fractional frames. The rule:

1. **Frames**: each interval counts as a whole number of typical (median) intervals, so a
   dropped frame leaves a gap of two; the measured rate is the frames counted over the clip's
   duration. The times are *regular* when each lies within ``GRID_TOLERANCE`` frames of that
   count's grid, anchored at the first time.
2. **Nice rate**: a regular clip whose measured rate lies within ``RATE_TOLERANCE`` (relative)
   of a whole number of frames per second, or of an NTSC rate N·1000/1001 (23.976, 29.97,
   47.952, 59.94, 119.88, 239.76), takes that exact rate, the nearest one; its keys lie on
   whole frames of it (the first on the whole frame nearest its time when within
   ``GRID_TOLERANCE``, else the grid keeps that fraction of a frame as an offset).
3. Otherwise the measured rate: a regular clip's keys on its own grid, an irregular clip's
   (a webcam's arrival times) at the clip's own times.

A clip that takes a nice rate plays at exactly that rate: its duration changes by at most
``RATE_TOLERANCE`` and no key moves by more than that plus ``GRID_TOLERANCE`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from physcap.arrays import FloatArray

# A fifth of the 0.1 % between a whole rate and its NTSC neighbour (30 and 30000/1001), so the
# two are never confused, yet above the rounding of frame times printed with six decimals up
# to 240 fps (Blender's BVH writer: 0.004167 s is 8e-5 off 1/240; CMU's 0.0083333, 4e-6).
RATE_TOLERANCE = 2e-4
# Millisecond timestamps (Matroska, WebM) are up to 0.5 ms off: 0.03 frames at 60 fps. Within
# 1/20 frame (0.8 ms at 60 fps) of one, a time is that frame's.
GRID_TOLERANCE = 0.05
NTSC_RATES: tuple[Fraction, ...] = tuple(Fraction(n * 1000, 1001) for n in (24, 30, 48, 60, 120, 240))
FALLBACK_RATE = Fraction(30)  # written for a one-frame clip, which has no rate of its own


def nice_rate(fps: float) -> Fraction | None:
    """The whole or NTSC rate nearest ``fps`` when within ``RATE_TOLERANCE`` of it, else None."""
    candidates = [Fraction(round(fps)), *NTSC_RATES] if fps >= 0.5 else list(NTSC_RATES)
    nearest = min(candidates, key=lambda rate: abs(fps / rate - 1.0))
    return nearest if abs(fps / nearest - 1.0) <= RATE_TOLERANCE else None


@dataclass(frozen=True, slots=True)
class FrameTiming:
    """How a clip's times are written.

    ``exact``: the nice rate, or None for a measured one; ``fps``: the rate as a float (the
    double nearest ``exact``); ``frames``: each key's time in frames of the rate (time codes;
    whole numbers on a nice rate's grid); ``seconds``: each key's time as written.
    """

    fps: float
    exact: Fraction | None
    frames: FloatArray
    seconds: FloatArray

    @property
    def frame_time(self) -> float:
        """Seconds per frame: the double nearest the exact interval where the rate is nice."""
        return self.exact.denominator / self.exact.numerator if self.exact is not None else 1.0 / self.fps

    @property
    def on_whole_frames(self) -> bool:
        return bool(np.all(self.frames == np.rint(self.frames)))

    def elapsed(self) -> FloatArray:
        """Each key's time after the first, seconds: on a nice rate from the frames counted,
        so that frame k of 60 is the double nearest k / 60 whatever the first frame."""
        if self.exact is None:
            return self.seconds - self.seconds[0]
        return (self.frames - self.frames[0]) * self.exact.denominator / self.exact.numerator


def frame_timing(times: FloatArray) -> FrameTiming:
    """The rate and key times to write for a clip's ``times`` (F,), increasing (module docstring)."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) == 1:
        return _on_grid(FALLBACK_RATE, times[0], np.zeros(1))
    intervals = np.diff(times)
    counts = np.concatenate([[0.0], np.cumsum(np.rint(intervals / np.median(intervals)))])
    measured = counts[-1] / (times[-1] - times[0])
    drift = (times - times[0]) * measured - counts
    if np.any(np.diff(counts) < 1.0) or np.abs(drift).max() > GRID_TOLERANCE:
        return FrameTiming(float(measured), None, times * measured, times.copy())
    exact = nice_rate(measured)
    if exact is None:
        frames = times[0] * measured + counts
        return FrameTiming(float(measured), None, frames, frames / measured)
    return _on_grid(exact, times[0], counts)


def _on_grid(rate: Fraction, start_time: float, counts: FloatArray) -> FrameTiming:
    """Keys ``counts`` frames of ``rate`` after the first, which starts on the whole frame
    nearest ``start_time`` when within ``GRID_TOLERANCE`` of it."""
    start = start_time * rate.numerator / rate.denominator
    if abs(start - round(start)) <= GRID_TOLERANCE:
        start = float(round(start))
    frames = start + counts
    # frames * 1001 is exact in a double: one rounding, so each time is the double nearest it.
    return FrameTiming(float(rate), rate, frames, frames * rate.denominator / rate.numerator)
