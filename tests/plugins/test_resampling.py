"""Resamplers: unbiased copy counts, low-variance schemes, validity, threshold semantics."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.errors import ConfigError, PluginError
from pfslam.plugins.resampling.resamplers import (
    Multinomial,
    NoResampling,
    Residual,
    Stratified,
    Systematic,
)
from pfslam.types import ParticleSet

SCHEMES = (Multinomial, Systematic, Stratified, Residual)
N, REPS = 50, 3000


def make(cls, seed=0, **params):
    return cls(cls.Params(**params), rng=np.random.default_rng(seed))


@pytest.fixture(scope="module")
def weights() -> np.ndarray:
    rng = np.random.default_rng(42)
    w = rng.gamma(0.5, size=N)
    w[[3, 17, 31]] = 0.0  # dead particles
    w[7] *= 20.0  # one dominant particle (N*w > 1: deterministic copies for residual)
    return w / w.sum()


@pytest.fixture(scope="module")
def counts(weights) -> dict[str, np.ndarray]:
    """``(REPS, N)`` copy counts of every scheme, fixed seeds."""
    out = {}
    for cls in SCHEMES:
        r = make(cls, seed=123)
        out[cls.name] = np.stack([np.bincount(r.indices(weights), minlength=N) for _ in range(REPS)])
    return out


@pytest.mark.parametrize("cls", SCHEMES, ids=lambda c: c.name)
def test_expected_copies_equal_n_times_weight(cls, weights, counts):
    c = counts[cls.name]
    expected = N * weights
    # z-test per particle; the multinomial variance N w (1 - w) bounds every scheme's variance
    se = np.sqrt(N * weights * (1.0 - weights) / REPS)
    live = weights > 0
    z = (c.mean(axis=0)[live] - expected[live]) / se[live]
    assert np.max(np.abs(z)) < 4.5, (cls.name, np.max(np.abs(z)))
    assert np.all(c[:, ~live] == 0)  # a zero-weight particle is never copied
    assert np.all(c.sum(axis=1) == N)


def test_multinomial_chi_square(weights, counts):
    """Summed counts over the repetitions are Multinomial(REPS*N, w): chi-square with df = live-1."""
    live = weights > 0
    total = counts["multinomial"].sum(axis=0)[live]
    e = REPS * N * weights[live]
    chi2 = float(np.sum((total - e) ** 2 / e))
    df = int(live.sum()) - 1
    assert df - 5 * np.sqrt(2 * df) < chi2 < df + 5 * np.sqrt(2 * df)


def test_low_variance_schemes_beat_multinomial(weights, counts):
    var = {name: c.var(axis=0).sum() for name, c in counts.items()}
    for name in ("systematic", "stratified", "residual"):
        assert var[name] < 0.7 * var["multinomial"], var
    # systematic: every particle gets floor(N w) or ceil(N w) copies
    nw = N * weights
    c = counts["systematic"]
    assert np.all(c >= np.floor(nw - 1e-9)) and np.all(c <= np.ceil(nw + 1e-9))


def test_residual_deterministic_part(weights, counts):
    floor = np.floor(N * weights).astype(np.int64)
    assert floor.sum() > 0 and floor[7] >= 1
    np.testing.assert_array_equal(Residual.deterministic_counts(weights), floor)
    assert np.all(counts["residual"] >= floor)
    # weights with integer N*w: the whole result is deterministic and no random number is drawn
    w = np.zeros(10)
    w[[1, 4, 9]] = [0.5, 0.3, 0.2]
    r = make(Residual, seed=9)
    state = r.rng.bit_generator.state
    np.testing.assert_array_equal(r.indices(w), [1, 1, 1, 1, 1, 4, 4, 4, 9, 9])
    assert r.rng.bit_generator.state == state


@pytest.mark.parametrize("cls", SCHEMES, ids=lambda c: c.name)
def test_indices_valid_and_deterministic_for_a_seed(cls, weights):
    ia, ib = make(cls, seed=5).indices(weights), make(cls, seed=5).indices(weights)
    assert ia.dtype == np.int64 and ia.shape == (N,)
    assert np.all((ia >= 0) & (ia < N))
    np.testing.assert_array_equal(ia, ib)
    # ... and it is random: other seeds give other draws
    assert any(not np.array_equal(make(cls, seed=s).indices(weights), ia) for s in range(6, 26))
    # a single surviving particle, last in the array: the cumulative sum must end exactly at 1
    w = np.zeros(N)
    w[-1] = 1.0
    assert np.all(make(cls).indices(w) == N - 1)
    # unnormalized weights whose float sum is not 1
    w = np.full(N, 0.1 / 3)
    idx = make(cls).indices(w)
    assert idx.shape == (N,) and np.all((idx >= 0) & (idx < N))


@pytest.mark.parametrize("cls", SCHEMES, ids=lambda c: c.name)
@pytest.mark.parametrize("bad", [np.array([0.5, np.nan, 0.5]), np.array([0.5, -0.1, 0.6]),
                                 np.zeros(3), np.zeros(0)])
def test_invalid_weights_are_errors(cls, bad):
    with pytest.raises(PluginError, match="weights"):
        make(cls).indices(bad)


def test_take_copies_never_alias():
    p = ParticleSet(poses=np.arange(12, dtype=np.float64).reshape(4, 3), log_weights=np.zeros(4))
    original = p.poses
    before = original.copy()
    w = np.array([0.0, 1.0, 0.0, 0.0])
    p.take(make(Systematic).indices(w))
    assert np.all(p.poses == before[1])
    p.poses[0, 0] = -100.0
    assert p.poses[1, 0] == before[1, 0]  # a resampled copy is not a view of its sibling
    np.testing.assert_array_equal(original, before)  # nor of the old array
    assert not np.shares_memory(p.poses, original)
    np.testing.assert_allclose(p.log_weights, -np.log(4))


def test_should_resample_threshold_semantics():
    uniform = np.full(100, 0.01)
    skew = np.full(100, 0.5 / 99)
    skew[0] = 0.5  # N_eff = 1 / (0.25 + 99 * (0.5/99)^2) ~ 3.9 -> N_eff/N ~ 0.039
    neff_n = 1.0 / np.sum(skew ** 2) / 100
    for cls in SCHEMES:
        assert make(cls, neff_threshold=1.0).should_resample(uniform)  # 1.0: every step
        assert not make(cls, neff_threshold=0.0).should_resample(skew)  # 0.0: never
        assert make(cls, neff_threshold=neff_n + 0.01).should_resample(skew)
        assert not make(cls, neff_threshold=neff_n - 0.01).should_resample(skew)
        assert not make(cls).should_resample(uniform)  # default 0.5
        assert make(cls).params.neff_threshold == 0.5
    none = make(NoResampling)
    assert not none.should_resample(skew)
    np.testing.assert_array_equal(none.indices(skew), np.arange(100))


def test_registered_with_validated_params(plugins):
    names = set(plugins.registry.names("resampler"))
    assert {"multinomial", "systematic", "stratified", "residual", "none"} <= names
    r = plugins.registry.build("resampler", {"name": "stratified", "params": {"neff_threshold": 0.3}})
    assert isinstance(r, Stratified) and r.params.neff_threshold == 0.3
    with pytest.raises(ConfigError, match="neff_threshold"):
        plugins.registry.build("resampler", {"name": "systematic", "params": {"neff_threshold": 1.5}})
    with pytest.raises(ConfigError, match="unknown key"):
        plugins.registry.build("resampler", {"name": "none", "params": {"neff_threshold": 0.5}})
