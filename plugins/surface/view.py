"""A shaded picture of a coloured mesh without a GPU: Open3D ``RaycastingScene`` on the CPU.

:func:`mesh_view` casts one ray per pixel of an oblique bird's-eye camera (parallel rays, looking
down at ``elevation`` degrees from ``azimuth``) over the mesh; each hit takes its triangle's
vertex colours interpolated at the hit (the barycentric ``primitive_uvs``), lit by a fixed sun
through the triangle's normal (a constant ambient part plus a Lambert part). Parallel rays keep
a street's scale the same across the picture and fit a bounding box exactly.
"""

from __future__ import annotations

import numpy as np

from pfslam.o3d import open3d

BACKGROUND = np.array([236, 236, 236], np.uint8)


def mesh_view(vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray, *, width: int = 1600,
              elevation: float = 55.0, azimuth: float = -60.0, ambient: float = 0.45,
              max_pixels: int = 4_000_000) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB picture of the mesh (``colors`` (V, 3) uint8 per vertex)."""
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    tri = np.ascontiguousarray(triangles, dtype=np.uint32)
    if v.shape[0] == 0 or tri.shape[0] == 0:
        return np.tile(BACKGROUND, (width // 2, width, 1))
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(tri))
    el, az = np.radians(elevation), np.radians(azimuth)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])  # view direction
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    lo, hi = np.percentile(v, 0.5, axis=0), np.percentile(v, 99.5, axis=0)  # a few stray vertices aside
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cr, cu = corners @ right, corners @ up
    span_r, span_u = cr.max() - cr.min(), cu.max() - cu.min()
    px = max(span_r / width, np.sqrt(span_r * span_u / max_pixels))
    w = int(np.ceil(span_r / px))
    h = max(1, int(np.ceil(span_u / px)))
    centre = 0.5 * (lo + hi)
    start = centre - fwd * (np.linalg.norm(hi - lo) + 10.0)
    i, j = np.meshgrid(np.arange(w), np.arange(h))
    offs_r = cr.min() - centre @ right + (i.ravel() + 0.5) * px
    offs_u = cu.max() - centre @ up - (j.ravel() + 0.5) * px
    rays = np.empty((w * h, 6), np.float32)
    rays[:, :3] = start + offs_r[:, None] * right + offs_u[:, None] * up
    rays[:, 3:] = fwd
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    uv = hit["primitive_uvs"].numpy().astype(np.float64)
    nrm = hit["primitive_normals"].numpy().astype(np.float64)
    ok = np.isfinite(t)
    img = np.tile(BACKGROUND.astype(np.float64), (w * h, 1))
    if np.any(ok):
        tr = tri[prim[ok]].astype(np.int64)
        a, b = uv[ok, 0:1], uv[ok, 1:2]
        c = np.asarray(colors, np.float64)
        rgb = (1.0 - a - b) * c[tr[:, 0]] + a * c[tr[:, 1]] + b * c[tr[:, 2]]
        n = nrm[ok]
        n[np.einsum("ij,j->i", n, fwd) > 0] *= -1.0  # the side facing the viewer
        sun = np.array([-0.35, -0.45, 0.82])
        sun /= np.linalg.norm(sun)
        lit = ambient + (1.0 - ambient) * np.clip(n @ sun, 0.0, 1.0)
        img[ok] = rgb * lit[:, None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8).reshape(h, w, 3)
