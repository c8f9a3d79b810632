"""Clips the exporter tests share (with tests/conftest.py's CMU clip): the character's own clip, a rig
with rest rotations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physcap.character import Character
from physcap.records import Clip


@pytest.fixture(scope="session")
def character_clip(character: Character) -> Clip:
    """Two seconds at 30 fps of random poses inside every joint's range, the root walking and turning."""
    rng = np.random.default_rng(11)
    n = 60
    times = np.arange(n) / 30.0
    qs = np.tile(character.neutral_q(), (n, 1))
    qs[:, 0] = np.linspace(0.0, 2.0, n)
    qs[:, 3:6] = rng.uniform(-np.pi / 2, np.pi / 2, (n, 3)) * [2.0, 0.6, 0.6]
    qs[:, 6:] = rng.uniform(character.q_lower[6:], character.q_upper[6:], (n, 37))
    return character.clip(times, qs)


@pytest.fixture(scope="session")
def rig_clip(cmu_clip: Clip) -> Clip:
    """The CMU motion on a rig whose joints have their own rest orientations (as USD or glTF rigs do)."""
    rest = Rotation.random(len(cmu_clip.skeleton.names), random_state=5).as_quat()
    return replace(cmu_clip, skeleton=replace(cmu_clip.skeleton, rest_rotations=rest))
