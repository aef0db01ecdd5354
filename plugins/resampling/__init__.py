"""Built-in resamplers: ``multinomial``, ``systematic``, ``stratified``, ``residual``, ``none``."""

from __future__ import annotations

from pfslam import hookimpl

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


def __getattr__(name: str):
    """The component classes, imported on first use (importing this package stays cheap)."""
    if name in _CLASSES:
        import importlib

        return getattr(importlib.import_module(_CLASSES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
