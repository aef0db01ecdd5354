"""The texture pass's frame loop: a rendered street scene -> texture map, coloured cloud, files,
metrics; the library call behind ``pfslam texture``; the stereo capabilities it reads."""

from __future__ import annotations

import json
from typing import ClassVar

import cv2
import numpy as np
import pytest

from pfslam.components import StereoBase, stereo_capability
from pfslam.errors import DataError, PluginError
from pfslam.evaluation import texture_metrics
from pfslam.plugins.texture import GroundPainter, SgbmStereo
from pfslam.types import TextureOutputs
from pfslam.results import cloud_topdown, image_step, texture_image, write_texture_outputs
from pfslam.texturing import texture, texture_pass
from pfslam.types import GridGeometry, GroundTruth, OccupancyGrid, Trajectory, rot_z

from ..street import CAM_T, LANE_HALF, LANES, PATCH, TRUTH_GEO, WALL_Y, street, street_sequence  # noqa: F401 (a fixture)

# --------------------------------------------------------------------------- the pass


def test_pass_paints_lane_markings_where_they_are(street):
    seq, traj, out, calls, _ = street
    assert out.metrics["frames"] == 6 and out.metrics["frames_skipped_outside_trajectory"] == 1
    assert calls == [(i, 6) for i in range(6)]
    tex, count, geo = out.texture, out.count, out.geometry
    assert geo == TRUTH_GEO and tex.shape == (3, *geo.shape)
    c = geo.center_of(np.indices(geo.shape).transpose(1, 2, 0))
    true_lane = np.zeros(geo.shape, bool)
    for yl in LANES:
        true_lane |= np.abs(c[..., 1] - yl) <= LANE_HALF + geo.resolution / 2  # cells touching the line
    dil = cv2.dilate(true_lane.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # one cell
    painted = count > 0
    t = tex.astype(np.int32)
    white = painted & (t.min(axis=0) > 195) & (np.ptp(t, axis=0) < 30)
    n_white = int(white.sum())
    assert n_white > 150
    # every painted white cell is within one cell of a true lane-line cell ...
    misplaced = white & ~dil
    print(f"lane cells: {n_white} painted white, {int(misplaced.sum())} off the true lines")
    assert misplaced.sum() <= 0.02 * n_white
    # ... and the lines are found along the painted road seen from up to 12 m (farther, the stereo
    # points' spread blurs the 15 cm lines into the asphalt)
    core = np.zeros(geo.shape, bool)
    for yl in LANES:
        core |= np.abs(c[..., 1] - yl) <= LANE_HALF - 0.03
    frame_xy = traj.interpolate(seq.stereo.t[1:])[:, :2]
    near = np.min(np.linalg.norm(c[:, :, None, :] - frame_xy[None, None], axis=-1), axis=-1) <= 12.0
    seen = core & painted & near
    recall = (seen & cv2.dilate(white.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)).sum() / seen.sum()
    print(f"lane recall over painted line cells: {100 * recall:.1f}% of {int(seen.sum())}")
    assert seen.sum() > 100 and recall > 0.8
    # the red patch is red where painted
    xa, xb, ya, yb = PATCH
    inner = painted & (c[..., 0] > xa + 0.2) & (c[..., 0] < xb - 0.2) & (c[..., 1] > ya + 0.2) & (c[..., 1] < yb - 0.2)
    assert inner.sum() > 50
    med = np.median(t[:, inner], axis=1)
    assert med[0] > 150 and med[1] < 90 and med[2] < 90


def test_pass_metrics_against_the_true_texture(street):
    seq, traj, out, _, _ = street
    m = out.metrics
    print(f"street texture: colour MAE {m['color_mae']:.1f}, painted {100 * m['painted_fraction']:.1f}% "
          f"of the visible road, {m['painted_cells']} cells, cloud {m['points']} voxels")
    assert m["color_mae"] < 25.0  # asphalt noise is 50..150: blur/misplacement would be ~25+
    assert m["painted_fraction"] > 0.7
    assert m["points"] == out.cloud_points.shape[0] > 1000
    assert m["points_total"] == sum(f.points for f in out.frames)
    assert all(f.ground_points > 0 for f in out.frames)
    # the frames' matcher times overlap when frames are matched at once (sgbm: two)
    assert m["match_threads"] == 2
    assert out.timings["sgbm_s"] > 0 and m["match_threads"] * out.timings["total_s"] >= out.timings["sgbm_s"]
    # the cloud: voxels over the road (between the facades) and within ~10 m of the cameras lie on
    # the ground (farther, the depth error grows with the square of the distance), high ones on a
    # facade
    z = out.cloud_points[:, 2]
    road = (np.abs(out.cloud_points[:, 1]) < 5.0) & (out.cloud_points[:, 0] < 15.0)
    print(f"cloud: {100 * np.mean(np.abs(z[road]) < 0.3):.1f}% of {road.sum()} near road voxels within "
          f"0.3 m of z = 0")
    assert road.sum() > 2000 and np.mean(np.abs(z[road]) < 0.3) > 0.85 and np.median(np.abs(z[road])) < 0.05
    high = (z > 1.0) & (out.cloud_points[:, 0] < 15.0)
    off_wall = np.abs(np.abs(out.cloud_points[high, 1]) - WALL_Y)
    print(f"cloud: {high.sum()} near voxels above 1 m, median {np.median(off_wall):.2f} m off a facade")
    assert high.sum() > 1000 and np.median(off_wall) < 0.3


def test_every_and_cloud_range(street):
    seq, traj, out, _, _ = street
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0, resolution=None), rng=np.random.default_rng(0))
    o2 = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, every=2, cloud_max_range=10.0, voxel_size=0.5)
    assert [f.index for f in o2.frames] == [2, 4, 6]  # index 0 is outside the trajectory
    assert o2.metrics["cloud_max_range"] == 10.0
    assert all(f.cloud_points < f.points for f in o2.frames)
    # every cloud point is within 10 m (+ a voxel) of some frame's camera
    cams = [rot_z(p[2]) @ CAM_T + [p[0], p[1], 0.0] for p in traj.interpolate(seq.stereo.t[[2, 4, 6]])]
    d = np.min([np.linalg.norm(o2.cloud_points - c, axis=1) for c in cams], axis=0)
    assert d.max() <= 10.0 + 0.5 * np.sqrt(3)


