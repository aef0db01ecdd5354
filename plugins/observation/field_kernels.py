"""Numba kernels of the likelihood-field observation model.

The field ``D`` holds, at the centre of each cell of a crop of the occupancy bitmap, the Euclidean
distance in cells to the centre of the nearest occupied cell, clipped at ``cut``: ``D[i, j]``
belongs to bitmap cell ``(r0 + i, c0 + j)``, i.e. to the world point
``(x0 + (c0 + j + 0.5) * res, y0 + (r0 + i + 0.5) * res)``. Between centres it is interpolated
bilinearly, so it is continuous, with a gradient of about one cell per cell near the walls, and a
scan can be aligned to it to a fraction of a cell (the idea of Kohlbrecher et al.'s Hector SLAM
matcher and of chamfer matching).

For a pose ``xi = (x, y, yaw)`` and vehicle-frame points ``p_k``, ``d_k = D(R(yaw) p_k + t)``.
:func:`refine` minimises ``sum_k w_k d_k^2 + (xi - xi0)' L (xi - xi0)`` by Gauss-Newton steps, the
weights ``w_k = exp(-d_k^2 / (2 sigma^2))`` recomputed at each step (iteratively reweighted least
squares: endpoints far from any mapped wall, e.g. on a new building, hardly pull), and
``L = diag(lam_xy, lam_xy, lam_yaw)`` a damping toward the predicted pose ``xi0`` for the
directions the scan leaves open (along a straight wall). Only the endpoints that fall on known
cells (observed at least once) under *every* particle's pose take part (:func:`common_known`),
for every particle alike: at the frontier of what has been seen (the newest part of a wall, just
beyond its mapped end) a pose shifted outward would lose endpoints to unknown cells and one
shifted inward gain them, a bias toward the mapped part that the filter would otherwise follow
at every scan. (With ``own``, each pose uses the endpoints on known cells under itself: for
particles spread over metres, after poor odometry, few endpoints are known under all of them.)
The score of a pose is
``sum_k exp(-r_k^2 / (2 sigma^2))`` over ``d_k < cut``: its endpoints on occupied cells, counted
smoothly.

Residual. With no normal, ``r_k = d_k``. With a surface normal ``n_k`` for the endpoint (from
its neighbours in the scan, :func:`scan_normals`, or else from the occupied cells around its
nearest occupied cell, :func:`map_normals`), ``r_k = d_k (R n_k . g_k)``, ``g_k`` the field's unit
gradient: the distance from the endpoint to the line through its nearest occupied cell along the
surface (point-to-plane rather than point-to-point, as in ICP). The difference matters at the
newest, not yet mapped part of a wall beside the road: its endpoints' nearest occupied cell is the
wall's mapped end, behind them, and with ``r_k = d_k`` they pull the pose back along the wall at
every scan; the map is then extended from the pulled-back pose, and the next scan's newest
endpoints pull again (on the simulator, one particle with the map built as it goes drifted 5 m
back in 30 s on perfect sensors, against 0.1 m with the map from the true poses).
"""

from __future__ import annotations

import math

from numba import njit, prange


@njit(cache=True, inline="always")
def _sample(field, u, v, far):
    """Bilinear value and gradient (per cell) of ``field`` at fractional index ``(v, u)``
    (``far`` outside the field)."""
    n_rows = field.shape[0]
    n_cols = field.shape[1]
    if not (u >= 0.0 and v >= 0.0 and u < n_cols - 1 and v < n_rows - 1):
        return far, 0.0, 0.0
    j = int(u)
    i = int(v)
    a = u - j
    b = v - i
    f00 = field[i, j]
    f01 = field[i, j + 1]
    f10 = field[i + 1, j]
    f11 = field[i + 1, j + 1]
    val = (1.0 - b) * ((1.0 - a) * f00 + a * f01) + b * ((1.0 - a) * f10 + a * f11)
    du = (1.0 - b) * (f01 - f00) + b * (f11 - f10)
    dv = (1.0 - a) * (f10 - f00) + a * (f11 - f01)
    return val, du, dv


