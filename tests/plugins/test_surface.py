"""The surface role: TSDF fusion of stereo points into a mesh, the CPU mesh view, the cloud's
cleaning, the stereo masks and the scores against a true world."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.components import PROTOCOLS, SurfaceMesh
from pfslam.evaluation import sky_fraction, surface_metrics
from pfslam.plugins.surface.clean import clean_cloud
from pfslam.plugins.surface.truth import TrueSurface, true_surface
from pfslam.plugins.surface.tsdf import (NoSurface, TsdfSurface, _pack, fill_holes, surface_blocks,
                                        touched_blocks)
from pfslam.plugins.surface.view import BACKGROUND, mesh_view
from pfslam.plugins.texture.sgbm import SgbmStereo

FX, W, H = 300.0, 320, 160
INTR = (FX, FX, W / 2 - 0.5, H / 2 - 0.5)


def _camera(x: float, height: float = 1.6) -> np.ndarray:
    """A camera at (x, 0, height) looking along +x (camera z = world x, camera y = -world z)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = (x, 0.0, height)
    return T


def _ground_points(T: np.ndarray, color=(200, 40, 40), max_range: float = 15.0):
    """The points of the plane z = 0 seen by every pixel below the horizon of camera ``T``."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - INTR[2]) / FX, (v - INTR[3]) / FX, np.ones(u.shape)], -1).reshape(-1, 3) @ T[:3, :3].T
    c = T[:3, 3]
    ok = d[:, 2] < -1e-3
    t = -c[2] / d[ok, 2]
    p = c + t[:, None] * d[ok]
    p = p[np.linalg.norm(p - c, axis=1) <= max_range]
    return p, np.tile(np.array(color, np.uint8), (p.shape[0], 1))


def _fused(**params) -> SurfaceMesh:
    surf = TsdfSurface(TsdfSurface.Params(**params), rng=np.random.default_rng(0))
    surf.begin()
    for x in (0.0, 3.0, 6.0):
        T = _camera(x)
        p, c = _ground_points(T)
        surf.add_frame(p, c, T, INTR, (W, H))
    return surf.result()


def test_contract_and_registration(plugins):
    assert isinstance(TsdfSurface(TsdfSurface.Params(), rng=np.random.default_rng(0)), PROTOCOLS["surface"])
    assert {"tsdf", "none"} <= set(plugins.registry.names("surface"))
    none = NoSurface(NoSurface.Params(), rng=np.random.default_rng(0))
    none.begin()
    none.add_frame(np.zeros((3, 3)), np.zeros((3, 3), np.uint8), np.eye(4), INTR, (W, H))
    assert none.result() is None


def test_tsdf_mesh_of_a_plane_lies_on_it_with_its_colour():
    mesh = _fused()
    assert mesh.triangles.shape[0] > 1000 and mesh.triangles.dtype == np.int32
    assert mesh.vertices.shape == mesh.colors.shape and mesh.colors.dtype == np.uint8
    z = mesh.vertices[:, 2]
    assert np.median(np.abs(z)) < 0.03 and np.percentile(np.abs(z), 90) < 0.08
    # the plane is covered from where the first camera sees it (6 m ahead) to 15 m from the last
    x = mesh.vertices[:, 0]
    assert x.min() < 6.5 and x.max() > 19.0
    assert np.abs(np.median(mesh.colors, axis=0) - (200, 40, 40)).max() <= 3
    assert mesh.stats["frames"] == 3 and mesh.stats["grid_trims"] == 0


def test_block_budget_meshes_and_erases_far_blocks():
    full = _fused()
    capped = _fused(max_blocks=100, keep_radius=4.0)
    assert capped.stats["grid_trims"] >= 1
    # the far blocks' triangles were kept when they were erased: the same plane, about as much of it
    assert np.median(np.abs(capped.vertices[:, 2])) < 0.03
    assert capped.triangles.shape[0] > 0.8 * full.triangles.shape[0]


def test_blocks_allocated_after_a_trim_start_empty():
    """The hash map hands an erased block's buffer slot to the next block it allocates: a drive
    long enough to trim many times still meshes the plane alone (no surfaces carried over from
    erased blocks, which sat 0.4-0.8 m below or above it before the slots were reset; 0.1 m
    voxels, for which the bounds below are set)."""
    surf = TsdfSurface(TsdfSurface.Params(voxel_size=0.1, max_blocks=150, keep_radius=6.0),
                       rng=np.random.default_rng(0))
    surf.begin()
    for x in np.arange(0.0, 60.0, 2.0):
        T = _camera(float(x))
        p, c = _ground_points(T)
        surf.add_frame(p, c, T, INTR, (W, H))
    mesh = surf.result()
    assert mesh.stats["grid_trims"] >= 10
    z = np.abs(mesh.vertices[:, 2])
    assert np.percentile(z, 99.5) < 0.12 and np.mean(z > 0.2) == 0.0


def _street_frames(surf: TsdfSurface, xs) -> None:
    """Frames of the ground plane and of a wall across the street at x = 18 m (with a step in it),
    so that the surface crosses blocks on their faces, edges and corners."""
    for x in xs:
        T = _camera(float(x))
        p, c = _ground_points(T)
        wall = np.stack(np.meshgrid(np.arange(-6.0, 6.0, 0.03), np.arange(0.0, 4.0, 0.03)), -1).reshape(-1, 2)
        q = np.column_stack([18.0 + 0.4 * (wall[:, 0] > 1.0), wall[:, 0], wall[:, 1]])
        q = q[q[:, 0] - x < 15.0]
        surf.add_frame(np.concatenate([p[p[:, 0] < 18.0], q]),
                       np.concatenate([c[p[:, 0] < 18.0], np.tile(np.uint8([90, 90, 200]), (q.shape[0], 1))]),
                       T, INTR, (W, H))


def _triangle_rows(v: np.ndarray, tri: np.ndarray, col: np.ndarray) -> np.ndarray:
    """Each triangle as its corners' coordinates and colours, rows sorted: a mesh up to its order."""
    r = np.concatenate([np.round(v[tri].reshape(len(tri), -1) * 1e5), col[tri].reshape(len(tri), -1)], axis=1)
    return r[np.lexsort(r.T[::-1])]


