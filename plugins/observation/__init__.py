"""Built-in observation models: ``correlation`` (laser scan-to-map correlation),
``likelihood-field`` (sub-cell scan matching on a likelihood field) and ``none``."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

# Registration is lazy ("module:Class"): a component's module (and its numba kernels) is imported
# only when that component is built, validated or described.
_CLASSES = {
    "CorrelationObservation": "pfslam.plugins.observation.correlation",
    "LikelihoodFieldObservation": "pfslam.plugins.observation.field",
    "NoObservation": "pfslam.plugins.observation.correlation",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("observation", "pfslam.plugins.observation.correlation:CorrelationObservation", name="correlation")
    registry.add("observation", "pfslam.plugins.observation.field:LikelihoodFieldObservation", name="likelihood-field")
    registry.add("observation", "pfslam.plugins.observation.correlation:NoObservation", name="none")


__getattr__ = lazy_attributes(__name__, _CLASSES)
