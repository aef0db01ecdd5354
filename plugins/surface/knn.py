"""Nearest neighbours of 3D points in numba: a k-d tree, its k nearest neighbour query, and the
cloud cleaning built on them and on the grid of :mod:`pfslam.plugins.surface.lattice`
(:func:`clean_kernel`).

The cleaning keeps the points Open3D's ``remove_statistical_outlier`` keeps and gives the normals
of its ``estimate_normals``; one search per point serves both steps. On the texture pass's voxel
clouds the grid finds the neighbours in about 0.6 of the tree's CPU time, the whole cleaning the
same (city loop, 1.27 M points: 1.8-2.0 s against 3.2-3.3 s; tiny, 38 k: 0.047 s against 0.08 s),
with the same output to the bit.

The tree is balanced: each node splits its points at the median of the axis of largest extent
(quickselect), down to leaves of at most :data:`LEAF` points. A query walks it depth first,
nearer child first, and skips a child whose splitting plane lies farther than the current k-th
distance; the distances it returns are exact (of equally distant points, either may be returned).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from pfslam.plugins.surface.lattice import (PAD, axis_bound, build_coarse, build_grid, coarse_query, covered,
                                            grid_query, insert, scan, unkey)

#: points per leaf of the tree
LEAF = 12


@njit(cache=True, nogil=True)
def _select(pts, perm, lo, hi, k, axis):
    """Reorder ``perm[lo:hi]`` so that ``perm[k]`` holds the point of rank ``k - lo`` along
    ``axis``, the smaller ones before it and the larger after (quickselect, middle pivot)."""
    while hi - lo > 1:
        pivot = pts[perm[(lo + hi) // 2], axis]
        i, j = lo, hi - 1
        while i <= j:
            while pts[perm[i], axis] < pivot:
                i += 1
            while pts[perm[j], axis] > pivot:
                j -= 1
            if i <= j:
                perm[i], perm[j] = perm[j], perm[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j + 1
        elif k >= i:
            lo = i
        else:
            return


@njit(cache=True, nogil=True)
def build_tree(pts):
    """``(perm, nodes, split)``: a k-d tree of ``pts`` (N, 3). Node ``m`` covers
    ``perm[nodes[m, 0]:nodes[m, 1]]``; an inner node has children ``nodes[m, 3]`` and
    ``nodes[m, 4]`` split on axis ``nodes[m, 2]`` at ``split[m]`` (left <= split <= right); a
    leaf has ``nodes[m, 3] == -1``. Node 0 is the root."""
    n = pts.shape[0]
    perm = np.arange(n)
    cap = 2 * (n // LEAF + 1) * 2 + 1
    nodes = np.full((cap, 5), -1, np.int64)
    split = np.zeros(cap, np.float64)
    nodes[0, 0], nodes[0, 1] = 0, n
    stack = np.empty(128, np.int64)
    stack[0] = 0
    top = 1
    n_nodes = 1
    while top > 0:
        top -= 1
        m = stack[top]
        lo, hi = nodes[m, 0], nodes[m, 1]
        if hi - lo <= LEAF:
            continue
        axis = 0
        best = -1.0
        for a in range(3):
            mn, mx = np.inf, -np.inf
            for t in range(lo, hi):
                v = pts[perm[t], a]
                mn = min(mn, v)
                mx = max(mx, v)
            if mx - mn > best:
                best, axis = mx - mn, a
        mid = (lo + hi) // 2
        _select(pts, perm, lo, hi, mid, axis)
        nodes[m, 2] = axis
        split[m] = pts[perm[mid], axis]
        left, right = n_nodes, n_nodes + 1
        n_nodes += 2
        nodes[left, 0], nodes[left, 1] = lo, mid
        nodes[right, 0], nodes[right, 1] = mid, hi
        nodes[m, 3], nodes[m, 4] = left, right
        stack[top] = left
        stack[top + 1] = right
        top += 2
    return perm, nodes[:n_nodes], split[:n_nodes]


@njit(cache=True, nogil=True)
def query_knn(pts, perm, nodes, split, q, k, max_d2, out_d2, out_i):
    """The up to ``k`` points of the tree nearest to ``q`` (3,) at squared distances below
    ``max_d2`` (``inf``: any): their squared distances and indices, nearest first, in
    ``out_d2`` / ``out_i``; returns how many."""
    count = 0
    worst = max_d2
    stack = np.empty(128, np.int64)
    bound = np.empty(128, np.float64)
    stack[0] = 0
    bound[0] = 0.0
    top = 1
    while top > 0:
        top -= 1
        m = stack[top]
        lower = bound[top]
        if lower >= worst:
            continue
        if nodes[m, 3] == -1:
            for t in range(nodes[m, 0], nodes[m, 1]):
                j = perm[t]
                dx = pts[j, 0] - q[0]
                dy = pts[j, 1] - q[1]
                dz = pts[j, 2] - q[2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 >= worst:
                    continue
                count = insert(d2, j, k, count, out_d2, out_i)  # the sorted list keeps at most k
                if count == k:
                    worst = out_d2[k - 1]
            continue
        diff = q[nodes[m, 2]] - split[m]
        near, far = (nodes[m, 3], nodes[m, 4]) if diff <= 0.0 else (nodes[m, 4], nodes[m, 3])
        stack[top], bound[top] = far, max(lower, diff * diff)
        stack[top + 1], bound[top + 1] = near, lower
        top += 2
    return count


@njit(cache=True, nogil=True)
def _smallest_eigenvector(c00, c01, c02, c11, c12, c22):
    """Unit eigenvector ``(x, y, z)`` of the smallest eigenvalue of the symmetric 3x3 matrix of
    the entries ``cij`` ((0, 0, 0) when it is not determined: fewer than two independent
    directions). Scalars throughout: no array is allocated per point."""
    scale = max(abs(c00), abs(c01), abs(c02), abs(c11), abs(c12), abs(c22))
    if scale == 0.0:
        return 0.0, 0.0, 0.0
    a00, a01, a02 = c00 / scale, c01 / scale, c02 / scale
    a11, a12, a22 = c11 / scale, c12 / scale, c22 / scale
    # eigenvalues of a symmetric 3x3 matrix in closed form (trigonometric solution)
    p1 = a01 ** 2 + a02 ** 2 + a12 ** 2
    tr = (a00 + a11 + a22) / 3.0
    p2 = (a00 - tr) ** 2 + (a11 - tr) ** 2 + (a22 - tr) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    if p == 0.0:
        return 0.0, 0.0, 0.0  # a multiple of the identity: every direction
    b00, b01, b02 = (a00 - tr) / p, a01 / p, a02 / p  # (a - tr I) / p
    b11, b12, b22 = (a11 - tr) / p, a12 / p, (a22 - tr) / p
    r = (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)) / 2.0
    r = min(1.0, max(-1.0, r))
    phi = np.arccos(r) / 3.0
    lam = tr + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)  # the smallest
    m00, m11, m22 = a00 - lam, a11 - lam, a22 - lam  # m = a - lam I, symmetric
    # the eigenvector is orthogonal to the rows of m: the longest cross product of two of them
    # (rows 0 x 1, 0 x 2, 1 x 2; the first of equal lengths)
    x = y = z = best = 0.0
    x2, y2, z2 = a01 * a12 - a02 * m11, a02 * a01 - m00 * a12, m00 * m11 - a01 * a01
    nn = x2 * x2 + y2 * y2 + z2 * z2
    if nn > best:
        best, x, y, z = nn, x2, y2, z2
    x2, y2, z2 = a01 * m22 - a02 * a12, a02 * a02 - m00 * m22, m00 * a12 - a01 * a02
    nn = x2 * x2 + y2 * y2 + z2 * z2
    if nn > best:
        best, x, y, z = nn, x2, y2, z2
    x2, y2, z2 = m11 * m22 - a12 * a12, a12 * a02 - a01 * m22, a01 * a12 - m11 * a02
    nn = x2 * x2 + y2 * y2 + z2 * z2
    if nn > best:
        best, x, y, z = nn, x2, y2, z2
    if best <= 1e-24:
        return 0.0, 0.0, 0.0
    s = np.sqrt(best)
    return x / s, y / s, z / s


@njit(cache=True, nogil=True)
def _normal(pts, idx, c):
    """The unit normal ``(x, y, z)`` of the points ``pts[idx[:c]]`` (covariance, smallest
    eigenvector), turned up (z >= 0); (0, 0, 1) for fewer than 3 points or when it is not
    determined."""
    x = y = z = 0.0
    if c >= 3:
        mx = my = mz = 0.0
        for t in range(c):
            j = idx[t]
            mx += pts[j, 0]
            my += pts[j, 1]
            mz += pts[j, 2]
        mx, my, mz = mx / c, my / c, mz / c
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        for t in range(c):
            j = idx[t]
            d0, d1, d2 = pts[j, 0] - mx, pts[j, 1] - my, pts[j, 2] - mz
            c00 += d0 * d0
            c01 += d0 * d1
            c02 += d0 * d2
            c11 += d1 * d1
            c12 += d1 * d2
            c22 += d2 * d2
        x, y, z = _smallest_eigenvector(c00 / c, c01 / c, c02 / c, c11 / c, c12 / c, c22 / c)
    if x == 0.0 and y == 0.0 and z == 0.0:
        z = 1.0
    if z < 0.0:
        x, y, z = -x, -y, -z
    return x, y, z


@njit(cache=True, nogil=True, inline="always")
def _record(t, i, c, d2, idx, neighbours, r2, nb, n_near, avg):
    """Row ``t`` of the lists from the point's ``c`` nearest points (``d2`` / ``idx``, nearest
    first): ``nb[t]`` (int32, -1 past ``c``) and how many lie within ``sqrt(r2)``
    (``n_near[t]``); ``avg[i]``: the mean distance to the first ``neighbours`` (-1 without any)."""
    s = 0.0
    near = 0
    for u in range(c):
        nb[t, u] = idx[u]
        if u < neighbours:
            s += np.sqrt(d2[u])
        if d2[u] < r2:
            near += 1
    for u in range(c, nb.shape[1]):
        nb[t, u] = -1
    n_near[t] = near
    m = min(c, neighbours)
    avg[i] = s / m if m > 0 else -1.0


@njit(cache=True, nogil=True)
def _tree_chunk(spts, order, perm, nodes, split, todo, lo, hi, neighbours, r2, nb, n_near, avg):
    """:func:`_record` of the points at positions ``todo[lo:hi]`` from the tree's k nearest."""
    k = nb.shape[1]
    d2 = np.empty(k)
    idx = np.empty(k, np.int64)
    for u in range(lo, hi):
        t = todo[u]
        c = query_knn(spts, perm, nodes, split, spts[t], k, np.inf, d2, idx)
        _record(t, order[t], c, d2, idx, neighbours, r2, nb, n_near, avg)