@pytest.mark.parametrize("min_weight", [0.0, 1.0])
def test_blocks_no_surface_passes_through_are_left_out_of_the_mesh_without_changing_it(min_weight):
    """surface_blocks keeps every block a triangle needs: the grid meshed with the other blocks
    erased gives the same triangles as the whole grid, and it does leave blocks out."""
    surf = TsdfSurface(TsdfSurface.Params(min_weight=min_weight), rng=np.random.default_rng(0))
    surf.begin()
    _street_frames(surf, (0.0, 2.0, 4.0, 6.0))
    whole = surf._mesh(surf.grid)
    n_blocks = int(surf.grid.hashmap().size())
    pruned = surf._extract()  # erases the blocks surface_blocks leaves out
    assert 0 < int(surf.grid.hashmap().size()) < n_blocks
    assert whole[1].shape[0] > 1000
    np.testing.assert_array_equal(_triangle_rows(*whole), _triangle_rows(*pruned))


def test_surface_blocks_needs_both_signs_in_a_block_or_its_neighbour():
    """A block takes part with an observed voxel of each sign in it or its neighbours; unobserved
    voxels count for neither; a neighbour two blocks away does not count."""
    keys = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0], [5, 0, 0], [6, 1, 1]], np.int32)
    tsdf = np.ones((5, 8), np.float32)
    weight = np.ones((5, 8), np.uint16)
    tsdf[1, :4] = -0.5  # block 1 holds both signs: it and block 0 (a neighbour) take part
    tsdf[2] = -1.0      # block 2 only negative, no positive neighbour (block 1 is 2 away)
    tsdf[4] = -1.0      # block 4 negative, diagonal neighbour of the positive block 3
    weight[4, :] = 0    # ... but unobserved
    on = surface_blocks(keys, np.arange(5), tsdf, weight, 0.0)
    np.testing.assert_array_equal(on, [True, True, False, False, False])
    weight[4, 0] = 1    # observed now: blocks 3 and 4 take part together
    on = surface_blocks(keys, np.arange(5), tsdf, weight, 0.0)
    np.testing.assert_array_equal(on, [True, True, False, True, True])
    tsdf[2, 0] = 0.0    # a distance of exactly 0 counts as both signs
    assert surface_blocks(keys, np.arange(5), tsdf, weight, 0.0)[2]