def test_write_outputs(street, tmp_path):
    seq, traj, out, _, _ = street
    lo = np.zeros(TRUTH_GEO.shape, np.float32)
    lo[:, :5] = 5.0  # an occupied strip, unpainted: shows through
    occ = OccupancyGrid(TRUTH_GEO, lo)
    m = write_texture_outputs(tmp_path, out, occ, traj, truth=seq.truth)
    for f in ("texture.png", "texture_trajectory.png", "texture.npy", "texture_count.npy", "cloud.ply",
              "cloud_topdown.png", "texture.json"):
        assert (tmp_path / f).is_file(), f
    assert not list(tmp_path.glob(".*")), "no temporary files left behind"
    assert {"frames", "points", "voxel_size", "painted_cells", "color_mae", "painted_fraction",
            "sgbm_s", "total_s"} <= set(m)
    assert m["color_mae"] == pytest.approx(out.metrics["color_mae"])
    np.testing.assert_array_equal(np.load(tmp_path / "texture.npy"), out.texture)
    # the raw texture image (one pixel per cell) that the figures are drawn from
    img = texture_image(out, occ, image_step(out.geometry.shape))
    assert img.shape == (*TRUTH_GEO.shape, 3)
    # north up: image row 0 is the grid's top row
    painted = out.count[::-1] > 0
    np.testing.assert_array_equal(img[painted], out.texture.transpose(1, 2, 0)[::-1][painted])
    strip = ~painted[:, :5]
    assert strip.any() and np.all(img[:, :5][strip] < 5)  # occupied -> black
    rest = ~painted & (np.arange(img.shape[1]) >= 5)[None, :]
    assert np.all(img[rest] == 128)  # unknown -> mid gray
    traj_img = cv2.imread(str(tmp_path / "texture_trajectory.png"))[:, :, ::-1]
    assert np.sum(np.all(traj_img != img, axis=-1)) > 50  # the path was drawn
    # texture.png is a figure a person reads: about 1,000+ pixels a side, the estimate drawn in
    fig = cv2.imread(str(tmp_path / "texture.png"))[:, :, ::-1]
    assert min(fig.shape[:2]) >= 500 and max(fig.shape[:2]) >= 1000
    assert np.all(np.abs(fig.astype(int) - (220, 40, 40)) <= 30, axis=-1).sum() > 200
    meta = json.loads((tmp_path / "texture.json").read_text())
    assert len(meta["frames"]) == 6 and meta["metrics"]["texture_geometry"]["resolution"] == 0.1

    from pfslam.o3d import open3d

    pc = open3d().io.read_point_cloud(str(tmp_path / "cloud.ply"))
    assert len(pc.points) == out.cloud_points.shape[0]
    assert pc.has_colors()
    np.testing.assert_allclose(np.asarray(pc.points), out.cloud_points, atol=1e-6)
    np.testing.assert_allclose(np.asarray(pc.colors) * 255.0, out.cloud_colors, atol=0.51)
    assert (tmp_path / "cloud.ply").read_bytes()[:64].find(b"binary_little_endian") > 0
    top = cv2.imread(str(tmp_path / "cloud_topdown.png"))[:, :, ::-1]
    assert min(top.shape[:2]) >= 500
    # where no point falls the figure is light gray, not black: most of it is light
    assert np.mean(np.all(top < 40, axis=-1)) < 0.2 and np.mean(top.mean(axis=-1) > 200) > 0.3


def test_no_frame_inside_the_trajectory(street, tmp_path):
    seq, traj, _, _, _ = street
    later = Trajectory(t=traj.t + 10**12, poses=traj.poses)
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(resolution=None), rng=np.random.default_rng(0))
    out = texture_pass(seq, later, TRUTH_GEO, stereo, painter)
    assert out.metrics["frames"] == 0 and out.metrics["frames_skipped_outside_trajectory"] == 7
    assert out.count.sum() == 0 and out.cloud_points.shape == (0, 3)
    m = write_texture_outputs(tmp_path, out, None, later)
    assert m["points"] == 0 and (tmp_path / "cloud.ply").read_bytes().startswith(b"ply\n")


def test_missing_image_names_the_file(tmp_path):
    seq, traj = street_sequence(tmp_path, n_frames=2, extra_outside=False)
    seq.stereo.left[1].unlink()
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(resolution=None), rng=np.random.default_rng(0))
    for pipeline in (True, False):
        with pytest.raises(DataError, match=str(seq.stereo.left[1].name)):
            texture_pass(seq, traj, TRUTH_GEO, stereo, painter, pipeline=pipeline)


def test_a_stage_error_names_the_frame(tmp_path):
    seq, traj = street_sequence(tmp_path, n_frames=3, extra_outside=False)

    class Failing(SgbmStereo):
        def stage_finish(self, frame, world_from_camera=None):
            raise DataError(None, "no usable disparity")

    stereo = Failing(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(resolution=None), rng=np.random.default_rng(0))
    with pytest.raises(DataError, match=f"{seq.stereo.left[0].name}.*no usable disparity"):
        texture_pass(seq, traj, TRUTH_GEO, stereo, painter)


# --------------------------------------------------------------------------- the library call


def test_texture_writes_the_run_directory(street, tmp_path):
    seq, traj, out, _, _ = street
    occ = OccupancyGrid(TRUTH_GEO, np.zeros(TRUTH_GEO.shape, np.float32))
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0, resolution=None), rng=np.random.default_rng(0))
    r = texture(seq, traj, occ, stereo, painter, run_dir=tmp_path / "new", slam_metrics={"scans": 3},
                voxel_size=0.2)
    assert r.run_dir == tmp_path / "new"
    np.testing.assert_array_equal(r.outputs.texture, out.texture)
    np.testing.assert_array_equal(r.outputs.cloud_points, out.cloud_points)
    m = json.loads((tmp_path / "new" / "metrics.json").read_text())
    assert m["scans"] == 3 and m["texture"]["files"] == r.metrics["files"]
    assert m["texture"]["color_mae"] == pytest.approx(out.metrics["color_mae"])
    assert (tmp_path / "new" / "cloud.ply").is_file() and (tmp_path / "new" / "texture.json").is_file()
    # a run's metrics.json keeps its keys and gains the texture's
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.json").write_text(json.dumps({"ate": 1.5}))
    r = texture(seq, traj, occ, stereo, painter, run_dir=tmp_path / "run", slam_metrics={"scans": 3})
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["ate"] == 1.5 and "scans" not in m and m["texture"]["points"] == r.metrics["points"]
    # without a run directory nothing is written
    r = texture(seq, traj, occ, stereo, painter, max_frames=2)
    assert r.run_dir is None and r.metrics["frames"] == 2 and "files" not in r.metrics


