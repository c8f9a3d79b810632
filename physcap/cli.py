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


@app.command()
def retarget(
    sources: Annotated[list[Path], typer.Argument(help="Clips to retarget: BVH, USD, glTF or our JSON.")],
    rig: Annotated[Path, typer.Option(help="Target rig: BVH, USD, glTF or a .toml/.json description.")],
    out: Annotated[Path, typer.Option(help="Folder for the retargeted clips.")],
    format: Annotated[str, typer.Option(help="Output format: usd, bvh, json or gltf.")] = "bvh",
    map: Annotated[str | None, typer.Option(help="Joint map: a preset name or a map file.")] = None,
    jobs: Annotated[int, typer.Option("-j", "--jobs", min=1, help="Parallel processes.")] = 1,
    rig_up: Annotated[str, typer.Option(help="Up axis of a BVH rig: y or z.")] = "y",
    rig_units: Annotated[float, typer.Option(help="Metres per unit of a BVH rig.")] = 0.01,
    src_up: Annotated[str, typer.Option(help="Up axis of BVH sources: y, z or auto (the body's).")] = "auto",
    src_units: Annotated[float, typer.Option(help="Metres per unit of BVH sources.")] = 0.01,
) -> None:
    """Retarget recorded clips onto a rig, in parallel, and write them to OUT."""
    from retarget.batch import Options, retarget_with_progress, summary

    try:
        options = Options(rig, out, format, map, None, rig_up, rig_units, src_up, src_units)
        results = retarget_with_progress(sources, options, jobs=jobs)
    except PhyscapError as error:
        raise fail(error) from error
    typer.echo(summary(results))
    if any(r.error is not None for r in results):
        raise typer.Exit(code=1)
