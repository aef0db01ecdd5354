"""The filter loop end to end on an exact synthetic data set (no simulator needed)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from pfslam import config as cfgmod
from pfslam.errors import PluginError
from pfslam.manager import load_plugins
from pfslam.results import read_tum
from pfslam.results import load_run
from pfslam.runner import run

from .helpers import BOX_CONFIG, Recorder, box_plugin, interrupt_at, load_config_text


@pytest.fixture
def box_plugins():
    return load_plugins(autoload=False, extra=[box_plugin()])


def box_cfg(tmp_path, extra=()):
    return load_config_text(tmp_path, BOX_CONFIG, extra, name="box.yaml")


def test_run_writes_every_output(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path)
    rec = Recorder()
    res = run(cfg, source=src, plugins=box_plugins, out_dir=tmp_path / "run", observers=(rec,))
    d = tmp_path / "run"
    for f in ("config.yaml", "trajectory.tum", "trajectory.csv", "map.npy", "map.json", "map.png",
              "reference.tum", "metrics.json", "status.json"):
        assert (d / f).exists(), f
    assert json.loads((d / "status.json").read_text())["state"] == "complete"
    m = json.loads((d / "metrics.json").read_text())
    assert m["scans"] == 120 and m["particles"] == 30
    assert set(m["timing"]["per_scan_ms"]) == {"predict", "project", "correlate", "resample", "map", "bookkeeping"}
    assert m["accuracy"]["ate"]["rmse"] < 0.2  # exact data: the filter stays on the true path
    traj = read_tum(d / "trajectory.tum")
    assert len(traj) == 120 and np.allclose(traj.poses, res.trajectory.poses, atol=1e-5)
    assert rec.calls[0] == ("start", 120) and rec.calls[-1] == ("end", None)
    assert [c[1] for c in rec.calls if c[0] == "step"] == list(range(120))
    # the resolved config in the run directory repeats the run exactly
    cfg2, src2 = cfgmod.load_config(d / "config.yaml")
    res2 = run(cfg2, source=src2, plugins=box_plugins, write=False)
    assert np.array_equal(res2.trajectory.poses, res.trajectory.poses)
    assert np.array_equal(res2.grid.log_odds, res.grid.log_odds)
    c3, traj3, grid3 = load_run(d)
    assert np.array_equal(grid3.log_odds, res.grid.log_odds)


def test_dead_reckoning_is_a_config(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path, ["particles=1", "observation.name=none", "resampler.name=none",
                                  "motion.params.sigma_v=0", "motion.params.sigma_w=0"])
    res = run(cfg, source=src, plugins=box_plugins, write=False)
    # exact encoders + FOG: dead reckoning follows the truth up to tick quantization
    assert res.metrics["accuracy"]["ate"]["rmse"] < 0.05
    assert res.metrics["weight_updates"] == 0


def test_same_seed_same_result_different_seed_differs(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path)
    a = run(cfg, source=src, plugins=box_plugins, write=False)
    b = run(cfg, source=src, plugins=box_plugins, write=False)
    assert np.array_equal(a.trajectory.poses, b.trajectory.poses)
    cfg_c, _ = box_cfg(tmp_path, ["seed=4"])
    c = run(cfg_c, source=src, plugins=box_plugins, write=False)
    assert not np.array_equal(a.trajectory.poses, c.trajectory.poses)


class NaNMotion:
    """Wraps a motion model and poisons the poses at one step."""


def test_nan_weights_are_caught_at_their_step(box_plugins, tmp_path, monkeypatch):
    cfg, src = box_cfg(tmp_path)
    from pfslam import runner

    orig = runner.Filter.step

    def poisoned(self):
        if self.k == 37:
            obs = self.c.observation
            real = obs.update

            def bad(poses, lw, scan, view):
                real(poses, lw, scan, view)
                lw[3] = np.nan
            obs.update = bad
        return orig(self)

    monkeypatch.setattr(runner.Filter, "step", poisoned)
    with pytest.raises(PluginError, match=r"observation 'correlation' \(plugin 'pfslam.plugins.observation'\) produced 1 non-finite log-weights at scan 37"):
        run(cfg, source=src, plugins=box_plugins, out_dir=tmp_path / "r")
    st = json.loads((tmp_path / "r" / "status.json").read_text())
    assert st["state"] == "failed" and "scan 37" in st["reason"]


def test_interrupt_writes_partial_and_resume_matches(box_plugins, tmp_path, monkeypatch):
    cfg, src = box_cfg(tmp_path, ["checkpoint.every=10"])
    full = run(cfg, source=src, plugins=box_plugins, write=False)
    interrupt_at(monkeypatch, 55)
    from pfslam.errors import RunInterrupted

    d = tmp_path / "r"
    with pytest.raises(RunInterrupted, match=r"interrupted at scan 55/120.*pfslam run --resume"):
        run(cfg, source=src, plugins=box_plugins, out_dir=d)
    assert json.loads((d / "status.json").read_text())["state"] == "interrupted"
    assert len(read_tum(d / "trajectory.tum")) == 55
    monkeypatch.undo()  # the loop steps again
    res = run(cfg, source=src, plugins=box_plugins, resume=d)
    assert np.array_equal(res.trajectory.poses, full.trajectory.poses)
    assert np.array_equal(res.grid.log_odds, full.grid.log_odds)
    assert not (d / "checkpoint.pkl").exists()


def test_max_scans_and_update_every(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path, ["max_scans=50", "update_every=5"])
    res = run(cfg, source=src, plugins=box_plugins, write=False)
    assert res.metrics["scans"] == 50
    assert res.metrics["weight_updates"] <= 10


def test_config_file_written_is_resolved(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path)
    run(cfg, source=src, plugins=box_plugins, out_dir=tmp_path / "r", write=True)
    data = yaml.safe_load((tmp_path / "r" / "config.yaml").read_text())
    assert "resolution" in data["mapper"]["params"] and "neff_threshold" in data["resampler"]["params"]


def test_map_pose_mean_runs_and_differs(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path, ["max_scans=60"])
    best = run(cfg, source=src, plugins=box_plugins, write=False)
    cfg_m, _ = box_cfg(tmp_path, ["max_scans=60", "map_pose=mean"])
    mean = run(cfg_m, source=src, plugins=box_plugins, write=False)
    assert mean.metrics["accuracy"]["ate"]["rmse"] < 0.2
    assert not np.array_equal(best.trajectory.poses, mean.trajectory.poses)


def test_weighted_mean_pose_wraps_yaw():
    from pfslam.se2 import weighted_mean_pose

    poses = np.array([[0.0, 0.0, np.pi - 0.01], [2.0, 4.0, -np.pi + 0.01]])
    m = weighted_mean_pose(poses, np.array([0.5, 0.5]))
    assert m[0] == pytest.approx(1.0) and m[1] == pytest.approx(2.0)
    assert abs(abs(m[2]) - np.pi) < 1e-9


def test_observe_margin_keeps_inner_points_for_the_observation():
    from pfslam.geometry import ScanProjector
    from pfslam.testing import box_sequence

    seq = box_sequence(2)
    r = seq.lidar.ranges[0].astype(float)
    proj = ScanProjector(seq.calibration, max_range=20.0, observe_margin=2.0)
    scan = proj(0, r)
    obs = scan.for_observation()
    valid = (r > 0) & (r <= 20.0)
    assert scan.points.shape[0] == int(valid.sum())  # the mapper still gets every endpoint
    assert obs.points.shape[0] == int(((r > 0) & (r <= 18.0)).sum())
    assert ScanProjector(seq.calibration, max_range=20.0)(0, r).for_observation().points.shape[0] == scan.points.shape[0]


def test_range_edges_mark_both_sides_of_a_jump_and_lost_returns():
    from pfslam.geometry import range_edges

    r = np.array([10.0, 10.1, 10.2, 30.0, 30.5, np.nan, 31.0, 31.0, 31.0, 0.0, 31.0])
    valid = np.isfinite(r) & (r > 0)
    # 2 | 3: the silhouette and its shadow; 5 and 9: no return, so their neighbours are edges too
    want = [0, 0, 1, 1, 1, 1, 1, 0, 1, 1, 1]
    np.testing.assert_array_equal(range_edges(r, valid, 0.1), np.array(want, dtype=bool))
    assert not range_edges(np.array([5.0]), np.array([True]), 0.1).any()


def test_edge_jump_drops_edge_points_from_the_observation_only():
    from pfslam.geometry import ScanProjector, range_edges
    from pfslam.testing import box_sequence

    seq = box_sequence(2)
    r = seq.lidar.ranges[0].astype(float)
    r[40] = 0.0  # a lost return
    r[80] += 5.0  # something in front of / behind the wall
    scan = ScanProjector(seq.calibration, max_range=20.0, edge_jump=0.1)(0, r)
    valid = (r > 0) & (r <= 20.0)
    edges = range_edges(r, valid, 0.1)
    assert edges[39] and edges[41] and edges[79] and edges[81]
    assert scan.points.shape[0] == int(valid.sum())
    np.testing.assert_array_equal(scan.observe, ~edges[valid])
    obs = scan.for_observation()
    assert obs.points.shape[0] == int((valid & ~edges).sum()) < scan.points.shape[0]


def test_resampler_returning_bad_indices_names_the_plugin(tmp_path):
    import types

    from pfslam import hookimpl
    from pfslam.components import Params as BaseParams
    from pfslam.components import ResamplerBase

    class Broken(ResamplerBase):
        name = "broken"

        class Params(BaseParams):
            neff_threshold: float = 1.0

        def indices(self, weights):
            return np.arange(weights.shape[0] - 1)  # one short

    mod = types.ModuleType("brokenplugin")

    @hookimpl
    def pfslam_register_components(registry):
        registry.add("resampler", Broken)

    mod.pfslam_register_components = pfslam_register_components
    pl = load_plugins(autoload=False, extra=[box_plugin(), mod])
    cfg, src = box_cfg(tmp_path, ["resampler.name=broken", "resampler.params={}"])
    with pytest.raises(PluginError, match=r"resampler 'broken' \(plugin 'brokenplugin'\) returned invalid indices at scan 0: expected 30 ints"):
        run(cfg, source=src, plugins=pl, write=False)


def test_identical_results_with_one_and_two_threads(box_plugins, tmp_path):
    """300 particles: above the correlation's parallel threshold, so the threads really split."""
    import numba

    cfg, src = box_cfg(tmp_path, ["particles=300", "max_scans=60"])
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run(cfg, source=src, plugins=box_plugins, write=False)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = run(cfg, source=src, plugins=box_plugins, write=False)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(one.trajectory.poses, two.trajectory.poses)
    assert np.array_equal(one.grid.log_odds, two.grid.log_odds)


