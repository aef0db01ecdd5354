"""Cleaning of the texture pass's coloured cloud: statistical outlier removal and normals
(:func:`pfslam.plugins.surface.knn.clean_kernel`: the points and normals Open3D's
``remove_statistical_outlier`` and ``estimate_normals`` give; the neighbours from a grid of
two-voxel cells, whose cells hold at most 8 points of a voxel cloud, or from a k-d tree)."""

from __future__ import annotations

import numpy as np

from pfslam.plugins.surface.knn import clean_kernel


def clean_cloud(points: np.ndarray, colors: np.ndarray, *, voxel_size: float, outliers: bool = True,
                neighbours: int = 16, std_ratio: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(points, colors, normals)``: the points whose mean distance to their ``neighbours``
    nearest points is within ``std_ratio`` standard deviations of the cloud's mean (statistical
    outlier removal; all points when ``outliers`` is false), with unit normals from the
    covariance of their neighbours within 3 voxels (at most 16), turned to point up (z > 0) --
    a single stereo camera sees a surface from above or from the street, so an upward normal
    faces the camera for the ground and flips at most a facade's sign.

    Any cloud is cleaned exactly; the neighbour search is fastest on a voxel cloud of
    ``voxel_size`` (at most 8 points per two-voxel cell), and goes to a k-d tree when a cell
    holds more than :data:`pfslam.plugins.surface.knn.MAX_CELL_POINTS`.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    cols = np.ascontiguousarray(colors, dtype=np.uint8)
    if pts.shape[0] < max(neighbours, 3) + 1:
        return pts, cols, np.zeros_like(pts)
    keep, normals = clean_kernel(pts, bool(outliers), int(neighbours), float(std_ratio),
                                 3.0 * float(voxel_size), 16, 2.0 * float(voxel_size))
    if keep.shape[0] < pts.shape[0]:
        pts, cols = pts[keep], cols[keep]
    return pts, cols, normals
