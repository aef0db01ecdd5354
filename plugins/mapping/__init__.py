"""Built-in mappers: ``logodds`` (tiled log-odds occupancy grid that grows with the drive) and
``rbpf`` (a log-odds map per particle on shared copy-on-write tiles)."""

from __future__ import annotations

from pfslam import hookimpl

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


def __getattr__(name: str):
    """The component classes, imported on first use (importing this package stays cheap)."""
    if name in _CLASSES:
        import importlib

        return getattr(importlib.import_module(_CLASSES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
