"""Ray casting for the simulator: the world as an Open3D ``RaycastingScene`` (CPU), the lidar, and
the stereo cameras rendered through a calibration's projection model.

Cameras: for every pixel ``(u, v)`` of a camera, the ray is ``(x_n, y_n, 1)`` in that camera's
frame, where ``(x_n, y_n)`` are the undistorted normalized coordinates of the pixel under the
camera's ``K`` and ``D`` (exact when ``D`` is zero). The left camera sits at ``vehicle_from_left``;
the right one is placed from the rectification: ``p_raw_left = R1^T (R2 p_raw_right + (B, 0, 0))``
with ``B = -P_right[0, 3] / P_right[0, 0]``. For rectified views (``R = I``, ``D = 0``,
``K = P[:3, :3]``) this is exactly the rectified pair of the ``P`` matrices; for the raw KAIST
YAMLs it renders the distorted, unrectified images a real camera pair would record. Because
the rays have unit ``z`` in their camera's frame, the hit parameter ``t`` is the depth ``Z``.
"""

from __future__ import annotations

import numpy as np

from pfslam.o3d import open3d
from pfslam.plugins.datasets.sim import paint
from pfslam.plugins.datasets.sim.world import World
from pfslam.types import CameraModel, StereoRig, rot_z


class Scene:
    """The world's triangle mesh in a ``RaycastingScene`` plus what the shading kernels need."""

    def __init__(self, world: World, threads: int = 0):
        o3d = open3d()
        self.world = world
        verts, tris, self.tri_kind, self.tri_obj = world.mesh()
        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
        self.threads = int(threads)
        self.n_triangles = int(tris.shape[0])

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(t_hit (N,) float32, primitive (N,) uint32)``; ``t_hit`` is ``inf`` for no hit and in
        units of the (not necessarily unit) directions."""
        n = dirs.shape[0]
        rays = np.empty((n, 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = dirs
        out = self.scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=self.threads)
        t = out["t_hit"].numpy()
        prim = out["primitive_ids"].numpy()
        return t, prim

    def shade(self, origin: np.ndarray, dirs: np.ndarray, t_hit: np.ndarray, prim: np.ndarray,
              pix_angle: np.ndarray) -> np.ndarray:
        """(N, 3) float32 RGB in 0..1 of the rays cast from ``origin``."""
        w = self.world
        out = np.empty((dirs.shape[0], 3), dtype=np.float32)
        prim = np.where(np.isfinite(t_hit), prim, 0).astype(np.int64)
        paint.shade_rays(float(origin[0]), float(origin[1]), float(origin[2]),
                             np.ascontiguousarray(dirs, dtype=np.float32), t_hit, prim,
                             pix_angle, self.tri_kind, self.tri_obj, w.obj_class, w.obj_rgb,
                             w.obj_rgb2, w.obj_par, w.xs, w.ys, w.block_mat, np.int64(w.seed), out)
        return out


# --------------------------------------------------------------------------- lidar


def lidar_ranges(scene: Scene, poses: np.ndarray, vehicle_from_lidar, angles: np.ndarray,
                 batch: int = 2000) -> np.ndarray:
    """True ranges (M, B) float32 of beams ``angles`` from vehicle ``poses`` (M, 3); ``inf`` for
    no hit. Beams are cast in 3D through the full extrinsic (the vehicle is level, z = 0)."""
    R_vl = np.asarray(vehicle_from_lidar.R, dtype=np.float64)
    T_vl = np.asarray(vehicle_from_lidar.T, dtype=np.float64)
    d_l = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    d_v = d_l @ R_vl.T  # (B, 3) in the vehicle frame
    nb = d_v.shape[0]
    out = np.empty((poses.shape[0], nb), dtype=np.float32)
    for a in range(0, poses.shape[0], batch):
        p = poses[a:a + batch]
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        # world directions: Rz(yaw) @ d_v
        dx = c[:, None] * d_v[None, :, 0] - s[:, None] * d_v[None, :, 1]
        dy = s[:, None] * d_v[None, :, 0] + c[:, None] * d_v[None, :, 1]
        dz = np.broadcast_to(d_v[None, :, 2], dx.shape)
        ox = p[:, 0] + c * T_vl[0] - s * T_vl[1]
        oy = p[:, 1] + s * T_vl[0] + c * T_vl[1]
        oz = np.full(p.shape[0], T_vl[2])
        origins = np.repeat(np.stack([ox, oy, oz], axis=1), nb, axis=0)
        dirs = np.stack([dx, dy, dz], axis=-1).reshape(-1, 3)
        t, _ = scene.cast(origins, dirs)
        out[a:a + batch] = t.reshape(-1, nb)
    return out


# --------------------------------------------------------------------------- cameras


def pixel_rays(cam: CameraModel) -> np.ndarray:
    """(H*W, 3) rays ``(x_n, y_n, 1)`` of every pixel centre (row-major), undistorted."""
    import cv2

    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    K = np.asarray(cam.K, dtype=np.float64)
    D = np.asarray(cam.D, dtype=np.float64).ravel()
    if not np.any(D):
        Ki = np.linalg.inv(K)
        uv1 = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
        n = np.einsum("ij,kj->ik", uv1, Ki)
        n /= n[:, 2:3]
    else:
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
            und = cv2.undistortPointsIter(pts, K, D, None, None, crit)
        else:  # OpenCV 5: the criteria moved into undistortPoints
            und = cv2.undistortPoints(pts, K, D, None, None, None, crit)
        und = und.reshape(-1, 2)
        n = np.concatenate([und, np.ones((und.shape[0], 1))], axis=1)
    return n


class StereoRenderer:
    """Renders the stereo pair of ``rig`` (the calibration that will be written) from a pose."""

    def __init__(self, scene: Scene, rig: StereoRig):
        self.scene = scene
        self.rig = rig
        self.height, self.width = rig.left.height, rig.left.width
        R1 = np.asarray(rig.left.R, dtype=np.float64)
        R2 = np.asarray(rig.right.R, dtype=np.float64)
        self.baseline = float(-rig.right.P[0, 3] / rig.right.P[0, 0])
        self.R_vl = np.asarray(rig.vehicle_from_left.R, dtype=np.float64)
        self.T_vl = np.asarray(rig.vehicle_from_left.T, dtype=np.float64)
        self.R_lr = R1.T @ R2  # right camera orientation in the left camera frame
        self.c_r = R1.T @ np.array([self.baseline, 0.0, 0.0])  # right centre in the left frame
        self.rays_l = pixel_rays(rig.left)
        self.rays_r = pixel_rays(rig.right)
        self.pix_l = self._pix_angle(self.rays_l, rig.left)
        self.pix_r = self._pix_angle(self.rays_r, rig.right)

    @staticmethod
    def _pix_angle(rays: np.ndarray, cam: CameraModel) -> np.ndarray:
        f = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
        return (1.0 / (f * (rays[:, 0] ** 2 + rays[:, 1] ** 2 + 1.0))).astype(np.float64)

    def camera_poses(self, pose: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """World ``(R, origin)`` of the left and right cameras for a vehicle pose (x, y, yaw)."""
        R_wv = rot_z(float(pose[2]))
        p = np.array([pose[0], pose[1], 0.0])
        R_wl = R_wv @ self.R_vl
        o_l = p + R_wv @ self.T_vl
        R_wr = R_wl @ self.R_lr
        o_r = o_l + R_wl @ self.c_r
        return (R_wl, o_l), (R_wr, o_r)

    def _cast(self, R: np.ndarray, o: np.ndarray, rays: np.ndarray):
        dirs = np.einsum("ij,kj->ik", rays, R).astype(np.float32)  # rays @ R.T (faster for tall arrays)
        origins = np.broadcast_to(o.astype(np.float32), dirs.shape)
        t, prim = self.scene.cast(origins, dirs)
        return dirs, t, prim

    def depth(self, pose: np.ndarray, which: str = "left") -> np.ndarray:
        """(H, W) float32 depth Z in the camera's frame (inf where the ray hits nothing)."""
        (R_l, o_l), (R_r, o_r) = self.camera_poses(pose)
        if which == "left":
            _, t, _ = self._cast(R_l, o_l, self.rays_l)
        else:
            _, t, _ = self._cast(R_r, o_r, self.rays_r)
        return t.reshape(self.height, self.width)

    def render_rgb(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free (H, W, 3) float32 RGB (0..1) left and right views."""
        out = []
        for (R, o), rays, pix in zip(self.camera_poses(pose), (self.rays_l, self.rays_r),
                                     (self.pix_l, self.pix_r)):
            dirs, t, prim = self._cast(R, o, rays)
            rgb = self.scene.shade(o, dirs, t, prim, pix)
            out.append(rgb.reshape(self.height, self.width, 3))
        return out[0], out[1]

    def render_bayer(self, pose: np.ndarray, frame_seed: int, noise_dn: float) -> tuple[np.ndarray, np.ndarray]:
        """The stored form: two (H, W) uint8 Bayer-BG mosaics with sensor noise."""
        left, right = self.render_rgb(pose)
        bl = paint.bayer_bg(left, np.int64(2 * frame_seed), float(noise_dn))
        br = paint.bayer_bg(right, np.int64(2 * frame_seed + 1), float(noise_dn))
        return bl, br