@njit(cache=True, nogil=True)
def _coarse_chunk(spts, order, start, keys, dims, base, cell, eps, ckeys, cstart, cells, cdims, todo, lo,
                  hi, neighbours, r2, nb, n_near, avg, unsettled):
    """:func:`_record` of the points at positions ``todo[lo:hi]`` from the coarse cells' k
    nearest (:func:`~pfslam.plugins.surface.lattice.coarse_query`); a point that
    :data:`COARSE_SHELLS` coarse shells do not settle stays marked in ``unsettled``."""
    k = nb.shape[1]
    d2 = np.empty(k)
    idx = np.empty(k, np.int64)
    for u in range(lo, hi):
        t = todo[u]
        c = coarse_query(spts, start, keys, dims, base, cell, eps, ckeys, cstart, cells, cdims, COARSE,
                         spts[t], k, COARSE_SHELLS, d2, idx)
        if c >= 0:
            unsettled[t] = False
            _record(t, order[t], c, d2, idx, neighbours, r2, nb, n_near, avg)


#: cells a side of the coarse cells that serve the points the grid's shells leave, and the
#: coarse shells they scan before leaving a point to the tree (on two-voxel cells: 8 * 0.4 m,
#: 8 shells: a point more than 25 m from its k-th neighbour)
COARSE = 8
COARSE_SHELLS = 8

