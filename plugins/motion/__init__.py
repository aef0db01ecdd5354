"""Built-in motion models: ``diffdrive-fog`` (encoders + FOG) and ``odometry`` (odometry poses)."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.plugins.motion.diffdrive import DiffDriveFog
from pfslam.plugins.motion.odometry import OdometryMotion

__all__ = ["DiffDriveFog", "OdometryMotion"]


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("motion", DiffDriveFog)
    registry.add("motion", OdometryMotion)
