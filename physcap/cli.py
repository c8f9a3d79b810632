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


contacts_app = typer.Typer(help="Stage II: the foot-contact and stationary network.", no_args_is_help=True)
app.add_typer(contacts_app, name="contacts")
_CMU = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "cmu"


@contacts_app.command("train")
def contacts_train(
    mocap: Annotated[Path, typer.Option(help="Folder of CMU BVH clips.")] = _CMU,
    out: Annotated[Path | None, typer.Option(help="Weights file to write (default: the shipped asset).")] = None,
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
