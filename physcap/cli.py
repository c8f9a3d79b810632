"""The ``physcap`` command: one typer app, each command a thin wrapper over the library."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import __version__
from .body import DEFAULT_HEIGHT, DEFAULT_MASS
from .errors import PhyscapError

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


physics_app = typer.Typer(help="Stage III: physics-based pose optimisation.", no_args_is_help=True)
app.add_typer(physics_app, name="physics")


@physics_app.command("bench")
def physics_bench(
    mocap: Annotated[Path, typer.Option(help="Folder of CMU-named BVH clips (NAME.bvh).", exists=True,
                                        file_okay=False)],
    clips: Annotated[list[str] | None, typer.Option(
        help="Clip names (repeat or comma-separate); default: 12 clips of walking, running, jumping, "
             "standing and dancing.")] = None,
    json_output: Annotated[bool, typer.Option("--json", help="Print the results as JSON only.")] = False,
) -> None:
    """Stage III's plausibility benchmark: a Stage-I-like input from mocap, its metrics and Stage III's."""
    import json

    from .physics_bench import format_clip, format_targets, run_bench

    names = [n for value in clips or [] for n in value.split(",") if n]
    try:
        progress = None if json_output else lambda result: typer.echo(format_clip(result))
        report = run_bench(mocap, names or None, progress=progress)
    except PhyscapError as error:
        raise fail(error) from error
    if json_output:
        typer.echo(json.dumps(report.to_json(), indent=1))
    else:
        typer.echo("targets (over all clips):\n" + format_targets(report.targets))
