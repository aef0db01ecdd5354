"""Nearest neighbours of 3D points in numba: a k-d tree, its k nearest neighbour query, and the
cloud cleaning built on them (:func:`clean_kernel`).

The cleaning keeps the points Open3D's ``remove_statistical_outlier`` keeps and gives the normals
of its ``estimate_normals`` with a third less CPU time (tiny preset's 50 k-point cloud: 0.15 s
against 0.21 s, both on two threads): one tree and one query per point serve both steps.

The tree is balanced: each node splits its points at the median of the axis of largest extent
(quickselect), down to leaves of at most :data:`LEAF` points. A query walks it depth first,
nearer child first, and skips a child whose splitting plane lies farther than the current k-th
distance; the distances it returns are exact (of equally distant points, either may be returned).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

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
                # insertion into the sorted list (it keeps at most k)
                s = count if count < k else k - 1
                while s > 0 and out_d2[s - 1] > d2:
                    out_d2[s] = out_d2[s - 1]
                    out_i[s] = out_i[s - 1]
                    s -= 1
                out_d2[s] = d2
                out_i[s] = j
                if count < k:
                    count += 1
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
def _smallest_eigenvector(c):
    """Unit eigenvector of the smallest eigenvalue of the symmetric 3x3 ``c`` ((0, 0, 0) when
    it is not determined: fewer than two independent directions)."""
    scale = 0.0
    for i in range(3):
        for j in range(3):
            scale = max(scale, abs(c[i, j]))
    out = np.zeros(3)
    if scale == 0.0:
        return out
    a = c / scale
    # eigenvalues of a symmetric 3x3 matrix in closed form (trigonometric solution)
    p1 = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
    tr = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    p2 = (a[0, 0] - tr) ** 2 + (a[1, 1] - tr) ** 2 + (a[2, 2] - tr) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    if p == 0.0:
        return out  # a multiple of the identity: every direction
    b = (a - tr * np.eye(3)) / p
    r = (b[0, 0] * (b[1, 1] * b[2, 2] - b[1, 2] * b[2, 1]) - b[0, 1] * (b[1, 0] * b[2, 2] - b[1, 2] * b[2, 0])
         + b[0, 2] * (b[1, 0] * b[2, 1] - b[1, 1] * b[2, 0])) / 2.0
    r = min(1.0, max(-1.0, r))
    phi = np.arccos(r) / 3.0
    lam = tr + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)  # the smallest
    m = a - lam * np.eye(3)
    # the eigenvector is orthogonal to the rows of m: the longest cross product of two of them
    best = 0.0
    for i, j in ((0, 1), (0, 2), (1, 2)):
        x = m[i, 1] * m[j, 2] - m[i, 2] * m[j, 1]
        y = m[i, 2] * m[j, 0] - m[i, 0] * m[j, 2]
        z = m[i, 0] * m[j, 1] - m[i, 1] * m[j, 0]
        nn = x * x + y * y + z * z
        if nn > best:
            best = nn
            out[0], out[1], out[2] = x, y, z
    if best <= 1e-24:
        return np.zeros(3)
    return out / np.sqrt(best)


@njit(cache=True, nogil=True)
def _normal(pts, idx, c, cov):
    """The unit normal of the points ``pts[idx[:c]]`` (covariance, smallest eigenvector), turned
    up (z >= 0); (0, 0, 1) for fewer than 3 points or when it is not determined."""
    v = np.zeros(3)
    if c >= 3:
        mx = my = mz = 0.0
        for t in range(c):
            j = idx[t]
            mx += pts[j, 0]
            my += pts[j, 1]
            mz += pts[j, 2]
        mx, my, mz = mx / c, my / c, mz / c
        cov[:] = 0.0
        for t in range(c):
            j = idx[t]
            d0, d1, d2 = pts[j, 0] - mx, pts[j, 1] - my, pts[j, 2] - mz
            cov[0, 0] += d0 * d0
            cov[0, 1] += d0 * d1
            cov[0, 2] += d0 * d2
            cov[1, 1] += d1 * d1
            cov[1, 2] += d1 * d2
            cov[2, 2] += d2 * d2
        cov[1, 0], cov[2, 0], cov[2, 1] = cov[0, 1], cov[0, 2], cov[1, 2]
        v = _smallest_eigenvector(cov / c)
    if v[0] == 0.0 and v[1] == 0.0 and v[2] == 0.0:
        v[2] = 1.0
    if v[2] < 0.0:
        v = -v
    return v


@njit(cache=True, nogil=True)
def _query_chunk(pts, perm, nodes, split, k, neighbours, r2, lo, hi, nb_i, n_near, avg):
    """For points ``lo..hi``: their ``k`` nearest points (``nb_i[i]``, nearest first, int32), how
    many of them lie within ``sqrt(r2)`` (``n_near[i]``) and the mean distance to the first
    ``neighbours`` of them (``avg[i]``, -1 without any)."""
    d2 = np.empty(k)
    idx = np.empty(k, np.int64)
    for i in range(lo, hi):
        c = query_knn(pts, perm, nodes, split, pts[i], k, np.inf, d2, idx)
        s = 0.0
        near = 0
        for t in range(c):
            nb_i[i, t] = idx[t]
            if t < neighbours:
                s += np.sqrt(d2[t])
            if d2[t] < r2:
                near += 1
        for t in range(c, k):
            nb_i[i, t] = -1
        n_near[i] = near
        m = min(c, neighbours)
        avg[i] = s / m if m > 0 else -1.0


@njit(cache=True, nogil=True)
def _normals_chunk(pts, perm, nodes, split, keep, keep_mask, nb_i, n_near, r2, normal_nn, lo, hi,
                   normals):
    """``normals[t]`` for the kept points ``keep[lo:hi]`` (see :func:`clean_kernel`)."""
    k = nb_i.shape[1]
    cov = np.empty((3, 3))
    sel = np.empty(normal_nn, np.int64)
    more_d2 = np.empty(0)
    more_i = np.empty(0, np.int64)
    for t in range(lo, hi):
        i = keep[t]
        c = 0
        for s in range(n_near[i]):  # the listed points within the radius, nearest first
            if c == normal_nn:
                break
            j = nb_i[i, s]
            if keep_mask[j]:
                sel[c] = j
                c += 1
        m = k
        while c < normal_nn and n_near[i] == k and m < pts.shape[0]:
            # every listed point lies within the radius, some were outliers: more are needed
            m = min(2 * m, pts.shape[0])
            if more_d2.shape[0] < m:
                more_d2 = np.empty(m)
                more_i = np.empty(m, np.int64)
            c_all = query_knn(pts, perm, nodes, split, pts[i], m, r2, more_d2, more_i)
            c = 0
            for s in range(c_all):
                if c == normal_nn:
                    break
                if keep_mask[more_i[s]]:
                    sel[c] = more_i[s]
                    c += 1
            if c_all < m:  # all the points within the radius were listed
                break
        normals[t] = _normal(pts, sel, c, cov)


@njit(cache=True, nogil=True, parallel=True)
def clean_kernel(pts, outliers, neighbours, std_ratio, normal_radius, normal_nn):
    """``(kept indices, normals of the kept points)`` of the cloud ``pts`` (N, 3).

    Outliers (when ``outliers``): a point's mean distance to its ``neighbours`` nearest points
    (itself among them, at 0) is computed for every point; the points whose mean is positive
    and below ``mean + std_ratio * std`` of the positive means (std with Bessel's correction)
    are kept, as by Open3D's ``remove_statistical_outlier``.
    Normals: the eigenvector of the smallest eigenvalue of the covariance of the kept points'
    ``normal_nn`` nearest kept points within ``normal_radius`` (itself included), as by Open3D's
    ``estimate_normals`` of the kept points; (0, 0, 1) with fewer than 3 of them or when it is
    not determined; turned to point up (z >= 0).

    One tree and one query per point serve both: a kept point's nearest kept points are its
    nearest points less the outliers among them (a point whose listed neighbours all lie within
    the radius and include outliers is queried again, for more). The lists take 68 bytes per
    point (int32 indices and a count), the whole kernel about 170.
    """
    n = pts.shape[0]
    k = max(neighbours, normal_nn)
    r2 = normal_radius * normal_radius
    perm, nodes, split = build_tree(pts)
    nb_i = np.empty((n, k), np.int32)
    n_near = np.empty(n, np.int32)
    avg = np.empty(n)
    n_chunks = min(64, n)
    for ch in prange(n_chunks):
        _query_chunk(pts, perm, nodes, split, k, neighbours, r2, (ch * n) // n_chunks,
                     ((ch + 1) * n) // n_chunks, nb_i, n_near, avg)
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
    normals = np.zeros((keep.shape[0], 3))
    n_chunks = min(64, keep.shape[0])
    for ch in prange(n_chunks):
        _normals_chunk(pts, perm, nodes, split, keep, keep_mask, nb_i, n_near, r2, normal_nn,
                       (ch * keep.shape[0]) // n_chunks, ((ch + 1) * keep.shape[0]) // n_chunks, normals)
    return keep, normals
