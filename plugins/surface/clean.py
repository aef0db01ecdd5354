"""Cleaning of the texture pass's coloured cloud: statistical outlier removal and normals (Open3D)."""

from __future__ import annotations

import numpy as np

from pfslam.o3d import open3d


def clean_cloud(points: np.ndarray, colors: np.ndarray, *, voxel_size: float, outliers: bool = True,
                neighbours: int = 16, std_ratio: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(points, colors, normals)``: the points whose mean distance to their ``neighbours``
    nearest points is within ``std_ratio`` standard deviations of the cloud's mean (Open3D's
    statistical outlier removal; all points when ``outliers`` is false), with unit normals from
    the covariance of their neighbours within 3 voxels (at most 16), turned to point up (z > 0) --
    a single stereo camera sees a surface from above or from the street, so an upward normal
    faces the camera for the ground and flips at most a facade's sign.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    cols = np.ascontiguousarray(colors, dtype=np.uint8)
    if pts.shape[0] < max(neighbours, 3) + 1:
        return pts, cols, np.zeros_like(pts)
    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if outliers:
        _, keep = pc.remove_statistical_outlier(nb_neighbors=int(neighbours), std_ratio=float(std_ratio))
        keep = np.asarray(keep, dtype=np.int64)
        pts, cols = pts[keep], cols[keep]
        pc = pc.select_by_index(keep)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * float(voxel_size), max_nn=16))
    normals = np.asarray(pc.normals, dtype=np.float64).copy()
    normals[normals[:, 2] < 0.0] *= -1.0
    return pts, cols, normals
