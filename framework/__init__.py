"""pfslam: particle-filter SLAM for ground vehicles."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pfslam")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from pfslam.hookspecs import hookimpl  # noqa: E402  (the one public marker for plugin authors)

__all__ = ["__version__", "hookimpl"]
