"""Built-in loop closure: ``pose-graph`` (loop matches and a pose graph) and ``none``."""

from __future__ import annotations

from pfslam import hookimpl

# Registration is lazy ("module:Class"): a component's module (and its numba kernels) is imported
# only when that component is built, validated or described.
_CLASSES = {
    "NoLoopClosure": "pfslam.plugins.loopclosure.posegraph",
    "PoseGraphLoopClosure": "pfslam.plugins.loopclosure.posegraph",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("loop_closure", "pfslam.plugins.loopclosure.posegraph:PoseGraphLoopClosure", name="pose-graph")
    registry.add("loop_closure", "pfslam.plugins.loopclosure.posegraph:NoLoopClosure", name="none")


def __getattr__(name: str):
    """The component classes, imported on first use (importing this package stays cheap)."""
    if name in _CLASSES:
        import importlib

        return getattr(importlib.import_module(_CLASSES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
