"""Built-in mappers: ``logodds`` (tiled log-odds occupancy grid that grows with the drive) and
``rbpf`` (a log-odds map per particle on shared copy-on-write tiles)."""

from pfslam import hookimpl
from pfslam.plugins.mapping.logodds import LogOddsMapper
from pfslam.plugins.mapping.rbpf import RbpfMapper

__all__ = ["LogOddsMapper", "RbpfMapper"]


@hookimpl
def pfslam_register_components(registry):
    registry.add("mapper", LogOddsMapper)
    registry.add("mapper", RbpfMapper)
