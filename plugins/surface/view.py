"""A shaded picture of a coloured mesh without a GPU: Open3D ``RaycastingScene`` on the CPU.

:func:`mesh_view` casts one ray per pixel of an oblique bird's-eye camera (parallel rays, looking
down at ``elevation`` degrees from ``azimuth``) over the mesh; each hit takes its triangle's
vertex colours interpolated at the hit (the barycentric ``primitive_uvs``), lit by a fixed sun
through the triangle's normal (a constant ambient part plus a Lambert part). Parallel rays keep
a street's scale the same across the picture and fit a bounding box exactly.

The picture is cast tile by tile (:func:`pfslam.plugins.surface.tiles.tile_triangles`): a
parallel ray can only meet a triangle whose projection onto the image plane covers its pixel, so
a scene over the triangles overlapping one tile (plus a pixel) gives each of its rays the same
hit as a scene over the whole mesh, and the memory of a scene is that of the densest tile rather
than of the mesh (about 100 bytes per triangle).
"""

from __future__ import annotations

import numpy as np

from pfslam.plugins.surface.tiles import sub_scene, tile_triangles

BACKGROUND = np.array([236, 236, 236], np.uint8)


def mesh_view(vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray, *, width: int = 1600,
              elevation: float = 55.0, azimuth: float = -60.0, ambient: float = 0.45,
              max_pixels: int = 4_000_000, tile: int = 256, max_triangles: int = 1_500_000) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB picture of the mesh (``colors`` (V, 3) uint8 per vertex).

    ``tile`` (pixels) and ``max_triangles`` (a tile holding more is split) bound the scene built
    at once; they do not change the picture."""
    v = np.asarray(vertices)
    tri = np.asarray(triangles)
    colors = np.asarray(colors)
    if v.shape[0] == 0 or tri.shape[0] == 0:
        return np.tile(BACKGROUND, (width // 2, width, 1))
    if tri.dtype not in (np.int32, np.int64, np.uint32):
        tri = tri.astype(np.int64)
    el, az = np.radians(elevation), np.radians(azimuth)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])  # view direction
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    v32 = v if v.dtype == np.float32 else v.astype(np.float32)
    lo, hi = np.percentile(v32, 0.5, axis=0), np.percentile(v32, 99.5, axis=0)  # a few stray vertices aside
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cr, cu = corners @ right, corners @ up
    span_r, span_u = cr.max() - cr.min(), cu.max() - cu.min()
    px = max(span_r / width, np.sqrt(span_r * span_u / max_pixels))
    w = int(np.ceil(span_r / px))
    h = max(1, int(np.ceil(span_u / px)))
    centre = 0.5 * (lo + hi)
    start = centre - fwd * (np.linalg.norm(hi - lo) + 10.0)
    # each vertex's pixel column and row (ray i of a row passes at column i exactly)
    pu = np.empty(v.shape[0], np.float32)
    pv = np.empty(v.shape[0], np.float32)
    for a in range(0, v.shape[0], 1 << 20):
        c = v32[a:a + (1 << 20)].astype(np.float64)
        pu[a:a + c.shape[0]] = (c @ right - cr.min()) / px - 0.5
        pv[a:a + c.shape[0]] = (cu.max() - c @ up) / px - 0.5
    sun = np.array([-0.35, -0.45, 0.82])
    sun /= np.linalg.norm(sun)
    img = np.tile(BACKGROUND, (h, w, 1))
    u_edges = np.append(np.arange(0, w, tile), w)
    v_edges = np.append(np.arange(0, h, tile), h)
    for u0, u1, r0, r1, idx in tile_triangles(pu, pv, tri, u_edges, v_edges, 1.0, max_triangles):
        cols = np.arange(int(np.ceil(u0)), int(np.ceil(u1)))
        rows = np.arange(int(np.ceil(r0)), int(np.ceil(r1)))
        if cols.size == 0 or rows.size == 0:
            continue
        i, j = np.meshgrid(cols, rows)
        offs_r = cr.min() - centre @ right + (i.ravel() + 0.5) * px
        offs_u = cu.max() - centre @ up - (j.ravel() + 0.5) * px
        rays = np.empty((i.size, 6), np.float32)
        rays[:, :3] = start + offs_r[:, None] * right + offs_u[:, None] * up
        rays[:, 3:] = fwd
        scene, o3d = sub_scene(v32, tri, idx)
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        del scene
        ok = np.isfinite(hit["t_hit"].numpy())
        if not np.any(ok):
            continue
        prim = idx[hit["primitive_ids"].numpy()[ok].astype(np.int64)]
        uv = hit["primitive_uvs"].numpy()[ok].astype(np.float64)
        n = hit["primitive_normals"].numpy()[ok].astype(np.float64)
        tr = tri[prim].astype(np.int64)
        a, b = uv[:, 0:1], uv[:, 1:2]
        rgb = ((1.0 - a - b) * colors[tr[:, 0]].astype(np.float64) + a * colors[tr[:, 1]].astype(np.float64)
               + b * colors[tr[:, 2]].astype(np.float64))
        n[np.einsum("ij,j->i", n, fwd) > 0] *= -1.0  # the side facing the viewer
        lit = ambient + (1.0 - ambient) * np.clip(n @ sun, 0.0, 1.0)
        img[j.ravel()[ok], i.ravel()[ok]] = np.clip(np.rint(rgb * lit[:, None]), 0, 255).astype(np.uint8)
    return img
