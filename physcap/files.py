"""File writing that never leaves a partial file behind."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

from .errors import ConfigError


def _creation_mode() -> int:
    """The mode ``open`` would give a new file (0o666 less the umask); mkstemp's is 0o600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, then rename it over ``path``."""
    write_atomic_group({Path(path): data})


def write_atomic_group(files: Mapping[Path, bytes]) -> None:
    """Write files that belong together (a .gltf and its .bin) as ``write_atomic`` does, each to
    a temporary file first; only once all are written are they renamed into place."""
    staged: list[tuple[Path, Path]] = []
    mode = _creation_mode()
    try:
        for path, data in files.items():
            path = Path(path)
            if not path.parent.is_dir():
                raise ConfigError(f"cannot write {path}: folder {path.parent} does not exist")
            try:
                fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            except OSError as exc:
                raise ConfigError(f"cannot write {path}: {exc.strerror}") from exc
            staged.append((Path(tmp), path))
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                os.fchmod(handle.fileno(), mode)
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise
