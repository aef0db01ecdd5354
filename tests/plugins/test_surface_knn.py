"""The cloud cleaning's neighbour searches (k-d tree, sorted grid, coarse cells): exact nearest
neighbours, the grid's cleaning the same as the tree's, and both the same as Open3D's."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from pfslam.plugins.surface.clean import clean_cloud
from pfslam.plugins.surface.knn import MAX_CELL_POINTS, build_tree, clean_kernel, query_knn
from pfslam.plugins.surface.lattice import build_coarse, build_grid, coarse_query, grid_query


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


def _voxel_cloud(pts: np.ndarray, voxel: float) -> np.ndarray:
    """The mean of the points of each occupied voxel, as the texture pass's cloud is."""
    keys, inv = np.unique(np.floor(pts / voxel).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    sums = np.stack([np.bincount(inv, pts[:, a], len(keys)) for a in range(3)], 1)
    return sums / np.bincount(inv, minlength=len(keys))[:, None]


def _scattered(rng: np.random.Generator) -> np.ndarray:
    """No lattice: a noisy ground and facade, a dense cluster, points 2-40 m from the rest and
    one 1 km away (whose neighbours the grid's coarse cells do not reach: the tree finds them)."""
    ground = np.stack([rng.uniform(0, 15, 4000), rng.uniform(-4, 4, 4000), rng.normal(0, 0.05, 4000)], 1)
    facade = np.stack([rng.uniform(0, 15, 2000), rng.normal(4.0, 0.03, 2000), rng.uniform(0, 6, 2000)], 1)
    cluster = rng.normal([5.0, 0.0, 1.0], 0.02, (40, 3))
    stray = np.concatenate([rng.uniform([-20, -20, 2], [35, 20, 30], (60, 3)), [[1000.0, 0.0, 0.0]]])
    return np.concatenate([ground, facade, cluster, stray])


def _brute(pts, q, k, max_d2=np.inf):
    d2 = np.sort(np.sum((pts - q) ** 2, axis=1))
    return d2[d2 < max_d2][:k]


def test_grid_and_coarse_queries_match_brute_force():
    rng = np.random.default_rng(1)
    pts = _scattered(rng)[:-1]
    spts, order, start, keys, dims, base, eps = build_grid(pts, 0.3)
    assert len(keys) > 0 and np.array_equal(spts, pts[order])
    assert np.array_equal(np.sort(order), np.arange(len(pts)))
    ckeys, cstart, cells, cdims = build_coarse(keys, dims, 8)
    assert np.array_equal(np.sort(cells), np.arange(len(keys)))
    d2, idx = np.empty(16), np.empty(16, np.int64)
    queries = np.concatenate([pts[rng.integers(0, len(pts), 200)],
                              rng.uniform([-25, -25, -5], [40, 25, 35], (100, 3))])
    for q in queries:
        true = _brute(pts, q, 16)
        n = grid_query(spts, start, keys, dims, base, 0.3, eps, q, 16, np.inf, d2, idx)
        assert n == 16
        np.testing.assert_array_equal(d2[:n], true)
        np.testing.assert_array_equal(np.sum((spts[idx[:n]] - q) ** 2, axis=1), d2[:n])
        within = _brute(pts, q, 16, 0.5 ** 2)
        n = grid_query(spts, start, keys, dims, base, 0.3, eps, q, 16, 0.5 ** 2, d2, idx)
        np.testing.assert_array_equal(d2[:n], within)
        n = coarse_query(spts, start, keys, dims, base, 0.3, eps, ckeys, cstart, cells, cdims, 8, q, 16, 30,
                         d2, idx)
        assert n == 16
        np.testing.assert_array_equal(d2[:n], true)
    # a query far from every coarse cell's reach is left to the caller
    assert coarse_query(spts, start, keys, dims, base, 0.3, eps, ckeys, cstart, cells, cdims, 8,
                        np.array([500.0, 0.0, 0.0]), 16, 3, d2, idx) == -1


def _clouds():
    rng = np.random.default_rng(7)
    street = _street(rng)
    scattered = _scattered(rng)
    dense = np.concatenate([scattered, rng.normal([7.0, 0.2, 0.2], 0.01, (MAX_CELL_POINTS + 1, 3))])
    return {
        "voxel cloud": (_voxel_cloud(street + rng.normal(0, 0.02, street.shape), 0.2), 0.2),
        "voxel cloud, 0.5 m": (_voxel_cloud(scattered, 0.5), 0.5),
        "scattered": (scattered, 0.2),
        "scattered, cells of 0.05": (scattered, 0.025),
        "a cell over the limit (tree)": (dense, 0.2),
        "span too large for the grid (tree)": (np.concatenate([scattered, [[3e18, -3e18, 3e18]]]), 0.2),
    }


@pytest.mark.parametrize("name", list(_clouds()))
@pytest.mark.parametrize("outliers", [True, False])
def test_grid_cleaning_is_the_tree_cleaning(name, outliers):
    """The grid (cells of two voxels) keeps the points the tree keeps and gives the same normals:
    on voxel clouds, on clouds not on any lattice (stray points found through the coarse cells
    or the tree), and where the grid gives way to the tree."""
    pts, voxel = _clouds()[name]
    keep_t, normals_t = clean_kernel(pts, outliers, 16, 2.0, 3 * voxel, 16, 0.0)
    keep_g, normals_g = clean_kernel(pts, outliers, 16, 2.0, 3 * voxel, 16, 2 * voxel)
    np.testing.assert_array_equal(keep_g, keep_t)
    assert len(keep_t) < len(pts) if outliers else len(keep_t) == len(pts)
    np.testing.assert_allclose(normals_g, normals_t, rtol=0, atol=1e-12)


_DETERMINISM = """
import hashlib, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_surface_knn import _clouds
from pfslam.plugins.surface.clean import clean_cloud
h = hashlib.sha256()
for pts, voxel in _clouds().values():
    for a in clean_cloud(pts, np.zeros(pts.shape, np.uint8), voxel_size=voxel):
        h.update(np.ascontiguousarray(a).tobytes())
print(h.hexdigest())
"""


def test_cleaning_is_the_same_on_one_and_two_threads():
    script = _DETERMINISM.format(tests=os.path.dirname(os.path.abspath(__file__)))
    out = []
    for threads in ("1", "2"):
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                             timeout=600)
        assert res.returncode == 0, res.stderr
        out.append(res.stdout.strip())
    assert len(out[0]) == 64 and out[0] == out[1]