def test_loop_closure_corrects_the_trajectory_and_keeps_the_filters(box_plugins, tmp_path):
    from pfslam import hookimpl

    lc = ("loop_closure={name: pose-graph, params: {keyframe_distance: 1.0, submap_distance: 4.0, "
          "query_distance: 0.5, min_loop_path: 20.0, candidate_radius: 3.0, search_xy: 1.0}}")
    cfg, src = box_cfg(tmp_path, ["dataset.params.scans=320", lc])

    class Stages:
        calls: list = []

        @hookimpl
        def pfslam_stage_progress(self, info, stage, done, total):
            self.calls.append((stage, done, total))

    rec = Stages()
    res = run(cfg, source=src, plugins=box_plugins, out_dir=tmp_path / "run", observers=(rec,))
    d = tmp_path / "run"
    m = json.loads((d / "metrics.json").read_text())
    lcm = m["loop_closure"]
    assert lcm["name"] == "pose-graph" and lcm["loops"] > 0 and lcm["seconds"] > 0
    assert m["timing"]["loop_closure_s"] == lcm["seconds"]
    assert rec.calls and rec.calls[-1] == ("loop closure", lcm["candidates"], lcm["candidates"])
    # the filter's own trajectory is kept beside the corrected one, and both are scored
    filt = read_tum(d / "trajectory_filter.tum")
    assert np.allclose(filt.poses, res.filter_trajectory.poses, atol=1e-5)
    assert np.allclose(read_tum(d / "trajectory.tum").poses, res.trajectory.poses, atol=1e-5)
    assert m["accuracy"]["ate"]["rmse"] < 0.2 and m["accuracy_filter"]["ate"]["rmse"] < 0.2
    # the map is rebuilt from the corrected poses: the same as mapping them directly
    from pfslam.filter import scan_projector

    mapper = box_plugins.registry.build("mapper", cfg.mapper)
    proj = scan_projector(cfg, res.sequence.calibration)
    for k in range(len(res.trajectory)):
        mapper.update(res.trajectory.poses[k], proj(int(res.trajectory.t[k]), res.sequence.lidar.ranges[k]))
    assert np.array_equal(mapper.grid().log_odds, res.grid.log_odds)