@njit(cache=True, inline="always")
def _known(known, u, v):
    """Whether the cell under fractional field index ``(v, u)`` was ever observed (outside the
    crop: no)."""
    i = math.floor(v + 0.5)
    j = math.floor(u + 0.5)
    if i < 0 or j < 0 or i >= known.shape[0] or j >= known.shape[1]:
        return False
    return known[i, j] != 0


@njit(cache=True, inline="always")
def _residual(field, u, v, cut, rx, ry, c, s, nx, ny, inv_res):
    """Residual (cells) of one endpoint and its derivatives by (x, y, yaw) of the pose.

    With no normal (``nx = ny = 0``): the field distance ``d`` (point to nearest occupied cell).
    With the endpoint's surface normal ``n`` (vehicle frame): ``d`` projected on the rotated
    normal, ``r = d * (R n . g)`` with ``g`` the field's unit gradient, i.e. the distance from the
    endpoint to the line through its nearest occupied cell along the endpoint's surface. An
    endpoint on the unmapped continuation of a mapped wall then pulls across the wall only, not
    back along it toward the wall's mapped end. Returns ``(d, r, jx, jy, jt)``.
    """
    d, du, dv = _sample(field, u, v, cut)
    if nx != 0.0 or ny != 0.0:
        gn = math.sqrt(du * du + dv * dv)
        if gn > 1e-9:
            gx = du / gn
            gy = dv / gn
            wx = c * nx - s * ny
            wy = s * nx + c * ny
            jx = wx * inv_res
            jy = wy * inv_res
            jt = jx * (-ry) + jy * rx + d * (wx * gy - wy * gx)
            return d, d * (wx * gx + wy * gy), jx, jy, jt
    jx = du * inv_res
    jy = dv * inv_res
    return d, d, jx, jy, jx * (-ry) + jy * rx


@njit(cache=True)
def common_known(poses, points, known, ox, oy, inv_res, use):
    """``use[k] = 1`` where endpoint ``k`` falls on a known cell under every pose, else 0;
    returns the number of such endpoints."""
    n = 0
    for k in range(points.shape[0]):
        use[k] = 1
    for p in range(poses.shape[0]):
        c = math.cos(poses[p, 2])
        s = math.sin(poses[p, 2])
        for k in range(points.shape[0]):
            if use[k] == 0:
                continue
            px = points[k, 0]
            py = points[k, 1]
            u = (c * px - s * py + poses[p, 0] - ox) * inv_res
            v = (s * px + c * py + poses[p, 1] - oy) * inv_res
            if not _known(known, u, v):
                use[k] = 0
    for k in range(points.shape[0]):
        n += use[k]
    return n