#: points per grid cell beyond which the tree serves the cloud (a grid cell is scanned by every
#: query next to it); a voxel cloud on cells of two voxels holds at most 8
MAX_CELL_POINTS = 64


#: the columns ``(dx, dy)`` of the cells within :data:`~pfslam.plugins.surface.lattice.PAD`
#: of a cell, its own first
_COLUMNS = np.array(sorted([(x, y) for x in range(-PAD, PAD + 1) for y in range(-PAD, PAD + 1)],
                           key=lambda c: (max(abs(c[0]), abs(c[1])), abs(c[0]) + abs(c[1]))), np.int64)


@njit(cache=True, nogil=True)
def _grid_chunk(spts, order, start, keys, dims, base, cell, eps, c_lo, c_hi, neighbours, r2, nb, n_near,
                avg, unsettled):
    """:func:`_record` of the points of cells ``c_lo..c_hi`` from the grid's k nearest within
    :data:`~pfslam.plugins.surface.lattice.PAD` shells; a point that those do not settle (a
    stray point: its k-th neighbour lies farther) is marked in ``unsettled`` instead.

    The cells are walked in order; the cells around each are found once for all its points, per
    column ``(x + dx, y + dy)`` from a pointer into the sorted keys that only moves forward (the
    keys' order is lexicographic, so the column's first key near cell ``c`` grows with ``c``)."""
    k = nb.shape[1]
    w = PAD
    n_cells = keys.shape[0]
    sy = dims[2]
    sx = dims[1] * dims[2]
    n_cols = _COLUMNS.shape[0]
    ptr = np.empty(n_cols, np.int64)
    for s in range(n_cols):
        key = keys[c_lo] + _COLUMNS[s, 0] * sx + _COLUMNS[s, 1] * sy - w
        lo, hi = 0, n_cells
        while lo < hi:  # the first cell with a key of at least key
            mid = (lo + hi) // 2
            if keys[mid] < key:
                lo = mid + 1
            else:
                hi = mid
        ptr[s] = lo
    side = 2 * w + 1
    near_c = np.empty(27, np.int64)  # the cells of shells 0 and 1: the cell's own first
    near_b = np.empty((27, 3), np.int64)  # their offsets + w (rows of bound)
    far_c = np.empty(side ** 3, np.int64)  # shells 2..w
    far_b = np.empty((side ** 3, 3), np.int64)
    bound = np.empty((3, side))
    d2 = np.empty(k)
    idx = np.empty(k, np.int64)
    f = np.empty(3)
    for c in range(c_lo, c_hi):
        key = keys[c]
        cx, cy, cz = unkey(key, dims)
        n_a = 1
        n_b = 0
        near_c[0] = c
        near_b[0, 0] = near_b[0, 1] = near_b[0, 2] = w
        for s in range(n_cols):
            dx, dy = _COLUMNS[s, 0], _COLUMNS[s, 1]
            first = key + dx * sx + dy * sy - w  # the column's cell at dz = -w
            p = ptr[s]
            while p < n_cells and keys[p] < first:
                p += 1
            ptr[s] = p
            while p < n_cells and keys[p] <= first + 2 * w:
                dz = keys[p] - first - w
                if abs(dx) <= 1 and abs(dy) <= 1 and abs(dz) <= 1:
                    if p != c:
                        near_c[n_a] = p
                        near_b[n_a, 0], near_b[n_a, 1], near_b[n_a, 2] = dx + w, dy + w, dz + w
                        n_a += 1
                else:
                    far_c[n_b] = p
                    far_b[n_b, 0], far_b[n_b, 1], far_b[n_b, 2] = dx + w, dy + w, dz + w
                    n_b += 1
                p += 1
        for t in range(start[c], start[c + 1]):
            qx, qy, qz = spts[t, 0], spts[t, 1], spts[t, 2]
            f[0] = qx - (cx + base[0] - w) * cell
            f[1] = qy - (cy + base[1] - w) * cell
            f[2] = qz - (cz + base[2] - w) * cell
            for a in range(3):
                for d in range(side):
                    bound[a, d] = axis_bound(d - w, f[a], cell, eps)
            count = 0
            worst = np.inf
            for u in range(n_a):
                if bound[0, near_b[u, 0]] + bound[1, near_b[u, 1]] + bound[2, near_b[u, 2]] < worst:
                    j = near_c[u]
                    count, worst = scan(spts, start[j], start[j + 1], qx, qy, qz, k, count, worst, d2, idx)
            done = covered(f, cell, eps, 1, worst)
            if not done:
                for u in range(n_b):
                    if bound[0, far_b[u, 0]] + bound[1, far_b[u, 1]] + bound[2, far_b[u, 2]] < worst:
                        j = far_c[u]
                        count, worst = scan(spts, start[j], start[j + 1], qx, qy, qz, k, count, worst, d2,
                                            idx)
                done = covered(f, cell, eps, w, worst)
            if done:
                _record(t, order[t], count, d2, idx, neighbours, r2, nb, n_near, avg)
            else:
                unsettled[t] = True


