"""Built-in mappers: ``logodds`` (tiled log-odds occupancy grid that grows with the drive) and
``rbpf`` (a log-odds map per particle on shared copy-on-write tiles)."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

# Registration is lazy ("module:Class"): a component's module (and its numba kernels) is imported
# only when that component is built, validated or described.
_CLASSES = {
    "LogOddsMapper": "pfslam.plugins.mapping.logodds",
    "RbpfMapper": "pfslam.plugins.mapping.rbpf",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("mapper", "pfslam.plugins.mapping.logodds:LogOddsMapper", name="logodds")
    registry.add("mapper", "pfslam.plugins.mapping.rbpf:RbpfMapper", name="rbpf")


__getattr__ = lazy_attributes(__name__, _CLASSES)