def test_a_trim_meshes_the_far_blocks_as_the_whole_grid_does():
    """The trim meshes the far blocks and their neighbours in a grid of their own: the far blocks'
    triangles are those the whole grid's marching cubes gives them."""
    surf = TsdfSurface(TsdfSurface.Params(keep_radius=9.0), rng=np.random.default_rng(0))
    surf.begin()
    _street_frames(surf, (0.0, 2.0, 4.0, 6.0, 8.0, 10.0))
    p = surf.params
    block = p.voxel_size * p.block_resolution
    hm = surf.grid.hashmap()
    keys = hm.key_tensor().numpy()[hm.active_buf_indices().numpy().astype(np.int64)]
    camera = np.array([24.0, 0.0, 1.6])
    far = np.linalg.norm((keys[:, :2] + 0.5) * block - camera[None, :2], axis=1) > p.keep_radius
    assert 0 < far.sum() < far.shape[0]
    v, tri, col = surf._mesh(surf.grid)
    in_far = np.isin(_pack(np.floor(v[tri].mean(axis=1) / block).astype(np.int64)), _pack(keys[far]))
    expected = _triangle_rows(v, tri[in_far], col)
    surf._trim(camera)
    assert surf.trims == 1 and int(surf.grid.hashmap().size()) == int((~far).sum())
    stem = surf._done[0][0]
    got = _triangle_rows(*(np.load(f"{stem}.{n}.npy") for n in ("v", "t", "c")))
    assert expected.shape[0] > 500
    np.testing.assert_allclose(got, expected, atol=1.0)  # float32 vertices kept: within 1e-5 m


def test_touched_blocks_are_open3d_unique_block_coordinates():
    """The numba block search gives the blocks Open3D's compute_unique_block_coordinates gives
    (as a set: Open3D's come out of a concurrent set in no fixed order), each once, and grows
    its buffers when they are too small."""
    from pfslam.o3d import open3d

    o3d = open3d()
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(-20.0, 20.0, (20_000, 3)),
                          np.round(rng.uniform(-5.0, 5.0, (5_000, 3)) / 0.8) * 0.8])  # on block faces
    surf = TsdfSurface(TsdfSurface.Params(), rng=np.random.default_rng(0))
    surf._touch_out = np.empty((16, 3), np.int32)  # far too small: _touched must grow it
    surf._touch_table = np.empty(32, np.int32)
    for step in (1, 7):
        ours = surf._touched(pts, step)
        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts[::step].astype(np.float32)))
        theirs = surf._new_grid(16).compute_unique_block_coordinates(pcd, trunc_voxel_multiplier=4.0).numpy()
        assert ours.dtype == np.int32 and len({tuple(b) for b in ours}) == ours.shape[0]
        assert {tuple(b) for b in ours} == {tuple(b) for b in theirs}
    table, out = np.full(64, -1, np.int32), np.empty((4, 3), np.int32)
    assert touched_blocks(pts, 1, np.float32(0.4), np.float32(0.8), table, out) == -1  # full


def test_grid_grown_by_reserve_keeps_every_block():
    """A grid that starts small and grows (keys and values copied into a larger grid) meshes the
    same as one large enough from the start."""
    def fused(first_blocks: int) -> SurfaceMesh:
        surf = TsdfSurface(TsdfSurface.Params(), rng=np.random.default_rng(0))
        surf.begin()
        surf.grid = surf._new_grid(first_blocks)
        for x in (0.0, 3.0, 6.0):
            T = _camera(x)
            p, c = _ground_points(T)
            surf.add_frame(p, c, T, INTR, (W, H))
        grows = surf.grows
        return surf.result(), grows

    (small, grows), (large, no_grows) = fused(64), fused(8192)
    assert grows >= 2 and no_grows == 0

    def rows(m):
        r = np.concatenate([m.vertices.astype(np.float64), m.colors.astype(np.float64)], axis=1)
        return r[np.lexsort(r.T[::-1])]

    assert small.triangles.shape == large.triangles.shape
    np.testing.assert_array_equal(rows(small), rows(large))


