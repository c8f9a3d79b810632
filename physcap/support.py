"""The height of the surface the subject stands on, followed through a clip.

The floor found before tracking (``physcap.calibration``) is where the subject stood then.
A subject can step or jump down from it (the real sports2d clip: from the top of a utility
box to the grass about 2 m lower, out of sight behind the box) or up onto something.
Stage III knows one floor, z = 0; the capture gives it poses relative to the support height
followed here and puts its results back.

The support moves only where a foot rests, never for a foot in flight. Two rules, on Stage
I's contact points and Stage II's planted flags:

- **A foot resting at a new height**: for ``rest_time`` a foot is flagged planted on every
  frame, is the body's lowest (no other contact point more than ``rest_spread`` under it), its
  centre moves less than ``rest_speed`` on average and its lowest point stays within
  ``rest_spread`` of one height, more than ``step`` from the support. The support moves to the
  median of that point's heights. A foot in flight stays within ``rest_spread`` of its apex for
  2 sqrt(2 rest_spread / g) = 0.35 s, less than ``rest_time``, flagged or not.
- **The feet under the support**: Stage I's lowest contact point stays more than ``drop``
  under the support, within ``rest_spread`` of one height (resting there, not falling
  through), for ``rest_time``; or for only ``drop_time`` when it is more than ``sure_drop``
  under, further than any error of Stage I's. Nobody stands in the floor, so this needs no
  flags: it follows a subject who lands and walks on (sports2d: seen for 0.67 s after landing
  2 m down, never with a planted foot for the whole ``rest_time``). The support moves to the
  median of those lowest points, then settles: the feet may still have been coming down, so
  where the lowest point next stays within ``rest_spread`` of one height for ``rest_time``,
  starting within ``rest_time`` of the move, the support takes the median of that rest (the
  same change).

Time is counted, not frames: each frame stands for one frame interval, and a rule holds when
its frames cover its duration, the same at any frame rate.
"""

from __future__ import annotations

import math
from collections import deque
from statistics import median
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .arrays import FloatArray
from .errors import ConfigError

FEET = ((0, 1), (2, 3))  # rows of ``CONTACT_NAMES`` (l_heel, l_forefoot, r_heel, r_forefoot) per foot
_EPSILON_S = 1e-6  # timestamps are sums of frame intervals: 3 / 30 s must count as 0.1 s


class _Seen(NamedTuple):
    """One valid frame as the rules need it (plain floats: the rules run every frame)."""

    t: float
    lowest: float  # the lowest contact point's height (world z)
    feet: tuple[float, float]  # each foot's lowest point's height
    centres: tuple[tuple[float, float], tuple[float, float]]  # each foot's centre (world x, y)


class SupportHeight:
    """``update`` per valid frame with Stage I's contact points and Stage II's flags;
    ``height`` (world z), ``changes`` [(time, new height)]; ``forget`` when the subject was lost.

    - ``step`` (m): the smallest change followed on a resting foot: above Stage I's error on a
      resting foot's height (up to 0.2 m on the real clips with a good floor), below a box or
      a chair seat;
    - ``rest_time`` (s): module docstring; a foot rests this long in a slow walk's stance;
    - ``rest_speed`` (m/s): between a planted foot (still) and a swinging one (2-4 m/s on
      average over a step); Stage I's depth noise moves a still foot 0.1-0.9 m in
      ``rest_time`` on the real clips, so there the rule is cautious: a missed change leaves
      the support where it was, a wrong one moves the whole body;
    - ``rest_spread`` (m): module docstring (a foot in flight); Stage I's still feet span
      0.05-0.19 m of height over ``rest_time`` on the real clips;
    - ``drop`` (m): beyond Stage I's feet under the floor once it has settled (0.2 m at worst
      on the real clips); they reach 0.5 m in the first frames after a cold start, for about
      0.2 s (sports2d), shorter than ``rest_time``;
    - ``sure_drop`` (m): twice that worst error; a step or jump down from a box or a wall;
    - ``drop_time`` (s): longer than a glitch of a frame or two, short enough to follow a
      subject who lands and walks on.
    """

    def __init__(
        self,
        fps: float,
        step: float = 0.3,
        rest_time: float = 0.4,
        rest_speed: float = 1.0,
        rest_spread: float = 0.15,
        drop: float = 0.3,
        sure_drop: float = 1.0,
        drop_time: float = 0.1,
    ) -> None:
        settings = {
            "fps": fps,
            "step": step,
            "rest_time": rest_time,
            "rest_speed": rest_speed,
            "rest_spread": rest_spread,
            "drop": drop,
            "sure_drop": sure_drop,
            "drop_time": drop_time,
        }
        for name, value in settings.items():
            if not (np.isfinite(value) and value > 0.0):
                raise ConfigError(f"support height: {name} must be a positive number, got {value}")
        if rest_spread >= step:
            raise ConfigError(f"support height: rest_spread ({rest_spread} m) must be under step ({step} m)")
        if sure_drop < drop:
            raise ConfigError(f"support height: sure_drop ({sure_drop} m) must be at least drop ({drop} m)")
        self.frame_time = 1.0 / fps
        self.step, self.rest_time, self.rest_spread = step, rest_time, rest_spread
        self.rest_reach = rest_speed * rest_time  # m: how far a foot resting for rest_time may drift
        self.drop, self.sure_drop, self.drop_time = drop, sure_drop, drop_time
        self.height = 0.0
        self.changes: list[tuple[float, float]] = []  # (time, new height)
        self.below = False  # the last frame's feet are more than ``drop`` under the support
        self._seen: deque[_Seen] = deque()
        self._keep = max(rest_time, drop_time)
        self._resting_since = [np.inf, np.inf]  # per foot: the first frame of its current rest (s)
        self._settle_by = -np.inf  # after a quick move down: the latest start of the rest it settles on

    def forget(self) -> None:
        """Drop the evidence so far: frames before the subject was lost say nothing of where
        the subject stands now."""
        self._seen.clear()
        self._resting_since = [np.inf, np.inf]
        self._settle_by = -np.inf
        self.below = False

    def update(self, t: float, points: FloatArray, planted: NDArray[np.bool_]) -> bool:
        """Take one valid frame's contact points (4, 3) (world, ``CONTACT_NAMES``) and Stage II's
        flags (4,); True when the support height moved."""
        p = np.asarray(points, dtype=np.float64).tolist()
        flags = np.asarray(planted, dtype=bool).tolist()
        feet = (min(p[0][2], p[1][2]), min(p[2][2], p[3][2]))
        lowest = min(feet)
        centres = tuple((0.5 * (p[a][0] + p[b][0]), 0.5 * (p[a][1] + p[b][1])) for a, b in FEET)
        seen = self._seen
        seen.append(_Seen(t, lowest, feet, centres))
        while len(seen) > 1 and self._covers(seen[1].t, t, self._keep):
            seen.popleft()
        target, settled, quick = None, False, False
        self.below = lowest < self.height - self.drop
        if self._settle_by > -np.inf:
            target = self._settled()
            settled = target is not None
        if target is None and self.below:
            target, quick = self._under()
        rest_window = None
        for foot, (a, b) in enumerate(FEET):
            resting = (flags[a] or flags[b]) and feet[foot] <= lowest + self.rest_spread
            if not resting:
                self._resting_since[foot] = np.inf
                continue
            self._resting_since[foot] = min(self._resting_since[foot], t)
            # Its heights are within rest_spread of this one, so their median is within step
            # of the support unless this one is over step - rest_spread away: the usual case.
            if target is None and abs(feet[foot] - self.height) > self.step - self.rest_spread:
                rest_window = rest_window or self._window(self.rest_time)
                target = self._resting(foot, rest_window)
        if target is None:
            return False
        self.height = target
        if settled:  # the same step, now where the feet came to rest
            self.changes[-1] = (self.changes[-1][0], target)
        else:
            self.changes.append((t, target))
        self.forget()
        if quick:  # the feet may still have been coming down
            self._settle_by = t + self.rest_time
        return True

    def _covers(self, first: float, last: float, duration: float) -> bool:
        """Whether frames from ``first`` to ``last`` (s), each one frame interval long, cover ``duration``."""
        return last - first + self.frame_time >= duration - _EPSILON_S

    def _window(self, duration: float) -> list[_Seen]:
        """The latest frames that cover ``duration``, oldest first; empty while too few are seen."""
        t = self._seen[-1].t
        frames = []
        for seen in reversed(self._seen):
            frames.append(seen)
            if self._covers(seen.t, t, duration):
                return frames[::-1]
        return []

    def _under(self) -> tuple[float | None, bool]:
        """The new height when the feet have rested under the support (or None), and whether
        it was found in ``drop_time``, the feet more than ``sure_drop`` under it, not ``rest_time``."""
        frames = self._window(self.drop_time)
        quick = bool(frames) and max(f.lowest for f in frames) < self.height - self.sure_drop
        if not quick:
            frames = self._window(self.rest_time)
        if not frames:
            return None, False
        heights = [f.lowest for f in frames]
        if max(heights) >= self.height - self.drop or max(heights) - min(heights) > self.rest_spread:
            return None, False
        return median(heights), quick

    def _settled(self) -> float | None:
        """After a move under the support: the height where the lowest point then rests for
        ``rest_time``, if that rest starts within ``rest_time`` of the move."""
        frames = self._window(self.rest_time)
        if not frames:
            return None
        if frames[0].t > self._settle_by:
            self._settle_by = -np.inf
            return None
        heights = [f.lowest for f in frames]
        if max(heights) - min(heights) > self.rest_spread:
            return None
        self._settle_by = -np.inf
        height = median(heights)
        return height if height != self.height else None

    def _resting(self, foot: int, frames: list[_Seen]) -> float | None:
        """The new height when ``foot`` has rested over ``frames`` (``rest_time``) at one more
        than ``step`` away."""
        if not frames or frames[0].t < self._resting_since[foot]:
            return None
        heights = [f.feet[foot] for f in frames]
        if max(heights) - min(heights) > self.rest_spread:
            return None
        x = [f.centres[foot][0] for f in frames]
        y = [f.centres[foot][1] for f in frames]
        if math.hypot(max(x) - min(x), max(y) - min(y)) > self.rest_reach:
            return None
        height = median(heights)
        return height if abs(height - self.height) > self.step else None
