"""Built-in resamplers: ``multinomial``, ``systematic``, ``stratified``, ``residual``, ``none``."""

from __future__ import annotations

from pfslam import hookimpl
from pfslam.plugins.resampling.resamplers import (
    RESAMPLERS,
    Multinomial,
    NoResampling,
    Residual,
    Stratified,
    Systematic,
)

__all__ = ["Multinomial", "NoResampling", "Residual", "Stratified", "Systematic"]


@hookimpl
def pfslam_register_components(registry) -> None:
    for cls in RESAMPLERS:
        registry.add("resampler", cls)
