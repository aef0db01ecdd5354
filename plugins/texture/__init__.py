"""Built-in stereo and texture plugin: ``sgbm`` (stereo role) and ``ground-painter`` (texture role)."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

# Registration is lazy ("module:Class"): a component's module (and its numba kernels) is imported
# only when that component is built, validated or described.
_CLASSES = {
    "GroundPainter": "pfslam.plugins.texture.painter",
    "SgbmStereo": "pfslam.plugins.texture.sgbm",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("stereo", "pfslam.plugins.texture.sgbm:SgbmStereo", name="sgbm")
    registry.add("texture", "pfslam.plugins.texture.painter:GroundPainter", name="ground-painter")


__getattr__ = lazy_attributes(__name__, _CLASSES)
