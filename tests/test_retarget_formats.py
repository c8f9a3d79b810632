"""Rigs and sources in the exporters' formats: USD, glTF and our JSON, written by
``exporters.save``, read back by ``load_rig``/``exporters.load``, through the solve and the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physcap.exporters.timing import frame_timing
from physcap.retarget import metrics
from physcap.retarget.batch import read_clip
from physcap.retarget.mapping import preset, suggest_mapping
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import Rig, load_rig, rig_from_skeleton
from physcap.retarget.solve import Retargeter
from shared_paths import CMU
from typer.testing import CliRunner

from physcap import exporters
from physcap.cli import app
from physcap.mocap import CMU_METRES_PER_UNIT
from physcap.records import Clip

RIG_SUFFIXES = (".usda", ".usdc", ".gltf", ".glb", ".json")


@pytest.fixture(scope="module")
def walk(cmu_walk: Path) -> Clip:
    return read_clip(cmu_walk, metres_per_unit=CMU_METRES_PER_UNIT)


def rest_clip(rig: Rig) -> Clip:
    """One frame of ``rig`` at rest: what a rig file written by an exporter holds."""
    skeleton = rig.skeleton
    return Clip(skeleton, np.zeros(1), skeleton.offsets[:1].copy(), skeleton.rest_rotations[None].copy())


def rest_positions(rig: Rig) -> np.ndarray:
    return rig.rest_transforms()[0]


@pytest.mark.parametrize("suffix", RIG_SUFFIXES)
def test_a_reference_rig_saved_by_the_exporters_retargets_as_the_original(
    tmp_path: Path, walk: Clip, suffix: str
) -> None:
    original = reference_rig("ue5", pose="a", axes="x")
    path = tmp_path / f"ue5{suffix}"
    exporters.save(rest_clip(original), path)
    rig = load_rig(path)
    assert rig.names == original.names and rig.skeleton.parents == original.skeleton.parents
    # glTF stores float32: rest positions within a few micrometres.
    np.testing.assert_allclose(rest_positions(rig), rest_positions(original), atol=1e-5)
    source = rig_from_skeleton(walk.skeleton, name="cmu_02")
    source_map = suggest_mapping(source)
    expected = Retargeter(original, preset("ue5"), source, source_map).retarget(walk)
    out = Retargeter(rig, preset("ue5"), source, source_map).retarget(walk)
    np.testing.assert_array_equal(out.contacts, expected.contacts)
    np.testing.assert_allclose(out.world_positions(), expected.world_positions(), atol=1e-4)


@pytest.mark.parametrize("suffix", [".usda", ".glb"])
def test_a_cmu_clip_saved_as_usd_or_gltf_is_a_rig(tmp_path: Path, walk: Clip, suffix: str) -> None:
    path = tmp_path / f"cmu_02_01{suffix}"
    exporters.save(walk, path)
    rig = load_rig(path)
    assert rig.names == walk.skeleton.names
    original = rig_from_skeleton(walk.skeleton)
    np.testing.assert_allclose(rest_positions(rig), rest_positions(original), atol=1e-5)
    # Another subject's run onto the saved CMU rig: the bones point as the source's.
    run = read_clip(CMU / "16_35.bvh", metres_per_unit=CMU_METRES_PER_UNIT)
    source = rig_from_skeleton(run.skeleton, name="cmu_16")
    retargeter = Retargeter(rig, suggest_mapping(rig), source, suggest_mapping(source))
    out = retargeter.retarget(run)
    links, target_dirs = metrics.bone_directions(retargeter.target, out.world_positions())
    source_links, source_dirs = metrics.bone_directions(retargeter.source, run.world_positions())
    upper = [link for link in links if link in source_links and not link[2:].startswith(("thigh", "shank"))]
    angles = metrics.angles_deg(
        target_dirs[:, [links.index(link) for link in upper]],
        source_dirs[:, [source_links.index(link) for link in upper]],
    )
    assert np.median(angles) < 1e-3


@pytest.mark.parametrize(("fmt", "suffix"), [("usd", ".usda"), ("gltf", ".glb"), ("json", ".json")])
def test_cli_writes_clips_that_read_back(tmp_path: Path, walk: Clip, fmt: str, suffix: str) -> None:
    rig_path = tmp_path / "mixamo.glb"
    exporters.save(rest_clip(reference_rig("mixamo")), rig_path)
    usd_source = tmp_path / "walk_usd.usda"  # a source in USD too, beside the BVH one
    exporters.save(walk, usd_source)
    sources = [CMU / "02_01.bvh", usd_source]
    result = CliRunner().invoke(
        app,
        [
            "retarget",
            *map(str, sources),
            "--rig",
            str(rig_path),
            "--map",
            "mixamo",
            "--out",
            str(tmp_path / "out"),
            "--format",
            fmt,
            "--src-units",
            str(CMU_METRES_PER_UNIT),
            "-j",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "retargeted 2 of 2 clips" in result.output
    rig = load_rig(rig_path)
    source = rig_from_skeleton(walk.skeleton, name="cmu_02")
    expected = Retargeter(rig, preset("mixamo"), source, suggest_mapping(source), fps=walk.fps).retarget(walk)
    for stem in ("02_01", "walk_usd"):
        written = exporters.load(tmp_path / "out" / f"{stem}{suffix}")
        assert written.skeleton.names == rig.names and written.n_frames == walk.n_frames
        # Written at CMU's exact 120 fps (its files say 0.0083333 s a frame: exporters.timing).
        np.testing.assert_allclose(written.times, frame_timing(walk.times).seconds, atol=1e-6)
        # USD and glTF keep float32 or text precision; millimetres would show a wrong pose.
        np.testing.assert_allclose(written.world_positions(), expected.world_positions(), atol=1e-4)