@njit(cache=True, nogil=True)
def _normals_chunk(spts, order, grid, start, keys, dims, base, cell, eps, perm, nodes, split, kept,
                   rank, nb, n_near, r2, normal_nn, lo, hi, normals):
    """``normals[rank[order[t]]]`` for the kept points among positions ``lo..hi`` (``kept[t]``;
    see :func:`clean_kernel`); a point that needs more neighbours than its list holds asks the
    grid (``grid``) or the tree."""
    n = spts.shape[0]
    k = nb.shape[1]
    sel = np.empty(normal_nn, np.int64)
    more_d2 = np.empty(0)
    more_i = np.empty(0, np.int64)
    for t in range(lo, hi):
        if not kept[t]:
            continue
        c = 0
        for s in range(n_near[t]):  # the listed points within the radius, nearest first
            if c == normal_nn:
                break
            j = nb[t, s]
            if kept[j]:
                sel[c] = j
                c += 1
        m = k
        while c < normal_nn and n_near[t] == k and m < n:
            # every listed point lies within the radius, some were outliers: more are needed
            m = min(2 * m, n)
            if more_d2.shape[0] < m:
                more_d2 = np.empty(m)
                more_i = np.empty(m, np.int64)
            if grid:
                c_all = grid_query(spts, start, keys, dims, base, cell, eps, spts[t], m, r2, more_d2, more_i)
            else:
                c_all = query_knn(spts, perm, nodes, split, spts[t], m, r2, more_d2, more_i)
            c = 0
            for s in range(c_all):
                if c == normal_nn:
                    break
                if kept[more_i[s]]:
                    sel[c] = more_i[s]
                    c += 1
            if c_all < m:  # all the points within the radius were listed
                break
        row = rank[order[t]]
        normals[row, 0], normals[row, 1], normals[row, 2] = _normal(spts, sel, c)


