"""Built-in loop closure: ``pose-graph`` (loop matches and a pose graph) and ``none``."""

from pfslam import hookimpl
from pfslam.plugins.loopclosure.posegraph import NoLoopClosure, PoseGraphLoopClosure

__all__ = ["NoLoopClosure", "PoseGraphLoopClosure"]


@hookimpl
def pfslam_register_components(registry):
    registry.add("loop_closure", PoseGraphLoopClosure)
    registry.add("loop_closure", NoLoopClosure)
