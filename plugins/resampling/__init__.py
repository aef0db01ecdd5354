"""Built-in resamplers: ``multinomial``, ``systematic``, ``stratified``, ``residual``, ``none``."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes

# Registration is lazy ("module:Class"): a component's module (and its numba kernels) is imported
# only when that component is built, validated or described.
_CLASSES = {
    "Multinomial": "pfslam.plugins.resampling.resamplers",
    "NoResampling": "pfslam.plugins.resampling.resamplers",
    "Residual": "pfslam.plugins.resampling.resamplers",
    "Stratified": "pfslam.plugins.resampling.resamplers",
    "Systematic": "pfslam.plugins.resampling.resamplers",
}
__all__ = sorted(_CLASSES)


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("resampler", "pfslam.plugins.resampling.resamplers:Multinomial", name="multinomial")
    registry.add("resampler", "pfslam.plugins.resampling.resamplers:Systematic", name="systematic")
    registry.add("resampler", "pfslam.plugins.resampling.resamplers:Stratified", name="stratified")
    registry.add("resampler", "pfslam.plugins.resampling.resamplers:Residual", name="residual")
    registry.add("resampler", "pfslam.plugins.resampling.resamplers:NoResampling", name="none")


__getattr__ = lazy_attributes(__name__, _CLASSES)
