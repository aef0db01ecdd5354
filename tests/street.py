"""A rendered street scene for the texture pass's tests: a stereo rig, frames along a gentle curve
(Bayer-encoded, written in the KAIST layout), the true ground texture, and the pass on them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pfslam.plugins.texture import GroundPainter, SgbmStereo
from pfslam.texturing import texture_pass
from pfslam.types import (
    Calibration,
    CameraModel,
    Extrinsic,
    GridGeometry,
    GroundTruth,
    LidarModel,
    LidarStream,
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
    """``(sequence, trajectory, outputs of the pass, its progress calls, data directory)``: six
    frames (and one before the trajectory) through the default pipelined pass."""
    root = tmp_path_factory.mktemp("street")
    seq, traj = street_sequence(root)
    # the painter paints to 20 m: beyond the range cap of this rig's disparity precision (13 m)
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0, resolution=None), rng=np.random.default_rng(0))
    calls = []
    out = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2,
                       progress=lambda i, n: calls.append((i, n)))
    return seq, traj, out, calls, root

