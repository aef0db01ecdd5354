"""Built-in observation models: ``correlation`` (laser scan-to-map correlation),
``likelihood-field`` (sub-cell scan matching on a likelihood field) and ``none``."""

from pfslam import hookimpl
from pfslam.plugins.observation.correlation import CorrelationObservation, NoObservation
from pfslam.plugins.observation.field import LikelihoodFieldObservation

__all__ = ["CorrelationObservation", "LikelihoodFieldObservation", "NoObservation"]


@hookimpl
def pfslam_register_components(registry):
    registry.add("observation", CorrelationObservation)
    registry.add("observation", LikelihoodFieldObservation)
    registry.add("observation", NoObservation)
