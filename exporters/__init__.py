"""Animation file formats: one module per format, each an encode/decode pair of plain data.

``EXPORTERS`` maps a file extension to its encoder, ``encode(clip, **options)``, which returns
the file's contents: ``str`` or ``bytes``, or for a format written as several files (``.gltf``
and its ``.bin``) a dict from file suffix to contents, the requested suffix first.
``READERS`` maps an extension to ``read(path, **options) -> Clip``. ``save`` and ``load`` pick
both by the path's extension. Formats that store a name (USD's root prim, the FBX take, the
glTF animation and its buffer file) are given the file's stem as ``name``. Formats that hold
meshes take the body as ``proxies`` (``holds_mesh`` says which); those that can animate a user's
rig file take it as ``rig`` (``keeps_rig``).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from pathlib import Path

import numpy as np

from physcap.errors import ConfigError, FormatError
from physcap.files import write_atomic_group
from physcap.records import Clip

from . import bvh, fbx, gltf, json_
from .meshes import CARRIED_RIGS

Encoded = str | bytes | dict[str, bytes]
Encoder = Callable[..., Encoded]
Reader = Callable[..., Clip]


class Deferred:
    """A format function whose module, and the library behind it, is imported on first use;
    where that library is missing, using it raises an ImportError that names the package."""

    def __init__(self, module: str, function: str, package: str) -> None:
        self.module, self.function, self.package = module, function, package

    def target(self) -> Callable[..., object]:
        try:
            module = importlib.import_module(f"{__name__}.{self.module}")
        except ImportError as exc:
            raise ImportError(
                f"{self.module} files need the {self.package} package (pip install {self.package}): {exc}"
            ) from exc
        return getattr(module, self.function)

    @property
    def __signature__(self) -> inspect.Signature:
        return inspect.signature(self.target())

    def __call__(self, *args: object, **kwargs: object) -> object:
        return self.target()(*args, **kwargs)


EXPORTERS: dict[str, Encoder] = {
    "bvh": bvh.dumps,
    "json": json_.dumps,
    "fbx": fbx.dumps,
    "gltf": gltf.dumps_gltf,
    "glb": gltf.dumps_glb,
    "usda": Deferred("usd", "dumps_usda", "usd-core"),
    "usdc": Deferred("usd", "dumps_usdc", "usd-core"),
}
READERS: dict[str, Reader] = {
    "bvh": bvh.read,
    "json": json_.read,
    "fbx": fbx.read,
    "gltf": gltf.read,
    "glb": gltf.read,
    "usda": Deferred("usd", "read", "usd-core"),
    "usdc": Deferred("usd", "read", "usd-core"),
}


def _lookup(table: dict[str, Callable[..., object]], path: Path) -> Callable[..., object]:
    extension = path.suffix[1:].lower()
    if extension not in table:
        raise FormatError(
            f"{path}: unknown file extension {path.suffix!r}; known: {', '.join(sorted(table))}"
        )
    return table[extension]


def _bind(function: Callable[..., object], path: Path, first: object, options: dict[str, object]) -> None:
    """Check ``options`` against the format's keyword arguments before any work is done."""
    try:
        inspect.signature(function).bind(first, **options)
    except TypeError as exc:
        raise ConfigError(f"{path.suffix} options {sorted(options)}: {exc}") from None


def _require_finite(clip: Clip) -> None:
    """Records check this on construction; a clip changed since (or built around it) is caught here."""
    arrays = {
        "times": clip.times,
        "root_positions": clip.root_positions,
        "rotations": clip.rotations,
        "offsets": clip.skeleton.offsets,
        "rest_rotations": clip.skeleton.rest_rotations,
    }
    for name, values in arrays.items():
        if not np.all(np.isfinite(values)):
            raise FormatError(f"clip {name} contain NaN or infinity: nothing was written")


def check_writable(path: Path | str) -> None:
    """Raise before any work is done if ``save`` could not write ``path``: an unknown
    extension or a missing folder."""
    path = Path(path)
    _lookup(EXPORTERS, path)
    if not path.parent.is_dir():
        raise ConfigError(f"cannot write {path}: folder {path.parent} does not exist")


# The rig files each format can write the user's character into (its encoder's ``rig`` option):
# a rig in the output's own format comes back as a copy of its file (meshes, skins, materials,
# textures) with the new animation; a rig in another of these formats has its meshes, skin and
# base colour materials carried across (``meshes.read``).
RIG_FORMATS: dict[str, tuple[str, ...]] = dict.fromkeys(("gltf", "glb", "usda", "usdc", "fbx"), CARRIED_RIGS)


def keeps_rig(path: Path | str, rig: Path | str) -> bool:
    """Whether writing ``path`` can carry the character of the rig file ``rig`` (see ``RIG_FORMATS``)."""
    return Path(rig).suffix.lower() in RIG_FORMATS.get(Path(path).suffix[1:].lower(), ())


def rig_option(path: Path | str, rig: Path | str) -> dict[str, object]:
    """``save``'s options for writing ``path`` onto the rig file ``rig``: the rig itself where
    the format can carry its character (``keeps_rig``: the user's character moving), else none."""
    return {"rig": rig} if keeps_rig(path, rig) else {}


def holds_mesh(path: Path | str) -> bool:
    """Whether the format of ``path``'s extension can carry a body: its encoder takes
    ``proxies`` (joint name -> mesh in that joint's frame, ``Character.proxies()``)."""
    return "proxies" in inspect.signature(_lookup(EXPORTERS, Path(path))).parameters


def save(clip: Clip, path: Path | str, **options: object) -> list[Path]:
    """Write ``clip`` in the format of ``path``'s extension; returns the files written.

    The whole file is encoded before anything is written, then written to temporary files that
    are renamed into place, so a failure leaves no partial or mismatched file behind.
    """
    path = Path(path)
    encode = _lookup(EXPORTERS, path)
    if "name" in inspect.signature(encode).parameters:
        options.setdefault("name", path.stem)
    _bind(encode, path, clip, options)
    _require_finite(clip)
    data = encode(clip, **options)
    if isinstance(data, dict):
        first, *sidecars = data
        files = {
            path: data[first],
            **{path.with_name(path.stem + suffix): data[suffix] for suffix in sidecars},
        }
    else:
        files = {path: data.encode() if isinstance(data, str) else data}
    try:
        write_atomic_group(files)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return list(files)


def load(path: Path | str, **options: object) -> Clip:
    """Read a clip from ``path`` in the format of its extension."""
    path = Path(path)
    read = _lookup(READERS, path)
    _bind(read, path, path, options)
    return read(path, **options)
