"""Every registered format: save, load, same motion; and what save does with bad input."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from compare import assert_same_motion, same_rotations
from physcap.exporters import EXPORTERS, READERS, load, save

from physcap.errors import ConfigError, FormatError
from physcap.files import write_atomic_group
from physcap.records import Clip


def test_every_exporter_has_a_reader() -> None:
    assert set(EXPORTERS) == set(READERS) == {"bvh", "json", "fbx", "gltf", "glb", "usda", "usdc"}


@pytest.mark.parametrize("extension", sorted(EXPORTERS))
@pytest.mark.parametrize("clip_name", ["cmu_clip", "character_clip"])
def test_save_then_load_gives_the_same_motion(
    extension: str, clip_name: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    clip: Clip = request.getfixturevalue(clip_name)
    path = tmp_path / f"walk.{extension}"
    written = save(clip, path)
    assert written[0] == path and all(p.is_file() for p in written)
    assert sorted(tmp_path.iterdir()) == sorted(written)  # no temporary file left behind
    assert_same_motion(load(path), clip)


@pytest.mark.parametrize("extension", ["usda", "json", "gltf", "glb", "fbx"])
def test_rest_rotations_survive_formats_that_store_them(
    extension: str, rig_clip: Clip, tmp_path: Path
) -> None:
    path = tmp_path / f"rig.{extension}"
    save(rig_clip, path)
    back = load(path)
    assert_same_motion(back, rig_clip)
    assert same_rotations(back.skeleton.rest_rotations, rig_clip.skeleton.rest_rotations).max() < 1e-5


def test_gltf_writes_its_buffer_beside_it(character_clip: Clip, tmp_path: Path) -> None:
    written = save(character_clip, tmp_path / "Take.GLTF")
    assert [p.name for p in written] == ["Take.GLTF", "Take.bin"]
    assert '"uri": "Take.bin"' in written[0].read_text()


def test_unknown_extension(character_clip: Clip, tmp_path: Path) -> None:
    with pytest.raises(
        FormatError, match=r"unknown file extension '\.abc'.*known: bvh, fbx, glb, gltf, json"
    ):
        save(character_clip, tmp_path / "walk.abc")
    with pytest.raises(FormatError, match="unknown file extension"):
        load(tmp_path / "walk")
    assert not list(tmp_path.iterdir())


def test_unknown_option_is_a_config_error(character_clip: Clip, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unexpected keyword argument 'fps'"):
        save(character_clip, tmp_path / "walk.bvh", fps=30)
    with pytest.raises(ConfigError, match="up axis"):
        save(character_clip, tmp_path / "walk.usda", up="x")
    with pytest.raises(ConfigError, match="metres_per_unit"):
        save(character_clip, tmp_path / "walk.json", metres_per_unit=0.0)
    assert not list(tmp_path.iterdir())


def test_unwritable_path(character_clip: Clip, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        save(character_clip, tmp_path / "missing" / "walk.bvh")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="cannot write"):
        save(character_clip, blocker / "walk.glb")


def test_clip_with_nan_writes_nothing_and_keeps_the_old_file(character_clip: Clip, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="NaN"):
        replace(character_clip, root_positions=np.full_like(character_clip.root_positions, np.nan))
    # A clip whose array was changed after its checks ran (records cannot stop that) is caught by save.
    positions = character_clip.root_positions.copy()
    positions[5, 2] = np.nan
    broken = replace(character_clip)
    object.__setattr__(broken, "root_positions", positions)
    path = tmp_path / "walk.gltf"
    save(character_clip, path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(FormatError, match="root_positions contain NaN"):
        save(broken, path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_failed_encoding_leaves_no_file(character_clip: Clip, tmp_path: Path) -> None:
    names = tuple("left hand" if n == "l_hand" else n for n in character_clip.skeleton.names)
    spaced = replace(character_clip, skeleton=replace(character_clip.skeleton, names=names))
    with pytest.raises(FormatError, match="'left hand' cannot be written to BVH"):
        save(spaced, tmp_path / "walk.bvh")
    assert not list(tmp_path.iterdir())


def test_a_group_is_written_whole_or_not_at_all(tmp_path: Path) -> None:
    first = tmp_path / "a.gltf"
    first.write_bytes(b"old")
    with pytest.raises(ConfigError, match="does not exist"):
        write_atomic_group({first: b"new", tmp_path / "gone" / "a.bin": b"data"})
    assert first.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["a.gltf"]


def test_missing_library_raises_a_helpful_import_error(
    character_clip: Clip, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pxr", None)  # as if usd-core were not installed
    monkeypatch.delitem(sys.modules, "physcap.exporters.usd", raising=False)
    with pytest.raises(ImportError, match=r"usd files need the usd-core package \(pip install usd-core\)"):
        save(character_clip, tmp_path / "walk.usda")
    assert not list(tmp_path.iterdir())
    save(character_clip, tmp_path / "walk.bvh")  # the other formats do not need it


@pytest.mark.slow
def test_convert_command(cmu_walk: Path, tmp_path: Path, cmu_clip: Clip) -> None:
    target = tmp_path / "walk.glb"
    result = subprocess.run(
        [sys.executable, "-m", "physcap", "convert", str(cmu_walk), str(target), "--source-unit", "0.056444"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "343 frames of 38 joints" in result.stdout
    assert_same_motion(load(target), cmu_clip)
    bad = subprocess.run(
        [sys.executable, "-m", "physcap", "convert", str(target), str(tmp_path / "x.abc")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "unknown file extension '.abc'" in bad.stderr
