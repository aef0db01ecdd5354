"""Tile-by-tile ray casting and distances (plugins/surface/tiles.py) give what one scene over the
whole mesh gives; the chunked PLY writer writes what Open3D reads back."""

from __future__ import annotations

import numpy as np

from pfslam.o3d import open3d
from pfslam.plugins.surface.ply import vertex_normals
from pfslam.plugins.surface.tiles import distances_within
from pfslam.plugins.surface.view import mesh_view
from pfslam.results import write_mesh


def _street(n: int = 60, seed: int = 0):
    """A bumpy ground 30 m x 30 m (2 n^2 triangles) with two walls and a floating box: many
    triangles, occlusions and slopes, random colours."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(0, 30, n + 1), np.linspace(0, 30, n + 1))
    z = 0.3 * np.sin(xs / 3.0) * np.cos(ys / 4.0) + rng.normal(0, 0.02, xs.shape)
    v = [np.stack([xs.ravel(), ys.ravel(), z.ravel()], 1)]
    idx = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    t = [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    base = xs.size
    for x0, y0, x1, y1, h, z0 in ((5, 10, 25, 10.5, 6, 0), (12, 20, 12.5, 28, 4, 0), (18, 3, 21, 6, 2, 3)):
        corners = np.array([[x, y, zz] for zz in (z0, z0 + h) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))])
        faces = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4],
                          [3, 4, 7], [4, 5, 6], [4, 6, 7], [0, 2, 1], [0, 3, 2]])
        v.append(corners)
        t.append(faces + base)
        base += 8
    v = np.concatenate(v).astype(np.float32)
    tri = np.concatenate(t).astype(np.int32)
    col = rng.integers(0, 256, (v.shape[0], 3), dtype=np.uint8)
    return v, tri, col


def test_tiled_view_equals_the_whole_scene_view():
    v, tri, col = _street()
    whole = mesh_view(v, tri, col, width=300, tile=10 ** 6, max_triangles=None)  # one scene over all
    tiled = mesh_view(v, tri, col, width=300, tile=32, max_triangles=500)  # 32 px tiles, split when dense
    assert whole.shape == tiled.shape
    assert np.any(np.all(whole != whole[0, 0], axis=2))  # the mesh is in the picture
    assert np.array_equal(whole, tiled)


def test_tiled_distances_equal_the_whole_scene_within_the_bound():
    v, tri, col = _street()
    rng = np.random.default_rng(3)
    pts = np.stack([rng.uniform(-2, 32, 20000), rng.uniform(-2, 32, 20000), rng.uniform(-0.6, 6.5, 20000)], 1)
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(tri.astype(np.uint32)))
    ref = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    got = distances_within(pts, v, tri, 0.2, tile=3.0, max_triangles=300)
    near = ref <= 0.2
    assert 0.05 < near.mean() < 0.95
    assert np.array_equal(got <= 0.2, near)
    assert np.array_equal(got[near], ref[near])
    far = ~near
    assert np.all(got[far] >= ref[far] - 1e-5)  # farther: from fewer triangles (float32 rounding aside)


def test_mesh_ply_reads_back_with_open3d(tmp_path):
    v, tri, col = _street(n=8)
    write_mesh(tmp_path / "mesh.ply", v, tri, col)
    m = open3d().io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert np.array_equal(np.asarray(m.vertices), v.astype(np.float64))
    assert np.array_equal(np.asarray(m.triangles), tri)
    assert np.array_equal(np.rint(np.asarray(m.vertex_colors) * 255).astype(np.uint8), col)
    ref = open3d().geometry.TriangleMesh(m.vertices, m.triangles)
    ref.compute_vertex_normals()
    assert np.allclose(np.asarray(m.vertex_normals), np.asarray(ref.vertex_normals), atol=1e-6)
    assert np.allclose(vertex_normals(v, tri), np.asarray(ref.vertex_normals), atol=1e-6)


def test_erased_blocks_wait_on_disk_and_the_result_frees_them():
    """The meshes of erased blocks go to a temporary directory during the drive (the memory does
    not grow with the distance) and come back in order; result() removes the directory and hands
    over float32 / int32 arrays."""
    from pathlib import Path

    from tests.plugins.test_surface import INTR, H, W, _camera, _ground_points
    from pfslam.plugins.surface.tsdf import TsdfSurface

    surf = TsdfSurface(TsdfSurface.Params(max_blocks=150, keep_radius=6.0), rng=np.random.default_rng(0))
    surf.begin()
    for x in np.arange(0.0, 40.0, 2.0):
        T = _camera(float(x))
        p, c = _ground_points(T)
        surf.add_frame(p, c, T, INTR, (W, H))
    spill = Path(surf._spill.name)
    parts = sorted(spill.glob("*.v.npy"))
    assert len(parts) == surf.trims >= 5
    first = np.load(parts[0])
    mesh = surf.result()
    assert not spill.exists() and surf._done == [] and surf.frames == 0  # an empty surface again
    assert mesh.vertices.dtype == np.float32 and mesh.triangles.dtype == np.int32
    assert np.array_equal(mesh.vertices[:first.shape[0]], first)  # the first part comes first
    assert mesh.triangles.min() == 0 and mesh.triangles.max() == mesh.vertices.shape[0] - 1
    assert mesh.stats["grid_trims"] == len(parts)