def test_frames_near_the_last_fused_one_are_not_fused_unless_turned():
    surf = TsdfSurface(TsdfSurface.Params(min_travel=1.0, min_turn=5.0), rng=np.random.default_rng(0))
    surf.begin()
    for x in (0.0, 0.5, 1.0, 1.5):
        T = _camera(x)
        p, c = _ground_points(T)
        surf.add_frame(p, c, T, INTR, (W, H))
    T = _camera(1.5)
    yaw = np.radians(10.0)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    T[:3, :3] = Rz @ T[:3, :3]
    p, c = _ground_points(T)
    surf.add_frame(p, c, T, INTR, (W, H))
    stats = surf.result().stats
    assert (stats["frames"], stats["frames_skipped"]) == (3, 2)  # x = 0, 1 and the turned view
    every = TsdfSurface(TsdfSurface.Params(min_travel=0.0, min_turn=0.0), rng=np.random.default_rng(0))
    every.begin()
    for x in (0.0, 0.5):
        T = _camera(x)
        p, c = _ground_points(T)
        every.add_frame(p, c, T, INTR, (W, H))
    assert every.result().stats["frames"] == 2


def test_fill_holes_fills_small_gaps_but_not_depth_edges():
    depth = np.full((20, 20), 5.0, np.float32)
    depth[:, 10:] = 10.0
    color = np.full((20, 20, 3), 100, np.uint8)
    depth[5, 3] = 0.0  # a hole in a flat region
    depth[12, 10] = 0.0  # a hole on the depth edge
    d, c = fill_holes(depth, color, 5, 0.3)
    assert d[5, 3] == pytest.approx(5.0) and c[5, 3, 0] == 100
    assert d[12, 10] == 0.0
    assert depth[5, 3] == 0.0  # the input is left as it was


def test_mesh_view_shows_the_mesh_shaded_in_its_colours():
    v = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]], float)
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    col = np.tile(np.array([[220, 30, 30]], np.uint8), (4, 1))
    img = mesh_view(v, tri, col, width=200)
    assert img.dtype == np.uint8 and img.shape[1] == 200
    hit = np.any(img != BACKGROUND, axis=2)
    assert hit.mean() > 0.2
    px = img[hit].astype(int)
    assert np.all(px[:, 0] > 2 * px[:, 1])  # red, darkened by the shading only
    assert mesh_view(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((0, 3), np.uint8), width=64).shape == (32, 64, 3)


def test_clean_cloud_drops_outliers_and_gives_upward_normals():
    rng = np.random.default_rng(1)
    g = np.stack([rng.uniform(0, 10, 5000), rng.uniform(0, 10, 5000), np.zeros(5000)], 1)
    pts = np.concatenate([g, [[5.0, 5.0, 6.0], [50.0, 50.0, 3.0]]])
    cols = np.zeros(pts.shape, np.uint8)
    p, c, n = clean_cloud(pts, cols, voxel_size=0.2)
    assert p.shape[0] >= 4900 and not np.any(p[:, 2] > 1.0)
    assert p.shape == c.shape == n.shape
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0) and np.median(n[:, 2]) > 0.99


def test_sky_fraction_counts_sky_colours_only():
    sky = np.array([[199, 214, 235], [153, 184, 226], [107, 153, 217]], np.uint8)
    other = np.array([[80, 80, 80], [140, 153, 168], [220, 30, 30], [60, 120, 40]], np.uint8)
    assert sky_fraction(np.concatenate([sky, other])) == pytest.approx(3 / 7)
    assert sky_fraction(np.zeros((0, 3), np.uint8)) is None


def _plane_truth() -> TrueSurface:
    v = np.array([[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]], np.float32)
    tri = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    return TrueSurface(v, tri, np.ones(2, bool), np.ones(2, bool), np.zeros((0, 4)))


