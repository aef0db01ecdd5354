"""Built-in stereo and texture plugin: ``sgbm`` (stereo role) and ``ground-painter`` (texture role)."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.plugins.texture.painter import GroundPainter
from pfslam.plugins.texture.sgbm import SgbmStereo

__all__ = ["GroundPainter", "SgbmStereo"]


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("stereo", SgbmStereo)
    registry.add("texture", GroundPainter)
