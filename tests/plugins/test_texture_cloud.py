"""The texture pass's voxel cloud (pfslam.plugins.texture.cloud): the numba kernels against a numpy
reference of voxel downsampling."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.plugins.texture.cloud import VoxelCloud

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
    import pfslam.plugins.texture.cloud as cloud

    monkeypatch.setattr(cloud, "LOCAL_VOXELS", 64)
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


