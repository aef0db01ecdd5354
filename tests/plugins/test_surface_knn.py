"""The k-d tree of the cloud cleaning: exact nearest neighbours, and the same cleaning as Open3D's."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.plugins.surface.clean import clean_cloud
from pfslam.plugins.surface.knn import build_tree, query_knn


def _street(rng: np.random.Generator) -> np.ndarray:
    """A ground plane, a facade, a pole of points on one line, repeated points and stray ones."""
    ground = np.stack([rng.uniform(0, 20, 6000), rng.uniform(-5, 5, 6000), rng.normal(0, 0.01, 6000)], 1)
    facade = np.stack([rng.uniform(0, 20, 3000), np.full(3000, 5.0), rng.uniform(0, 8, 3000)], 1)
    pole = np.stack([np.full(200, 3.0), np.full(200, -2.0), np.linspace(0, 4, 200)], 1)
    copies = np.repeat([[10.0, 0.0, 0.0]], 20, axis=0)
    stray = rng.uniform([-10, -10, 3], [30, 10, 15], (150, 3))
    return np.concatenate([ground, facade, pole, copies, stray])


def test_knn_matches_brute_force():
    rng = np.random.default_rng(0)
    pts = _street(rng)
    perm, nodes, split = build_tree(pts)
    d2, idx = np.empty(16), np.empty(16, np.int64)
    for q in np.concatenate([pts[rng.integers(0, len(pts), 300)], rng.uniform(-15, 35, (100, 3))]):
        true = np.sort(np.sum((pts - q) ** 2, axis=1))
        n = query_knn(pts, perm, nodes, split, q, 16, np.inf, d2, idx)
        assert n == 16
        np.testing.assert_allclose(d2[:n], true[:16], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.sum((pts[idx[:n]] - q) ** 2, axis=1), d2[:n], rtol=1e-12)
        n = query_knn(pts, perm, nodes, split, q, 16, 0.3 ** 2, d2, idx)  # within a radius
        within = true[true < 0.09][:16]
        assert n == within.shape[0]
        np.testing.assert_allclose(d2[:n], within, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("voxel, std_ratio, removed", [(0.1, 2.0, (1, 200)), (1.0, 0.02, (1000, 2000))])
def test_clean_cloud_keeps_and_orients_as_open3d(voxel, std_ratio, removed):
    """The numba cleaning keeps the points Open3D's remove_statistical_outlier keeps and gives
    the normals of its estimate_normals (up to the sign, which both turn up). The second case
    (a 3 m normal radius, a tenth of the points removed) has kept points whose 16 nearest all lie
    within the radius and include removed ones: they are queried again for more."""
    from pfslam.o3d import open3d

    o3d = open3d()
    pts = _street(np.random.default_rng(4))
    cols = np.zeros(pts.shape, np.uint8)
    p, c, n = clean_cloud(pts, cols, voxel_size=voxel, std_ratio=std_ratio)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    _, keep = pc.remove_statistical_outlier(nb_neighbors=16, std_ratio=std_ratio)
    assert removed[0] <= pts.shape[0] - len(keep) <= removed[1]
    np.testing.assert_array_equal(p, pts[np.asarray(keep)])
    ref = pc.select_by_index(keep)
    ref.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * voxel, max_nn=16))
    ref_n = np.asarray(ref.normals)
    assert np.all(n[:, 2] >= 0.0) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # on the pole every direction across it is a normal (Open3D's falls back to (0, 0, 1) or
    # (1, 0, 0) there); elsewhere the two agree
    pole = (p[:, 0] == 3.0) & (p[:, 1] == -2.0)
    high = pole & (p[:, 2] > 0.5)  # no ground point among their neighbours
    assert high.sum() > 150 and np.all(np.abs(n[high, 2]) < 1e-9)
    dot = np.abs(np.sum(n[~pole] * ref_n[~pole], axis=1))
    assert np.percentile(dot, 1) > 1 - 1e-6 and np.mean(dot > 1 - 1e-6) > 0.995
