"""Exceptions raised by the toolkit; each says what is wrong and where."""

from __future__ import annotations


class PhyscapError(Exception):
    """Base class of every error the toolkit raises on purpose."""


class ConfigError(PhyscapError):
    """An option, a subject measurement or a configuration value is invalid."""


class FormatError(PhyscapError):
    """A file or a record does not have the expected content."""


class RetargetError(PhyscapError):
    """A rig or a joint mapping cannot serve a retargeting request."""


class SolverError(PhyscapError):
    """A numerical solve failed; ``t`` is the capture time of the frame, when known."""

    def __init__(self, message: str, t: float | None = None) -> None:
        super().__init__(message if t is None else f"t={t:.3f}s: {message}")
        self.t = t
