"""The height of the surface the subject stands on, followed through a clip.

The floor found before tracking (``physcap.calibration``) is where the subject stood then.
A subject can step or jump down from it (the real sports2d clip: from the top of a utility
box to the grass about 1.5 m lower, out of sight behind the box) or up onto something.
Stage III knows one floor, z = 0; the capture gives it poses relative to the support height
followed here and puts its results back.

The support moves only on sustained evidence, never on one frame: down when Stage I's lowest
contact point stays more than ``drop`` below it (a person cannot stand in the floor; Stage
I's feet are a few centimetres off it, 20 cm at worst on the real clips with a good floor),
up when a contact point Stage II flags as planted stays more than ``rise`` above it (feet
are high in a jump, but not planted). It then moves to the median of those frames' lowest
points.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

FloatArray = NDArray[np.float64]


class SupportHeight:
    """``update`` per frame with Stage I's contact points' heights and Stage II's flags; ``height`` (world z)."""

    def __init__(self, fps: float, drop: float = 0.3, rise: float = 0.3, settle: float = 0.1) -> None:
        if not (fps > 0.0 and drop > 0.0 and rise > 0.0 and settle > 0.0):
            raise ConfigError("support height: fps, drop, rise and settle must be positive")
        self.drop, self.rise = drop, rise
        self.frames = max(1, round(settle * fps))
        self.height = 0.0
        self.changes: list[tuple[float, float]] = []  # (time, new height)
        self._below: list[float] = []
        self._above: list[float] = []

    def update(self, t: float, heights: FloatArray, planted: NDArray[np.bool_]) -> bool:
        """Take one valid frame's contact point heights (4,) (world z) and Stage II's flags (4,);
        True when the support height moved."""
        relative = np.asarray(heights, dtype=np.float64) - self.height
        lowest = float(relative.min())
        self._below = self._below + [lowest] if lowest < -self.drop else []
        flagged = relative[np.asarray(planted, dtype=bool)]
        lowest_planted = float(flagged.min()) if flagged.size else -np.inf
        self._above = self._above + [lowest_planted] if lowest_planted > self.rise else []
        for run in (self._below, self._above):
            if len(run) >= self.frames:
                self.height += float(np.median(run))
                self.changes.append((t, self.height))
                self._below, self._above = [], []
                return True
        return False