@njit(cache=True)
def field_score(pose, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2, cut):
    """``sum_k exp(-r_k^2 / (2 sigma^2))`` over the endpoints nearer than ``cut`` cells to an
    occupied cell (``r_k``: :func:`_residual` with the endpoint's normal, ``(0, 0)`` for none):
    the number of endpoints on occupied cells, counted smoothly (0..K). The endpoints are those
    with ``use[k]``, or with ``own``, those on known cells under ``pose``."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    total = 0.0
    for k in range(points.shape[0]):
        if not own and use[k] == 0:
            continue
        px = points[k, 0]
        py = points[k, 1]
        rx = c * px - s * py
        ry = s * px + c * py
        u = (rx + pose[0] - ox) * inv_res
        v = (ry + pose[1] - oy) * inv_res
        if own and not _known(known, u, v):
            continue
        d, r, jx, jy, jt = _residual(field, u, v, cut, rx, ry, c, s, normals[k, 0], normals[k, 1],
                                     inv_res)
        if d < cut:
            total += math.exp(-r * r * inv_two_sigma2)
    return total


@njit(cache=True, inline="always")
def _sym2_eigenvalues(a, b, c):
    """``(small, big)``: the eigenvalues of the symmetric 2x2 matrix ``[[a, b], [b, c]]``."""
    half_tr = 0.5 * (a + c)
    root = math.sqrt(max(0.0, 0.25 * (a - c) ** 2 + b * b))
    return half_tr - root, half_tr + root


@njit(cache=True, inline="always")
def _sym2_unit_vector(a, b, c, lam):
    """The unit eigenvector of ``[[a, b], [b, c]]`` for its eigenvalue ``lam``, from whichever of
    ``(b, lam - a)`` and ``(lam - c, b)`` is better conditioned; ``(0, 0)`` if it vanishes."""
    vx = b
    vy = lam - a
    if abs(a - lam) < abs(c - lam):
        vx = lam - c
        vy = b
    norm = math.sqrt(vx * vx + vy * vy)
    if norm <= 0.0:
        return 0.0, 0.0
    return vx / norm, vy / norm


@njit(cache=True, inline="always")
def _translation_information(a00, a01, a02, a11, a12, a22):
    """``(small, big, s00, s01, s11)``: the translation block of the normal matrix with the yaw
    eliminated (see :func:`weak_direction`) and its eigenvalues."""
    s00 = a00
    s01 = a01
    s11 = a11
    if a22 > 0.0:
        s00 -= a02 * a02 / a22
        s01 -= a02 * a12 / a22
        s11 -= a12 * a12 / a22
    small, big = _sym2_eigenvalues(s00, s01, s11)
    return small, big, s00, s01, s11


@njit(cache=True, inline="always")
def weak_direction(a00, a01, a02, a11, a12, a22, ratio, min_info):
    """The translation direction the endpoints leave open, from their Gauss-Newton normal matrix
    ``A = J' W J`` (without the prior; rows x, y in metres, yaw in radians).

    The translation's information with the yaw free is the Schur complement
    ``S = A_tt - a_t a_t' / a22`` (``a_t = (a02, a12)``); ``S``'s eigenvalues share one unit, so
    their ratio is a property of the geometry alone (a straight corridor: ~0; a room: ~1).
    Returns ``(vx, vy)``, the unit eigenvector of the smaller eigenvalue when that is below
    ``ratio`` times the larger one or below ``min_info`` (per square metre: ``n / res^2`` is the
    information of ``n`` endpoints on a wall square to the direction), else ``(0, 0)`` (also
    when the endpoints give no information). This is the degeneracy test of Zhang, Kaess and
    Singh (2016) on the translation block."""
    small, big, s00, s01, s11 = _translation_information(a00, a01, a02, a11, a12, a22)
    if not big > 0.0 or (small >= ratio * big and small >= min_info):
        return 0.0, 0.0
    return _sym2_unit_vector(s00, s01, s11, small)


@njit(cache=True)
def _normal_matrix(pose, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2, cut):
    """The endpoints' Gauss-Newton normal matrix ``J' W J`` at ``pose`` (no prior), as
    :func:`_refine_one` builds it: ``(a00, a01, a02, a11, a12, a22)``, rows x, y (per metre) and
    yaw (per radian), residuals in cells."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    a00 = 0.0
    a01 = 0.0
    a02 = 0.0
    a11 = 0.0
    a12 = 0.0
    a22 = 0.0
    for k in range(points.shape[0]):
        if not own and use[k] == 0:
            continue
        px = points[k, 0]
        py = points[k, 1]
        rx = c * px - s * py
        ry = s * px + c * py
        u = (rx + pose[0] - ox) * inv_res
        v = (ry + pose[1] - oy) * inv_res
        if own and not _known(known, u, v):
            continue
        d, r, jx, jy, jt = _residual(field, u, v, cut, rx, ry, c, s, normals[k, 0], normals[k, 1],
                                     inv_res)
        if d >= cut:
            continue
        w = math.exp(-r * r * inv_two_sigma2)
        a00 += w * jx * jx
        a01 += w * jx * jy
        a02 += w * jx * jt
        a11 += w * jy * jy
        a12 += w * jy * jt
        a22 += w * jt * jt
    return a00, a01, a02, a11, a12, a22


