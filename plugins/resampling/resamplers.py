"""SIR resamplers: ``multinomial``, ``systematic``, ``stratified``, ``residual`` and ``none``.

Every resampler returns ``(N,)`` int64 indices into the particle set; the runner copies the
chosen particles (``ParticleSet.take``), so two copies of one particle never share memory. All
draws come from the component's own ``rng``, so a run is repeatable for a seed.

Resampling is due when ``N_eff / N < neff_threshold`` with ``N_eff = 1 / sum(w^2)``
(``neff_threshold: 1.0`` resamples at every step, ``0.0`` never).

Variance of the copy counts (Douc, Cappe & Moulines 2005): multinomial is the baseline;
stratified, systematic and residual are never worse. Systematic uses a single uniform number and
is the usual default.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from pfslam.components import Params, ResamplerBase
from pfslam.errors import PluginError


class ThresholdParams(Params):
    neff_threshold: float = Field(
        0.5, ge=0.0, le=1.0,
        description="resample when N_eff/N falls below this fraction; 1.0 = every step, 0.0 = never",
    )


def _cumulative(weights: np.ndarray) -> np.ndarray:
    """Normalized cumulative sum whose last element is exactly 1 (no index can run past N-1)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.shape[0] == 0:
        raise PluginError(f"resampler: weights must be a non-empty (N,) array, got shape {w.shape}")
    c = np.cumsum(w)
    total = c[-1]
    if not (np.isfinite(total) and total > 0.0) or np.any(w < 0.0):
        raise PluginError("resampler: weights must be finite, non-negative and not all zero")
    c /= total
    c[-1] = 1.0
    return c


def _search(cdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Index i with cdf[i-1] <= u < cdf[i] (zero-weight particles are never chosen)."""
    idx = np.searchsorted(cdf, u, side="right")
    np.minimum(idx, cdf.shape[0] - 1, out=idx)
    return idx.astype(np.int64, copy=False)


class Multinomial(ResamplerBase):
    """N independent draws from the weights."""

    name: ClassVar[str] = "multinomial"
    summary: ClassVar[str] = "N independent draws from the weights (highest variance)"

    class Params(ThresholdParams):
        pass

    def indices(self, weights: np.ndarray) -> np.ndarray:
        cdf = _cumulative(weights)
        u = self.rng.random(cdf.shape[0])
        u.sort()  # sorted draws give sorted indices (same distribution, better memory locality)
        return _search(cdf, u)


class Systematic(ResamplerBase):
    """One uniform offset, N evenly spaced pointers ``(u + i) / N``."""

    name: ClassVar[str] = "systematic"
    summary: ClassVar[str] = "one uniform offset, N evenly spaced pointers (low variance)"

    class Params(ThresholdParams):
        pass

    def indices(self, weights: np.ndarray) -> np.ndarray:
        cdf = _cumulative(weights)
        n = cdf.shape[0]
        u = (self.rng.random() + np.arange(n)) / n
        return _search(cdf, u)


class Stratified(ResamplerBase):
    """One uniform draw in each of the N strata ``[i/N, (i+1)/N)``."""

    name: ClassVar[str] = "stratified"
    summary: ClassVar[str] = "one uniform draw per stratum [i/N, (i+1)/N) (low variance)"

    class Params(ThresholdParams):
        pass

    def indices(self, weights: np.ndarray) -> np.ndarray:
        cdf = _cumulative(weights)
        n = cdf.shape[0]
        u = (self.rng.random(n) + np.arange(n)) / n
        return _search(cdf, u)


class Residual(ResamplerBase):
    """``floor(N w_i)`` copies of each particle, the remaining draws multinomial on the residuals."""

    name: ClassVar[str] = "residual"
    summary: ClassVar[str] = "floor(N*w) deterministic copies, the rest multinomial on the residuals"

    class Params(ThresholdParams):
        pass

    @staticmethod
    def deterministic_counts(weights: np.ndarray) -> np.ndarray:
        """The ``floor(N w_i)`` copies every particle gets for sure.

        A count within 1e-9 below an integer is that integer (``N * 0.2`` may come out as
        ``1.9999999999999996``); the floors still sum to at most N.
        """
        _cumulative(weights)  # validation
        w = np.asarray(weights, dtype=np.float64)
        nw = w.shape[0] * (w / w.sum())
        return np.floor(nw + 1e-9).astype(np.int64)

    def indices(self, weights: np.ndarray) -> np.ndarray:
        counts = self.deterministic_counts(weights)
        w = np.asarray(weights, dtype=np.float64)
        n = w.shape[0]
        rest = n - int(counts.sum())
        if rest > 0:
            resid = np.maximum(n * (w / w.sum()) - counts, 0.0)
            rc = np.cumsum(resid)
            if rc[-1] > 0.0:
                rc /= rc[-1]
                rc[-1] = 1.0
                u = np.sort(self.rng.random(rest))
                counts += np.bincount(_search(rc, u), minlength=n)
            else:  # pragma: no cover - only rounding left mass unassigned
                counts[np.argmax(w)] += rest
        return np.repeat(np.arange(n, dtype=np.int64), counts)


class NoResampling(ResamplerBase):
    """Never resamples (dead reckoning, or studying the raw weights)."""

    name: ClassVar[str] = "none"
    summary: ClassVar[str] = "never resample (dead reckoning)"

    class Params(Params):
        pass

    def should_resample(self, weights: np.ndarray) -> bool:
        return False

    def indices(self, weights: np.ndarray) -> np.ndarray:
        return np.arange(np.asarray(weights).shape[0], dtype=np.int64)


RESAMPLERS = (Multinomial, Systematic, Stratified, Residual, NoResampling)
