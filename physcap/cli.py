"""The ``physcap`` command: one typer app, each command a thin wrapper over the library."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from . import __version__
from .body import DEFAULT_HEIGHT, DEFAULT_MASS
from .errors import ConfigError, PhyscapError

app = typer.Typer(
    name="physcap",
    help="Physically plausible monocular 3D motion capture, exported as skeletal animation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"physcap {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Physically plausible monocular 3D motion capture, exported as skeletal animation."""


SettingsFile = Annotated[
    Path | None,
    typer.Option(
        "--config", help="Settings file (TOML: a table per stage, [fit] and [physics]; docs/settings.md)."
    ),
]
SettingAssignments = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="One setting, SECTION.FIELD=VALUE (e.g. physics.tangential_speed=0.15), applied after "
        "--config; repeat for several.",
    ),
]


def fail(error: PhyscapError) -> typer.Exit:
    """Report a toolkit error as a one-line message and a non-zero exit."""
    typer.secho(f"error: {error}", err=True, fg=typer.colors.RED)
    return typer.Exit(code=2)


@app.command()
def character(
    height: Annotated[float, typer.Option(help="Subject height, metres.")] = DEFAULT_HEIGHT,
    mass: Annotated[float, typer.Option(help="Body mass, kilograms.")] = DEFAULT_MASS,
    urdf: Annotated[Path | None, typer.Option(help="Also write the model as URDF to this path.")] = None,
) -> None:
    """Build the physics character for a subject and print its summary."""
    from .character import Character
    from .files import write_atomic

    try:
        char = Character.from_height(height, mass)
        if urdf is not None:
            write_atomic(urdf, char.to_urdf().encode())
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(char.summary())
    if urdf is not None:
        typer.echo(f"wrote {urdf}")


@app.command()
def convert(
    source: Annotated[
        Path, typer.Argument(help="Animation to read (.bvh, .json, .fbx, .gltf, .glb, .usda, .usdc).")
    ],
    target: Annotated[Path, typer.Argument(help="File to write; its extension picks the format.")],
    source_unit: Annotated[
        float | None, typer.Option(help="Metres per unit of a BVH source (0.01 = cm, 0.056444 = CMU).")
    ] = None,
    body: Annotated[
        bool,
        typer.Option(
            help="USD, glTF, FBX: add the default character's proxy meshes, skinned to the skeleton "
            "(for a clip of the character's own skeleton)."
        ),
    ] = False,
    fbx_target: Annotated[
        str | None, typer.Option(help="FBX: unity (Y up, metres; the default) or unreal (Z up, centimetres).")
    ] = None,
) -> None:
    """Convert an animation between the exporters' formats."""
    from physcap.exporters import holds_mesh, load, save

    from .character import Character

    try:
        if body and not holds_mesh(target):
            raise ConfigError(f"--body: {target.suffix} files hold no mesh (.usda .usdc .gltf .glb .fbx do)")
        if fbx_target is not None and target.suffix.lower() != ".fbx":
            raise ConfigError(f"--fbx-target {fbx_target}: {target} is not an .fbx file")
        options = {"proxies": Character().proxies()} if body else {}
        if fbx_target is not None:
            options["target"] = fbx_target
        clip = load(source) if source_unit is None else load(source, metres_per_unit=source_unit)
        written = save(clip, target, **options)
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(
        f"wrote {', '.join(map(str, written))}: {clip.n_frames} frames of {len(clip.skeleton.names)} joints"
    )


