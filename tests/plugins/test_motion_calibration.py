"""diffdrive-fog's online calibration: gyro scale factor, crab angle (lidar yaw mount), the gates,
the bounds and the degenerate-geometry rule of the corrections it learns from; turn noise."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.types import EncoderStream, FogStream

from .test_motion import MS, NO_NOISE, T0, diffdrive, lidar_times, make_sequence, wheel_streams


def weaving_streams(seconds: float, ticks: int = 50):
    """Encoders at 100 Hz driving straight ahead at a constant speed; a FOG at 1 kHz whose turn rate
    weaves between left, right and straight (so a bias, b * t, and a scale error, g * yaw turned,
    leave different signatures)."""
    n_enc = int(seconds * 100) + 1
    t_enc = T0 + np.arange(n_enc, dtype=np.int64) * 10 * MS
    counts = (np.arange(n_enc) * ticks)[:, None].repeat(2, 1).astype(np.int64)
    n_fog = int(seconds * 1000) + 1
    t_fog = T0 + np.arange(n_fog, dtype=np.int64) * MS
    t = np.arange(n_fog) / 1000.0
    delta = np.zeros((n_fog, 3))
    delta[:, 2] = 4e-4 * np.sin(2 * np.pi * t / 6.0) + 2e-4 * np.sin(2 * np.pi * t / 2.3)
    delta[0, 2] = 0.0
    return EncoderStream(t=t_enc, ticks=counts), FogStream(t=t_fog, delta=delta)


CAL = dict(scale_adapt_distance=5.0, bias_adapt_time=2.0, gyro_scale_adapt_angle=1.0,
           crab_adapt_distance=5.0)


def test_a_perfect_matcher_teaches_scale_bias_gyro_scale_and_crab():
    """Closed loop: true wheels 1 % larger, a gyro bias of 1e-4 rad/s, a gyro reading 0.5 % too
    much, and a direction of travel 0.5 deg right of the heading; a matcher that puts every pose
    on the truth. All four converge, and the corrections shrink."""
    seconds = 40.0
    enc, fog = weaving_streams(seconds)
    times = lidar_times(seconds)
    seq = make_sequence(times, encoder=enc, fog=fog)
    exact = diffdrive(**NO_NOISE)
    exact.bind(seq, times)
    scale, bias, g, crab = 1.01, 1e-4, 0.005, np.deg2rad(-0.5)
    model = diffdrive(**NO_NOISE, **CAL)
    model.bind(seq, times)
    truth, est, steps = np.zeros(3), np.zeros((1, 3)), []
    for k in range(1, len(times)):
        ds = exact.ds[k] * scale
        dyaw = (exact.dyaw[k] - bias * exact.dt[k]) / (1.0 + g)
        h = truth[2] + 0.5 * dyaw + crab
        chord = ds * np.sinc(dyaw / 2 / np.pi)
        truth = truth + [chord * np.cos(h), chord * np.sin(h), dyaw]
        model.predict(est, k)
        model.corrected(est.copy(), truth[None, :])
        steps.append(np.hypot(*(truth[:2] - est[0, :2])))
        est[0] = truth
    assert model.scale[0] == pytest.approx(scale, abs=2e-4)
    assert model.bias[0] == pytest.approx(bias, abs=5e-6)
    assert model.gscale[0] == pytest.approx(g, abs=5e-4)
    assert model.crab[0] == pytest.approx(crab, abs=np.deg2rad(0.02))
    per_second = len(times) // int(seconds)
    assert max(steps[-per_second:]) < 0.02 * max(steps[:per_second])


def one_correction(model, shift, poses=None):
    """Drive two steps, then report a correction of ``shift`` (along, across, yaw) per particle
    in each particle's frame; returns the poses before it."""
    enc, fog = wheel_streams(1.0, 50, 50, 0.0)
    times = lidar_times(1.0)
    model.bind(make_sequence(times, encoder=enc, fog=fog), times)
    if poses is None:
        poses = np.tile([1.0, 2.0, 0.7], (len(shift), 1))
    model.predict(poses, 1)
    model.predict(poses, 2)
    shift = np.asarray(shift, dtype=np.float64)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    after = poses.copy()
    after[:, 0] += c * shift[:, 0] - s * shift[:, 1]
    after[:, 1] += s * shift[:, 0] + c * shift[:, 1]
    after[:, 2] += shift[:, 2]
    model.corrected(poses.copy(), after)
    return poses


