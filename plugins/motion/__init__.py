"""Built-in motion models: ``diffdrive-fog`` (encoders + FOG) and ``odometry`` (odometry poses)."""

from __future__ import annotations

from pfslam import hookimpl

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


def __getattr__(name: str):
    """The component classes, imported on first use (importing this package stays cheap)."""
    if name in _CLASSES:
        import importlib

        return getattr(importlib.import_module(_CLASSES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