@app.command()
def listen(
    port: Annotated[int | None, typer.Option(help="UDP port [default: 9763, VMC 39539].")] = None,
    fmt: Annotated[str, typer.Option("--format", help="own (binary or JSON) or vmc.")] = "own",
    record: Annotated[Path | None, typer.Option(help="Save the stream as this animation file.")] = None,
    host: Annotated[str, typer.Option(help="Address to listen on; 0.0.0.0: every interface.")] = "127.0.0.1",
    duration: Annotated[float | None, typer.Option(help="Seconds to listen [default: until Ctrl-C].")] = None,
) -> None:
    """Receive a live pose stream, print its rate, loss and drops, and optionally record it."""
    import signal

    from physcap.exporters import check_writable, save

    from .stream.transport import Receiver, Recorder, run_receiver

    try:
        if record is not None and fmt != "own":
            raise ConfigError("--record needs --format own (VMC carries no skeleton to build a clip on)")
        if record is not None:
            check_writable(record)
        recorder = Recorder() if record is not None else None
        with Receiver(port, host, fmt) as receiver:
            typer.echo(f"listening on {receiver.address[0]}:{receiver.address[1]} ({fmt})")
            # A kill or a closed terminal stops it as Ctrl-C does, so that the recording is saved.
            stop_signals = (signal.SIGTERM, signal.SIGHUP)
            handlers = {number: signal.signal(number, signal.default_int_handler) for number in stop_signals}
            try:
                run_receiver(receiver, duration, typer.echo, recorder)
            except KeyboardInterrupt:
                typer.echo(f"stopped; {receiver.stats.frames} frames received")
            finally:
                for number, handler in handlers.items():
                    signal.signal(number, handler)
                if recorder is not None and record is not None:
                    clip = recorder.clip()
                    save(clip, record)
                    typer.echo(f"wrote {record}: {clip.n_frames} frames")
    except PhyscapError as error:
        raise fail(error) from error


@app.command()
def keypoints(
    source: Annotated[str, typer.Argument(help="Video file, folder of images, or webcam:N.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Keypoint file to write (.npz).")],
    max_width: Annotated[int, typer.Option(help="Downscale wider frames to this width for the CNN.")] = 640,
    fps: Annotated[float | None, typer.Option(help="Frame rate of an image folder (default 30).")] = None,
) -> None:
    """Run the pose CNN over a video and record its keypoints (docs/keypoint-format.md)."""
    from rich.progress import Progress

    from .detect import MediaPipePose
    from .keypoint_file import record, save
    from .sources import open_source

    try:
        with open_source(source, fps) as frames, MediaPipePose(max_width) as detector, Progress() as bar:
            task = bar.add_task("keypoints", total=frames.frame_count)
            recording = record(
                frames, detector.process, frames.fps, source=str(source), on_frame=lambda _: bar.advance(task)
            )
        save(recording, output)
    except PhyscapError as error:
        raise fail(error) from error
    missing = sum(1 for k in recording if not k.confidence.any())
    typer.echo(f"wrote {output}: {recording.n_frames} frames, {missing} without a person")


@app.command()
def people(
    source: Annotated[str, typer.Argument(help="Video file or folder of images.")],
    seconds: Annotated[float, typer.Option(help="How much of the start to look at, seconds.")] = 5.0,
    sheet: Annotated[
        Path | None, typer.Option(help="Write a contact sheet (.png): where each person was first seen.")
    ] = None,
) -> None:
    """List the people seen in the first seconds: their ids (for capture --subject), where and
    when each was first seen and for how long."""
    from .people import check_sheet, contact_sheet, list_people

    try:
        if sheet is not None:
            check_sheet(sheet)
        seen, image = list_people(source, seconds, sheet is not None)
        if sheet is not None:
            contact_sheet(sheet, image, seen)
    except PhyscapError as error:
        raise fail(error) from error
    if not seen:
        typer.echo(f"nobody seen in the first {seconds:g} s")
    for person in seen:
        x0, y0, x1, y1 = person.first_box
        typer.echo(
            f"person {person.id}: first seen at {person.first_t:.2f} s around "
            f"{(x0 + x1) / 2:.0f},{(y0 + y1) / 2:.0f} (box {x0:.0f},{y0:.0f} to {x1:.0f},{y1:.0f}), "
            f"visible {person.visible_s:.2f} s ({person.frames} frames)"
        )
    if sheet is not None:
        typer.echo(f"wrote {sheet}")


