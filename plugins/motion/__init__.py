"""Built-in motion models: ``diffdrive-fog`` (encoders + FOG) and ``odometry`` (odometry poses)."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

# Registration is lazy ("module:Class"): a component's module (and its numba kernels) is imported
# only when that component is built, validated or described.
_CLASSES = {
    "DiffDriveFog": "pfslam.plugins.motion.diffdrive",
    "OdometryMotion": "pfslam.plugins.motion.odometry",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("motion", "pfslam.plugins.motion.diffdrive:DiffDriveFog", name="diffdrive-fog")
    registry.add("motion", "pfslam.plugins.motion.odometry:OdometryMotion", name="odometry")


__getattr__ = lazy_attributes(__name__, _CLASSES)
