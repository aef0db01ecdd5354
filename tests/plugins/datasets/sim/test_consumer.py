"""The consumer noise profile: systematic sensor errors drawn per seed, and the outputs of the
other profiles left as they are."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.plugins.datasets.sim.generate import GenParams
from pfslam.plugins.datasets.sim.sensors import (
    PROFILES,
    NoiseTerms,
    draw_consumer,
    encoder_ticks,
    resolve_noise,
    slip_bursts,
    true_lidar_mount,
)
from pfslam.plugins.datasets.sim.calib import kaist_calibration
from pfslam.types import Extrinsic

from .test_sensors import _errors, _make, dead_reckon

SYSTEMATIC = ("wheel_base_error", "slip_burst_rate_per_min", "lidar_yaw_error_deg",
              "lidar_x_error_m", "lidar_y_error_m")


def test_existing_profiles_carry_no_systematic_terms_and_keep_their_cache_keys():
    for name in ("kaist", "degraded", "none"):
        n = resolve_noise(name, NoiseTerms(), seed=5)
        assert n == PROFILES[name]
        assert not set(SYSTEMATIC) & set(n)
    # the cache keys of existing drives (the simulator's outputs for them did not change)
    assert GenParams(preset="city-loop", seed=100, noise="kaist").cache_key() == "646a7273388696d8"
    assert GenParams(preset="tiny", seed=1, noise="degraded").cache_key() == "2a9318f6aab30246"


def test_consumer_draws_are_per_seed_within_the_documented_ranges():
    draws = [draw_consumer(s) for s in range(200)]
    assert draw_consumer(3) == draws[3]  # a pure function of the seed
    assert draws[0] != draws[1]
    for d in draws:
        left = d["wheel_diameter_error"] - 0.5 * d["wheel_diameter_asymmetry"]
        right = d["wheel_diameter_error"] + 0.5 * d["wheel_diameter_asymmetry"]
        assert abs(left) <= 0.015 + 1e-12 and abs(right) <= 0.015 + 1e-12
        assert 10.0 <= abs(d["fog_bias_deg_h"]) <= 60.0
        assert abs(d["fog_scale_ppm"]) <= 5000.0
        assert abs(d["wheel_base_error"]) <= 0.02
        assert 0.5 <= d["slip_burst_rate_per_min"] <= 2.0
        assert abs(d["lidar_yaw_error_deg"]) <= 1.0
        assert max(abs(d["lidar_x_error_m"]), abs(d["lidar_y_error_m"])) <= 0.03
    biases = np.array([d["fog_bias_deg_h"] for d in draws])
    assert (biases > 0).any() and (biases < 0).any()
    # the two wheels' scale errors are unequal (the drawn asymmetry is of the order of 1 %)
    assert np.median([abs(d["wheel_diameter_asymmetry"]) for d in draws]) > 0.005
    # an override wins over the draw
    n = resolve_noise("consumer", NoiseTerms(fog_bias_deg_h=0.0), seed=3)
    assert n["fog_bias_deg_h"] == 0.0 and n["wheel_base_error"] == draws[3]["wheel_base_error"]


def test_slip_bursts_hit_one_wheel_at_a_time_with_the_given_peak():
    t = np.arange(0.0, 600.0, 0.01)
    noise = {"slip_burst_rate_per_min": 2.0, "slip_burst_duration_s": 1.0, "slip_burst_magnitude": 0.1}
    b = slip_bursts(t, noise, np.random.default_rng(0))
    assert np.abs(b).max() <= 0.1 * 2 + 1e-12  # two bursts on one wheel may overlap
    active = np.abs(b) > 1e-9
    starts = np.sum(np.diff(active.astype(int), axis=0) == 1)
    assert 10 <= starts <= 40  # ~20 bursts in 10 minutes
    assert 0.001 < active.any(axis=1).mean() < 0.1  # about 2 % of the time
    assert not slip_bursts(t, {**noise, "slip_burst_rate_per_min": 0.0},
                           np.random.default_rng(0)).any()
    # the encoders count the burst: a spinning wheel reports more travel than it rolled
    em = kaist_calibration(rectified=True).encoder
    travel = np.linspace(0.0, 6000.0, len(t))
    base = {**PROFILES["none"], "slip_burst_duration_s": 1.0, "slip_burst_magnitude": 0.1}
    plain = encoder_ticks(travel, travel, t, base, em, np.random.default_rng(1), (0, 0))
    burst = encoder_ticks(travel, travel, t, {**base, "slip_burst_rate_per_min": 2.0}, em,
                          np.random.default_rng(1), (0, 0), burst_rng=np.random.default_rng(0))
    assert not np.array_equal(plain, burst)
    with pytest.raises(ValueError, match="burst_rng"):
        encoder_ticks(travel, travel, t, {**base, "slip_burst_rate_per_min": 2.0}, em,
                      np.random.default_rng(1), (0, 0))


def test_lidar_mounting_error_moves_the_true_extrinsic_only_when_set():
    nominal = Extrinsic(np.eye(3), np.array([1.0, 0.0, 2.0]))
    assert true_lidar_mount(nominal, PROFILES["kaist"]) is nominal
    moved = true_lidar_mount(nominal, {"lidar_yaw_error_deg": 90.0, "lidar_x_error_m": 0.01})
    np.testing.assert_allclose(moved.T, [0.01, 1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(moved.R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_consumer_dead_reckoning_drifts_systematically(tmp_path):
    """A consumer kit's dead reckoning drifts (scale and heading errors), and its sim.json lists
    the drawn errors; the kaist drive of the same seed (same world and route) stays close."""
    seq = _make(tmp_path / "consumer", preset="tiny", noise="consumer", seed=1)
    kaist = _make(tmp_path / "kaist", preset="tiny", noise="kaist", seed=1)
    ec, dist = _errors(seq, dead_reckon(seq))
    ek, _ = _errors(kaist, dead_reckon(kaist))
    assert dist[-1] > 40
    assert ec[-1] > 0.1 and ec[-1] > 5 * ek[-1]
    import json

    meta = json.loads((tmp_path / "consumer" / "sim.json").read_text())
    assert meta["noise"]["wheel_base_error"] == draw_consumer(1)["wheel_base_error"]


def test_consumer_is_a_dataset_and_cli_profile():
    from pfslam.plugins.datasets.sim.dataset import NoiseName, SimDataset, simulate_params

    assert SimDataset.Params(noise="consumer").noise == "consumer"
    assert NoiseName("consumer").value == "consumer"
    p = simulate_params("tiny", 100, "consumer", ["noise_terms.lidar_yaw_error_deg=0.5"])
    assert p.noise_terms.lidar_yaw_error_deg == 0.5
    assert "consumer" in SimDataset.Params.model_fields["noise_terms"].description
