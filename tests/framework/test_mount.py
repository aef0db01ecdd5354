"""The lidar's mounting yaw from the warm-up (pfslam.mount, scan.mount_yaw_warmup)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pfslam import config as cfgmod
from pfslam import hookimpl, runner
from pfslam.errors import ConfigError, RunInterrupted
from pfslam.filter import Components, build_components
from pfslam.manager import load_plugins
from pfslam.mount import _Keyframe, crab_sums, estimate_lidar_yaw, with_lidar_yaw
from pfslam.runner import run
from pfslam.testing import box_sequence


def path_with_crab(crab: float, heading: np.ndarray, step: float = 0.1) -> np.ndarray:
    """A path whose every step travels at ``crab`` to the heading of its middle."""
    n = heading.shape[0]
    poses = np.zeros((n, 3))
    poses[:, 2] = heading
    for k in range(1, n):
        mid = heading[k - 1] + 0.5 * (heading[k] - heading[k - 1])
        poses[k, :2] = poses[k - 1, :2] + step * np.array([math.cos(mid + crab), math.sin(mid + crab)])
    return poses


def test_crab_sums_give_the_angle_between_travel_and_heading():
    heading = np.concatenate([np.zeros(100), np.linspace(0.0, math.pi, 200), np.full(100, math.pi)])
    for crab in (0.0, 0.01, -0.02):
        across, along = crab_sums(path_with_crab(crab, heading))
        assert along == pytest.approx(0.1 * math.cos(crab) * 399, rel=1e-9)
        # a turn of 180 deg adds nothing: each step is resolved at its own mid heading
        assert math.atan2(across, along) == pytest.approx(crab, abs=1e-9)


def test_crab_sums_count_reversing_as_travel():
    fwd = path_with_crab(0.01, np.zeros(50))
    back = fwd[::-1].copy()  # the same street driven backwards, heading unchanged
    across, along = crab_sums(back)
    assert along > 0 and math.atan2(across, along) == pytest.approx(0.01, abs=1e-9)
    assert crab_sums(fwd[:1]) == (0.0, 0.0)


def test_with_lidar_yaw_turns_the_extrinsic_only():
    seq = box_sequence(5)
    before = seq.calibration.vehicle_from_lidar
    R0, T0 = before.R.copy(), before.T.copy()
    turned = with_lidar_yaw(seq, math.radians(2.0))
    after = turned.calibration.vehicle_from_lidar
    assert np.array_equal(before.R, R0) and np.array_equal(before.T, T0)  # not mutated
    assert np.array_equal(after.T, T0)
    rel = after.R @ R0.T
    assert math.degrees(math.atan2(rel[1, 0], rel[0, 0])) == pytest.approx(2.0, abs=1e-12)
    assert np.allclose(rel[2], [0, 0, 1]) and turned.lidar is seq.lidar


def sim_cfg(plugins, *extra):
    cfg, source = cfgmod.load_config("degraded", [
        "dataset.params.preset=tiny", "dataset.params.stereo_rate_hz=0.0",
        "output.map_png=false", *extra])
    return cfgmod.resolve(cfg, plugins.registry, source), source


@pytest.fixture(scope="module")
def plugins():
    return load_plugins()


@pytest.mark.parametrize("noise,yaw", [("none", 1.0), ("degraded", -0.5)])
def test_warmup_finds_the_simulated_mounting_yaw(plugins, noise, yaw):
    cfg, source = sim_cfg(plugins, f"dataset.params.noise={noise}",
                          f"dataset.params.noise_terms.lidar_yaw_error_deg={yaw}",
                          "scan.mount_yaw_warmup=40")
    seq = Components(**build_components(cfg, plugins, source)).dataset.load()
    turned, est = estimate_lidar_yaw(cfg, plugins, source, seq)
    assert est.applied and est.warmup_m >= 40.0
    assert est.yaw_deg == pytest.approx(yaw, abs=0.1)
    assert est.passes[-1] == est.yaw_deg and abs(est.passes[0]) < abs(yaw) + 0.1
    rel = turned.calibration.vehicle_from_lidar.R @ seq.calibration.vehicle_from_lidar.R.T
    assert math.degrees(math.atan2(rel[1, 0], rel[0, 0])) == pytest.approx(est.yaw_deg, abs=1e-5)  # R may be float32


def test_run_reports_the_estimate_and_maps_with_it(plugins, tmp_path):
    err = ["dataset.params.noise=none", "dataset.params.noise_terms.lidar_yaw_error_deg=1.0"]
    cfg, source = sim_cfg(plugins, *err, "scan.mount_yaw_warmup=40")
    res = run(cfg, source=source, plugins=plugins, out_dir=tmp_path / "r")
    mount = json.loads((tmp_path / "r" / "metrics.json").read_text())["lidar_mount"]
    assert mount["applied"] and mount["yaw_deg"] == pytest.approx(1.0, abs=0.1)
    assert res.metrics["timing"]["mount_warmup_s"] > 0
    # the same drive with the calibration trusted: the map and path turn with the lidar ...
    off = "scan.mount_yaw_warmup=0"
    plain = run(sim_cfg(plugins, *err, off)[0], source=source, plugins=plugins, write=False)
    assert "lidar_mount" not in plain.metrics
    # ... and with a lidar mounted as calibrated: the warm-up's run is as good as that one
    exact = run(sim_cfg(plugins, err[0], off)[0], source=source, plugins=plugins, write=False)
    ate = {name: r.metrics["accuracy"]["ate_aligned"]["rmse"]
           for name, r in (("warmup", res), ("plain", plain), ("exact", exact))}
    assert ate["warmup"] < 0.75 * ate["plain"], ate
    assert abs(ate["warmup"] - ate["exact"]) < 0.02, ate


def test_short_log_keeps_the_calibration(plugins):
    cfg, source = sim_cfg(plugins, "scan.mount_yaw_warmup=500")
    seq = Components(**build_components(cfg, plugins, source)).dataset.load()
    same, est = estimate_lidar_yaw(cfg, plugins, source, seq)
    assert same is seq and not est.applied and est.yaw_deg == 0.0
    assert "less than half of scan.mount_yaw_warmup (500 m)" in est.reason


def test_per_particle_mapper_is_refused(plugins):
    cfg, source = cfgmod.load_config("rbpf", ["dataset={name: sim, params: {preset: tiny}}",
                                               "scan.mount_yaw_warmup=40"])
    cfg = cfgmod.resolve(cfg, plugins.registry, source)
    seq = Components(**build_components(cfg, plugins, source)).dataset.load()
    with pytest.raises(ConfigError, match="scan.mount_yaw_warmup needs a mapper with one map"):
        estimate_lidar_yaw(cfg, plugins, source, seq)


class StageRecorder:
    def __init__(self):
        self.calls = []

    @hookimpl
    def pfslam_stage_progress(self, info, stage, done, total):
        self.calls.append((stage, done, total))


def test_warmup_progress_and_resume(plugins, tmp_path, monkeypatch):
    err = ["dataset.params.noise=none", "dataset.params.noise_terms.lidar_yaw_error_deg=1.0",
           "scan.mount_yaw_warmup=40", "checkpoint.every=100"]
    cfg, source = sim_cfg(plugins, *err)
    rec = StageRecorder()
    full = run(cfg, source=source, plugins=plugins, write=False, observers=(rec,))
    warm = [c for c in rec.calls if c[0] == "lidar yaw warm-up"]
    assert warm and warm[-1][1] == warm[-1][2] == 4 * 40  # reaches its total, at most 4 passes
    assert [c[1] for c in warm] == sorted(c[1] for c in warm)

    orig = runner.Filter.step

    def interrupted(self):
        # the run's own filter, not the warm-up's (whose mapper is a segment's)
        if self.k == 500 and not isinstance(self.c.mapper, _Keyframe):
            raise KeyboardInterrupt
        return orig(self)

    monkeypatch.setattr(runner.Filter, "step", interrupted)
    d = tmp_path / "r"
    with pytest.raises(RunInterrupted, match="interrupted at scan 500/"):
        run(cfg, source=source, plugins=plugins, out_dir=d)
    monkeypatch.setattr(runner.Filter, "step", orig)
    res = run(cfg, source=source, plugins=plugins, resume=d)
    # the warm-up finds the same yaw again, and the resumed run continues the same filter
    assert res.metrics["lidar_mount"] == full.metrics["lidar_mount"]
    assert np.array_equal(res.trajectory.poses, full.trajectory.poses)