# --------------------------------------------------------------------------- stereo capabilities


class _Plain:
    """A stereo component by the protocol alone (no base class, no stages)."""

    name = "plain"

    def compute(self, left, right, rig):  # pragma: no cover - never called
        raise AssertionError


def test_stereo_capabilities_are_declared_not_guessed():
    sgbm = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    assert stereo_capability(sgbm, "concurrent_match") and stereo_capability(sgbm, "finishes_in_world")
    assert not stereo_capability(_Plain(), "concurrent_match")
    assert not stereo_capability(_Plain(), "finishes_in_world")
    with pytest.raises(ValueError, match="unknown stereo capability 'concurrent_matches'"):
        stereo_capability(sgbm, "concurrent_matches")
    # a misspelt declaration would switch the feature off: it is an error instead
    with pytest.raises(PluginError, match="'concurent_match'.*did you mean 'concurrent_match'"):
        class Typo(StereoBase):
            concurent_match: ClassVar[bool] = True

    class PlainTypo(_Plain):
        finishes_in_wrld = True

    with pytest.raises(PluginError, match="did you mean 'finishes_in_world'"):
        stereo_capability(PlainTypo(), "finishes_in_world")

    class NotStaged(_Plain):
        concurrent_match = True

    with pytest.raises(PluginError, match="'plain' declares concurrent_match but has no stage_prepare"):
        stereo_capability(NotStaged(), "concurrent_match")

    class NotBool(_Plain):
        concurrent_match = "yes"

    with pytest.raises(PluginError, match="concurrent_match must be a bool"):
        stereo_capability(NotBool(), "concurrent_match")

    class NoWorld(SgbmStereo):  # declares finishes_in_world (inherited) but cannot honour it
        def stage_finish(self, frame):
            return super().stage_finish(frame)

    with pytest.raises(PluginError, match="declares finishes_in_world but its stage_finish takes no"):
        stereo_capability(NoWorld(SgbmStereo.Params(), rng=np.random.default_rng(0)), "finishes_in_world")


@pytest.mark.parametrize("in_world", [True, False])
def test_the_declaration_decides_how_stage_finish_is_called(street, in_world):
    seq, traj, out, _, _ = street
    calls = []

    class Recording(SgbmStereo):
        finishes_in_world: ClassVar[bool] = in_world

        def stage_finish(self, frame, world_from_camera=None):
            calls.append(world_from_camera is not None)
            return super().stage_finish(frame, world_from_camera=world_from_camera)

    stereo = Recording(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0, resolution=None), rng=np.random.default_rng(0))
    o = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2)
    assert calls == [in_world] * 6
    np.testing.assert_array_equal(o.texture, out.texture)
    np.testing.assert_array_equal(o.cloud_points, out.cloud_points)
    # the cloud's range needs the camera-frame points: then never in the world frame
    calls.clear()
    texture_pass(seq, traj, TRUTH_GEO, stereo, painter, cloud_max_range=10.0, max_frames=2)
    assert calls == [False] * 2


# --------------------------------------------------------------------------- metrics and images


def test_texture_metrics_on_known_values():
    geo = GridGeometry(0.0, 0.0, 1.0, (2, 3))
    truth_geo = GridGeometry(0.0, 0.0, 0.5, (4, 6))  # twice as fine: sampled at our cell centres
    truth_tex = np.zeros((3, 4, 6), np.uint8)
    truth_tex[0] = 100
    drivable = np.zeros((4, 6), bool)
    drivable[:, :4] = True  # the first two of our columns
    truth = GroundTruth(texture=truth_tex, texture_geometry=truth_geo, drivable=drivable)
    tex = np.zeros((3, 2, 3), np.uint8)
    tex[0] = 110  # 10 off in red
    count = np.array([[1, 0, 1], [1, 1, 0]], np.int32)
    m = texture_metrics(tex, count, geo, truth)
    assert m["compared_cells"] == 4 and m["drivable_cells"] == 4
    assert m["color_mae"] == pytest.approx(10.0 / 3.0)
    assert m["color_mae_rgb"] == pytest.approx([10.0, 0.0, 0.0])
    assert m["painted_fraction"] == pytest.approx(3 / 4)
    assert texture_metrics(tex, count, geo, GroundTruth()) == {}


