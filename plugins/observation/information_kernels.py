"""Numba kernels of the match information: how well a scan matched against a map pins the pose,
per direction (the observation models' ``last_match_information()``, the run's health record).

Both give the least-squares normal matrix ``A = J' J`` of the matched endpoints' residuals in
``(x, y, yaw)`` (x, y in metres, yaw in radians), eliminate the yaw (the Schur complement of its
row: the translation's information with the yaw free, one unit for both eigenvalues) and return
the smaller over the larger eigenvalue of that 2x2 block with the unit eigenvector of the smaller
one, the direction the scan pins least: ~0 and along the walls in a straight corridor, of the
order of 1 in a room. :func:`match_information` reads the likelihood-field model's own normal
matrix (:func:`.field_kernels._normal_matrix`, what its ``degenerate_ratio`` test reads);
:func:`hit_information` builds one for the correlation model from the endpoints on occupied
cells and their surface normals in the scan.
"""

from __future__ import annotations

import math

from numba import njit

from pfslam.plugins.observation.field_kernels import (_normal_matrix, _sym2_unit_vector,
                                                      _translation_information, scan_run)


@njit(cache=True, inline="always")
def _ratio_and_direction(a00, a01, a02, a11, a12, a22):
    """``(ratio, vx, vy)`` of a normal matrix in ``(x, y, yaw)``: the translation information's
    smaller over larger eigenvalue with the yaw free (clipped at 0) and the unit direction of the
    smaller (``vx >= 0``, and ``vy > 0`` when ``vx == 0``); ratio ``-1`` without information."""
    small, big, s00, s01, s11 = _translation_information(a00, a01, a02, a11, a12, a22)
    if not big > 0.0:
        return -1.0, 0.0, 0.0
    vx, vy = _sym2_unit_vector(s00, s01, s11, small)
    if vx < 0.0 or (vx == 0.0 and vy < 0.0):
        vx = -vx
        vy = -vy
    return max(small, 0.0) / big, vx, vy


@njit(cache=True)
def match_information(pose, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2,
                      cut):
    """``(ratio, vx, vy)`` of the endpoints' normal matrix at ``pose`` (:func:`_normal_matrix`):
    the translation information's smaller over larger eigenvalue with the yaw free (clipped at 0)
    and the unit direction of the smaller (``vx >= 0``); ratio ``-1`` when the endpoints give no
    information. What :func:`weak_direction` tests, as numbers for the run's health record."""
    a00, a01, a02, a11, a12, a22 = _normal_matrix(pose, points, normals, use, known, own, field, ox, oy,
                                                  inv_res, inv_two_sigma2, cut)
    return _ratio_and_direction(a00, a01, a02, a11, a12, a22)


@njit(cache=True)
def scan_support(points, radius, support):
    """``support[k]``: the number of endpoints (``k`` included) in the run of consecutive
    endpoints around ``k`` within ``radius`` of it, the neighbourhood :func:`scan_normals` reads."""
    n = points.shape[0]
    r2 = radius * radius
    for k in range(n):
        lo, hi = scan_run(points, k, r2)
        support[k] = hi - lo + 1


@njit(cache=True)
def hit_information(pose, points, normals, support, min_support, occ, x0, y0, res):
    """``(ratio, vx, vy, hits)`` of the endpoints that fall on occupied cells of the bitmap
    ``occ`` (origin ``x0, y0``, cells of ``res``) under ``pose``, as :func:`match_information`
    (the yaw eliminated, ``vx >= 0``, ratio ``-1`` without information). An endpoint with a
    surface normal ``n`` (vehicle frame) is a point-to-line residual, Jacobian ``(n, r x n)``
    (``n`` and the lever arm ``r`` rotated by the yaw): it pins the position across its surface
    only. One without a normal but with ``min_support`` neighbours or more (``support``, from
    :func:`scan_support`: a corner, clutter) is a point-to-point residual: it pins both
    directions. One with fewer (a sparse far endpoint, whose surface the scan does not show)
    counts nothing. The cells are those of the correlation search (:mod:`.kernels`)."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    rows = occ.shape[0]
    cols = occ.shape[1]
    a00 = 0.0
    a01 = 0.0
    a02 = 0.0
    a11 = 0.0
    a12 = 0.0
    a22 = 0.0
    hits = 0
    for k in range(points.shape[0]):
        px = points[k, 0]
        py = points[k, 1]
        wx = c * px - s * py + pose[0]
        wy = s * px + c * py + pose[1]
        fc = (wx - x0) / res
        fr = (wy - y0) / res
        if not (fc >= 0.0 and fr >= 0.0 and fc < cols and fr < rows):
            continue
        if occ[int(math.floor(fr)), int(math.floor(fc))] & 1 == 0:
            continue
        hits += 1
        has_normal = normals[k, 0] != 0.0 or normals[k, 1] != 0.0
        if not has_normal and support[k] < min_support:
            continue
        rx = c * px - s * py
        ry = s * px + c * py
        nx = c * normals[k, 0] - s * normals[k, 1]
        ny = s * normals[k, 0] + c * normals[k, 1]
        if has_normal:
            jt = rx * ny - ry * nx
            a00 += nx * nx
            a01 += nx * ny
            a02 += nx * jt
            a11 += ny * ny
            a12 += ny * jt
            a22 += jt * jt
        else:
            # two residuals, along x and along y
            a00 += 1.0
            a02 -= ry
            a11 += 1.0
            a12 += rx
            a22 += rx * rx + ry * ry
    ratio, vx, vy = _ratio_and_direction(a00, a01, a02, a11, a12, a22)
    return ratio, vx, vy, hits