@njit(cache=True, inline="always")
def gauss_newton_step(h00, h01, h02, h11, h12, h22, g0, g1, g2, max_step_xy, max_step_yaw):
    """One damped Gauss-Newton step: ``(ok, ex, ey, eyaw, n)`` solving the symmetric 3x3 system
    ``H e = g`` by Cholesky (``H`` is positive definite when the damping is positive; ``ok`` is
    False when rounding made it not), the position step clipped to ``max_step_xy`` in length and
    the yaw step to ``max_step_yaw``; ``n`` is the position step's length before the clip (what
    the callers' convergence test reads). Shared by this model's refinement and ``rbpf``'s per-tile one,
    so that both take the same steps from the same sums."""
    l00 = math.sqrt(h00)
    l10 = h01 / l00
    l20 = h02 / l00
    d11 = h11 - l10 * l10
    if d11 <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    l11 = math.sqrt(d11)
    l21 = (h12 - l20 * l10) / l11
    d22 = h22 - l20 * l20 - l21 * l21
    if d22 <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    l22 = math.sqrt(d22)
    z0 = g0 / l00
    z1 = (g1 - l10 * z0) / l11
    z2 = (g2 - l20 * z0 - l21 * z1) / l22
    e2 = z2 / l22
    e1 = (z1 - l21 * e2) / l11
    e0 = (z0 - l10 * e1 - l20 * e2) / l00
    n = math.sqrt(e0 * e0 + e1 * e1)
    if n > max_step_xy:
        e0 *= max_step_xy / n
        e1 *= max_step_xy / n
    if e2 > max_step_yaw:
        e2 = max_step_yaw
    elif e2 < -max_step_yaw:
        e2 = -max_step_yaw
    return True, e0, e1, e2, n


@njit(cache=True)
def _refine_one(pose, anchor, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2, cut,
                lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw, degenerate_ratio, degenerate_min_info):
    """Gauss-Newton on one pose (in place); returns the field score at the final pose.

    With ``degenerate_ratio > 0`` or ``degenerate_min_info > 0``, the endpoints' normal matrix is taken at the refined pose
    (:func:`_normal_matrix`; at the optimum, where the weights mean what they say: away from it,
    endpoints beyond the field's clip make any pose look degenerate), and where it has a weak
    direction (:func:`weak_direction`) the pose's position along that direction is put back to
    that of ``anchor`` (the motion model's prediction, before any whole-cell search): along a
    corridor the scan says nothing, and the pose keeps the odometry's position there rather
    than following the field's noise (or the search's move) along the walls. Across it, and in
    yaw, the refined values stay (in a degenerate geometry the cost does not change along it)."""
    x0 = pose[0]
    y0 = pose[1]
    t0 = pose[2]
    for _ in range(iterations):
        c = math.cos(pose[2])
        s = math.sin(pose[2])
        h00 = lam_xy
        h11 = lam_xy
        h22 = lam_yaw
        h01 = 0.0
        h02 = 0.0
        h12 = 0.0
        g0 = -lam_xy * (pose[0] - x0)
        g1 = -lam_xy * (pose[1] - y0)
        g2 = -lam_yaw * (pose[2] - t0)
        for k in range(points.shape[0]):
            if not own and use[k] == 0:
                continue
            px = points[k, 0]
            py = points[k, 1]
            rx = c * px - s * py
            ry = s * px + c * py
            u = (rx + pose[0] - ox) * inv_res
            v = (ry + pose[1] - oy) * inv_res
            if own and not _known(known, u, v):
                continue
            # the residual (cells) as a function of (x, y, yaw) in metres and radians
            d, r, jx, jy, jt = _residual(field, u, v, cut, rx, ry, c, s, normals[k, 0],
                                         normals[k, 1], inv_res)
            if d >= cut:
                continue
            w = math.exp(-r * r * inv_two_sigma2)
            wd = w * r
            g0 -= jx * wd
            g1 -= jy * wd
            g2 -= jt * wd
            h00 += w * jx * jx
            h01 += w * jx * jy
            h02 += w * jx * jt
            h11 += w * jy * jy
            h12 += w * jy * jt
            h22 += w * jt * jt
        ok, e0, e1, e2, n = gauss_newton_step(h00, h01, h02, h11, h12, h22, g0, g1, g2, max_step_xy,
                                              max_step_yaw)
        if not ok:
            break
        pose[0] += e0
        pose[1] += e1
        pose[2] += e2
        if n < 1e-4 and abs(e2) < 1e-6:
            break
    if (degenerate_ratio > 0.0 or degenerate_min_info > 0.0) and iterations > 0:
        a00, a01, a02, a11, a12, a22 = _normal_matrix(pose, points, normals, use, known, own, field, ox, oy,
                                                      inv_res, inv_two_sigma2, cut)
        vx, vy = weak_direction(a00, a01, a02, a11, a12, a22, degenerate_ratio,
                                degenerate_min_info)
        if vx != 0.0 or vy != 0.0:
            # back to the anchor along the open direction: the position's offset from it, less
            # its part along (vx, vy)
            along = (pose[0] - anchor[0]) * vx + (pose[1] - anchor[1]) * vy
            pose[0] -= along * vx
            pose[1] -= along * vy
    a = pose[2] + math.pi
    pose[2] = a - 2.0 * math.pi * math.floor(a / (2.0 * math.pi)) - math.pi
    return field_score(pose, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2, cut)