def test_surface_metrics_on_known_geometry():
    truth = _plane_truth()
    # a mesh 5 cm above the true ground, covering x in [0, 20], y in [-5, 5]
    xs, ys = np.meshgrid(np.linspace(0, 20, 81), np.linspace(-5, 5, 41))
    v = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.05)], 1)
    idx = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    mesh = SurfaceMesh(v, tri, np.zeros(v.shape, np.uint8))
    T = _camera(0.0)
    cams = np.concatenate([T[:3, :3].ravel(), T[:3, 3]])[None]
    m = surface_metrics(mesh, truth, cams, INTR, (W, H), cloud=np.array([[1.0, 0, 0.0], [2.0, 0, 3.0]]))
    assert m["mesh_accuracy_median"] == pytest.approx(0.05, abs=1e-3)
    assert m["mesh_accuracy_p90"] == pytest.approx(0.05, abs=1e-3)
    assert m["cloud_floating_fraction"] == pytest.approx(0.5)
    # the camera sees the ground from ~2 m ahead to 20 m, +-FOV: the mesh covers the middle of it
    assert 0.2 < m["mesh_completeness"] < 0.9
    wide = np.stack([xs.ravel() * 1.2 - 2, ys.ravel() * 5, np.full(xs.size, 0.05)], 1)
    m2 = surface_metrics(SurfaceMesh(wide, tri, mesh.colors), truth, cams, INTR, (W, H))
    assert m2["mesh_completeness"] > 0.99


def test_true_surface_is_none_outside_the_simulator(tmp_path):
    assert true_surface(None) is None
    assert true_surface(tmp_path) is None


def test_stereo_masks_texture_height_and_range():
    s = SgbmStereo(SgbmStereo.Params(), rng=np.random.default_rng(0))
    assert s.range_cap(800.0, 0.5) == pytest.approx(np.sqrt(0.2 * 800 * 0.5 / 0.25))
    s_far = SgbmStereo(SgbmStereo.Params(max_depth_error=None), rng=np.random.default_rng(0))
    assert s_far.range_cap(800.0, 0.5) == np.inf
    rng = np.random.default_rng(0)
    img = np.full((60, 80), 128, np.uint8)
    img[:, 40:] = rng.integers(0, 255, (60, 40), dtype=np.uint8)  # textured right half
    mask = s.textured(img)
    assert mask[30, 10] == 0 and mask[30, 70] == 1
    assert SgbmStereo(SgbmStereo.Params(min_texture=0.0), rng=rng).textured(img).shape == (0, 0)


@pytest.mark.slow
def test_pass_on_the_simulator_scores_the_mesh_against_the_true_world(plugins, tmp_path_factory):
    """The tiny preset textured along its true trajectory: the mesh meets the accuracy,
    completeness and sky targets against the simulator's world, and the files are written."""
    pytest.importorskip("pfslam.plugins.datasets.sim")
    from pfslam.o3d import open3d
    from pfslam.results import write_texture_outputs
    from pfslam.texturing import texture_pass

    cache = tmp_path_factory.mktemp("sim-cache")
    seq = plugins.registry.build("dataset", {"name": "sim", "params": {
        "preset": "tiny", "cache_dir": str(cache)}}).load()
    stereo = plugins.registry.build("stereo", {"name": "sgbm"})
    painter = plugins.registry.build("texture", {"name": "ground-painter"})
    surface = plugins.registry.build("surface", {"name": "tsdf"})
    out = texture_pass(seq, seq.reference, seq.truth.texture_geometry, stereo, painter, surface=surface)
    m = out.metrics
    print({k: m[k] for k in ("mesh_accuracy_median", "mesh_accuracy_p90", "mesh_completeness",
                             "sky_points_fraction", "mesh_color_mae", "cloud_floating_fraction")})
    assert m["mesh_accuracy_median"] <= 0.10 and m["mesh_accuracy_p90"] <= 0.30
    assert m["mesh_completeness"] >= 0.60 and m["completeness_samples"] > 1000
    assert m["sky_points_fraction"] < 0.02
    assert m["mesh_color_mae"] < 20.0
    run = tmp_path_factory.mktemp("run")
    written = write_texture_outputs(run, out, None, seq.reference, truth=seq.truth)
    assert {"mesh.ply", "mesh_view.png"} <= set(written["files"])
    o3d = open3d()
    mesh = o3d.io.read_triangle_mesh(str(run / "mesh.ply"))
    assert len(mesh.triangles) == m["mesh_triangles"] and mesh.has_vertex_colors()
    assert o3d.io.read_point_cloud(str(run / "cloud.ply")).has_normals()
