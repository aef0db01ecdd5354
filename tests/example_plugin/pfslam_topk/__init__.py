"""Example third-party pfslam plugin: a resampler that keeps only the best particles.

`top-k` draws the new particle set uniformly from the `keep` fraction of particles with the
highest weights (a greedy resampler: less diversity, faster convergence).
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from pfslam import hookimpl
from pfslam.components import Params, ResamplerBase

__version__ = "0.1.0"


class TopK(ResamplerBase):
    name = "top-k"
    summary = "resample uniformly among the best `keep` fraction of particles"

    class Params(Params):
        keep: float = Field(0.5, gt=0.0, le=1.0, description="fraction of particles kept")
        neff_threshold: float = Field(0.5, ge=0.0, le=1.0, description="resample when N_eff/N < this")

    def indices(self, weights: np.ndarray) -> np.ndarray:
        n = weights.shape[0]
        k = max(1, int(round(self.params.keep * n)))
        # stable sort: ties keep the lower index first, so the result is deterministic
        best = np.argsort(-weights, kind="stable")[:k]
        best = best[weights[best] > 0] if np.any(weights[best] > 0) else best
        return best[self.rng.integers(0, best.shape[0], size=n)].astype(np.int64)


@hookimpl
def pfslam_register_components(registry):
    registry.add("resampler", TopK)


@hookimpl
def pfslam_add_commands(app):
    import typer

    @app.command("topk-info")
    def topk_info() -> None:
        """Say what the top-k example plugin provides."""
        typer.echo("pfslam-topk: resampler 'top-k'")
