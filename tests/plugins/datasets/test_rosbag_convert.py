"""``pfslam convert``: a CARMEN log and a simulator drive as ROS 1 / ROS 2 bags, run again."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

from typer.testing import CliRunner  # noqa: E402

from pfslam.cli import make_app  # noqa: E402
from pfslam.config import load_config_for  # noqa: E402
from pfslam.runner import run  # noqa: E402


def _cli(plugins, *args):
    res = CliRunner().invoke(make_app(plugins), list(args))
    assert res.exit_code == 0, res.output
    return res.output


@pytest.mark.data
@pytest.mark.slow
def test_carmen_bag_gives_the_carmen_trajectory(shared_data, plugins, tmp_path):
    log = shared_data / "carmen_radish_corrected" / "intel-corrected.log.gz"
    if not log.is_file():
        pytest.skip(f"{log} not found")
    ov = ["max_scans=120", "particles=20"]
    cfg, src = load_config_for("carmen", ov, log, plugins)
    want = run(cfg, source=src, plugins=plugins, write=False).trajectory
    for name, storage in (("intel2", "sqlite3"), ("intel.bag", "sqlite3"), ("intelm", "mcap")):
        dst = tmp_path / name
        out = _cli(plugins, "convert", str(log), str(dst), "--storage", storage)
        assert "/scan 910" in out and "/reference 910" in out
        cfg, src = load_config_for("carmen", ov + ["dataset.params.reference_topic=/reference"], dst, plugins)
        assert cfg.dataset.name == "rosbag"
        got = run(cfg, source=src, plugins=plugins, write=False).trajectory
        np.testing.assert_array_equal(got.t, want.t)
        assert np.max(np.abs(got.poses - want.poses)) <= 1e-6, name


@pytest.mark.slow
def test_sim_drive_as_a_bag_runs_end_to_end(plugins, tmp_path, monkeypatch):
    """A short simulator drive (encoders + FOG + rolled lidar + stereo) -> mcap bag -> run + texture."""
    monkeypatch.setenv("PFSLAM_CACHE_DIR", str(tmp_path / "cache"))
    sim = tmp_path / "sim"
    _cli(plugins, "simulate", str(sim), "--preset", "tiny", "--set", "duration_s=3",
         "--set", "stereo_rate_hz=1", "-q")
    bag = tmp_path / "sim_mcap"
    out = _cli(plugins, "convert", str(sim), str(bag), "--storage", "mcap")
    assert "/imu" in out and "/ground_truth" in out and "/stereo/left/image_raw" in out
    # the rolled KAIST-class lidar needs the height band of the default (sim) config
    cfg_file = tmp_path / "simbag.yaml"
    cfg_file.write_text(
        "extends: default\n"
        "motion: {name: odometry, params: {alpha1: 0.0001, alpha2: 0.00001, alpha3: 0.0001, "
        "alpha4: 0.0001, yaw: auto}}\n")
    run_dir = tmp_path / "run"
    _cli(plugins, "texture", str(cfg_file), "--data", str(bag), "-o", str(run_dir), "-q",
         "--set", "particles=10", "--set", "dataset.params.reference_topic=/ground_truth",
         "--set", "dataset.params.reference_kind=ground-truth")
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["reference_kind"] == "ground-truth"
    # dead reckoning of this drive is centimetres off; the filter must stay close to the truth
    assert m["accuracy"]["ate"]["rmse"] < 0.5
    assert m["texture"]["frames"] >= 2 and m["texture"]["painted_cells"] > 0
    assert (run_dir / "trajectory.tum").is_file()
