"""Built-in observation models: ``correlation`` (laser scan-to-map correlation) and ``none``."""

from pfslam import hookimpl
from pfslam.plugins.observation.correlation import CorrelationObservation, NoObservation

__all__ = ["CorrelationObservation", "NoObservation"]


@hookimpl
def pfslam_register_components(registry):
    registry.add("observation", CorrelationObservation)
    registry.add("observation", NoObservation)
