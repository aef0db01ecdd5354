"""Built-in loop closure: ``pose-graph`` (loop matches and a pose graph) and ``none``."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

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


__getattr__ = lazy_attributes(__name__, _CLASSES)
