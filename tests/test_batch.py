"""``physcap batch``: takes from manifests, the local pool and a real Ray cluster (started here,
on 127.0.0.1, stopped after), byte-identical outputs, skips, failures, retries, killed workers."""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
from physcap.retarget.reference import reference_rig
from physcap.retarget.rig import description_from_rig
from shared_paths import CMU, DATA
from typer.testing import CliRunner

from physcap import exporters
from physcap.batch import (
    CAPTURE_REPORT,
    FORMAT_SUFFIXES,
    REPORT,
    RUNNING,
    BatchOptions,
    manifest_takes,
    run_batch,
    take_hash,
    takes_from_inputs,
)
from physcap.cli import app
from physcap.errors import ConfigError

# Every test here takes seconds (captures, subprocesses, servers): left out of make test-fast.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "assets" / "samples" / "cmu_09_12_keypoints.npz"
VIDEO = DATA / "video" / "pose2sim_balancing_cam01.mp4"
FAIR_RIG = DATA / "mocap" / "other" / "fair1_dab.bvh"
RAY_BIN = Path(sys.executable).with_name("ray")
# Wall-clock measurements: the only parts of the reports that differ between two runs.
LONG_TAKE_FRAMES = 240  # a take still running when its worker is killed half a second in
TIMINGS = {"seconds", "worker", "stages_ms", "fps", "setup_s", "latency_ms", "latency_after_cnn_ms"}


