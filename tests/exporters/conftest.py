"""Clips the exporter tests share: real CMU mocap, the character's own clip, a rig with rest rotations."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from exporters import bvh
from physcap.character import Character
from physcap.mocap import CMU_METRES_PER_UNIT
from physcap.records import Clip


@pytest.fixture(scope="session")
def cmu_clip(cmu_walk: Path) -> Clip:
    return bvh.loads(cmu_walk.read_text(), metres_per_unit=CMU_METRES_PER_UNIT)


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
