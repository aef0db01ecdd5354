"""Built-in surface plugin: ``tsdf`` (stereo depth fused into a TSDF -> coloured mesh) and ``none``."""

from __future__ import annotations

from pfslam import hookimpl

# Registration is lazy ("module:Class"): the module (Open3D, the fusion code) is imported only
# when a surface component is built, validated or described.
_CLASSES = {
    "NoSurface": "pfslam.plugins.surface.tsdf",
    "TsdfSurface": "pfslam.plugins.surface.tsdf",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("surface", "pfslam.plugins.surface.tsdf:TsdfSurface", name="tsdf")
    registry.add("surface", "pfslam.plugins.surface.tsdf:NoSurface", name="none")


def __getattr__(name: str):
    """The component classes, imported on first use (importing this package stays cheap)."""
    if name in _CLASSES:
        import importlib

        return getattr(importlib.import_module(_CLASSES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