@pytest.fixture(scope="module")
def rigs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the mixamo reference rig as a description, beside the real fair1 BVH rig."""
    folder = tmp_path_factory.mktemp("rigs")
    rig = description_from_rig(reference_rig("mixamo"), up="y", metres_per_unit=0.01)
    (folder / "mixamo.json").write_text(json.dumps(rig))
    return folder


@pytest.fixture(scope="module")
def manifest(rigs: Path) -> Path:
    """Seven takes: recorded keypoints and a real video captured (the first also onto a rig),
    four CMU clips retargeted onto two rigs, one truncated clip that fails."""
    bad = rigs / "truncated.bvh"
    bad.write_text((CMU / "02_01.bvh").read_text()[:3000])
    both = f"mixamo.json;{FAIR_RIG}"
    rows = [
        {
            "input": str(SAMPLE),
            "name": "keypoints",
            "frames": 24,
            "rig": "mixamo.json",
            "map": "mixamo",
            "format": "usda;bvh",
        },
        {"input": str(VIDEO), "frames": 12, "format": "glb", "height": 1.7},
        {"input": str(CMU / "09_03.bvh"), "rig": both, "map": "mixamo;", "format": "usda;usdc;json;gltf"},
        {"input": str(CMU / "09_02.bvh"), "rig": both, "format": "bvh;glb"},
        {"input": str(CMU / "09_04.bvh"), "rig": both, "format": "usdc"},
        {"input": str(CMU / "09_05.bvh"), "rig": "mixamo.json", "format": "json"},
        {"input": "truncated.bvh", "rig": "mixamo.json"},
    ]
    path = rigs / "takes.json"
    path.write_text(json.dumps(rows))
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory: pytest.TempPathFactory):
    """A real one-node Ray cluster (``ray start --head``, 2 CPUs, on 127.0.0.1), its logs,
    temporary files and token (Ray's token authentication is on) in a folder of the test;
    yields its address. ``ray start --block`` runs in a session of its own, so every process of
    the cluster is in its process group: stopped after by SIGTERM, then the group killed."""
    temp = tmp_path_factory.mktemp("ray")
    token = temp / "auth_token"
    token.write_text(secrets.token_hex(32))
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_AUTH_TOKEN_PATH": str(token)}
    saved = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)  # the driver's (this process's) token
    head = subprocess.Popen(
        [
            str(RAY_BIN),
            "start",
            "--head",
            "--block",
            f"--port={port}",
            "--node-ip-address=127.0.0.1",
            "--num-cpus=2",
            f"--temp-dir={temp}",
            "--include-dashboard=false",
            "--disable-usage-stats",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        _wait_for_port(port, head)
        yield f"127.0.0.1:{port}"
    finally:
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=5)  # Ray drains for up to 30 s; the tests' work is over
        except subprocess.TimeoutExpired:
            pass
        if _group_alive(head.pid):
            os.killpg(head.pid, signal.SIGKILL)
        head.wait()
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = saved
        deadline = time.monotonic() + 10
        while _group_alive(head.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
    assert not _group_alive(head.pid), "a Ray process outlived the cluster"


def _wait_for_port(port: int, head: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if head.poll() is not None:
            raise RuntimeError(f"ray start exited with {head.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError("the Ray head did not open its port")


def _without_timings(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _files(out: Path) -> dict[str, Path]:
    return {str(p.relative_to(out)): p for p in sorted(out.rglob("*")) if p.is_file()}


def test_local_and_ray_write_the_same_bytes(manifest: Path, ray_cluster: str, tmp_path: Path) -> None:
    takes = takes_from_inputs([str(manifest)], {})
    assert len(takes) == 7 and {t.kind for t in takes} == {"capture", "retarget"}
    local = run_batch(takes, BatchOptions(tmp_path / "local", "local", jobs=2))
    ray = run_batch(takes, BatchOptions(tmp_path / "ray", "ray", jobs=2, address=ray_cluster))
    for results in (local, ray):
        assert [r.status for r in results] == ["ok"] * 6 + ["failed"]
        assert results[-1].error.startswith(
            f"{manifest.parent / 'truncated.bvh'}: line 128: expected 'CHANNELS'"
        )
    assert {r.worker["pid"] for r in ray[:6]}.isdisjoint({r.worker["pid"] for r in local[:6]})
    local_files, ray_files = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert local_files.keys() == ray_files.keys()
    animations = [
        name for name in local_files if Path(name).name not in (REPORT, CAPTURE_REPORT, "summary.json")
    ]
    assert len(animations) == 4 + 1 + 2 * 5 + 2 * 2 + 2 + 1  # a .gltf brings its .bin
    for name in animations:
        assert local_files[name].read_bytes() == ray_files[name].read_bytes(), name
    for name in local_files.keys() - set(animations):
        assert _without_timings(json.loads(local_files[name].read_text())) == _without_timings(
            json.loads(ray_files[name].read_text())
        ), name
    # What was written is real animation: the captured take and a retargeted clip read back.
    captured = exporters.load(tmp_path / "ray" / "keypoints" / "keypoints.bvh")
    assert captured.n_frames == 24 and local[0].plausibility["final"]["pnp"] is not None
    moved = exporters.load(tmp_path / "ray" / "09_03" / "fair1_dab" / "09_03.usdc")
    assert moved.n_frames == 128 and moved.skeleton.names[0] == "Hips"
    assert json.loads((tmp_path / "ray" / "pose2sim_balancing_cam01" / CAPTURE_REPORT).read_text())[
        "subject"
    ]["height_m"] == pytest.approx(1.7)
    report = json.loads((tmp_path / "ray" / "09_03" / REPORT).read_text())
    assert len(report["outputs"]) == 10 and "fair1_dab/09_03.bin" in report["outputs"]
    summary = json.loads((tmp_path / "ray" / "summary.json").read_text())
    assert (summary["ok"], summary["failed"], summary["skipped"]) == (6, 1, 0)


def test_a_rerun_skips_every_take_done(manifest: Path, tmp_path: Path) -> None:
    retargets = [t for t in takes_from_inputs([str(manifest)], {}) if t.kind == "retarget"]
    out = tmp_path / "out"
    first = run_batch(retargets, BatchOptions(out))
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.*") if p.name != "summary.json"}
    rows = [row for row in json.loads(manifest.read_text()) if row["input"].endswith(".bvh")]
    again_manifest = manifest.with_name("retargets.json")
    again_manifest.write_text(json.dumps(rows))
    runner = CliRunner()
    again = runner.invoke(app, ["batch", str(again_manifest), "--out", str(out)])
    assert again.exit_code == 1  # the truncated clip fails again; nothing else was redone
    assert "skipped" in again.output and "line 128: expected 'CHANNELS'" in again.output
    summary = json.loads((out / "summary.json").read_text())
    assert [r["status"] for r in summary["results"]] == ["skipped"] * 4 + ["failed"]
    assert [r.status for r in first] == ["ok"] * 4 + ["failed"]
    assert all(p.stat().st_mtime_ns == stamp for p, stamp in stamps.items() if "truncated" not in str(p))
    # A changed output, or changed settings, is no longer up to date.
    (out / "09_05" / "mixamo" / "09_05.json").write_text("{}")
    changed = [t if t.name != "09_02" else replace(t, formats=("bvh",)) for t in retargets]
    assert take_hash(changed[1]) != take_hash(retargets[1])
    results = run_batch(changed[:4], BatchOptions(out))
    assert [r.status for r in results] == ["skipped", "ok", "skipped", "ok"]
    assert exporters.load(out / "09_05" / "mixamo" / "09_05.json").n_frames == 143


def _kill_once_running(marker: Path, killed: list[int]) -> None:
    """Kill (SIGKILL) the worker named in ``marker`` half a second after it starts the take."""
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            pid = json.loads(marker.read_text())["pid"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.02)
            continue
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)
        return


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_a_killed_worker_loses_only_its_take(
    manifest: Path, ray_cluster: str, tmp_path: Path, engine: str
) -> None:
    takes = takes_from_inputs([str(manifest)], {})
    long_take = replace(takes[0], frames=LONG_TAKE_FRAMES, rigs=())
    batch = [long_take, *takes[2:6]]
    out, killed = tmp_path / "out", []
    killer = threading.Thread(target=_kill_once_running, args=(out / long_take.name / RUNNING, killed))
    killer.start()
    options = BatchOptions(out, engine, jobs=2, retry=1, address=ray_cluster if engine == "ray" else None)
    results = run_batch(batch, options)
    killer.join()
    assert len(killed) == 1
    assert [r.status for r in results] == ["ok"] * 5
    assert results[0].attempts == 2 and results[0].worker["pid"] != killed[0]
    assert [r.attempts for r in results[1:]] == [1] * 4  # the others were not lost
    assert exporters.load(out / long_take.name / f"{long_take.name}.usda").n_frames == LONG_TAKE_FRAMES
    assert not (out / long_take.name / RUNNING).exists()


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_frames_are_counted_as_they_are_posed(
    manifest: Path, ray_cluster: str, tmp_path: Path, engine: str
) -> None:
    takes = takes_from_inputs([str(manifest)], {})
    batch = [replace(takes[0], frames=LONG_TAKE_FRAMES, rigs=()), takes[2]]
    seen: list[int] = []
    options = BatchOptions(tmp_path / "out", engine, jobs=2, address=ray_cluster if engine == "ray" else None)
    results = run_batch(batch, options, on_frames=seen.append)
    assert [r.status for r in results] == ["ok", "ok"]
    assert seen == sorted(seen) and seen[-1] == sum(r.frames for r in results) == LONG_TAKE_FRAMES + 128
    # The capture's frames were counted while it ran, not only once it was done.
    assert any(0 < frames < LONG_TAKE_FRAMES for frames in seen), seen


def test_without_retry_the_killed_take_fails_in_one_line(manifest: Path, tmp_path: Path) -> None:
    take = takes_from_inputs([str(manifest)], {})[0]
    take = replace(take, frames=LONG_TAKE_FRAMES, rigs=())
    out, killed = tmp_path / "out", []
    killer = threading.Thread(target=_kill_once_running, args=(out / take.name / RUNNING, killed))
    killer.start()
    results = run_batch(
        [take, takes_from_inputs([str(CMU / "09_03.bvh")], {"rig": [FAIR_RIG]})[0]], BatchOptions(out, jobs=2)
    )
    killer.join()
    assert [r.status for r in results] == ["failed", "ok"]
    assert results[0].error == "worker process died (killed, or out of memory) while on this take"
    assert json.loads((out / "summary.json").read_text())["failed"] == 1


def test_manifest_rows_are_checked_each_in_one_line(rigs: Path, tmp_path: Path) -> None:
    path = tmp_path / "takes.csv"
    path.write_text(
        "input,rig,height,frames,format\n"
        f"{CMU / '09_03.bvh'},{rigs / 'mixamo.json'},,,bvh\n"
        f"{SAMPLE},,tall,,usda\n"
        f"{CMU / 'missing.bvh'},{rigs / 'mixamo.json'},,,bvh\n"
        f"{CMU / '09_02.bvh'},,,,bvh\n"
        f"{SAMPLE},,3.1,,usda\n"
        f"{SAMPLE},,,0,usda\n"
        f"{CMU / '09_04.bvh'},{rigs / 'mixamo.json'},,,abc\n"
    )
    with pytest.raises(ConfigError) as caught:
        manifest_takes(path, {})
    lines = str(caught.value).splitlines()
    assert lines == [
        f"{path} row 3: height: expected a number, got 'tall'",
        f"{path} row 4: input: {CMU / 'missing.bvh'} does not exist",
        f"{path} row 5: input {CMU / '09_02.bvh'} is an animation: give a rig to retarget it onto",
        f"{path} row 6: subject height must be between 0.5 and 2.5 m, got 3.1",
        f"{path} row 7: frames: expected at least 1, got 0",
        f"{path} row 8: format abc: expected some of {', '.join(FORMAT_SUFFIXES)}",
    ]
    with pytest.raises(ConfigError, match=r"row 1: unknown column 'speed'"):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps([{"input": str(SAMPLE), "speed": 2}]))
        takes_from_inputs([str(bad)], {})
    with pytest.raises(ConfigError, match="takes would share an output folder: 09_03"):
        takes_from_inputs(
            [str(CMU / "09_03.bvh"), str(CMU / "09_03.bvh")], {"rig": [str(rigs / "mixamo.json")]}
        )
    runner = CliRunner()
    refused = runner.invoke(app, ["batch", str(path), "--out", str(tmp_path / "out")])
    assert refused.exit_code == 2 and "row 3: height" in refused.output and not (tmp_path / "out").exists()
