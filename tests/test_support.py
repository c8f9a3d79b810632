"""The support height: follows a sustained step down or up, not a jump or one bad frame."""

from __future__ import annotations

import numpy as np
import pytest

from physcap.errors import ConfigError
from physcap.support import SupportHeight

NONE, BOTH = np.zeros(4, bool), np.ones(4, bool)


def test_a_step_down_moves_the_support_after_the_settling_frames() -> None:
    support = SupportHeight(fps=30.0)
    assert support.frames == 3
    for i in range(20):  # standing, a few centimetres of Stage I noise, one bad frame
        assert not support.update(i / 30, np.full(4, 0.02 * np.sin(i)) - (0.5 if i == 7 else 0.0), BOTH)
    moved = [support.update((20 + i) / 30, np.array([-1.52, -1.50, -1.49, -1.48]) + 0.01 * i, NONE) for i in range(3)]
    assert moved == [False, False, True]
    assert support.height == pytest.approx(-1.51)  # the median of the frames' lowest points
    assert support.changes == [(22 / 30, support.height)]


def test_a_jump_does_not_raise_it_but_planted_feet_above_it_do() -> None:
    support = SupportHeight(fps=30.0)
    for i in range(15):  # in the air, feet flagged by mistake on a frame or two, or not at all
        assert not support.update(i / 30, np.full(4, 0.6), BOTH if i % 3 == 0 else NONE)
    moved = [support.update((15 + i) / 30, np.array([0.4, 0.42, 0.8, 0.8]), np.array([True, True, False, False]))
             for i in range(3)]
    assert moved[-1] and support.height == pytest.approx(0.4)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="positive"):
        SupportHeight(fps=0.0)