def test_without_loop_closure_there_is_no_filter_trajectory(box_plugins, tmp_path):
    cfg, src = box_cfg(tmp_path)
    res = run(cfg, source=src, plugins=box_plugins, out_dir=tmp_path / "run")
    assert res.filter_trajectory is None and not (tmp_path / "run" / "trajectory_filter.tum").exists()
    assert "loop_closure" not in res.metrics and "accuracy_filter" not in res.metrics


def test_map_accuracy_samples_the_truth_at_each_cell_centre():
    """Precision / recall against a per-cell brute force: the estimate's grid is finer than the
    truth's, offset from it and partly outside it."""
    from pfslam.evaluation import map_accuracy
    from pfslam.types import GridGeometry, OccupancyGrid

    rng = np.random.default_rng(3)
    truth_geo = GridGeometry(x0=-5.0, y0=-3.0, resolution=0.25, shape=(40, 48))
    truth = rng.random(truth_geo.shape) < 0.3
    geo = GridGeometry(x0=-6.03, y0=-2.51, resolution=0.1, shape=(90, 110))
    log_odds = rng.choice([-1.0, 0.0, 0.0, 1.0], size=geo.shape).astype(np.float32)
    got = map_accuracy(OccupancyGrid(geo, log_odds), truth, truth_geo)

    t_occ = np.zeros(geo.shape, dtype=bool)
    for r in range(geo.shape[0]):
        for c in range(geo.shape[1]):
            x, y = geo.x0 + (c + 0.5) * geo.resolution, geo.y0 + (r + 0.5) * geo.resolution
            tc = int(np.floor((x - truth_geo.x0) / truth_geo.resolution))
            tr = int(np.floor((y - truth_geo.y0) / truth_geo.resolution))
            if 0 <= tr < truth_geo.shape[0] and 0 <= tc < truth_geo.shape[1]:
                t_occ[r, c] = truth[tr, tc]
    assert 0 < t_occ.sum() < t_occ.size and not t_occ[:, :9].any()  # the left columns lie outside
    est, seen = log_odds > 0, log_odds != 0

    def near(m):  # within one cell (8-neighbourhood)
        p = np.pad(m, 1)
        return np.any([p[1 + dr:1 + dr + m.shape[0], 1 + dc:1 + dc + m.shape[1]]
                       for dr in (-1, 0, 1) for dc in (-1, 0, 1)], axis=0)

    t_seen = t_occ & near(seen)
    assert got["occupied_cells"] == est.sum()
    assert got["precision"] == pytest.approx((est & t_occ).sum() / est.sum(), abs=1e-12)
    assert got["precision_1cell"] == pytest.approx((est & near(t_occ)).sum() / est.sum(), abs=1e-12)
    assert got["recall"] == pytest.approx((t_seen & est).sum() / t_seen.sum(), abs=1e-12)
    assert got["recall_1cell"] == pytest.approx((t_seen & near(est)).sum() / t_seen.sum(), abs=1e-12)