def test_gates_ignore_jumps_and_bounds_clip():
    model = diffdrive(**NO_NOISE, **CAL, adapt_gate_m=0.05, adapt_gate_deg=0.5)
    one_correction(model, [[0.04, 0.03, np.deg2rad(0.4)], [0.2, -0.3, np.deg2rad(2.0)]])
    assert model.scale[0] == pytest.approx(1.0 + 0.04 / 5.0)
    assert model.crab[0] == pytest.approx(0.03 / 5.0)
    assert model.bias[0] == pytest.approx(-np.deg2rad(0.4) / 2.0)
    # the second particle's correction is a jump: nothing learned
    assert (model.scale[1], model.crab[1], model.bias[1], model.gscale[1]) == (1.0, 0.0, 0.0, 0.0)

    bounded = diffdrive(**NO_NOISE, **CAL, scale_max_error=0.002, gyro_bias_max=1e-4,
                        crab_max_deg=0.1)
    one_correction(bounded, [[0.04, 0.03, -0.01], [-0.04, -0.03, 0.01]])
    np.testing.assert_allclose(bounded.scale, [1.002, 0.998])
    np.testing.assert_allclose(bounded.bias, [1e-4, -1e-4])
    np.testing.assert_allclose(bounded.crab, np.deg2rad([0.1, -0.1]))


def test_no_scale_learning_while_the_cloud_stretches_along_the_track():
    """A cloud 20 cm long along the heading and 1 cm across: the scans did not fix the position
    along the street, so its along-track corrections teach no scale; the yaw ones still teach
    the bias. A round cloud learns both."""
    rng = np.random.default_rng(3)
    n = 200
    along, across = rng.normal(0, 0.2, n), rng.normal(0, 0.01, n)
    h = 0.7
    poses = np.stack([1 + along * np.cos(h) - across * np.sin(h),
                      2 + along * np.sin(h) + across * np.cos(h), np.full(n, h)], 1)
    shift = np.tile([0.02, 0.0, 0.001], (n, 1))
    model = diffdrive(**NO_NOISE, **CAL, adapt_degenerate_ratio=3.0)
    one_correction(model, shift, poses.copy())
    np.testing.assert_array_equal(model.scale, np.ones(n))
    np.testing.assert_allclose(model.bias, -0.001 / 2.0)
    round_cloud = poses.copy()
    round_cloud[:, :2] = [1, 2] + rng.normal(0, 0.1, (n, 2))
    model = diffdrive(**NO_NOISE, **CAL, adapt_degenerate_ratio=3.0)
    one_correction(model, shift, round_cloud)
    np.testing.assert_allclose(model.scale, 1.0 + 0.02 / 5.0)


def test_turn_noise_grows_with_the_yaw_turned():
    enc, fog = weaving_streams(5.0)
    times = lidar_times(5.0)
    model = diffdrive(sigma_v=0.0, sigma_w=1e-4, alpha_turn=0.01)
    model.bind(make_sequence(times, encoder=enc, fog=fog), times)
    np.testing.assert_allclose(model._sd_dyaw ** 2,
                               1e-8 * model.dt + 1e-4 * np.abs(model.dyaw), rtol=1e-12)


def test_new_terms_follow_resampling_and_checkpoints():
    model = diffdrive(**NO_NOISE, **CAL)
    one_correction(model, [[0.01, 0.02, 0.001], [0.0, -0.01, 0.0], [0.02, 0.0, -0.002]])
    assert np.any(model.crab != 0.0)
    idx = np.array([2, 2, 0])
    crab, gscale = model.crab.copy(), model.gscale.copy()
    model.resampled(idx)
    np.testing.assert_array_equal(model.crab, crab[idx])
    np.testing.assert_array_equal(model.gscale, gscale[idx])
    twin = diffdrive(**NO_NOISE, **CAL)
    twin.load_state_dict(model.state_dict())
    for name in ("scale", "bias", "gscale", "crab"):
        np.testing.assert_array_equal(getattr(twin, name), getattr(model, name))