@njit(cache=True, nogil=True, parallel=True)
def clean_kernel(pts, outliers, neighbours, std_ratio, normal_radius, normal_nn, cell):
    """``(kept indices, normals of the kept points)`` of the cloud ``pts`` (N, 3).

    Outliers (when ``outliers``): a point's mean distance to its ``neighbours`` nearest points
    (itself among them, at 0) is computed for every point; the points whose mean is positive
    and below ``mean + std_ratio * std`` of the positive means (std with Bessel's correction)
    are kept, as by Open3D's ``remove_statistical_outlier``.
    Normals: the eigenvector of the smallest eigenvalue of the covariance of the kept points'
    ``normal_nn`` nearest kept points within ``normal_radius`` (itself included), as by Open3D's
    ``estimate_normals`` of the kept points; (0, 0, 1) with fewer than 3 of them or when it is
    not determined; turned to point up (z >= 0).

    One search per point serves both: a kept point's nearest kept points are its nearest points
    less the outliers among them (a point whose listed neighbours all lie within the radius and
    include outliers is searched again, for more). The search is the sorted grid of
    :mod:`pfslam.plugins.surface.lattice` on cells of edge ``cell`` > 0 (unless a cell holds more
    than :data:`MAX_CELL_POINTS` points), with the k-d tree for the points it leaves (farther than
    :data:`~pfslam.plugins.surface.lattice.PAD` cells from their k-th neighbour), or the tree
    alone (``cell`` <= 0); both find the same distances, and each point's result does not depend
    on how the work is split between threads. The lists take 68 bytes per point (int32 indices
    and a count), the whole kernel about 150 (the grid's sorted copy of the points included).
    """
    n = pts.shape[0]
    k = max(neighbours, normal_nn)
    r2 = normal_radius * normal_radius
    spts, order, start, keys, dims, base, eps = build_grid(pts[:0], 1.0)
    if cell > 0.0:
        spts, order, start, keys, dims, base, eps = build_grid(pts, cell)
    n_cells = keys.shape[0]
    grid = n_cells > 0
    for c in range(n_cells):
        if start[c + 1] - start[c] > MAX_CELL_POINTS:
            grid = False
            break
    if not grid:
        spts, order = pts, np.arange(n)
    nb = np.empty((n, k), np.int32)  # in positions of the sorted cloud, as n_near
    n_near = np.empty(n, np.int32)
    avg = np.empty(n)  # by index
    unsettled = np.zeros(n, np.bool_)
    if grid:
        n_chunks = min(64, n_cells)
        for ch in prange(n_chunks):
            _grid_chunk(spts, order, start, keys, dims, base, cell, eps, (ch * n_cells) // n_chunks,
                        ((ch + 1) * n_cells) // n_chunks, neighbours, r2, nb, n_near, avg, unsettled)
        todo = np.flatnonzero(unsettled)
        if todo.shape[0] > 0:
            ckeys, cstart, cells, cdims = build_coarse(keys, dims, COARSE)
            n_todo = todo.shape[0]
            n_chunks = min(64, n_todo)
            for ch in prange(n_chunks):
                _coarse_chunk(spts, order, start, keys, dims, base, cell, eps, ckeys, cstart, cells, cdims,
                              todo, (ch * n_todo) // n_chunks, ((ch + 1) * n_todo) // n_chunks, neighbours,
                              r2, nb, n_near, avg, unsettled)
            todo = np.flatnonzero(unsettled)
    else:
        todo = np.arange(n)
    perm, nodes, split = build_tree(pts[:0])
    if todo.shape[0] > 0:
        perm, nodes, split = build_tree(spts)
        n_todo = todo.shape[0]
        n_chunks = min(64, n_todo)
        for ch in prange(n_chunks):
            _tree_chunk(spts, order, perm, nodes, split, todo, (ch * n_todo) // n_chunks,
                        ((ch + 1) * n_todo) // n_chunks, neighbours, r2, nb, n_near, avg)
    keep_mask = np.ones(n, np.bool_)
    if outliers:
        valid = 0  # points with a neighbour (every one): the mean and std divide by it
        total = 0.0
        for i in range(n):
            valid += avg[i] >= 0.0
            if avg[i] > 0.0:  # a point on 16 copies of itself (mean 0) is left out of the sums
                total += avg[i]
        mean = total / valid if valid > 0 else 0.0
        sq = 0.0
        for i in range(n):
            if avg[i] > 0.0:
                sq += (avg[i] - mean) ** 2
        std = np.sqrt(sq / (valid - 1)) if valid > 1 else 0.0
        limit = mean + std_ratio * std
        for i in range(n):
            keep_mask[i] = avg[i] > 0.0 and avg[i] < limit
    keep = np.flatnonzero(keep_mask)
    rank = np.empty(n, np.int64)  # a kept point's row of the normals
    kept = np.empty(n, np.bool_)  # by position
    r = 0
    for i in range(n):
        rank[i] = r
        r += keep_mask[i]
    for t in range(n):
        kept[t] = keep_mask[order[t]]
    normals = np.zeros((keep.shape[0], 3))
    n_chunks = min(64, n)
    for ch in prange(n_chunks):
        _normals_chunk(spts, order, grid, start, keys, dims, base, cell, eps, perm, nodes, split, kept,
                       rank, nb, n_near, r2, normal_nn, (ch * n) // n_chunks, ((ch + 1) * n) // n_chunks,
                       normals)
    return keep, normals
