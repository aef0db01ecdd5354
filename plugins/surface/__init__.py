"""Built-in surface plugin: ``tsdf`` (stereo depth fused into a TSDF -> coloured mesh) and ``none``."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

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


__getattr__ = lazy_attributes(__name__, _CLASSES)
