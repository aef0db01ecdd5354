"""The ``sim`` dataset: the layout it writes, its calibration, the component, hooks and CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pfslam.plugins.datasets import sim
from pfslam.plugins.datasets.kaist.calib import PARAM_FILES, read_calibration, write_calibration
from pfslam.plugins.datasets.kaist.layout import load_layout
from pfslam.plugins.datasets.kaist.reader import read_encoder
from pfslam.plugins.datasets.kaist.stereo import read_stereo_image
from pfslam.plugins.datasets.sim import calib as sim_calib
from pfslam.plugins.datasets.sim.dataset import default_cache_dir, load_sim
from pfslam.plugins.datasets.sim.generate import GenParams, generate
from pfslam.types import Trajectory


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sim") / "tiny"
    generate(root, GenParams(preset="tiny"), progress=False)
    return root


# --------------------------------------------------------------------------- the layout


def test_tiny_writes_the_full_layout_and_ground_truth(tiny):
    for f in ("sensor_data/encoder.csv", "sensor_data/fog.csv", "sensor_data/lidar.csv",
              *(f"param/{p}" for p in PARAM_FILES),
              "ground_truth/trajectory.tum", "ground_truth/trajectory.csv",
              "ground_truth/occupancy.npy", "ground_truth/occupancy.json",
              "ground_truth/texture.npy", "ground_truth/texture.json", "ground_truth/texture.png",
              "ground_truth/visible.npy", "sim.json"):
        assert (tiny / f).is_file(), f
    left = sorted((tiny / "stereo_images" / "stereo_left").glob("*.png"))
    right = sorted((tiny / "stereo_images" / "stereo_right").glob("*.png"))
    assert len(left) == len(right) == 5
    assert [p.name for p in left] == [p.name for p in right]
    meta = json.loads((tiny / "sim.json").read_text())
    assert meta["format"] == "pfslam-sim" and meta["preset"] == "tiny" and meta["seed"] == 0
    assert meta["stereo"]["rectified"] is True
    assert meta["counts"] == {"encoder": 1001, "fog": 10000, "lidar": 1000, "stereo": 5}
    # no temporary directories left behind
    assert not [p for p in tiny.parent.iterdir() if p.name.startswith(".")]


def test_load_layout_reads_it_back_at_kaist_rates(tiny):
    seq = load_layout(tiny)
    enc, fog, lid = seq.encoder, seq.fog, seq.lidar
    assert enc.ticks.shape == (1001, 2) and enc.ticks.dtype == np.int64
    assert np.median(np.diff(enc.t)) == pytest.approx(10_000_000, abs=1000)  # 100 Hz
    assert np.median(np.diff(fog.t)) == pytest.approx(1_000_000, abs=100)  # 1 kHz
    assert np.median(np.diff(lid.t)) == pytest.approx(10_000_000, abs=1000)  # 100 Hz
    assert lid.ranges.shape == (1000, 286)
    r = lid.ranges
    assert np.all((r == 0.0) | ((r > 0.0) & (r <= 80.0)))
    assert 0.001 < np.mean(r == 0.0) < 0.9  # no-returns (sky, beyond 80 m, dropouts) are 0.0
    assert np.all(np.diff(enc.ticks, axis=0) >= 0)  # driving forward
    assert seq.stereo is not None and len(seq.stereo.t) == 5
    img = read_stereo_image(seq.stereo.left[0], seq.calibration.stereo)
    assert img.shape == (560, 1280) and img.dtype == np.uint8


def test_ground_truth_files(tiny):
    traj = load_sim(tiny).reference
    tum = kf_read_tum(tiny / "ground_truth" / "trajectory.tum")
    assert len(tum) == len(traj) == 1001
    np.testing.assert_allclose(tum.poses[:, :2], traj.poses[:, :2], atol=1e-5)
    enc = read_encoder(tiny / "sensor_data" / "encoder.csv")
    assert np.array_equal(traj.t, enc.t)  # poses at the encoder stamps
    assert traj.poses[0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-3)  # starts at the origin, east
    assert abs(traj.poses[-1, 2] - np.pi / 2) < 0.05  # after one left turn: heading north
    assert 40.0 < traj.path_length() < 80.0
    occ = np.load(tiny / "ground_truth" / "occupancy.npy")
    geo = json.loads((tiny / "ground_truth" / "occupancy.json").read_text())
    assert occ.dtype == bool and list(occ.shape) == geo["shape"] and geo["resolution"] == 0.25
    assert 0.05 < occ.mean() < 0.7
    tex = np.load(tiny / "ground_truth" / "texture.npy")
    tgeo = json.loads((tiny / "ground_truth" / "texture.json").read_text())
    assert tex.dtype == np.uint8 and tex.shape == (3, *tgeo["shape"])
    # the route itself is drivable: never inside an occupied cell, ground visible
    seq = load_sim(tiny)
    rc = seq.truth.occupancy_geometry.cell_of(traj.poses[:, :2])
    assert not occ[rc[:, 0], rc[:, 1]].any()
    rc = seq.truth.texture_geometry.cell_of(traj.poses[:, :2])
    assert seq.truth.drivable[rc[:, 0], rc[:, 1]].all()
    # the road under the route is dark asphalt, not sidewalk or grass
    road = tex[:, rc[:, 0], rc[:, 1]].astype(float)
    assert np.median(road.mean(axis=0)) < 110


def kf_read_tum(path) -> Trajectory:
    from pfslam.results import read_tum

    return read_tum(path)


# --------------------------------------------------------------------------- calibration


def _assert_same_calibration(a, b, *, cameras: bool = True) -> None:
    np.testing.assert_array_equal(a.vehicle_from_lidar.R, b.vehicle_from_lidar.R)
    np.testing.assert_array_equal(a.vehicle_from_lidar.T, b.vehicle_from_lidar.T)
    np.testing.assert_allclose(a.lidar.angles, b.lidar.angles, rtol=0, atol=1e-12)
    assert a.lidar.max_range == b.lidar.max_range and a.lidar.n_beams == b.lidar.n_beams == 286
    assert a.encoder == b.encoder
    np.testing.assert_array_equal(a.vehicle_from_fog.R, b.vehicle_from_fog.R)
    np.testing.assert_array_equal(a.vehicle_from_fog.T, b.vehicle_from_fog.T)
    sa, sb = a.stereo, b.stereo
    assert sa.baseline == pytest.approx(sb.baseline, rel=1e-15)
    np.testing.assert_array_equal(sa.vehicle_from_left.R, sb.vehicle_from_left.R)
    np.testing.assert_array_equal(sa.vehicle_from_left.T, sb.vehicle_from_left.T)
    for ca, cb in ((sa.left, sb.left), (sa.right, sb.right)):
        assert (ca.width, ca.height) == (cb.width, cb.height) == (1280, 560)
        np.testing.assert_array_equal(ca.P, cb.P)
        if cameras:
            np.testing.assert_array_equal(ca.K, cb.K)
            np.testing.assert_array_equal(ca.D, cb.D)
            np.testing.assert_array_equal(ca.R, cb.R)


def test_written_calibration_has_the_embedded_kaist_numbers(tiny):
    cal = read_calibration(tiny / "param")
    real = sim_calib.kaist_calibration(rectified=False)
    _assert_same_calibration(cal, real, cameras=False)
    assert cal.encoder.resolution == 4096 and cal.encoder.d_left == 0.623479
    assert cal.encoder.d_right == 0.622806 and cal.encoder.wheel_base == 1.52439
    assert cal.stereo.baseline == pytest.approx(0.475143600050775, rel=1e-12)
    # rectified views: identity rectification, no distortion, K = P[:3, :3]; the reader says so
    assert cal.stereo.rectified and cal.stereo.bayer == "BG"
    for cam in (cal.stereo.left, cal.stereo.right):
        np.testing.assert_array_equal(cam.R, np.eye(3))
        assert not np.any(cam.D)
        np.testing.assert_array_equal(cam.K, cam.P[:, :3])


def test_raw_calibration_round_trips_exactly(tmp_path):
    real = sim_calib.kaist_calibration(rectified=False)
    write_calibration(tmp_path, real)
    back = read_calibration(tmp_path)
    _assert_same_calibration(back, real)
    assert not back.stereo.rectified


def test_embedded_constants_equal_the_real_param_files(shared_data, tmp_path):
    real = read_calibration(shared_data / "ece276a_pr2_kaist" / "param")
    ours = sim_calib.kaist_calibration(rectified=False)
    _assert_same_calibration(real, ours)
    write_calibration(tmp_path, ours)
    _assert_same_calibration(read_calibration(tmp_path), real)


def test_embedded_constants_are_consistent():
    R = sim_calib.LIDAR_R
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) == pytest.approx(1, abs=1e-5)
    from pfslam.types import rpy_to_matrix

    assert np.allclose(rpy_to_matrix(*np.deg2rad(sim_calib.LIDAR_RPY_DEG)), R, atol=1e-3)
    assert np.allclose(rpy_to_matrix(*np.deg2rad(sim_calib.STEREO_RPY_DEG)), sim_calib.STEREO_R, atol=1e-3)
    assert sim_calib.rectified_baseline() == pytest.approx(sim_calib.STEREO_BASELINE_MM / 1000, rel=1e-3)
    assert sim_calib.lidar_model().n_beams == 286


# --------------------------------------------------------------------------- component, hooks, CLI


def test_component_generates_into_the_cache_and_loads(tmp_path, plugins):
    from pfslam.testing import check_dataset

    spec = {"name": "sim", "params": {"preset": "tiny", "stereo_rate_hz": 0, "duration_s": 3.0,
                                      "cache_dir": str(tmp_path / "cache")}}
    ds = plugins.registry.build("dataset", spec)
    seq = check_dataset(ds)
    assert seq.reference_kind == "ground-truth" and isinstance(seq.reference, Trajectory)
    assert seq.truth.occupancy.dtype == bool and seq.truth.texture.shape[0] == 3
    assert seq.truth.drivable.shape == seq.truth.texture.shape[1:]
    assert seq.stereo is None and len(seq.lidar.t) == 300
    assert seq.name.startswith("sim-tiny-seed0")
    entries = [p for p in (tmp_path / "cache").iterdir()]
    assert len(entries) == 1 and (entries[0] / "sim.json").is_file()
    mtime = (entries[0] / "sim.json").stat().st_mtime_ns
    again = plugins.registry.build("dataset", spec).load()  # cached: not generated again
    assert (entries[0] / "sim.json").stat().st_mtime_ns == mtime
    assert np.array_equal(again.lidar.ranges, seq.lidar.ranges)
    # another parameter: another cache entry
    spec["params"]["noise"] = "degraded"
    plugins.registry.build("dataset", spec).load()
    assert len(list((tmp_path / "cache").iterdir())) == 2


def test_cache_dir_defaults_to_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PFSLAM_CACHE_DIR", str(tmp_path))
    assert default_cache_dir() == tmp_path / "sim"
    monkeypatch.delenv("PFSLAM_CACHE_DIR")
    assert default_cache_dir() == Path("~/.cache/pfslam/sim").expanduser()


def test_path_param_loads_an_existing_output(tiny, plugins):
    seq = plugins.registry.build("dataset", {"name": "sim", "params": {"path": str(tiny)}}).load()
    assert seq.source == tiny and len(seq.lidar.t) == 1000 and seq.stereo is not None


def test_params_are_validated(plugins):
    from pfslam.errors import ConfigError

    with pytest.raises(ConfigError, match="preset"):
        plugins.registry.params("dataset", "sim", {"preset": "huge"})
    with pytest.raises(ConfigError, match="noise_terms.fog_bias"):
        plugins.registry.params("dataset", "sim", {"noise_terms": {"fog_bias": 1.0}})
    p = plugins.registry.params("dataset", "sim", {"noise_terms": {"fog_bias_deg_h": 5.0}})
    assert p.noise_terms.fog_bias_deg_h == 5.0


def test_detect_dataset(tiny, tmp_path, plugins):
    assert sim.pfslam_detect_dataset(path=tiny) == {"name": "sim", "params": {"path": str(tiny)}}
    assert sim.pfslam_detect_dataset(path=tmp_path) is None
    # the manager asks the simulator before the plain KAIST reader
    assert plugins.hook.pfslam_detect_dataset(path=tiny)["name"] == "sim"


def test_load_sim_rejects_a_plain_kaist_layout(tmp_path):
    from pfslam.errors import DataError

    with pytest.raises(DataError, match="sim.json"):
        load_sim(tmp_path)


def test_simulate_command(tmp_path, plugins):
    from typer.testing import CliRunner

    from pfslam.cli import make_app

    app = make_app(plugins)
    out = tmp_path / "out"
    runner = CliRunner()
    res = runner.invoke(app, ["simulate", str(out), "--preset", "tiny", "--seed", "3",
                              "--set", "stereo_rate_hz=0", "--set", "duration_s=2"])
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and "sensor_data" in res.output
    meta = json.loads((out / "sim.json").read_text())
    assert meta["seed"] == 3 and meta["params"]["duration_s"] == 2.0 and meta["counts"]["stereo"] == 0
    assert load_layout(out).lidar.ranges.shape == (200, 286)
    # not over an existing output without --force; with it, yes
    res = runner.invoke(app, ["simulate", str(out), "--preset", "tiny", "--set", "duration_s=1"])
    assert res.exit_code == 2 and "--force" in res.output
    res = runner.invoke(app, ["simulate", str(out), "--preset", "tiny", "--force", "-q",
                              "--set", "duration_s=1", "--set", "stereo_rate_hz=0"])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "sim.json").read_text())["counts"]["lidar"] == 100
    res = runner.invoke(app, ["simulate", str(tmp_path / "x"), "--set", "no_such_key=1"])
    assert res.exit_code == 2 and "no_such_key: unknown key" in res.output
    res = runner.invoke(app, ["simulate", str(tmp_path / "y"), "--preset", "tiny",
                              "--set", "duration_s=100"])
    assert res.exit_code == 2 and "longer than the preset's route" in res.output
    assert not (tmp_path / "y").exists()


def test_a_later_detector_is_asked_first_and_can_defer_to_sim(tiny):
    from pfslam import hookimpl
    from pfslam.manager import load_plugins

    class Claims:
        @hookimpl
        def pfslam_detect_dataset(self, path):
            return {"name": "mine", "params": {"path": str(path)}} if path.name == "tiny" else None

    p = load_plugins(autoload=False, extra=[Claims()])
    assert p.hook.pfslam_detect_dataset(path=tiny)["name"] == "mine"
    assert p.hook.pfslam_detect_dataset(path=tiny.parent) is None  # nobody knows it
    other = tiny.parent / "elsewhere"
    other.symlink_to(tiny)
    assert p.hook.pfslam_detect_dataset(path=other) == {"name": "sim", "params": {"path": str(other)}}