@app.command()
def retarget(
    sources: Annotated[list[Path], typer.Argument(help="Clips to retarget: BVH, USD, glTF or our JSON.")],
    rig: Annotated[
        Path,
        typer.Option(
            help="Target rig: BVH, USD, glTF, FBX or a .toml/.json description. A "
            "glTF rig written as gltf, or a USD rig as usd, comes back whole: its "
            "meshes, skins, materials and textures, moving; a glTF, USD or FBX "
            "rig written as another of gltf, usd, fbx carries its meshes, skin "
            "and base colour texture."
        ),
    ],
    out: Annotated[Path, typer.Option(help="Folder for the retargeted clips.")],
    format: Annotated[
        str, typer.Option(help="Output format: usd (.usda), bvh, json, gltf (.glb) or fbx.")
    ] = "bvh",
    map: Annotated[str | None, typer.Option(help="Joint map: a preset name or a map file.")] = None,
    jobs: Annotated[int, typer.Option("-j", "--jobs", min=1, help="Parallel processes.")] = 1,
    rig_up: Annotated[str, typer.Option(help="Up axis of a BVH rig: y or z.")] = "y",
    rig_units: Annotated[float, typer.Option(help="Metres per unit of a BVH rig.")] = 0.01,
    src_up: Annotated[str, typer.Option(help="Up axis of BVH sources: y, z or auto (the body's).")] = "auto",
    src_units: Annotated[float, typer.Option(help="Metres per unit of BVH sources.")] = 0.01,
    fbx_target: Annotated[
        str, typer.Option(help="FBX: unity (Y up, metres) or unreal (Z up, centimetres).")
    ] = "unity",
) -> None:
    """Retarget recorded clips onto a rig, in parallel, and write them to OUT."""
    from physcap.retarget.batch import Options, retarget_with_progress, summary

    try:
        options = Options(rig, out, format, map, None, rig_up, rig_units, src_up, src_units, fbx_target)
        results = retarget_with_progress(sources, options, jobs=jobs)
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(summary(results))
    if any(r.error is not None for r in results):
        raise typer.Exit(code=1)


@app.command()
def batch(
    inputs: Annotated[
        list[str],
        typer.Argument(
            help="Takes: files (video, .npz keypoints, or an animation to "
            "retarget), globs, folders, or manifests (.csv/.json)."
        ),
    ],
    out: Annotated[Path, typer.Option(help="Folder for the outputs: OUT/<take>/..., OUT/summary.json.")],
    engine: Annotated[str, typer.Option(help="local (a process pool) or ray.")] = "local",
    jobs: Annotated[
        int, typer.Option("-j", "--jobs", help="Parallel workers (local; a local Ray's CPUs).")
    ] = 1,
    address: Annotated[
        str | None, typer.Option(help="Ray cluster: auto or HOST:PORT [default: start a local Ray here].")
    ] = None,
    temp_dir: Annotated[Path | None, typer.Option(help="A local Ray's logs and temporary files.")] = None,
    retry: Annotated[int, typer.Option(help="Run a failed take again up to this many times.")] = 0,
    force: Annotated[bool, typer.Option(help="Redo takes whose outputs are up to date.")] = False,
    format: Annotated[
        list[str] | None,
        typer.Option(
            help="Output format (usd, usda, usdc, bvh, json, gltf, glb); repeat for several [default: usd]."
        ),
    ] = None,
    rig: Annotated[
        list[Path] | None, typer.Option(help="Also retarget onto this rig; repeat for several.")
    ] = None,
    map: Annotated[
        list[str] | None, typer.Option(help="Joint map: one for every rig, or one per --rig.")
    ] = None,
    height: Annotated[
        float | None, typer.Option(help="Capture: subject height, metres [default: measured].")
    ] = None,
    mass: Annotated[float, typer.Option(help="Capture: body mass, kilograms.")] = DEFAULT_MASS,
    frames: Annotated[int | None, typer.Option(help="Capture: end each take after this many frames.")] = None,
) -> None:
    """Capture or retarget many takes, on this machine's processes or a Ray cluster (docs/batch.md).

    A take whose outputs are up to date (same input and settings) is skipped; a failing take is
    reported and the others go on. A manifest's columns override these options per take. Exit
    status 0 only when every take succeeded.
    """
    from rich.console import Console

    from .batch import BatchOptions, run_with_progress, summary_table, takes_from_inputs

    try:
        defaults = {
            "format": format or ["usd"],
            "rig": [str(r) for r in rig or ()],
            "map": map or [],
            "height": height,
            "mass": mass,
            "frames": frames,
        }
        takes = takes_from_inputs(inputs, {k: v for k, v in defaults.items() if v is not None})
        results = run_with_progress(takes, BatchOptions(out, engine, jobs, retry, address, temp_dir, force))
    except PhyscapError as error:
        raise fail(error) from error
    console = Console()
    # Piped or in CI the table gets a width of its own, not the 80 columns rich assumes there.
    (console if console.is_terminal else Console(width=160)).print(summary_table(results))
    typer.echo(f"wrote {out / 'summary.json'}")
    if any(not r.ok for r in results):
        raise typer.Exit(code=1)


