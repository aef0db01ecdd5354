"""Motion models: dead reckoning against analytic trajectories, noise statistics, data errors."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.errors import ConfigError, DataError
from pfslam.plugins.motion.diffdrive import DiffDriveFog
from pfslam.plugins.motion.odometry import OdometryMotion, odometry_increments
from pfslam.se2 import wrap_angle
from pfslam.types import (
    Calibration,
    EncoderModel,
    EncoderStream,
    Extrinsic,
    FogStream,
    LidarModel,
    LidarStream,
    OdometryStream,
    Sequence,
)

T0 = 1_544_590_000_000_000_000
MS = 1_000_000
RES, DIAM, BASE = 4096.0, 0.6, 1.5
M_PER_TICK = np.pi * DIAM / RES


def make_sequence(times: np.ndarray, *, encoder: EncoderStream | None = None,
                  fog: FogStream | None = None, odometry: OdometryStream | None = None,
                  enc_model: EncoderModel | None = EncoderModel(RES, DIAM, DIAM, BASE),
                  fog_ext: Extrinsic | None = None,
                  odometry_index: np.ndarray | None = None) -> Sequence:
    cal = Calibration(vehicle_from_lidar=Extrinsic.identity(),
                      lidar=LidarModel.from_fov(-5.0, 0.666, 286, 80.0),
                      encoder=enc_model, vehicle_from_fog=fog_ext)
    lidar = LidarStream(t=np.asarray(times, dtype=np.int64),
                        ranges=np.zeros((len(times), 286), np.float32),
                        odometry_index=odometry_index)
    return Sequence(name="synthetic", calibration=cal, lidar=lidar, encoder=encoder, fog=fog,
                    odometry=odometry)


def wheel_streams(seconds: float, dl: int, dr: int, fog_dyaw_per_ms: float):
    """Encoders at 100 Hz with constant tick increments, FOG at 1 kHz with constant increments."""
    n_enc = int(seconds * 100) + 1
    t_enc = T0 + np.arange(n_enc, dtype=np.int64) * 10 * MS
    ticks = np.stack([np.arange(n_enc) * dl, np.arange(n_enc) * dr], 1).astype(np.int64) + 123456
    n_fog = int(seconds * 1000) + 1
    t_fog = T0 + np.arange(n_fog, dtype=np.int64) * MS
    delta = np.zeros((n_fog, 3))
    delta[:, 2] = fog_dyaw_per_ms
    delta[0, 2] = 0.0  # the first row is the increment up to T0, before the encoders start
    delta[:, 0] = 1e-4  # roll/pitch increments must not leak into the yaw with R = I
    return EncoderStream(t=t_enc, ticks=ticks), FogStream(t=t_fog, delta=delta)


def lidar_times(seconds: float, period_ms: float = 25.0, offset_ms: float = 3.0) -> np.ndarray:
    n = int((seconds * 1000 - offset_ms) / period_ms)
    return T0 + np.round((offset_ms + np.arange(n) * period_ms) * MS).astype(np.int64)


def run(model, seq: Sequence, times: np.ndarray, start=(0.0, 0.0, 0.0), n: int = 1) -> np.ndarray:
    model.bind(seq, times)
    poses = np.tile(np.asarray(start, dtype=np.float64), (n, 1))
    for k in range(1, len(times)):
        model.predict(poses, k)
    return poses


def diffdrive(rng=0, **params) -> DiffDriveFog:
    return DiffDriveFog(DiffDriveFog.Params(**params), rng=np.random.default_rng(rng))


NO_NOISE = dict(sigma_v=0.0, sigma_w=0.0, alpha_v=0.0, alpha_w=0.0)


# --------------------------------------------------------------------------- diffdrive: dead reckoning


def test_straight_line_dead_reckoning_is_exact():
    enc, fog = wheel_streams(4.0, 50, 50, 0.0)
    times = lidar_times(4.0)
    poses = run(diffdrive(**NO_NOISE), make_sequence(times, encoder=enc, fog=fog), times,
                start=(1.0, 2.0, 0.3))
    # distance = cumulative ticks between the first and the last lidar time
    dist = 50 * 100 * (times[-1] - times[0]) / 1e9 * M_PER_TICK
    np.testing.assert_allclose(poses[0], [1.0 + dist * np.cos(0.3), 2.0 + dist * np.sin(0.3), 0.3],
                               atol=1e-9)


@pytest.mark.parametrize("mode", ["fog", "wheels", "fog-upside-down"])
def test_circle_of_known_radius(mode):
    dl, dr = 40, 60  # ticks per 10 ms
    ds = 0.5 * (dl + dr) * M_PER_TICK  # per 10 ms
    dyaw = (dr - dl) * M_PER_TICK / BASE  # per 10 ms
    radius = ds / dyaw  # = BASE * (dl + dr) / (2 (dr - dl)) = 3.75 m
    assert radius == pytest.approx(3.75)
    sign = -1.0 if mode == "fog-upside-down" else 1.0
    # FOG that agrees with the wheels; upside down: its z axis points down, increments negate
    enc, fog = wheel_streams(11.0, dl, dr, sign * dyaw / 10.0)
    ext = Extrinsic(np.diag([1.0, -1.0, -1.0]), np.zeros(3)) if mode == "fog-upside-down" else None
    times = lidar_times(11.0)
    model = diffdrive(**NO_NOISE, use_fog=(mode != "wheels"))
    seq = make_sequence(times, encoder=enc, fog=fog if mode != "wheels" else None, fog_ext=ext)
    model.bind(seq, times)
    assert model.yaw_source == ("wheels" if mode == "wheels" else "fog")
    poses = np.zeros((3, 3))
    traj = [poses[0].copy()]
    for k in range(1, len(times)):
        model.predict(poses, k)
        traj.append(poses[0].copy())
    traj = np.array(traj)
    elapsed = (times - times[0]) / 1e9
    w = dyaw * 100.0  # rad/s
    expect_yaw = wrap_angle(w * elapsed)
    np.testing.assert_allclose(wrap_angle(traj[:, 2] - expect_yaw), 0.0, atol=1e-9)
    # on the circle about (0, R), at the angle the vehicle turned
    np.testing.assert_allclose(traj[:, 0], radius * np.sin(w * elapsed), atol=1e-9)
    np.testing.assert_allclose(traj[:, 1], radius * (1.0 - np.cos(w * elapsed)), atol=1e-9)
    assert w * elapsed[-1] > 2 * np.pi  # more than a full lap
    assert np.all(poses == poses[0])  # every particle identical without noise


def test_wheel_yaw_without_fog_or_when_disabled():
    # the FOG says "straight", the wheels say "turn left"
    enc, fog = wheel_streams(2.0, 40, 60, 0.0)
    times = lidar_times(2.0)
    turned = (60 - 40) * M_PER_TICK / BASE * 100 * (times[-1] - times[0]) / 1e9
    with_fog = run(diffdrive(**NO_NOISE), make_sequence(times, encoder=enc, fog=fog), times)
    assert with_fog[0, 2] == pytest.approx(0.0, abs=1e-12)
    no_fog = run(diffdrive(**NO_NOISE), make_sequence(times, encoder=enc, fog=None), times)
    disabled = run(diffdrive(**NO_NOISE, use_fog=False), make_sequence(times, encoder=enc, fog=fog),
                   times)
    assert no_fog[0, 2] == pytest.approx(turned, abs=1e-12)
    np.testing.assert_allclose(disabled, no_fog, atol=1e-12)


def test_fog_increments_are_summed_between_filter_steps():
    # FOG rows are increments: random per-sample increments, yaw after a step = their sum
    rng = np.random.default_rng(0)
    enc, fog = wheel_streams(1.0, 10, 10, 0.0)
    fog.delta[1:, 2] = rng.normal(0.0, 1e-3, fog.delta.shape[0] - 1)
    times = T0 + np.array([0, 100, 250, 731], dtype=np.int64) * MS  # on FOG sample times
    model = diffdrive(**NO_NOISE)
    model.bind(make_sequence(times, encoder=enc, fog=fog), times)
    for k in range(1, len(times)):
        a, b = (times[k - 1] - T0) // MS, (times[k] - T0) // MS
        assert model.dyaw[k] == pytest.approx(fog.delta[a + 1:b + 1, 2].sum(), abs=1e-12)
    # unequal wheel diameters: the mean of the two wheels' distances
    model2 = diffdrive(**NO_NOISE)
    seq2 = make_sequence(times, encoder=enc, fog=fog, enc_model=EncoderModel(RES, 0.6, 0.7, BASE))
    model2.bind(seq2, times)
    assert model2.ds[1] == pytest.approx(10 * 10 * np.pi * (0.6 + 0.7) / 2 / RES, rel=1e-12)


def test_no_motion_outside_the_encoder_span():
    enc, fog = wheel_streams(1.0, 50, 60, 1e-4)
    times = T0 + np.array([-300, -200, -100, 0, 100, 200, 1500, 2000], dtype=np.int64) * MS
    model = diffdrive(sigma_v=0.5, sigma_w=0.1)  # noise on: still nothing before/after the data
    model.bind(make_sequence(times, encoder=enc, fog=fog), times)
    assert np.all(model.ds[:4] == 0.0) and np.all(model.dyaw[:4] == 0.0) and np.all(model.dt[:4] == 0)
    assert model.ds[4] > 0 and model.dt[4] == pytest.approx(0.1)
    assert model.ds[7] == 0.0 and model.dyaw[7] == 0.0 and model.dt[7] == 0.0
    poses = np.zeros((100, 3))
    for k in (1, 2, 3, 7):
        model.predict(poses, k)
    assert np.all(poses == 0.0)


def test_zero_noise_is_deterministic_and_draws_nothing():
    enc, fog = wheel_streams(1.0, 50, 55, 2e-5)
    times = lidar_times(1.0)
    seq = make_sequence(times, encoder=enc, fog=fog)
    a, b = diffdrive(rng=1, **NO_NOISE), diffdrive(rng=2, **NO_NOISE)
    state = a.rng.bit_generator.state
    pa, pb = run(a, seq, times, n=10), run(b, seq, times, n=10)
    np.testing.assert_array_equal(pa, pb)
    assert a.rng.bit_generator.state == state


# --------------------------------------------------------------------------- diffdrive: noise


def test_one_step_noise_matches_parameters():
    enc, fog = wheel_streams(1.0, 400, 400, 0.0)  # 1.84 m per 10 ms... fast, straight
    times = T0 + np.array([0, 40], dtype=np.int64) * MS
    p = dict(sigma_v=0.3, sigma_w=0.002, alpha_v=0.02, alpha_w=0.003)
    model = diffdrive(rng=11, **p)
    model.bind(make_sequence(times, encoder=enc, fog=fog), times)
    ds, dt = model.ds[1], model.dt[1]
    assert dt == pytest.approx(0.04)
    n = 200_000
    poses = np.zeros((n, 3))
    model.predict(poses, 1)
    assert poses.shape == (n, 3) and np.all(np.isfinite(poses))
    sd_ds = np.sqrt(p["sigma_v"] ** 2 * dt + p["alpha_v"] ** 2 * ds)
    sd_w = np.sqrt(p["sigma_w"] ** 2 * dt + p["alpha_w"] ** 2 * ds)
    se = 1.0 / np.sqrt(n)
    x, yaw = poses[:, 0], poses[:, 2]  # yaw noise ~1e-3: x equals ds to ~1e-7 relative
    assert abs(x.mean() - ds) < 5 * sd_ds * se
    assert abs(yaw.mean()) < 5 * sd_w * se
    # the std of a std estimate is std/sqrt(2n): 5 sigma ~ 0.8 %
    assert x.std() == pytest.approx(sd_ds, rel=5 * np.sqrt(0.5) * se)
    assert yaw.std() == pytest.approx(sd_w, rel=5 * np.sqrt(0.5) * se)
    # the lateral offset is the heading change at mid-step: y ~ x * dyaw / 2
    np.testing.assert_allclose(poses[:, 1], x * np.tan(yaw / 2), atol=1e-9)


def test_noise_spread_is_independent_of_the_filter_rate():
    """sqrt(dt) scaling: the spread after one second does not depend on the number of steps."""
    enc, fog = wheel_streams(1.2, 0, 0, 0.0)  # standing still: only the time term acts
    spreads = []
    for period in (10.0, 100.0):
        times = T0 + np.round(np.arange(0, 1000.0 + period / 2, period) * MS).astype(np.int64)
        model = diffdrive(rng=3, sigma_v=0.2, sigma_w=0.01, alpha_v=0.0)
        poses = run(model, make_sequence(times, encoder=enc, fog=fog), times, n=20_000)
        spreads.append((poses[:, 0].std(), poses[:, 2].std()))
    for sx, sw in spreads:
        assert sx == pytest.approx(0.2, rel=0.03)  # sigma_v * sqrt(1 s)
        assert sw == pytest.approx(0.01, rel=0.03)


# --------------------------------------------------------------------------- diffdrive: calibration


def test_per_particle_scale_and_gyro_bias():
    """Each particle drives with its own scale and subtracts its own gyro bias, fixed over the run
    (no walk): after the drive its distance is scale * the nominal one, its yaw the nominal yaw
    minus bias * time."""
    enc, fog = wheel_streams(2.0, 50, 50, 0.0)  # straight, yaw 0
    times = lidar_times(2.0)
    seq = make_sequence(times, encoder=enc, fog=fog)
    exact = run(diffdrive(**NO_NOISE), seq, times)[0]
    model = diffdrive(rng=5, **NO_NOISE, scale_sigma=0.01, gyro_bias_sigma=1e-4)
    n = 20_000
    poses = run(model, seq, times, n=n)
    seconds = (times[-1] - times[0]) / 1e9
    assert model.scale.shape == (n,) and model.bias.shape == (n,)
    assert model.scale.std() == pytest.approx(0.01, rel=0.03)
    assert model.bias.std() == pytest.approx(1e-4, rel=0.03)
    np.testing.assert_allclose(poses[:, 2], -model.bias * seconds, atol=1e-12)
    dist = np.hypot(poses[:, 0], poses[:, 1])
    # the arc of a slowly turning particle is a hair shorter than its path
    np.testing.assert_allclose(dist, model.scale * exact[0], rtol=1e-6)


def test_calibration_follows_resampling_and_checkpoints():
    enc, fog = wheel_streams(1.0, 50, 50, 0.0)
    times = lidar_times(1.0)
    seq = make_sequence(times, encoder=enc, fog=fog)
    model = diffdrive(rng=6, **NO_NOISE, scale_sigma=0.02, scale_walk=0.001,
                      gyro_bias_sigma=1e-4, gyro_bias_walk=1e-5)
    model.bind(seq, times)
    poses = np.zeros((5, 3))
    model.predict(poses, 1)
    scale, bias = model.scale.copy(), model.bias.copy()
    idx = np.array([4, 4, 0, 2, 1])
    model.resampled(idx)
    np.testing.assert_array_equal(model.scale, scale[idx])
    np.testing.assert_array_equal(model.bias, bias[idx])
    state = model.state_dict()
    twin = diffdrive(rng=6, **NO_NOISE, scale_sigma=0.02, scale_walk=0.001,
                     gyro_bias_sigma=1e-4, gyro_bias_walk=1e-5)
    twin.bind(seq, times)
    twin.load_state_dict(state)
    twin.rng.bit_generator.state = model.rng.bit_generator.state
    a, b = poses.copy(), poses.copy()
    for k in range(2, 10):
        model.predict(a, k)
        twin.predict(b, k)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(model.scale, scale[idx])  # the walk moved them


def box_run(hook: str, record) -> tuple:
    """The test box data set through the filter loop with ``comps.motion.<hook> = record``."""
    import yaml

    from pfslam import config as cfgmod
    from pfslam.manager import load_plugins
    from pfslam.filter import Components, Filter, build_components

    from ..framework.helpers import BOX_CONFIG, box_plugin

    cfg = cfgmod.RunConfig.model_validate(yaml.safe_load(BOX_CONFIG))
    plugins = load_plugins(autoload=False, extra=[box_plugin()])
    comps = Components(**build_components(cfg, plugins, "<test>"))
    setattr(comps.motion, hook, record)
    filt = Filter(cfg, comps, comps.dataset.load())
    while filt.k < filt.n:
        filt.step()
    return cfg, filt


def test_runner_calls_resampled_on_components_that_keep_particle_state():
    calls = []
    cfg, filt = box_run("resampled", lambda idx: calls.append(np.array(idx)))
    assert filt.resamples > 0 and len(calls) == filt.resamples
    assert all(c.shape == (cfg.particles,) for c in calls)


def test_adaptation_takes_a_share_of_each_correction():
    """corrected(): a correction of c metres along the heading after driving forward moves the
    scale by c / scale_adapt_distance (backward: by -c / ...), a yaw correction of y rad moves the
    bias by -y / bias_adapt_time; without driving the scale is left alone."""
    L, T = 40.0, 80.0
    times = lidar_times(1.0)
    for dl, sign in ((50, 1.0), (-50, -1.0)):
        enc, fog = wheel_streams(1.0, dl, dl, 0.0)
        model = diffdrive(**NO_NOISE, scale_adapt_distance=L, bias_adapt_time=T)
        model.bind(make_sequence(times, encoder=enc, fog=fog), times)
        poses = np.tile([1.0, 2.0, 0.7], (3, 1))
        model.predict(poses, 1)
        model.predict(poses, 2)
        assert model.scale.tolist() == [1.0] * 3 and model.bias.tolist() == [0.0] * 3
        after = poses.copy()
        c = np.array([0.03, -0.01, 0.0])
        after[:, 0] += c * np.cos(0.7) - 0.02 * np.sin(0.7)  # plus 2 cm across: no effect
        after[:, 1] += c * np.sin(0.7) + 0.02 * np.cos(0.7)
        after[:, 2] += np.array([0.0, 0.002, -0.004])
        twin = diffdrive(**NO_NOISE, scale_adapt_distance=L, bias_adapt_time=T)
        twin.load_state_dict(model.state_dict())  # a checkpoint keeps the distance driven
        model.corrected(poses, after)
        twin.corrected(poses, after)
        np.testing.assert_array_equal(twin.scale, model.scale)
        np.testing.assert_allclose(model.scale, 1.0 + sign * c / L, atol=1e-12)
        np.testing.assert_allclose(model.bias, -np.array([0.0, 0.002, -0.004]) / T, atol=1e-12)
        scale = model.scale.copy()
        model.corrected(after, after + np.array([0.05, 0.0, 0.0]))  # nothing driven since
        np.testing.assert_array_equal(model.scale, scale)


def test_adaptation_learns_the_true_scale_and_bias_from_a_perfect_matcher():
    """Closed loop: true wheels 2 % larger and a gyro bias of 2e-4 rad/s; a matcher that puts every
    pose on the truth at each scan. The calibration converges to both within a few time
    constants, and the pose error per scan shrinks accordingly."""
    seconds = 20.0
    enc, fog = wheel_streams(seconds, 50, 50, 1e-4)  # 2.3 m/s on a gentle left turn
    times = lidar_times(seconds)
    seq = make_sequence(times, encoder=enc, fog=fog)
    exact = diffdrive(**NO_NOISE)
    exact.bind(seq, times)
    true_scale, true_bias = 1.02, 2e-4
    model = diffdrive(**NO_NOISE, scale_adapt_distance=5.0, bias_adapt_time=2.0)
    model.bind(seq, times)
    truth = np.zeros(3)
    est = np.zeros((1, 3))
    steps = []  # the size of each correction
    for k in range(1, len(times)):
        # the true motion: more distance, less yaw than the sensors say
        ds, dyaw = exact.ds[k] * true_scale, exact.dyaw[k] - true_bias * exact.dt[k]
        h = truth[2] + 0.5 * dyaw
        truth = truth + [ds * np.sinc(dyaw / 2 / np.pi) * np.cos(h),
                         ds * np.sinc(dyaw / 2 / np.pi) * np.sin(h), dyaw]
        model.predict(est, k)
        model.corrected(est.copy(), truth[None, :])
        steps.append(np.hypot(*(truth[:2] - est[0, :2])))
        est[0] = truth
    assert model.scale[0] == pytest.approx(true_scale, abs=2e-4)
    assert model.bias[0] == pytest.approx(true_bias, abs=2e-6)
    per_second = len(times) // int(seconds)
    assert max(steps[-per_second:]) < 0.01 * max(steps[:per_second])


def test_runner_reports_the_observation_models_corrections():
    calls = []
    cfg, filt = box_run("corrected", lambda before, after: calls.append((before.copy(), after.copy())))
    assert len(calls) == filt.updates > 0
    moved = [not np.array_equal(b, a) for b, a in calls]
    assert any(moved)  # the correlation model refines the poses it weighs
    for before, after in calls:
        assert before.shape == after.shape == (cfg.particles, 3)


# --------------------------------------------------------------------------- diffdrive: errors


def test_missing_streams_are_data_errors():
    times = lidar_times(1.0)
    enc, fog = wheel_streams(1.0, 1, 1, 0.0)
    with pytest.raises(DataError, match=r"\[encoder\].*needs wheel encoder data"):
        diffdrive().bind(make_sequence(times, fog=fog), times)
    with pytest.raises(DataError, match=r"encoder calibration"):
        diffdrive().bind(make_sequence(times, encoder=enc, enc_model=None), times)
    with pytest.raises(DataError, match=r"wheel_base must be a positive"):
        diffdrive().bind(make_sequence(times, encoder=enc,
                                       enc_model=EncoderModel(RES, DIAM, DIAM, 0.0)), times)
    enc.t[50] = enc.t[48]
    with pytest.raises(DataError, match=r"\[encoder\].*backwards at sample 50"):
        diffdrive().bind(make_sequence(times, encoder=enc), times)


def test_registered_and_params_validated(plugins):
    assert {"diffdrive-fog", "odometry"} <= set(plugins.registry.names("motion"))
    m = plugins.registry.build("motion", {"name": "diffdrive-fog", "params": {"sigma_v": 0.1}})
    assert isinstance(m, DiffDriveFog) and m.params.sigma_v == 0.1
    with pytest.raises(ConfigError, match="sigma_vv: unknown key"):
        plugins.registry.build("motion", {"name": "diffdrive-fog", "params": {"sigma_vv": 0.1}})
    with pytest.raises(ConfigError, match="alpha1"):
        plugins.registry.build("motion", {"name": "odometry", "params": {"alpha1": -1.0}})
    for cls in (DiffDriveFog, OdometryMotion):
        for name, f in cls.Params.model_fields.items():
            assert f.description, f"{cls.name}.{name} has no description"


# --------------------------------------------------------------------------- odometry


def odo_model(rng=0, **params) -> OdometryMotion:
    return OdometryMotion(OdometryMotion.Params(**params), rng=np.random.default_rng(rng))


ODO_NO_NOISE = dict(alpha1=0.0, alpha2=0.0, alpha3=0.0, alpha4=0.0)


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])])


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    d = b[:2] - a[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(b[2] - a[2])])


def wiggly_odometry(n: int, rng: np.random.Generator, backwards: bool = False) -> np.ndarray:
    yaw = np.cumsum(rng.normal(0.0, 0.1, n))
    step = rng.uniform(0.05, 0.3, n) * (-1.0 if backwards else 1.0)
    poses = np.stack([np.cumsum(step * np.cos(yaw)), np.cumsum(step * np.sin(yaw)), wrap_angle(yaw)], 1)
    poses[5] = poses[4]  # standing still
    poses[6, :2] = poses[5, :2]  # turning on the spot
    return poses


@pytest.mark.parametrize("backwards", [False, True])
def test_odometry_zero_noise_reproduces_increments_in_any_frame(backwards):
    rng = np.random.default_rng(1)
    odo = wiggly_odometry(60, rng, backwards)
    t = T0 + np.arange(60, dtype=np.int64) * 100 * MS
    seq = make_sequence(t, odometry=OdometryStream(t=t, poses=odo))
    model = odo_model(**ODO_NO_NOISE)
    start = np.array([10.0, -3.0, 2.5])  # particles live in another frame than the odometry
    poses = np.tile(start, (4, 1))
    model.bind(seq, t)
    assert model.association == "time"
    for k in range(1, 60):
        model.predict(poses, k)
        expect = compose(start, relative(odo[0], odo[k]))
        np.testing.assert_allclose(poses[0, :2], expect[:2], atol=1e-9)
        assert wrap_angle(poses[0, 2] - expect[2]) == pytest.approx(0.0, abs=1e-9)
    if backwards:  # driven in reverse: negative translations, small first rotations
        assert np.all(model.controls[1:, 1] <= 0.0)
        assert np.all(np.abs(model.controls[1:, 0]) < 0.5)


def test_odometry_tiny_translation_is_a_pure_rotation():
    odo = np.array([[0.0, 0.0, 0.0], [1e-5, -1e-5, 0.5], [1e-5, -1e-5, 0.5]])
    c = odometry_increments(odo, min_translation=1e-3)
    assert c[1, 0] == 0.0 and c[1, 2] == pytest.approx(0.5)
    assert np.all(c[2] == 0.0)
    # with rotation-from-rotation noise only, the spread is alpha1 * rot (not atan2 of jitter)
    t = T0 + np.arange(3, dtype=np.int64) * 100 * MS
    model = odo_model(rng=2, alpha1=0.01, alpha2=0.0, alpha3=0.0, alpha4=0.0)
    model.bind(make_sequence(t, odometry=OdometryStream(t=t, poses=odo)), t)
    poses = np.zeros((50_000, 3))
    model.predict(poses, 1)
    assert poses[:, 2].std() == pytest.approx(0.1 * 0.5, rel=0.02)


def test_odometry_noise_matches_table_5_6_and_grows_with_alpha():
    t = T0 + np.array([0, 100], dtype=np.int64) * MS
    odo = np.array([[0.0, 0.0, 0.0], [0.8, 0.6, 0.9]])  # rot1 = atan2(0.6, 0.8), trans = 1
    seq = make_sequence(t, odometry=OdometryStream(t=t, poses=odo))
    rot1, trans = np.arctan2(0.6, 0.8), 1.0
    rot2 = 0.9 - rot1
    n = 100_000
    yaw_std, pos_spread = [], []
    for scale in (1.0, 4.0):
        a = dict(alpha1=0.01 * scale, alpha2=0.001 * scale, alpha3=0.002 * scale, alpha4=0.003 * scale)
        model = odo_model(rng=5, **a)
        model.bind(seq, t)
        poses = np.zeros((n, 3))
        model.predict(poses, 1)
        assert np.all(np.isfinite(poses))
        var_r1 = a["alpha1"] * rot1 ** 2 + a["alpha2"] * trans ** 2
        var_r2 = a["alpha1"] * rot2 ** 2 + a["alpha2"] * trans ** 2
        var_t = a["alpha3"] * trans ** 2 + a["alpha4"] * (rot1 ** 2 + rot2 ** 2)
        se = 1.0 / np.sqrt(n)
        # the mean heading change is the odometry's; its variance is var_r1 + var_r2
        assert abs(poses[:, 2].mean() - 0.9) < 5 * np.sqrt(var_r1 + var_r2) * se
        assert poses[:, 2].std() == pytest.approx(np.sqrt(var_r1 + var_r2), rel=5 * 0.71 * se)
        # distance travelled has the translation's distribution
        dist = np.hypot(poses[:, 0], poses[:, 1])
        assert abs(dist.mean() - trans) < 5 * np.sqrt(var_t) * se + 1e-4
        assert dist.std() == pytest.approx(np.sqrt(var_t), rel=0.02)
        # direction of travel is rot1 plus its noise
        direction = np.arctan2(poses[:, 1], poses[:, 0])
        assert direction.std() == pytest.approx(np.sqrt(var_r1), rel=0.02)
        yaw_std.append(poses[:, 2].std())
        pos_spread.append(np.std(poses[:, :2], axis=0).sum())
    assert yaw_std[1] == pytest.approx(2.0 * yaw_std[0], rel=0.03)  # variance ~ alpha
    assert pos_spread[1] > 1.8 * pos_spread[0]


def test_odometry_interpolated_at_filter_times():
    t_odo = T0 + np.arange(11, dtype=np.int64) * 100 * MS
    odo = np.stack([np.arange(11) * 0.1, np.zeros(11), np.linspace(0.0, 1.0, 11)], 1)
    times = T0 + np.array([-50, 0, 30, 250, 1000, 1200], dtype=np.int64) * MS
    model = odo_model(**ODO_NO_NOISE)
    seq = make_sequence(times, odometry=OdometryStream(t=t_odo, poses=odo))
    model.bind(seq, times)
    # clamped at the ends: no motion before the first / after the last odometry sample
    assert np.all(model.controls[1] == 0.0) and np.all(model.controls[5] == 0.0)
    p = np.zeros((1, 3))
    expect = {2: (0.03, 0.03), 3: (0.25, 0.25), 4: (1.0, 1.0), 5: (1.0, 1.0)}
    for k in range(1, len(times)):
        model.predict(p, k)
        if k in expect:  # the odometry pose interpolated at times[k] (x and yaw are linear)
            x, yaw = expect[k]
            np.testing.assert_allclose(p[0], [x, 0.0, yaw], atol=1e-9)


def test_odometry_index_association_by_line_order():
    rng = np.random.default_rng(4)
    odo = wiggly_odometry(30, rng)
    t_odo = T0 + np.arange(30, dtype=np.int64) * 100 * MS
    index = np.array([-1, -1, 0, 3, 3, 7, 12, 20, 29], dtype=np.int64)
    broken = np.full(index.shape[0], T0, dtype=np.int64)  # the scans' clocks are useless
    seq = make_sequence(broken, odometry=OdometryStream(t=t_odo, poses=odo), odometry_index=index)
    model = odo_model(**ODO_NO_NOISE)
    model.bind(seq, broken)
    assert model.association == "index"
    poses = np.tile(odo[0], (2, 1))
    for k in range(1, len(index)):
        model.predict(poses, k)
        expect = odo[max(index[k], 0)]
        np.testing.assert_allclose(poses[0, :2], expect[:2], atol=1e-9)
        assert wrap_angle(poses[0, 2] - expect[2]) == pytest.approx(0.0, abs=1e-9)
    # fewer filter times than scans (max_scans): the prefix of the index
    model.bind(seq, broken[:4])
    assert model.controls.shape == (4, 3)
    bad = make_sequence(broken, odometry=OdometryStream(t=t_odo, poses=odo),
                        odometry_index=np.array([0, 1, 30, 2, 3, 4, 5, 6, 7]))
    with pytest.raises(DataError, match=r"odometry_index\[2\] = 30"):
        model.bind(bad, broken)


def straight_odometry(n: int, step: float = 0.5, turn: float = 0.02):
    """``n`` odometry poses on a gentle left arc, ``step`` metres apart, with their times."""
    yaw = turn * np.arange(n)
    poses = np.stack([np.cumsum(step * np.cos(yaw)), np.cumsum(step * np.sin(yaw)), yaw], 1)
    return T0 + np.arange(n, dtype=np.int64) * 100 * MS, poses


def test_odometry_calibration_is_off_by_default_and_follows_resampling_and_checkpoints():
    t, odo = straight_odometry(5)
    seq = make_sequence(t, odometry=OdometryStream(t=t, poses=odo))
    plain = odo_model(**ODO_NO_NOISE)
    plain.bind(seq, t)
    poses = np.zeros((3, 3))
    plain.predict(poses, 1)
    assert plain.drift.shape == (0,) and plain.scale.shape == (0,)  # no state, no random draws
    model = odo_model(**ODO_NO_NOISE, drift_adapt_distance=10.0, scale_adapt_distance=20.0)
    model.bind(seq, t)
    same = np.zeros((3, 3))
    model.predict(same, 1)  # a zero calibration predicts what the plain model does
    np.testing.assert_allclose(same, poses, atol=1e-12)
    model.drift[:] = [0.1, 0.2, 0.3]
    model.scale[:] = [1.0, 1.1, 0.9]
    twin = odo_model(**ODO_NO_NOISE, drift_adapt_distance=10.0, scale_adapt_distance=20.0)
    twin.load_state_dict(model.state_dict())
    model.resampled(np.array([2, 2, 0]))
    np.testing.assert_array_equal(model.drift, [0.3, 0.3, 0.1])
    np.testing.assert_array_equal(model.scale, [0.9, 0.9, 1.0])
    np.testing.assert_array_equal(twin.drift, [0.1, 0.2, 0.3])  # the checkpoint is a copy


def test_odometry_calibration_takes_a_share_of_each_correction():
    """corrected(): a yaw correction of y rad moves the drift by -y / drift_adapt_distance, a
    correction of c metres along the heading moves the scale by c / scale_adapt_distance (across
    the heading: no effect); a correction with nothing driven since the last one changes
    nothing."""
    L, Ls = 10.0, 20.0
    t, odo = straight_odometry(5)
    model = odo_model(**ODO_NO_NOISE, drift_adapt_distance=L, scale_adapt_distance=Ls)
    model.bind(make_sequence(t, odometry=OdometryStream(t=t, poses=odo)), t)
    poses = np.tile([1.0, 2.0, 0.7], (3, 1))
    model.predict(poses, 1)
    after = poses.copy()
    c = np.array([0.03, -0.01, 0.0])
    y = np.array([0.0, 0.002, -0.004])
    h = poses[:, 2]
    after[:, 0] += c * np.cos(h) - 0.02 * np.sin(h)
    after[:, 1] += c * np.sin(h) + 0.02 * np.cos(h)
    after[:, 2] += y
    model.corrected(poses, after)
    np.testing.assert_allclose(model.drift, -y / L, atol=1e-12)
    np.testing.assert_allclose(model.scale, 1.0 + c / Ls, atol=1e-12)
    drift, scale = model.drift.copy(), model.scale.copy()
    model.corrected(after, after + np.array([0.05, 0.0, 0.01]))  # nothing driven since
    np.testing.assert_array_equal(model.drift, drift)
    np.testing.assert_array_equal(model.scale, scale)


def test_odometry_calibration_learns_drift_and_scale_from_a_perfect_matcher():
    """Closed loop: the odometry overstates every step by 2 % and turns 0.5 deg per metre too far
    to the left; a matcher puts the pose on the truth at each scan. The learned drift and scale
    converge to the odometry's, and the correction per scan shrinks to almost nothing."""
    n = 400
    t, odo = straight_odometry(n)
    true_drift, true_scale = np.radians(0.5), 1.0 / 1.02  # rad per odometry metre; true / odometry
    model = odo_model(**ODO_NO_NOISE, drift_adapt_distance=5.0, scale_adapt_distance=5.0)
    model.bind(make_sequence(t, odometry=OdometryStream(t=t, poses=odo)), t)
    truth = odo[0].copy()
    est = odo[0][None, :].copy()
    steps = []
    for k in range(1, n):
        rot1, trans, rot2 = model.controls[k]
        half = 0.5 * abs(trans) * true_drift
        h = truth[2] + rot1 - half
        truth = np.array([truth[0] + trans * true_scale * np.cos(h),
                          truth[1] + trans * true_scale * np.sin(h), wrap_angle(h + rot2 - half)])
        model.predict(est, k)
        model.corrected(est.copy(), truth[None, :])
        steps.append(np.hypot(*(truth[:2] - est[0, :2])) + abs(wrap_angle(truth[2] - est[0, 2])))
        est[0] = truth
    assert model.drift[0] == pytest.approx(true_drift, abs=1e-5)
    assert model.scale[0] == pytest.approx(true_scale, abs=1e-4)
    assert max(steps[-20:]) < 0.01 * max(steps[:20])


def test_odometry_missing_stream_is_a_data_error():
    times = lidar_times(1.0)
    with pytest.raises(DataError, match=r"\[odometry\].*needs an odometry stream"):
        odo_model().bind(make_sequence(times), times)


def test_dead_reckoning_on_the_box_sequence_follows_the_truth():
    """The framework's exact box data set: 40 m of circle, quantized ticks, FOG increments."""
    from pfslam import evaluation
    from pfslam.testing import box_sequence
    from pfslam.types import Trajectory

    seq = box_sequence(200)
    times = seq.lidar.t
    for use_fog, tol in ((True, 1e-3), (False, 3e-3)):  # ~1 tick (0.48 mm) of quantization
        model = diffdrive(**NO_NOISE, use_fog=use_fog)
        model.bind(seq, times)
        p = seq.reference.interpolate(times[:1])
        est = [p[0].copy()]
        for k in range(1, len(times)):
            model.predict(p, k)
            est.append(p[0].copy())
        res = evaluation.ate(Trajectory(t=times, poses=np.array(est)), seq.reference)
        assert res["n"] == len(times) and res["max"] < tol
