"""The texture pass: a rendered street scene -> texture map, coloured cloud, files, metrics."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pfslam.errors import DataError
from pfslam.plugins.texture import GroundPainter, SgbmStereo
from pfslam.texturing import (
    TextureOutputs,
    VoxelCloud,
    cloud_topdown,
    image_step,
    texture_image,
    texture_metrics,
    texture_pass,
    write_texture_outputs,
)
from pfslam.types import (
    Calibration,
    CameraModel,
    Extrinsic,
    GridGeometry,
    GroundTruth,
    LidarModel,
    LidarStream,
    OccupancyGrid,
    Sequence,
    StereoRig,
    StereoStream,
    Trajectory,
    rot_z,
)

# --------------------------------------------------------------------------- a rendered street

W, H = 640, 240
F, CX, CY = 320.0, 319.5, 119.5
BASELINE = 0.5
CAM_T = np.array([1.5, 0.0, 1.6])  # left camera in the vehicle frame (m)
PITCH = np.deg2rad(8.0)  # looking down
LANES = (-1.75, 1.75)  # white lane lines along world x, 0.15 m wide
LANE_HALF = 0.075
PATCH = (14.0, 16.0, -1.2, 0.2)  # a red box on the road: xmin, xmax, ymin, ymax
WALL_Y = 7.0  # building facades at y = +-7 m, 8 m tall
LATTICE = 0.06  # m, the asphalt noise


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# vehicle <- rectified-left camera (OpenCV axes: x right, y down, z forward), pitched down
R_V_RECT = _rot("y", PITCH) @ np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
# the raw cameras are rotated a little away from the rectified frame: p_rect = R_i p_raw
R1 = _rot("x", np.deg2rad(0.6)) @ _rot("y", np.deg2rad(-0.8)) @ _rot("z", np.deg2rad(0.4))
R2 = _rot("x", np.deg2rad(-0.5)) @ _rot("y", np.deg2rad(0.7)) @ _rot("z", np.deg2rad(-0.3))
K = np.array([[F, 0, CX], [0, F, CY], [0, 0, 1.0]])


def street_rig() -> StereoRig:
    P1 = np.array([[F, 0, CX, 0], [0, F, CY, 0], [0, 0, 1, 0.0]])
    P2 = P1.copy()
    P2[0, 3] = -F * BASELINE
    left = CameraModel(W, H, K, np.zeros(5), R1, P1)
    right = CameraModel(W, H, K, np.zeros(5), R2, P2)
    return StereoRig(left, right, BASELINE, Extrinsic(R_V_RECT @ R1, CAM_T), bayer="BG", rectified=False)


class Street:
    """Procedural colours of the world: asphalt noise, lane lines, a red patch, facades, sky."""

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.x0, self.y0 = -20.0, -12.0
        self.noise = rng.uniform(50, 150, (int(24 / LATTICE) + 2, int(100 / LATTICE) + 2, 3))
        self.noise[..., 2] *= 0.9  # slightly warm asphalt

    def _noise(self, a: np.ndarray, b: np.ndarray, a0: float, b0: float) -> np.ndarray:
        u = np.clip((a - a0) / LATTICE, 0, self.noise.shape[1] - 2)
        v = np.clip((b - b0) / LATTICE, 0, self.noise.shape[0] - 2)
        i, j = np.floor(v).astype(int), np.floor(u).astype(int)
        fv, fu = (v - i)[..., None], (u - j)[..., None]
        n = self.noise
        return ((1 - fv) * ((1 - fu) * n[i, j] + fu * n[i, j + 1]) + fv * ((1 - fu) * n[i + 1, j] + fu * n[i + 1, j + 1]))

    def ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        rgb = self._noise(x, y, self.x0, self.y0)
        lane = np.zeros(x.shape, bool)
        for yl in LANES:
            lane |= np.abs(y - yl) <= LANE_HALF
        rgb[lane] = (240.0, 240.0, 235.0)
        xa, xb, ya, yb = PATCH
        red = (x >= xa) & (x < xb) & (y >= ya) & (y < yb)
        rgb[red] = (200.0, 30.0, 30.0) + 0.3 * (rgb[red] - 100.0)
        return rgb

    def wall(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return 0.8 * self._noise(x, z, self.x0, -1.0)[..., ::-1] + 30.0

    def render(self, pose: np.ndarray, side: str) -> np.ndarray:
        """The raw (unrectified) RGB image of one camera at vehicle pose (x, y, yaw)."""
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        rays = np.stack([(u - CX) / F, (v - CY) / F, np.ones_like(u)], -1).reshape(-1, 3)
        R_wv = rot_z(pose[2])
        o_v = CAM_T if side == "left" else CAM_T + R_V_RECT @ np.array([BASELINE, 0.0, 0.0])
        R_raw = R1 if side == "left" else R2
        d = rays @ (R_wv @ R_V_RECT @ R_raw).T
        o = R_wv @ o_v + np.array([pose[0], pose[1], 0.0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(d[:, 2] < 0, -o[2] / d[:, 2], np.inf)
            t_wall = np.full(d.shape[0], np.inf)
            for yw in (-WALL_Y, WALL_Y):
                t = (yw - o[1]) / d[:, 1]
                zt = o[2] + t * d[:, 2]
                ok = (t > 0) & (zt >= 0) & (zt <= 8.0)
                t_wall = np.where(ok & (t < t_wall), t, t_wall)
        rgb = np.empty((d.shape[0], 3))
        rgb[:] = (190.0, 210.0, 240.0)  # sky
        g = (t_ground <= t_wall) & np.isfinite(t_ground)
        pg = o + t_ground[g, None] * d[g]
        rgb[g] = self.ground(pg[:, 0], pg[:, 1])
        wl = (t_wall < t_ground) & np.isfinite(t_wall)
        pw = o + t_wall[wl, None] * d[wl]
        rgb[wl] = self.wall(pw[:, 0], pw[:, 2])
        return np.clip(rgb, 0, 255).astype(np.uint8).reshape(H, W, 3)


def bayer_bg(rgb: np.ndarray) -> np.ndarray:
    """Mosaic an RGB image so that cv2.COLOR_BAYER_BG2BGR restores it (R at (0, 0))."""
    raw = np.empty(rgb.shape[:2], np.uint8)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 0]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 1]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 1]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return raw


TRUTH_GEO = GridGeometry(-2.0, -8.0, 0.1, (160, 400))  # x in [-2, 38), y in [-8, 8)


def street_truth(street: Street, traj: Trajectory) -> GroundTruth:
    rows, cols = TRUTH_GEO.shape
    acc = np.zeros((rows, cols, 3))
    for dy in (0.25, 0.75):  # 2x2 samples per cell
        for dx in (0.25, 0.75):
            x = TRUTH_GEO.x0 + (np.arange(cols) + dx) * TRUTH_GEO.resolution
            y = TRUTH_GEO.y0 + (np.arange(rows) + dy) * TRUTH_GEO.resolution
            acc += street.ground(*np.meshgrid(x, y))
    tex = np.clip(np.rint(acc / 4), 0, 255).astype(np.uint8).transpose(2, 0, 1)
    # "drivable / visible": the road between the facades, 5-18 m ahead of some frame
    c = TRUTH_GEO.center_of(np.indices((rows, cols)).transpose(1, 2, 0))
    ahead = np.zeros((rows, cols), bool)
    for p in traj.poses:
        ahead |= (c[..., 0] - p[0] >= 5.0) & (c[..., 0] - p[0] <= 18.0)
    drivable = ahead & (np.abs(c[..., 1]) <= 4.0)
    return GroundTruth(texture=tex, texture_geometry=TRUTH_GEO, drivable=drivable)


def street_sequence(root: Path, n_frames: int = 6, extra_outside: bool = True) -> tuple[Sequence, Trajectory]:
    """Frames along a gentle curve, Bayer-encoded, written in the KAIST layout."""
    t0 = 1_000_000_000_000
    dt = 200_000_000  # 5 Hz
    traj_t = t0 + np.arange(0, (n_frames + 1) * 4) * (dt // 4)
    s = (traj_t - t0) / 1e9 * 5.0  # 5 m/s
    yaw = 0.06 * np.sin(s / 8.0)
    traj = Trajectory(t=traj_t, poses=np.stack([s, 0.3 * np.sin(s / 6.0), yaw], 1))
    frame_t = t0 + dt // 8 + dt * np.arange(n_frames)  # between trajectory samples
    if extra_outside:
        frame_t = np.concatenate([[t0 - dt], frame_t])  # before the trajectory: must be skipped
    poses = traj.interpolate(frame_t)
    street = Street()
    for side in ("left", "right"):
        (root / f"stereo_{side}").mkdir(parents=True, exist_ok=True)
    left, right = [], []
    for t, pose in zip(frame_t, poses):
        for side, paths in (("left", left), ("right", right)):
            p = root / f"stereo_{side}" / f"{t}.png"
            cv2.imwrite(str(p), bayer_bg(street.render(pose, side)))
            paths.append(p)
    calib = Calibration(vehicle_from_lidar=Extrinsic.identity(),
                        lidar=LidarModel.from_fov(-5.0, 0.666, 286, 80.0), stereo=street_rig())
    seq = Sequence(name="street", calibration=calib,
                   lidar=LidarStream(t=traj_t.copy(), ranges=np.zeros((len(traj_t), 286), np.float32)),
                   stereo=StereoStream(t=frame_t.astype(np.int64), left=left, right=right),
                   reference=traj, truth=street_truth(street, traj), source=root)
    return seq, traj


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    root = tmp_path_factory.mktemp("street")
    seq, traj = street_sequence(root)
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0), rng=np.random.default_rng(0))
    calls = []
    out = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2,
                       progress=lambda i, n: calls.append((i, n)))
    return seq, traj, out, calls, root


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


def test_pipeline_and_sequential_give_the_same_result(street, tmp_path):
    seq, traj, out, _, _ = street
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0), rng=np.random.default_rng(0))
    seq_out = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2, pipeline=False)
    np.testing.assert_array_equal(seq_out.texture, out.texture)
    np.testing.assert_array_equal(seq_out.count, out.count)
    np.testing.assert_array_equal(seq_out.cloud_points, out.cloud_points)
    np.testing.assert_array_equal(seq_out.cloud_colors, out.cloud_colors)
    assert out.metrics["pipeline"] and not seq_out.metrics["pipeline"]
    # sgbm matches two frames at once by default (its own StereoSGBM per thread); one or three
    # at once give the same result
    for m in (1, 3):
        o = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2, match_threads=m)
        np.testing.assert_array_equal(o.texture, out.texture)
        np.testing.assert_array_equal(o.cloud_points, out.cloud_points)
    with pytest.raises(ValueError, match="match_threads"):
        texture_pass(seq, traj, TRUTH_GEO, stereo, painter, match_threads=0)
    # OpenCV runs single-threaded while two frames are matched at once, and is given back its
    # thread count afterwards; an explicit count is used as given, with the same result
    from pfslam.texturing import _cores

    before = cv2.getNumThreads()
    assert out.metrics["match_threads"] == 2
    assert out.metrics["opencv_threads"] == (1 if _cores() <= 2 else before)
    assert seq_out.metrics["opencv_threads"] is None and cv2.getNumThreads() == before
    o = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2, opencv_threads=2)
    assert o.metrics["opencv_threads"] == 2 and cv2.getNumThreads() == before
    np.testing.assert_array_equal(o.texture, out.texture)
    with pytest.raises(ValueError, match="opencv_threads"):
        texture_pass(seq, traj, TRUTH_GEO, stereo, painter, opencv_threads=0)
    for o in (out, seq_out):  # frame wall times add up to the loop; stage times are positive
        tm = o.timings
        assert 0 < tm["wall_s"] <= tm["total_s"] and tm["cpu_s"] > 0
        assert all(f.wall_s > 0 and f.read_s > 0 and f.cloud_s > 0 for f in o.frames)


class _ComputeOnly:
    """A stereo component seen through compute() alone: the pass cannot split it in stages."""

    name = "compute-only"

    def __init__(self, stereo):
        self._stereo = stereo

    def compute(self, left, right, rig):
        return self._stereo.compute(left, right, rig)


def test_staged_and_compute_only_stereo_give_the_same_result(street):
    from pfslam.components import StagedStereoMatcher

    seq, traj, out, _, _ = street
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    assert isinstance(stereo, StagedStereoMatcher) and not isinstance(_ComputeOnly(stereo), StagedStereoMatcher)
    # the stages chained equal compute(), with fresh images (compute() reuses its own)
    rig = seq.calibration.stereo
    left = cv2.imread(str(seq.stereo.left[2]), cv2.IMREAD_UNCHANGED)
    right = cv2.imread(str(seq.stereo.right[2]), cv2.IMREAD_UNCHANGED)
    a = stereo.compute(left, right, rig)
    frame = stereo.stage_prepare(left, right, rig)
    b = stereo.stage_finish(stereo.stage_match(frame))
    assert frame.match_s > 0 and frame.left is not stereo._work_images["left-rect"]
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.colors, b.colors)
    np.testing.assert_array_equal(a.disparity, b.disparity)
    # given the camera's world pose, the points come out in the world frame (what the pass asks
    # of sgbm), equal to the camera-frame points transformed
    from pfslam.texturing import _world_from_rectified

    pose = np.array([3.0, -1.0, 0.4])
    R, t = _world_from_rectified(pose, rig, None)
    w = stereo.stage_finish(stereo.stage_match(stereo.stage_prepare(left, right, rig)), world_from_camera=(R, t))
    assert w.in_world and not b.in_world
    np.testing.assert_allclose(w.points, b.points @ (R @ b.camera_from_rectified).T + t, atol=1e-9)
    np.testing.assert_array_equal(w.colors, b.colors)
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0), rng=np.random.default_rng(0))
    plain = texture_pass(seq, traj, TRUTH_GEO, _ComputeOnly(stereo), painter, voxel_size=0.2)
    np.testing.assert_array_equal(plain.texture, out.texture)
    np.testing.assert_array_equal(plain.cloud_points, out.cloud_points)
    np.testing.assert_array_equal(plain.cloud_colors, out.cloud_colors)


def test_every_and_cloud_range(street):
    seq, traj, out, _, _ = street
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0), rng=np.random.default_rng(0))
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
    img = cv2.imread(str(tmp_path / "texture.png"))[:, :, ::-1]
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
    meta = json.loads((tmp_path / "texture.json").read_text())
    assert len(meta["frames"]) == 6 and meta["metrics"]["texture_geometry"]["resolution"] == 0.1

    from pfslam.o3d import open3d

    pc = open3d().io.read_point_cloud(str(tmp_path / "cloud.ply"))
    assert len(pc.points) == out.cloud_points.shape[0]
    assert pc.has_colors()
    np.testing.assert_allclose(np.asarray(pc.points), out.cloud_points, atol=1e-6)
    np.testing.assert_allclose(np.asarray(pc.colors) * 255.0, out.cloud_colors, atol=0.51)
    assert (tmp_path / "cloud.ply").read_bytes()[:64].find(b"binary_little_endian") > 0
    top = cv2.imread(str(tmp_path / "cloud_topdown.png"))
    assert top is not None and top.shape[0] > 10 and top.shape[1] > 10 and top.max() > 0


def test_no_frame_inside_the_trajectory(street, tmp_path):
    seq, traj, _, _, _ = street
    later = Trajectory(t=traj.t + 10**12, poses=traj.poses)
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(), rng=np.random.default_rng(0))
    out = texture_pass(seq, later, TRUTH_GEO, stereo, painter)
    assert out.metrics["frames"] == 0 and out.metrics["frames_skipped_outside_trajectory"] == 7
    assert out.count.sum() == 0 and out.cloud_points.shape == (0, 3)
    m = write_texture_outputs(tmp_path, out, None, later)
    assert m["points"] == 0 and (tmp_path / "cloud.ply").read_bytes().startswith(b"ply\n")


def test_missing_image_names_the_file(tmp_path):
    seq, traj = street_sequence(tmp_path, n_frames=2, extra_outside=False)
    seq.stereo.left[1].unlink()
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(), rng=np.random.default_rng(0))
    for pipeline in (True, False):
        with pytest.raises(DataError, match=str(seq.stereo.left[1].name)):
            texture_pass(seq, traj, TRUTH_GEO, stereo, painter, pipeline=pipeline)


def test_a_stage_error_names_the_frame(tmp_path):
    seq, traj = street_sequence(tmp_path, n_frames=3, extra_outside=False)

    class Failing(SgbmStereo):
        def stage_finish(self, frame):
            raise DataError(None, "no usable disparity")

    stereo = Failing(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(), rng=np.random.default_rng(0))
    with pytest.raises(DataError, match=f"{seq.stereo.left[0].name}.*no usable disparity"):
        texture_pass(seq, traj, TRUTH_GEO, stereo, painter)


# --------------------------------------------------------------------------- building blocks


def _voxel_means(pts: np.ndarray, cols: np.ndarray, v: float):
    k = np.floor(pts / v).astype(np.int64)
    u, inv = np.unique(k, axis=0, return_inverse=True)
    inv = inv.ravel()
    n = np.bincount(inv)[:, None]
    mp = np.stack([np.bincount(inv, weights=pts[:, j]) for j in range(3)], 1) / n
    mc = np.stack([np.bincount(inv, weights=cols[:, j]) for j in range(3)], 1) / n
    order = np.lexsort(u.T[::-1])
    return u[order], mp[order], np.rint(mc[order])


@pytest.mark.parametrize("max_voxels", [4_000_000, None])
def test_voxel_cloud_equals_downsampling_everything_at_once(max_voxels):
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 8, (60000, 3))
    pts[:20000] = np.round(pts[:20000], 1) + 0.05  # many points per voxel
    cols = rng.integers(0, 256, (60000, 3)).astype(np.uint8)
    vc = VoxelCloud(0.25, capacity=1024, max_voxels=max_voxels)  # the index is rebuilt several times
    rows = vc.pool.shape[0]
    for part in np.array_split(np.arange(60000), 9):
        vc.add(pts[part], cols[part])
    p, c = vc.arrays()
    u, mp, mc = _voxel_means(pts, cols, 0.25)
    assert len(vc) == p.shape[0] == u.shape[0] and vc.capacity >= 2 * len(vc)
    # reserved for max_voxels at once; without a bound the pool doubles (its rows are copied)
    assert (vc.pool.shape[0] == rows) if max_voxels else (vc.pool.shape[0] > rows >= 1024)
    order = np.lexsort(np.floor(p / 0.25).astype(np.int64).T[::-1])
    np.testing.assert_allclose(p[order], mp, atol=1e-9)
    np.testing.assert_array_equal(c[order], mc)
    assert vc.points_added == 60000 and vc.dropped == 0


def test_voxel_cloud_resumes_when_its_per_call_voxels_fill(monkeypatch):
    """More distinct voxels in one add() than its per-call sums hold: still every point, once."""
    import pfslam.texturing as texturing

    monkeypatch.setattr(texturing, "LOCAL_VOXELS", 64)
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 5, (5000, 3))
    pts[::7] = 1e7  # beyond the key range: dropped, counted once
    cols = rng.integers(0, 256, (5000, 3)).astype(np.uint8)
    vc = VoxelCloud(0.5, capacity=1024)
    vc.add(pts, cols)
    ok = pts[:, 0] < 1e6
    p, c = vc.arrays()
    u, mp, mc = _voxel_means(pts[ok], cols[ok], 0.5)
    order = np.lexsort(np.floor(p / 0.5).astype(np.int64).T[::-1])
    assert p.shape[0] == u.shape[0] > 64 and vc.dropped == int((~ok).sum())
    np.testing.assert_allclose(p[order], mp, atol=1e-9)
    np.testing.assert_array_equal(c[order], mc)


def test_voxel_cloud_coarsens_to_stay_bounded():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-20, 20, (40000, 3))
    cols = rng.integers(0, 256, (40000, 3)).astype(np.uint8)
    vc = VoxelCloud(0.25, max_voxels=3000)
    for part in np.array_split(np.arange(40000), 8):
        vc.add(pts[part], cols[part])
        assert len(vc) <= 3000
    assert vc.coarsened >= 1 and vc.voxel_size == 0.25 * 2 ** vc.coarsened
    assert vc.capacity <= 8192  # the table shrank with the cloud
    p, c = vc.arrays()
    u, mp, mc = _voxel_means(pts, cols, vc.voxel_size)  # = downsampling everything at the final size
    order = np.lexsort(np.floor(p / vc.voxel_size).astype(np.int64).T[::-1])
    assert p.shape[0] == u.shape[0]
    np.testing.assert_allclose(p[order], mp, atol=1e-9)
    np.testing.assert_array_equal(c[order], mc)


def test_voxel_cloud_keep_mask_and_out_of_range():
    vc = VoxelCloud(0.1)
    pts = np.array([[0.0, 0.0, 0.0], [1e6, 0.0, 0.0], [0.01, 0.02, 0.03], [5.0, 5.0, 5.0]])
    cols = np.array([[10, 10, 10], [0, 0, 0], [20, 30, 40], [1, 2, 3]], np.uint8)
    vc.add(pts, cols, keep=np.array([True, True, True, False]))
    p, c = vc.arrays()
    assert vc.dropped == 1 and p.shape == (1, 3)
    np.testing.assert_allclose(p[0], [0.005, 0.01, 0.015])
    assert tuple(c[0]) == (15, 20, 25)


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
    painter = plugins.registry.build("texture", {"name": "ground-painter"})
    out = texture_pass(seq, seq.reference, seq.truth.texture_geometry, stereo, painter)
    m = out.metrics
    print(f"sim tiny ({'raw' if raw else 'rectified'} views): colour MAE {m['color_mae']:.1f} over "
          f"{m['compared_cells']} cells, valid disparity {100 * m['valid_fraction_mean']:.1f}%")
    assert m["compared_cells"] > 5000
    # 13.2 / 13.3 measured; painting with the pose shifted 0.4 m (or turned 0.6 degrees) gives 15+
    assert m["color_mae"] < 14.5
