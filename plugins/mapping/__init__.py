"""Built-in mapper: ``logodds`` (tiled log-odds occupancy grid that grows with the drive)."""

from pfslam import hookimpl
from pfslam.plugins.mapping.logodds import LogOddsMapper

__all__ = ["LogOddsMapper"]


@hookimpl
def pfslam_register_components(registry):
    registry.add("mapper", LogOddsMapper)
