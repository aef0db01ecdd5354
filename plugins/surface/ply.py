"""A coloured triangle mesh written as binary PLY in chunks, without a second copy of the mesh.

Open3D's writer needs a legacy ``TriangleMesh``: float64 vertices, colours and normals plus the
triangle normals that ``compute_vertex_normals`` keeps, about 90 bytes per vertex and 36 per
triangle beside the float32 / int32 mesh (1.8 GB for the 13.5 M vertices and 21.7 M triangles of
a 7.5 km drive). :func:`write_ply_mesh` writes the same elements (float32 position and normal,
uchar colour, a uchar-counted int list per face) straight from the arrays, a chunk at a time.
"""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
                   ("red", "u1"), ("green", "u1"), ("blue", "u1")])
FACE = np.dtype([("n", "u1"), ("i", "<i4", (3,))])


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray, chunk: int = 1 << 21) -> np.ndarray:
    """``(V, 3)`` float32 unit vertex normals: the sum of the adjacent triangles' (area-weighted)
    normals, normalized, as Open3D's ``compute_vertex_normals``; zero for a vertex on no triangle."""
    n_v = vertices.shape[0]
    acc = np.zeros((n_v, 3), np.float64)
    for a in range(0, triangles.shape[0], chunk):
        t = np.asarray(triangles[a:a + chunk], np.int64)
        p0 = vertices[t[:, 0]].astype(np.float64)
        tn = np.cross(vertices[t[:, 1]].astype(np.float64) - p0, vertices[t[:, 2]].astype(np.float64) - p0)
        for k in range(3):
            for c in range(3):
                acc[:, c] += np.bincount(t[:, k], weights=tn[:, c], minlength=n_v)
    norm = np.linalg.norm(acc, axis=1)
    acc[norm > 0] /= norm[norm > 0, None]
    return acc.astype(np.float32)


def write_ply_mesh(f: BinaryIO, vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray,
                   chunk: int = 1 << 20) -> None:
    """Write the mesh (``colors`` (V, 3) uint8) with its vertex normals as binary PLY to ``f``."""
    n_v, n_t = int(vertices.shape[0]), int(triangles.shape[0])
    header = ("ply\nformat binary_little_endian 1.0\ncomment pfslam\n"
              f"element vertex {n_v}\n"
              + "".join(f"property float {a}\n" for a in ("x", "y", "z", "nx", "ny", "nz"))
              + "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {n_t}\nproperty list uchar int vertex_indices\nend_header\n")
    f.write(header.encode("ascii"))
    normals = vertex_normals(vertices, triangles) if n_t else np.zeros((n_v, 3), np.float32)
    for a in range(0, n_v, chunk):
        b = min(n_v, a + chunk)
        rec = np.empty(b - a, VERTEX)
        for k, name in enumerate("xyz"):
            rec[name] = vertices[a:b, k]
            rec["n" + name] = normals[a:b, k]
        for k, name in enumerate(("red", "green", "blue")):
            rec[name] = colors[a:b, k]
        f.write(rec.tobytes())
    del normals
    for a in range(0, n_t, chunk):
        b = min(n_t, a + chunk)
        rec = np.empty(b - a, FACE)
        rec["n"] = 3
        rec["i"] = triangles[a:b]
        f.write(rec.tobytes())