def test_cloud_topdown_shows_the_highest_point():
    pts = np.array([[0.05, 0.05, 0.0], [0.05, 0.05, 2.0], [0.06, 0.04, 1.0], [1.05, 0.05, -1.0], [1.05, 0.95, 0.0]])
    cols = np.array([[1, 1, 1], [200, 0, 0], [0, 200, 0], [0, 0, 200], [9, 9, 9]], np.uint8)
    img, geo = cloud_topdown(pts, cols, 0.1)
    assert geo.resolution == 0.1 and img.shape == (geo.shape[0], geo.shape[1], 3)
    rc = geo.cell_of(pts[:, :2])
    assert tuple(img[geo.shape[0] - 1 - rc[0, 0], rc[0, 1]]) == (200, 0, 0)  # highest wins, north up
    assert tuple(img[geo.shape[0] - 1 - rc[3, 0], rc[3, 1]]) == (0, 0, 200)
    assert tuple(img[0, rc[4, 1]]) == (9, 9, 9)  # the northernmost point is in the top row


def test_texture_image_block_means_for_big_maps():
    geo = GridGeometry(0.0, 0.0, 1.0, (4, 4))
    tex = np.zeros((3, 4, 4), np.uint8)
    tex[0, 0, 0], tex[0, 0, 1] = 100, 201  # two painted cells of the bottom-left block
    count = np.zeros((4, 4), np.int32)
    count[0, 0] = count[0, 1] = 1
    out = TextureOutputs(texture=tex, count=count, geometry=geo, cloud_points=np.zeros((0, 3)),
                         cloud_colors=np.zeros((0, 3), np.uint8), voxel_size=0.2)
    occ = OccupancyGrid(geo, np.full((4, 4), -50.0, np.float32))  # free everywhere -> white
    img = texture_image(out, occ, step=2)
    assert img.shape == (2, 2, 3)
    assert tuple(img[1, 0]) == (150, 0, 0)  # bottom-left block (north up): mean of painted cells
    assert np.all(img[0] == 255) and tuple(img[1, 1]) == (255, 255, 255)
    assert image_step((100, 20000)) == 3 and image_step((10, 10)) == 1


@pytest.mark.slow
@pytest.mark.parametrize("raw", [False, True], ids=["rectified", "raw-distorted"])
def test_pass_on_the_simulator_matches_its_true_texture(plugins, tmp_path_factory, raw):
    """The KAIST-layout simulator, with rectified or raw views (the real YAMLs' distortion and
    camera rotations): painted with the true trajectory, the texture matches the true one."""
    pytest.importorskip("pfslam.plugins.datasets.sim")
    cache = tmp_path_factory.mktemp("sim-cache")
    ds = plugins.registry.build("dataset", {"name": "sim", "params": {
        "preset": "tiny", "duration_s": 4.0, "raw_stereo": raw, "cache_dir": str(cache)}})
    seq = ds.load()
    assert seq.calibration.stereo.rectified is (not raw) and len(seq.stereo.t) >= 2
    stereo = plugins.registry.build("stereo", {"name": "sgbm"})
    painter = plugins.registry.build("texture", {"name": "ground-painter", "params": {"resolution": None}})
    out = texture_pass(seq, seq.reference, seq.truth.texture_geometry, stereo, painter)
    m = out.metrics
    print(f"sim tiny ({'raw' if raw else 'rectified'} views): colour MAE {m['color_mae']:.1f} over "
          f"{m['compared_cells']} cells, valid disparity {100 * m['valid_fraction_mean']:.1f}%")
    assert m["compared_cells"] > 5000
    # 13.2 / 13.3 measured; painting with the pose shifted 0.4 m (or turned 0.6 degrees) gives 15+
    assert m["color_mae"] < 14.5
