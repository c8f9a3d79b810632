"""PhysCap toolkit: physically plausible monocular 3D motion capture with animation export."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("physcap")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