@njit(cache=True, parallel=True)
def refine(poses, anchors, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2, cut,
           lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw, degenerate_ratio, degenerate_min_info,
           scores):
    """:func:`_refine_one` for every particle (in parallel); ``scores[p]`` = field score.
    ``anchors`` ``(N, 3)``: each pose's prediction (read only with the degeneracy test on)."""
    for p in prange(poses.shape[0]):
        scores[p] = _refine_one(poses[p], anchors[p], points, normals, use, known, own, field, ox, oy, inv_res,
                                inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw,
                                degenerate_ratio, degenerate_min_info)


@njit(cache=True)
def refine_serial(poses, anchors, points, normals, use, known, own, field, ox, oy, inv_res, inv_two_sigma2,
                  cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw, degenerate_ratio,
                  degenerate_min_info, scores):
    """:func:`refine` on the calling thread (the same result)."""
    for p in range(poses.shape[0]):
        scores[p] = _refine_one(poses[p], anchors[p], points, normals, use, known, own, field, ox, oy, inv_res,
                                inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw,
                                degenerate_ratio, degenerate_min_info)


@njit(cache=True, inline="always")
def _minor_axis(n, sx, sy, sxx, sxy, syy, max_flatness):
    """Unit minor axis of ``n`` 2-D points given their sums (``sx = sum x``, ``sxy = sum x*y``, ...),
    or ``(0, 0)`` when their spread along it exceeds ``max_flatness`` times their spread along
    the major axis (standard deviations) or they do not spread at all."""
    mx = sx / n
    my = sy / n
    sxx = sxx - n * mx * mx
    sxy = sxy - n * mx * my
    syy = syy - n * my * my
    small, big = _sym2_eigenvalues(sxx, sxy, syy)
    if big <= 0.0 or small > max_flatness * max_flatness * big:
        return 0.0, 0.0
    return _sym2_unit_vector(sxx, sxy, syy, small)


@njit(cache=True, inline="always")
def scan_run(points, k, r2):
    """``(lo, hi)``: the run of consecutive endpoints ``points[lo:hi + 1]`` around endpoint ``k``
    that lie within ``sqrt(r2)`` of it (the run stops at the first one farther away)."""
    n = points.shape[0]
    lo = k
    while lo > 0:
        dx = points[lo - 1, 0] - points[k, 0]
        dy = points[lo - 1, 1] - points[k, 1]
        if dx * dx + dy * dy > r2:
            break
        lo -= 1
    hi = k
    while hi < n - 1:
        dx = points[hi + 1, 0] - points[k, 0]
        dy = points[hi + 1, 1] - points[k, 1]
        if dx * dx + dy * dy > r2:
            break
        hi += 1
    return lo, hi


