"""What a run directory holds for other tools: metrics that evo reproduces from the run's own
files, the nav2 map (map.pgm + map.yaml), KITTI poses, `pfslam export`, and `pfslam eval`'s
named files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pfslam import maps, results
from pfslam.cli import make_app
from pfslam.manager import load_plugins
from pfslam.runner import run

from .helpers import BOX_CONFIG, box_plugin, load_config_text

evo_metrics = pytest.importorskip("evo.core.metrics")
evo_sync = pytest.importorskip("evo.core.sync")
evo_files = pytest.importorskip("evo.tools.file_interface")


@pytest.fixture(scope="module")
def box_run(tmp_path_factory):
    """One run of the exact box world with noisy ranges (so that the errors are not zero)."""
    tmp = tmp_path_factory.mktemp("box")
    plugins = load_plugins(autoload=False, extra=[box_plugin()])
    cfg, src = load_config_text(tmp, BOX_CONFIG, ["dataset.params.scans=400", "particles=20",
                                                  "motion.params.sigma_v=0.02"], name="box.yaml")
    res = run(cfg, source=src, plugins=plugins, out_dir=tmp / "run")
    return tmp / "run", res


def _evo_pair(run_dir):
    ref = evo_files.read_tum_trajectory_file(str(run_dir / "reference.tum"))
    est = evo_files.read_tum_trajectory_file(str(run_dir / "trajectory.tum"))
    return evo_sync.associate_trajectories(ref, est, max_diff=0.01)


def _assert_stats(ours: dict, theirs: dict) -> None:
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert ours[key] == pytest.approx(float(theirs[key]), abs=1e-6), key


@pytest.mark.parametrize("align", [False, True])
def test_metrics_are_what_evo_ape_computes_from_the_run_files(box_run, align):
    run_dir, _ = box_run
    acc = json.loads((run_dir / "metrics.json").read_text())["accuracy"]
    ref, est = _evo_pair(run_dir)
    if align:  # evo_ape --align: SE(3) Umeyama, which is pfslam's SE(2) one for planar poses
        est.align(ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    ours = acc["ate_aligned" if align else "ate"]
    assert ours["n"] == ref.num_poses
    assert ours["rmse"] > 1e-4  # a real error, not two copies of the same file
    _assert_stats(ours, ape.get_all_statistics())


def test_metrics_rpe_is_what_evo_rpe_computes_from_the_run_files(box_run):
    run_dir, _ = box_run
    rpe = json.loads((run_dir / "metrics.json").read_text())["accuracy"]["rpe_10m"]
    assert rpe["n"] >= 3
    for relation, ours in ((evo_metrics.PoseRelation.translation_part, rpe["trans"]),
                           (evo_metrics.PoseRelation.rotation_angle_deg, rpe["rot_deg"])):
        ref, est = _evo_pair(run_dir)
        m = evo_metrics.RPE(relation, delta=10.0, delta_unit=evo_metrics.Unit.meters, all_pairs=False)
        m.process_data((ref, est))
        assert len(m.error) == rpe["n"]
        _assert_stats(ours, m.get_all_statistics())


def test_nav2_map_agrees_with_map_json_and_the_log_odds(box_run):
    run_dir, res = box_run
    meta = yaml.safe_load((run_dir / "map.yaml").read_text())
    geo = json.loads((run_dir / "map.json").read_text())["geometry"]
    assert set(meta) == {"image", "mode", "resolution", "origin", "negate", "occupied_thresh",
                         "free_thresh"}
    assert meta["image"] == "map.pgm" and meta["mode"] == "trinary" and meta["negate"] == 0
    assert meta["resolution"] == geo["resolution"]
    assert meta["origin"] == [geo["x0"], geo["y0"], 0.0]  # the image's lower-left corner
    img = maps.read_pgm(run_dir / "map.pgm")
    assert list(img.shape) == geo["shape"]
    lo = np.load(run_dir / "map.npy")
    p = 1.0 / (1.0 + np.exp(-lo.astype(np.float64)))
    grid_rows = img[::-1]  # north up: the image's last row is the grid's first
    occ, free = grid_rows == 0, grid_rows == 254
    assert occ.sum() > 50 and free.sum() > 500
    assert np.all(p[occ] >= 0.645) and np.all(p[free] <= 0.205)
    assert np.all(grid_rows[lo == 0] == 205)  # never observed: unknown
    assert set(np.unique(img)) <= {0, 205, 254}
    # as map_server reads the shades back (occupancy 1 - s/255): each class stays itself
    occupancy = 1.0 - np.array([0, 205, 254]) / 255.0
    assert occupancy[0] > meta["occupied_thresh"]
    assert meta["free_thresh"] <= occupancy[1] <= meta["occupied_thresh"]  # unknown, not free
    assert occupancy[2] < meta["free_thresh"]
    # the occupied cells of the image are where the walls are, at the resolution's place
    rows, cols = np.nonzero(occ)
    xy = res.grid.geometry.center_of(np.stack([rows, cols], -1))
    assert np.all(res.grid.log_odds[rows, cols] > 0) and xy.shape[0] == occ.sum()


def test_kitti_poses_follow_the_tum_trajectory(box_run):
    run_dir, _ = box_run
    tum = results.read_tum(run_dir / "trajectory.tum")
    m = results.read_kitti(run_dir / "trajectory.kitti")
    assert m.shape == (len(tum), 3, 4)
    np.testing.assert_array_equal(m[:, :2, 3], tum.poses[:, :2])  # the same six decimals
    np.testing.assert_array_equal(m[:, 2, 3], 0.0)
    yaw = np.arctan2(m[:, 1, 0], m[:, 0, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - tum.poses[:, 2]))), 0.0, atol=1e-8)
    r = m[:, :, :3]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-8)


def test_export_writes_each_format_from_a_finished_run(box_run, tmp_path):
    run_dir, res = box_run
    app = make_app(plugins=load_plugins(autoload=False))
    out = tmp_path / "exp"
    for fmt, files in (("nav2", ("map.pgm", "map.yaml")), ("kitti", ("trajectory.kitti",)),
                       ("tum", ("trajectory.tum", "reference.tum"))):
        r = CliRunner().invoke(app, ["export", str(run_dir), "--format", fmt, "--out", str(out)],
                               catch_exceptions=False)
        assert r.exit_code == 0, r.output
        for f in files:  # what the run wrote, byte for byte
            assert (out / f).read_bytes() == (run_dir / f).read_bytes(), f
            assert str(out / f) in r.output
    r = CliRunner().invoke(app, ["export", str(run_dir), "-f", "ply", "-o", str(out)])
    assert r.exit_code == 0, r.output
    from pfslam.o3d import open3d

    pc = open3d().io.read_point_cloud(str(out / "map.ply"))
    occ = np.argwhere(res.grid.log_odds > 0)
    np.testing.assert_allclose(np.asarray(pc.points)[:, :2], res.grid.geometry.center_of(occ), atol=1e-9)
    assert pc.has_colors()
    path = open3d().io.read_point_cloud(str(out / "trajectory.ply"))
    tum = results.read_tum(run_dir / "trajectory.tum")  # export reads the run's files
    np.testing.assert_array_equal(np.asarray(path.points)[:, :2], tum.poses[:, :2])
    r = CliRunner().invoke(app, ["export", str(run_dir), "-f", "obj"])
    assert r.exit_code == 2 and "--format 'obj': expected one of nav2, kitti, tum, ply" in r.output
    r = CliRunner().invoke(app, ["export", str(tmp_path), "-f", "kitti"])
    assert r.exit_code == 2 and "config.yaml" in r.output


def test_eval_named_files_and_the_positional_order(box_run, tmp_path):
    run_dir, _ = box_run
    app = make_app(plugins=load_plugins(autoload=False))
    est, ref = run_dir / "trajectory.tum", run_dir / "reference.tum"
    m = json.loads((run_dir / "metrics.json").read_text())["accuracy"]

    def ev(*args):
        out = tmp_path / "e.json"
        r = CliRunner().invoke(app, ["eval", *map(str, args), "--json", str(out)], catch_exceptions=False)
        assert r.exit_code == 0, r.output
        return r.output, json.loads(out.read_text())

    named, d1 = ev("--ref", ref, "--est", est)
    assert f"estimate:  {est}" in named and f"reference: {ref}" in named
    assert d1["files"] == {"estimate": str(est), "reference": str(ref)}
    _, d2 = ev(est, ref)  # positional: ESTIMATE REFERENCE, as before
    _, d3 = ev("--ref", ref, est)  # a positional file fills the role no option names
    for d in (d1, d2, d3):
        assert d["ate"]["rmse"] == pytest.approx(m["ate"]["rmse"], abs=1e-12)
        assert d["rpe_trans"]["rmse"] == pytest.approx(m["rpe_10m"]["trans"]["rmse"], abs=1e-12)
    r = CliRunner().invoke(app, ["eval", "--ref", str(ref)])
    assert r.exit_code == 2 and "missing the estimate (--est)" in r.output
    r = CliRunner().invoke(app, ["eval", "--ref", str(ref), "--est", str(est), str(est)])
    assert r.exit_code == 2 and "one file too many" in r.output
