"""Built-in surface plugin: ``tsdf`` (stereo depth fused into a TSDF -> coloured mesh) and ``none``."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.plugins.surface.tsdf import NoSurface, TsdfSurface

__all__ = ["NoSurface", "TsdfSurface"]


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("surface", TsdfSurface)
    registry.add("surface", NoSurface)