@njit(cache=True)
def scan_normals(points, radius, min_points, max_flatness, normals):
    """Unit surface normals of a scan's endpoints (vehicle frame), from its neighbours in beam
    order.

    The neighbours of endpoint ``k`` are the run of consecutive endpoints on either side of it
    that lie within ``radius`` of it (the run stops at the first one farther away: a depth jump
    ends the surface). Their principal axes give the surface direction; the normal is the minor
    one. ``normals[k] = (0, 0)`` (none) with fewer than ``min_points`` neighbours (``k``
    included) or when the spread across the surface exceeds ``max_flatness`` times the spread
    along it (standard deviations: a corner, a bush). Returns the number of normals found.
    """
    n = points.shape[0]
    r2 = radius * radius
    found = 0
    for k in range(n):
        normals[k, 0] = 0.0
        normals[k, 1] = 0.0
        lo, hi = scan_run(points, k, r2)
        m = hi - lo + 1
        if m < min_points:
            continue
        sx = 0.0
        sy = 0.0
        sxx = 0.0
        sxy = 0.0
        syy = 0.0
        for j in range(lo, hi + 1):
            ax = points[j, 0] - points[k, 0]  # about the endpoint: no cancellation far out
            ay = points[j, 1] - points[k, 1]
            sx += ax
            sy += ay
            sxx += ax * ax
            sxy += ax * ay
            syy += ay * ay
        ex, ey = _minor_axis(m, sx, sy, sxx, sxy, syy, max_flatness)
        if ex == 0.0 and ey == 0.0:
            continue
        normals[k, 0] = ex
        normals[k, 1] = ey
        found += 1
    return found


@njit(cache=True)
def map_normals(points, pose, field, ox, oy, inv_res, reach, radius, min_cells, max_flatness,
                normals):
    """Fill in the normals the scan could not give (rows of ``normals`` that are ``(0, 0)``) from
    the map: the principal axes of the occupied cells within ``radius`` cells of the occupied cell
    nearest to the endpoint (within ``reach`` cells) under ``pose``, rotated into the vehicle
    frame. The occupied cells are those of the distance ``field`` at 0 (its own crop of the bitmap:
    no second copy); cell ``(i, j)`` has its centre at ``(ox + j / inv_res, oy + i / inv_res)``.
    A wall's mapped end then gives the endpoints on its unmapped continuation the wall's normal;
    an isolated cell (a pole) or a corner gives none.
    Returns the number of normals filled in."""
    n_rows = field.shape[0]
    n_cols = field.shape[1]
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    rr = int(math.ceil(reach))
    rad = int(math.ceil(radius))
    r2 = radius * radius
    filled = 0
    for k in range(points.shape[0]):
        if normals[k, 0] != 0.0 or normals[k, 1] != 0.0:
            continue
        px = points[k, 0]
        py = points[k, 1]
        u = (c * px - s * py + pose[0] - ox) * inv_res
        v = (s * px + c * py + pose[1] - oy) * inv_res
        ci = int(math.floor(v + 0.5))
        cj = int(math.floor(u + 0.5))
        best = reach * reach
        bi = -1
        bj = -1
        for i in range(max(0, ci - rr), min(n_rows, ci + rr + 1)):
            for j in range(max(0, cj - rr), min(n_cols, cj + rr + 1)):
                if field[i, j] != 0.0:
                    continue
                dd = (i - v) * (i - v) + (j - u) * (j - u)
                if dd < best:
                    best = dd
                    bi = i
                    bj = j
        if bi < 0:
            continue
        m = 0
        sx = 0.0
        sy = 0.0
        sxx = 0.0
        sxy = 0.0
        syy = 0.0
        for i in range(max(0, bi - rad), min(n_rows, bi + rad + 1)):
            for j in range(max(0, bj - rad), min(n_cols, bj + rad + 1)):
                if field[i, j] == 0.0 and (i - bi) * (i - bi) + (j - bj) * (j - bj) <= r2:
                    ax = float(j - bj)
                    ay = float(i - bi)
                    m += 1
                    sx += ax
                    sy += ay
                    sxx += ax * ax
                    sxy += ax * ay
                    syy += ay * ay
        if m < min_cells:
            continue
        ex, ey = _minor_axis(m, sx, sy, sxx, sxy, syy, max_flatness)
        if ex == 0.0 and ey == 0.0:
            continue
        # world -> vehicle frame
        normals[k, 0] = c * ex + s * ey
        normals[k, 1] = -s * ex + c * ey
        filled += 1
    return filled
