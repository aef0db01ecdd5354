"""Triangles by rectangular tile of a 2D projection, so that a big mesh needs no whole ``RaycastingScene``.

Open3D's ``RaycastingScene`` takes about 100 bytes per triangle (its BVH, on top of the mesh), so a
scene over the 20 M triangles of a 7.5 km drive costs 2 GB. A query whose answer depends only on
the triangles whose projection onto a plane overlaps a small rectangle (a parallel ray, a distance
up to a bound) can be answered exactly with a scene over those triangles only.
:func:`tile_triangles` hands them out tile by tile; :func:`sub_scene` builds the scene of a subset
(its vertices compacted, so that the scene holds nothing more).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from pfslam.o3d import open3d


def _tri_extent(p: np.ndarray, triangles: np.ndarray, idx: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Min and max over each triangle's corners of the per-vertex coordinate ``p``."""
    t = triangles if idx is None else triangles[idx]
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def tile_triangles(pu: np.ndarray, pv: np.ndarray, triangles: np.ndarray, u_edges: np.ndarray,
                   v_edges: np.ndarray, margin: float,
                   max_triangles: int | None = None) -> Iterator[tuple[float, float, float, float, np.ndarray]]:
    """For each tile ``[u0, u1] x [v0, v1]`` of the grid ``u_edges`` x ``v_edges``, the indices of the
    triangles whose bounding box (of the per-vertex coordinates ``pu``, ``pv``) overlaps the tile
    grown by ``margin``: yields ``(u0, u1, v0, v1, indices)``, tiles with no triangle skipped.

    A tile holding more than ``max_triangles`` is split in four (down to ``margin``-sized tiles),
    which bounds the scene that one tile needs where the mesh is dense. Memory: two float arrays
    of one value per triangle, then one band of tile rows at a time.
    """
    vmin, vmax = _tri_extent(pv, triangles)
    for v0, v1 in zip(v_edges[:-1], v_edges[1:]):
        band = np.flatnonzero((vmax >= v0 - margin) & (vmin <= v1 + margin))
        if band.size == 0:
            continue
        umin, umax = _tri_extent(pu, triangles, band)
        bvmin, bvmax = vmin[band], vmax[band]
        for u0, u1 in zip(u_edges[:-1], u_edges[1:]):
            sel = (umax >= u0 - margin) & (umin <= u1 + margin)
            yield from _split(u0, u1, v0, v1, band[sel], umin[sel], umax[sel], bvmin[sel], bvmax[sel],
                              margin, max_triangles)


def _split(u0, u1, v0, v1, idx, umin, umax, vmin, vmax, margin, max_triangles):
    if idx.size == 0:
        return
    small = (u1 - u0) <= 2 * margin or (v1 - v0) <= 2 * margin
    if max_triangles is None or idx.size <= max_triangles or small:
        yield float(u0), float(u1), float(v0), float(v1), idx
        return
    um, vm = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    for a, b in ((u0, um), (um, u1)):
        for c, d in ((v0, vm), (vm, v1)):
            s = (umax >= a - margin) & (umin <= b + margin) & (vmax >= c - margin) & (vmin <= d + margin)
            yield from _split(a, b, c, d, idx[s], umin[s], umax[s], vmin[s], vmax[s], margin, max_triangles)


def sub_scene(vertices: np.ndarray, triangles: np.ndarray, idx: np.ndarray):
    """A ``RaycastingScene`` over the triangles ``idx`` of the mesh (their primitive ids are
    positions in ``idx``), and the ``open3d`` module."""
    o3d = open3d()
    t = triangles[idx]
    used, inverse = np.unique(t.ravel(), return_inverse=True)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices[used], dtype=np.float32)),
                        o3d.core.Tensor(inverse.reshape(-1, 3).astype(np.uint32)))
    return scene, o3d


def distances_within(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, bound: float, *,
                     tile: float = 40.0, max_triangles: int = 2_000_000) -> np.ndarray:
    """``(N,)`` float32 distance from each of ``points`` to the mesh, exact wherever it is at most
    ``bound``; a larger distance is reported as some value above ``bound`` (``inf`` when no
    triangle is near the point's tile).

    The points are taken by ``tile``-metre squares in xy, each against a scene over the triangles
    whose xy bounding box overlaps its square grown by ``bound``: a triangle within ``bound`` of a
    point is one of them, so the nearest one is whenever it lies within ``bound``.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.full(p.shape[0], np.inf, np.float32)
    if p.shape[0] == 0 or len(triangles) == 0:
        return out
    v = np.asarray(vertices)
    tri = np.asarray(triangles)
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    u_edges = lo[0] + tile * np.arange(int(np.floor((hi[0] - lo[0]) / tile)) + 2)
    v_edges = lo[1] + tile * np.arange(int(np.floor((hi[1] - lo[1]) / tile)) + 2)
    margin = float(bound) + 1e-3 * (1.0 + float(np.abs(p[:, :2]).max()) * 1e-3)  # float32 corners
    x = np.ascontiguousarray(v[:, 0], dtype=np.float32)
    y = np.ascontiguousarray(v[:, 1], dtype=np.float32)
    for u0, u1, v0, v1, idx in tile_triangles(x, y, tri, u_edges, v_edges, margin, max_triangles):
        inside = np.flatnonzero((p[:, 0] >= u0) & (p[:, 0] < u1) & (p[:, 1] >= v0) & (p[:, 1] < v1))
        if inside.size == 0:
            continue
        scene, o3d = sub_scene(v, tri, idx)
        q = o3d.core.Tensor(np.ascontiguousarray(p[inside], dtype=np.float32))
        out[inside] = scene.compute_distance(q).numpy()
        del scene
    return out