@app.command()
def capture(
    source: Annotated[
        str | None, typer.Argument(help="Video file, image folder, or recorded keypoints (.npz).")
    ] = None,
    camera: Annotated[
        int | None, typer.Option("--camera", help="Capture live from this webcam index.")
    ] = None,
    export: Annotated[
        list[Path] | None,
        typer.Option(help="Animation file to write (.usda .usdc .bvh .json .gltf .glb); repeat for several."),
    ] = None,
    stream: Annotated[str | None, typer.Option(help="Stream poses live over UDP to HOST:PORT.")] = None,
    stream_format: Annotated[str, typer.Option(help="Stream protocol: own, json or vmc.")] = "own",
    height: Annotated[
        float | None,
        typer.Option(help="Subject height, metres [default: measured from the detector's metric 3D]."),
    ] = None,
    mass: Annotated[float, typer.Option(help="Body mass, kilograms.")] = DEFAULT_MASS,
    fov: Annotated[
        float | None, typer.Option(help="Horizontal field of view of the camera, degrees.")
    ] = None,
    intrinsics: Annotated[Path | None, typer.Option(help="JSON file with fx, fy, cx, cy in pixels.")] = None,
    floor: Annotated[
        str,
        typer.Option(
            help="auto (estimate from resting feet), unknown, or a 4x4 T_world_camera file (.json/.npy)."
        ),
    ] = "auto",
    preview: Annotated[Path | None, typer.Option(help="Write a preview video (.mp4).")] = None,
    plots: Annotated[Path | None, typer.Option(help="Write contact and ground-force plots (.png).")] = None,
    report: Annotated[Path | None, typer.Option(help="Write the run report (.json).")] = None,
    live: Annotated[bool, typer.Option(help="Play a file at its frame rate, as a live source.")] = False,
    rig: Annotated[
        Path | None,
        typer.Option(
            help="Retarget onto this rig (BVH, USD, glTF, FBX, .toml/.json) as "
            "frames come; exports and the stream carry the rig "
            "(without the body); .gltf/.glb, USD and .fbx exports of a "
            "glTF, USD or FBX rig carry its own meshes."
        ),
    ] = None,
    map: Annotated[str | None, typer.Option(help="Joint map for --rig: a preset name or a map file.")] = None,
    duration: Annotated[
        float | None,
        typer.Option(
            help="End the take after this many seconds of the source [default: its end, or Ctrl-C]."
        ),
    ] = None,
    frames: Annotated[
        int | None, typer.Option("--frames", help="End the take after this many frames posed.")
    ] = None,
    config: SettingsFile = None,
    assignments: SettingAssignments = None,
    fbx_target: Annotated[
        str, typer.Option(help="FBX exports: unity (Y up, metres) or unreal (Z up, centimetres).")
    ] = "unity",
    subject: Annotated[
        str,
        typer.Option(
            help="Who to capture among several people: an id (as `physcap people` lists them), X,Y "
            "(pixels: the person there in the first second), largest, center, or auto (the person "
            "seen longest and largest over the first second)."
        ),
    ] = "auto",
    body: Annotated[
        bool,
        typer.Option(
            help="Exports that hold a mesh (.gltf .glb .usda .usdc .fbx) carry the subject's body, skinned "
            "to the skeleton, so a viewer shows a moving person; --no-body writes the skeleton only. "
            "Never with --rig: the captured body is not the rig's."
        ),
    ] = True,
) -> None:
    """Capture motion from a video, a webcam or recorded keypoints, and export it.

    Ctrl-C (or SIGTERM) ends the take and keeps it: every export and the report are written for
    the frames so far. The exit status is then 0 for a camera (its normal stop) and 130 (143 for
    SIGTERM) for a file cut short. A second Ctrl-C aborts at once, writing nothing more.
    """
    import signal

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    stop = None
    try:
        from .capture import CaptureOptions, StopRequest
        from .capture import capture as run_capture
        from .errors import ConfigError
        from .settings import load_settings

        if (source is None) == (camera is None):
            raise ConfigError("give either a SOURCE file or --camera N")
        spec = f"webcam:{camera}" if camera is not None else str(source)
        floor_option: str | Path = floor if floor in ("auto", "unknown") else Path(floor)
        options = CaptureOptions(
            tuple(export or ()),
            stream,
            stream_format,
            height,
            mass,
            fov,
            intrinsics,
            floor_option,
            preview,
            plots,
            report,
            live or camera is not None,
            rig=rig,
            rig_map=map,
            max_frames=frames,
            max_seconds=duration,
            body=body,
            fbx_target=fbx_target,
            subject=subject,
            settings=load_settings(config, assignments or ()),
        )
        columns = [
            TextColumn("capture"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeRemainingColumn(),
        ]
        stop = StopRequest()
        with stop.on_signals():
            if camera is not None:
                typer.echo(
                    f"capturing webcam {camera} until Ctrl-C; the first second with the subject "
                    "in view calibrates"
                )
            with Progress(*columns, transient=True) as bar:
                task = bar.add_task("capture", total=None, rate="")
                started = time.perf_counter()

                def progress(done: int, total: int | None) -> None:
                    rate = done / max(time.perf_counter() - started, 1e-9)
                    bar.update(task, completed=done, total=total, rate=f"{rate:.1f} fps")

                result = run_capture(spec, options, progress, stop)
            _print_capture_summary(result.report, result.written)
    except PhyscapError as error:
        raise fail(error) from error
    except KeyboardInterrupt:
        name = "SIGINT" if stop is None or stop.aborted_by is None else stop.aborted_by
        message = (
            "interrupted before the capture began: nothing was written"
            if stop is None
            else f"aborted by a second {name}; what was not yet written was not written"
        )
        typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
        raise typer.Exit(code=128 + signal.Signals[name]) from None
    end = result.report["end"]
    if end["reason"] in ("SIGINT", "SIGTERM") and result.report["input"]["kind"] != "webcam":
        raise typer.Exit(code=128 + signal.Signals[end["reason"]])


def _shown(value: float | None, spec: str) -> str:
    """``value`` formatted, or "n/a" where the take was too short to measure it (null in the report)."""
    return "n/a" if value is None else format(value, spec)


def _print_capture_summary(r: dict, written: list[Path]) -> None:
    typer.echo(
        f"captured {r['input']['frames']} frames at {r['fps']:.1f} fps "
        f"({r['input']['frames_without_person']} without a person); {r['floor']['description']}"
    )
    people = r["people"]
    if people["subject_id"] is not None:
        typer.echo(
            f"subject: person {people['subject_id']}, {people['description']} "
            f"({people['people_seen']} people seen; {r['input']['frames_of_mixed_bodies']} frames "
            "refused as mixing bodies)"
        )
    subject = r["subject"]
    scale = f"subject {subject['height_m']:.2f} m ({subject['height_source']})"
    if r["camera"]["guessed"]:
        scale += "; the scale rests on a guessed field of view (give --fov or --intrinsics)"
    elif r["camera"]["source"].startswith("estimated"):
        scale += "; the scale rests on a field of view estimated from the scene's edges"
    typer.echo(scale)
    latency = r["latency_ms"]["median"]
    stage1, final = r["plausibility"]["stage1"], r["plausibility"]["final"]
    skating = (_shown(stage1["foot_skating_m_per_s"], ".3f"), _shown(final["foot_skating_m_per_s"], ".3f"))
    typer.echo(
        ("" if latency is None else f"latency median {latency:.1f} ms; ")
        + "plausibility (Stage I -> final): "
        f"PNP {_shown(stage1['pnp'], '.1%')} -> {_shown(final['pnp'], '.1%')}, "
        f"foot skating {skating[0]} -> {skating[1]} m/s"
    )
    if r["physics"]["reference"] == "as it comes (live)":
        late = r["input"]["frames_dropped_late"]
        calibrating = r["input"]["frames_dropped_late_while_calibrating"]
        typer.echo(
            f"live: {late} frames dropped late ({calibrating} while calibrating); "
            "the latency covers every frame posed"
        )
    if r["stream"] is not None:
        sent = r["stream"]
        tried = sent["datagrams"] + sent["datagrams_dropped"]
        typer.echo(
            f"stream to {sent['address']} ({sent['format']}): {sent['frames']} frames, "
            f"{sent['datagrams_dropped']} of {tried} datagrams dropped"
            + (f" ({sent['refused']} refused: nobody listening)" if sent["refused"] else "")
        )
    end = r["end"]
    if end["cut_short"]:
        kept = "the take so far was saved" if end["reason"] in ("SIGINT", "SIGTERM") else "as asked"
        typer.echo(
            f"stopped by {end['reason']} after {end['frames']} frames (t = {end['last_t_s']:.2f} s): {kept}"
        )
    for path in written:
        typer.echo(f"wrote {path}")


contacts_app = typer.Typer(help="Stage II: the foot-contact and stationary network.", no_args_is_help=True)
app.add_typer(contacts_app, name="contacts")
_CMU = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "cmu"


@contacts_app.command("train")
def contacts_train(
    mocap: Annotated[Path, typer.Option(help="Folder of CMU BVH clips.")] = _CMU,
    out: Annotated[
        Path | None, typer.Option(help="Weights file to write (default: the shipped asset).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 0,
) -> None:
    """Train the network on the mocap outside the held-out subjects (seeded, one CPU thread)."""
    from .contact_training import TrainConfig, save_weights, train
    from .contacts import DEFAULT_WEIGHTS

    try:
        model, baseline, info = train(mocap, TrainConfig(seed=seed), log=typer.echo)
        save_weights(out or DEFAULT_WEIGHTS, model, baseline, info)
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(f"wrote {out or DEFAULT_WEIGHTS} ({info['seconds']:.0f} s)")


@contacts_app.command("eval")
def contacts_eval(
    mocap: Annotated[Path, typer.Option(help="Folder of BVH clips to label, project and score.")],
    subjects: Annotated[str | None, typer.Option(help="Only these CMU subjects, comma-separated.")] = None,
    weights: Annotated[Path | None, typer.Option(help="Weights file (default: the shipped asset).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the scores as JSON.")] = False,
) -> None:
    """Score the network and the threshold baseline: precision, recall, F1 per flag."""
    import json

    from .contact_training import evaluate_folder, format_scores

    try:
        scores = evaluate_folder(mocap, weights, None if subjects is None else set(subjects.split(",")))
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(json.dumps(scores, indent=1) if as_json else format_scores(scores))


physics_app = typer.Typer(help="Stage III: physics-based pose optimisation.", no_args_is_help=True)
app.add_typer(physics_app, name="physics")


@physics_app.command("bench")
def physics_bench(
    mocap: Annotated[
        Path, typer.Option(help="Folder of CMU-named BVH clips (NAME.bvh).", exists=True, file_okay=False)
    ],
    clips: Annotated[
        list[str] | None,
        typer.Option(
            help="Clip names (repeat or comma-separate); default: 12 clips of walking, running, jumping, "
            "standing and dancing."
        ),
    ] = None,
    split: Annotated[
        str | None,
        typer.Option(
            help="Every clip of a split by CMU subject instead: development (the default clips' subjects, "
            "tuned on), validation (judged on only) or all."
        ),
    ] = None,
    json_output: Annotated[bool, typer.Option("--json", help="Print the results as JSON only.")] = False,
    draws: Annotated[
        str,
        typer.Option(
            help="Draws of the Stage-I-like errors, e.g. 0-4 or 0,2: 0 is the reference; more show how much "
            "a result rests on one draw."
        ),
    ] = "0",
    jobs: Annotated[int, typer.Option("--jobs", "-j", min=1, help="Processes running clips at once.")] = 1,
    config: SettingsFile = None,
    assignments: SettingAssignments = None,
    compare_config: Annotated[
        Path | None,
        typer.Option(
            help="Also run settings B: A's with this file's applied, and print B / A per clip (paired)."
        ),
    ] = None,
    compare_assignments: Annotated[
        list[str] | None,
        typer.Option(
            "--compare-set", help="A setting of B (SECTION.FIELD=VALUE, after --compare-config); repeatable."
        ),
    ] = None,
) -> None:
    """Stage III's plausibility benchmark: a Stage-I-like input from mocap, its metrics and Stage III's.

    With --compare-config or --compare-set it runs twice, settings A (--config, --set) and B
    (A's changed by the --compare options), on the same clips and error draws, and prints both
    sets of targets and B's metrics as ratios of A's.
    """
    import json

    from .physics_bench import (
        format_clip,
        format_paired,
        format_summary,
        format_targets,
        parse_draws,
        run_bench,
        split_clips,
    )
    from .settings import load_settings

    names = [n for value in clips or [] for n in value.split(",") if n]
    comparing = compare_config is not None or bool(compare_assignments)
    try:
        if split is not None and names:
            raise ConfigError("give --clips or --split, not both")
        names = split_clips(mocap, split) if split is not None else names
        chosen_draws = parse_draws(draws)
        settings = load_settings(config, assignments or ())
        runs = {"A": settings}
        if comparing:
            runs["B"] = load_settings(compare_config, compare_assignments or (), base=settings)
        if any("fit" in run_settings.changed() for run_settings in runs.values()):
            raise ConfigError(
                "the physics bench runs Stage III alone on a Stage-I-like input: fit settings "
                "do not apply to it"
            )
        reports = {}
        for label, run_settings in runs.items():
            if comparing and not json_output:
                typer.echo(f"settings {label}: {run_settings.changed() or 'the defaults'}")
            progress = None if json_output else lambda result: typer.echo(format_clip(result))
            reports[label] = run_bench(
                mocap,
                names or None,
                progress=progress,
                config=run_settings.physics,
                draws=chosen_draws,
                jobs=jobs,
            )
    except PhyscapError as error:
        raise fail(error) from error
    if json_output:
        documents = {
            label: {**report.to_json(), "settings": runs[label].changed()}
            for label, report in reports.items()
        }
        typer.echo(json.dumps(documents if comparing else documents["A"], indent=1))
        return
    drawn = f", error draws {draws}" if chosen_draws != [0] else ""
    for label, report in reports.items():
        of = f" of settings {label}" if comparing else ""
        typer.echo(format_summary(report.summary))
        typer.echo(f"targets{of} (over all runs{drawn}):\n" + format_targets(report.targets))
        typer.echo(
            f"issue 21's targets{of} (meant for --split validation --draws 0-4):\n"
            + format_targets(report.suite_targets)
        )
    if comparing:
        typer.echo(format_paired(reports["A"], reports["B"]))


eval_app = typer.Typer(
    help="Accuracy on real footage and on mocap seen by virtual cameras.", no_args_is_help=True
)
app.add_typer(eval_app, name="eval")


@eval_app.command("footage")
def eval_footage(
    take: Annotated[
        Path,
        typer.Argument(
            help="A calibrated take laid out as Pose2Sim writes one (videos/, a "
            "calibration .toml, pose-3d/*.trc).",
            exists=True,
            file_okay=False,
        ),
    ],
    views: Annotated[
        str | None, typer.Option(help="Only these input views, comma-separated (e.g. cam01).")
    ] = None,
    settings: Annotated[
        str,
        typer.Option(
            help="Settings to capture each view in, comma-separated: default, intrinsics, calibrated."
        ),
    ] = ",".join(("default", "intrinsics", "calibrated")),
    json_output: Annotated[bool, typer.Option("--json", help="Print the results as JSON only.")] = False,
    config: SettingsFile = None,
    assignments: SettingAssignments = None,
) -> None:
    """Capture each view of a calibrated take in turn and score it against the take's 3D truth."""
    import json

    from .footage_eval import SETTINGS, evaluate_take, format_results
    from .settings import load_settings

    try:
        chosen = tuple(s for s in settings.split(",") if s)
        unknown = sorted(set(chosen) - set(SETTINGS))
        if unknown or not chosen:
            raise ConfigError(f"--settings: expected some of {', '.join(SETTINGS)}, got {settings!r}")
        view_names = None if views is None else tuple(v for v in views.split(",") if v)
        stages = load_settings(config, assignments or ())
        results = evaluate_take(
            take, chosen, view_names, log=None if json_output else typer.echo, stages=stages
        )
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(json.dumps(results, indent=1) if json_output else format_results(results))


@eval_app.command("simulated")
def eval_simulated(
    mocap: Annotated[Path, typer.Option(help="Folder of CMU-named BVH clips.", exists=True, file_okay=False)],
    split: Annotated[
        str, typer.Option(help="The clips of a split by CMU subject: development, validation or all.")
    ] = "validation",
    clips: Annotated[
        str | None, typer.Option(help="Only these clips, comma-separated (instead of --split).")
    ] = None,
    views: Annotated[int, typer.Option(min=1, help="Random cameras per clip.")] = 1,
    seconds: Annotated[
        float, typer.Option(min=1.0, help="Seconds of each view captured (at most the clip).")
    ] = 10.0,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 0,
    settings: Annotated[
        str,
        typer.Option(
            help="Captures per view, comma-separated: default (the guessed focal length), intrinsics "
            "(the true one), calibrated (the true focal length and floor)."
        ),
    ] = "default,intrinsics",
    jobs: Annotated[int, typer.Option("-j", "--jobs", min=1, help="Clips run in parallel processes.")] = 1,
    json_output: Annotated[bool, typer.Option("--json", help="Print the results as JSON only.")] = False,
    config: SettingsFile = None,
    assignments: SettingAssignments = None,
    compare_config: Annotated[
        Path | None,
        typer.Option(help="Also run settings B: A's with this file's applied; print B against A."),
    ] = None,
    compare_assignments: Annotated[
        list[str] | None,
        typer.Option("--compare-set", help="A setting of B (SECTION.FIELD=VALUE); repeatable."),
    ] = None,
) -> None:
    """The whole capture on mocap seen by random cameras through MediaPipe-like detections,
    scored as a real calibrated take is (``physcap eval footage``'s measures)."""
    import json

    from .footage_sim import format_paired_simulation, format_simulation, simulate
    from .settings import load_settings

    comparing = compare_config is not None or bool(compare_assignments)
    try:
        names = None if clips is None else [c for c in clips.split(",") if c]
        runs = {"A": load_settings(config, assignments or ())}
        if comparing:
            runs["B"] = load_settings(compare_config, compare_assignments or (), base=runs["A"])
        chosen = tuple(s for s in settings.split(",") if s)
        results = {
            label: simulate(mocap, split, views, seed, seconds, chosen, stages, names, jobs)
            for label, stages in runs.items()
        }
    except PhyscapError as error:
        raise fail(error) from error
    if json_output:
        typer.echo(json.dumps(results if comparing else results["A"], indent=1))
        return
    for label, result in results.items():
        if comparing:
            typer.echo(f"settings {label}:")
        typer.echo(format_simulation(result))
    if comparing:
        typer.echo(format_paired_simulation(results["A"], results["B"]))


@eval_app.command("floor")
def eval_floor(
    mocap: Annotated[Path, typer.Option(help="Folder of CMU-named BVH clips.", exists=True, file_okay=False)],
    views: Annotated[int, typer.Option(min=1, help="Random cameras per clip.")] = 2,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 0,
    jobs: Annotated[int, typer.Option("-j", "--jobs", min=1, help="Clips judged in parallel processes.")] = 1,
    clips: Annotated[str | None, typer.Option(help="Only these clips, comma-separated.")] = None,
    default_intrinsics: Annotated[
        bool, typer.Option(help="Calibrate with the capture's guessed focal length.")
    ] = False,
    json_output: Annotated[bool, typer.Option("--json", help="Print the results as JSON only.")] = False,
) -> None:
    """The floor estimate on mocap seen by random cameras (roll, pitch, height) through Stage-I-like input."""
    from .floor_check import check_floor, format_floor_check

    try:
        names = None if clips is None else [c for c in clips.split(",") if c]
        check = check_floor(mocap, views, seed, names, jobs, default_intrinsics=default_intrinsics)
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(check.to_json() if json_output else format_floor_check(check))
