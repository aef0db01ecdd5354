"""Exact k nearest neighbours of 3D points through a sorted grid of cubic cells (numba).

The texture pass's cloud has one point per occupied ``voxel_size`` voxel, so a grid of cells two
voxels wide holds at most 8 points per cell and a point's nearest neighbours lie in the cells
around its own. :func:`build_grid` sorts the points by cell (a radix sort of the cells' keys; a
copy of their coordinates, contiguous per cell) with the cells in lexicographic ``(x, y, z)``
order. A cell's key is a mixed-radix number of its coordinates, which carry a margin of
:data:`PAD` empty cells on every side, so the key of a cell ``(dx, dy, dz)`` away is the key plus
``dx * sx + dy * sy + dz`` and keys keep the cells' lexicographic order.

A query offers to its sorted list the points of the cells in growing cubic shells around its
cell, skipping a cell whose box lies no nearer than the current k-th distance, and stops after
shell ``r`` when no point outside the cube of shells ``0..r`` can be nearer than the k-th
distance (or than the search radius). The distances it finds are exact and computed as the k-d
tree of :mod:`pfslam.plugins.surface.knn` computes them (the same floating-point expression): of
equally distant points either may be listed. Cells are found by binary search over the sorted
keys; :mod:`~pfslam.plugins.surface.knn` walks the cells in order and finds the cells around
each from pointers that only move forward.

Cell membership is ``floor(x / cell)``, which floating point may round across a cell face by an
ulp; every bound is loosened by :data:`SLACK` times the coordinates' magnitude for that.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: empty cells kept around the occupied ones on every side (the shells the walk of
#: :mod:`~pfslam.plugins.surface.knn` looks at), so that no neighbour's coordinate is negative
PAD = 2

#: bits of a key: a grid spans at most 2^62 cells in all
KEY_BITS = 62

#: relative loosening of the cell bounds (floor() and the offsets round by ~1e-16 of |x|)
SLACK = 1e-9

_DIGIT = 11  # bits per pass of the radix sort


@njit(cache=True, nogil=True)
def build_grid(pts, cell):
    """``(spts, order, start, keys, dims, base, eps)`` of ``pts`` (N, 3) on cells of edge
    ``cell``, or ``keys`` empty when the cloud spans more than 2^62 cells (or is empty, or not
    finite).

    The sorted cloud: ``spts[t] = pts[order[t]]``, the cells' points contiguous, by index
    ascending within a cell. Cell ``c`` (in increasing ``keys[c]``) holds the positions
    ``start[c]:start[c + 1]``; its coordinates, relative to the cell ``base - PAD``, are
    ``unkey(keys[c], dims)``, ``dims`` the grid's cells along each axis (margins included).
    ``eps``: the slack of the bounds (:data:`SLACK`)."""
    n = pts.shape[0]
    inv = 1.0 / cell
    ci = np.empty((n, 3), np.int64)
    base = np.zeros(3, np.int64)
    top = np.zeros(3, np.int64)
    big = 0.0
    finite = True
    for i in range(n):
        for a in range(3):
            v = pts[i, a]
            if not np.isfinite(v) or abs(v * inv) > 1e15:
                finite = False
                break
            big = max(big, abs(v))
            c = np.int64(np.floor(v * inv))
            ci[i, a] = c
            if i == 0 or c < base[a]:
                base[a] = c
            if i == 0 or c > top[a]:
                top[a] = c
        if not finite:
            break
    dims = np.zeros(3, np.int64)
    bits = 0
    if n > 0 and finite:
        for a in range(3):
            dims[a] = top[a] - base[a] + 1 + 2 * PAD
            b = 0
            while (np.int64(1) << b) < dims[a]:
                b += 1
            bits += b
    if n == 0 or not finite or bits > KEY_BITS:
        e = np.empty(0, np.int64)
        return np.empty((0, 3)), e, e, e, dims, base, 0.0
    sy = dims[2]
    sx = dims[1] * dims[2]
    keys = np.empty(n, np.int64)
    for i in range(n):
        keys[i] = ((ci[i, 0] - base[0] + PAD) * sx + (ci[i, 1] - base[1] + PAD) * sy
                   + ci[i, 2] - base[2] + PAD)
    order, keys = _radix_argsort(keys, bits)
    n_cells = 0
    for t in range(n):
        if t == 0 or keys[t] != keys[t - 1]:
            n_cells += 1
    start = np.empty(n_cells + 1, np.int64)
    cell_keys = np.empty(n_cells, np.int64)
    c = 0
    for t in range(n):
        if t == 0 or keys[t] != keys[t - 1]:
            start[c] = t
            cell_keys[c] = keys[t]
            c += 1
    start[n_cells] = n
    spts = np.empty((n, 3))
    for t in range(n):
        i = order[t]
        spts[t, 0], spts[t, 1], spts[t, 2] = pts[i, 0], pts[i, 1], pts[i, 2]
    return spts, order, start, cell_keys, dims, base, SLACK * (big + cell)


@njit(cache=True, nogil=True)
def _radix_argsort(keys, bits):
    """``(order, keys[order])``: the stable ascending order of the non-negative ``keys`` below
    ``2**bits`` (least significant digit first, :data:`_DIGIT` bits a pass)."""
    n = keys.shape[0]
    order = np.arange(n)
    k = keys.copy()
    k2 = np.empty(n, np.int64)
    o2 = np.empty(n, np.int64)
    radix = 1 << _DIGIT
    count = np.empty(radix + 1, np.int64)
    for shift in range(0, max(bits, 1), _DIGIT):
        count[:] = 0
        for i in range(n):
            count[((k[i] >> shift) & (radix - 1)) + 1] += 1
        for d in range(radix):
            count[d + 1] += count[d]
        for i in range(n):
            d = (k[i] >> shift) & (radix - 1)
            p = count[d]
            count[d] = p + 1
            k2[p] = k[i]
            o2[p] = order[i]
        k, k2 = k2, k
        order, o2 = o2, order
    return order, k


@njit(cache=True, nogil=True, inline="always")
def unkey(key, dims):
    """The coordinates ``(x, y, z)`` of the cell of ``key``."""
    sx = dims[1] * dims[2]
    return key // sx, (key // dims[2]) % dims[1], key % dims[2]


@njit(cache=True, nogil=True)
def find_cell(keys, key):
    """The cell of ``key`` (binary search), or -1 when that cell holds no point."""
    lo, hi = 0, keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo if lo < keys.shape[0] and keys[lo] == key else -1


@njit(cache=True, nogil=True, inline="always")
def axis_bound(d, f, cell, eps):
    """Lower bound, along one axis, of the distance from a query at offset ``f`` in its cell to
    the points of the cell ``d`` cells away along that axis, squared."""
    if d > 0:
        v = d * cell - f - eps
    elif d < 0:
        v = f + (-d - 1) * cell - eps
    else:
        return 0.0
    return v * v if v > 0.0 else 0.0


@njit(cache=True, nogil=True, inline="always")
def insert(d2, j, k, count, out_d2, out_i):
    """Insert point ``j`` at squared distance ``d2`` into the sorted list ``out_d2`` / ``out_i``
    of ``count`` entries that keeps the ``k`` nearest (the caller has checked ``d2 < worst``;
    after an equal distance). Returns the new count."""
    s = count if count < k else k - 1
    while s > 0 and out_d2[s - 1] > d2:
        out_d2[s] = out_d2[s - 1]
        out_i[s] = out_i[s - 1]
        s -= 1
    out_d2[s] = d2
    out_i[s] = j
    return count + 1 if count < k else k


@njit(cache=True, nogil=True, inline="always")
def scan(spts, lo, hi, qx, qy, qz, k, count, worst, out_d2, out_i):
    """Offer the points ``lo..hi`` of the sorted cloud to the list (see :func:`insert`) of the
    query ``(qx, qy, qz)``; returns ``(count, worst)`` after them (``worst``: the k-th squared
    distance once ``k`` are listed)."""
    for t in range(lo, hi):
        dx = spts[t, 0] - qx
        dy = spts[t, 1] - qy
        dz = spts[t, 2] - qz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= worst:
            continue
        count = insert(d2, t, k, count, out_d2, out_i)
        if count == k:
            worst = out_d2[k - 1]
    return count, worst


@njit(cache=True, nogil=True, inline="always")
def covered(f, cell, eps, r, worst):
    """Whether every point outside the cube of shells ``0..r`` is at a squared distance of at
    least ``worst`` from the query (offset ``f`` (3,) in its cell)."""
    m = min(f[0], cell - f[0], f[1], cell - f[1], f[2], cell - f[2])
    m = r * cell + max(m, 0.0) - eps
    return m > 0.0 and m * m >= worst


@njit(cache=True, nogil=True)
def grid_query(spts, start, keys, dims, base, cell, eps, q, k, max_d2, out_d2, out_i):
    """The up to ``k`` points nearest to ``q`` (3,) at squared distances below ``max_d2``, as
    positions in the sorted cloud (``order[out_i]`` are their indices), nearest first; returns
    how many. Shells beyond the grid's margin are empty: the search ends there at the latest."""
    inv = 1.0 / cell
    f = np.empty(3)
    cq = np.empty(3, np.int64)
    for a in range(3):
        c = np.int64(np.floor(q[a] * inv))
        f[a] = q[a] - c * cell
        cq[a] = c - base[a] + PAD
    sy = dims[2]
    sx = dims[1] * dims[2]
    # the query's distance in cells to the grid's far side: no occupied cell lies beyond it
    reach = 0
    for a in range(3):
        reach = max(reach, cq[a], dims[a] - 1 - cq[a])
    count = 0
    worst = max_d2
    for r in range(reach + 1):
        for dx in range(-r, r + 1):
            x = cq[0] + dx
            bx = axis_bound(dx, f[0], cell, eps)
            if x < 0 or x >= dims[0] or bx >= worst:
                continue
            for dy in range(-r, r + 1):
                y = cq[1] + dy
                by = bx + axis_bound(dy, f[1], cell, eps)
                if y < 0 or y >= dims[1] or by >= worst:
                    continue
                step = 1 if abs(dx) == r or abs(dy) == r else 2 * r  # a side, or only the caps
                for dz in range(-r, r + 1, step):
                    z = cq[2] + dz
                    if z < 0 or z >= dims[2] or by + axis_bound(dz, f[2], cell, eps) >= worst:
                        continue
                    c = find_cell(keys, x * sx + y * sy + z)
                    if c >= 0:
                        count, worst = scan(spts, start[c], start[c + 1], q[0], q[1], q[2], k, count, worst,
                                             out_d2, out_i)
        if covered(f, cell, eps, r, worst):
            break
    return count


@njit(cache=True, nogil=True)
def build_coarse(keys, dims, factor):
    """``(ckeys, cstart, cells, cdims)``: the grid's occupied cells grouped into coarse cells of
    ``factor`` cells a side. Coarse cell ``C`` (in increasing ``ckeys[C]``, keys as
    :func:`build_grid`'s on ``cdims`` coarse cells a side, without margins) holds the cells
    ``cells[cstart[C]:cstart[C + 1]]``, in increasing key."""
    n_cells = keys.shape[0]
    cdims = (dims + factor - 1) // factor
    bits = 0
    for a in range(3):
        b = 0
        while (np.int64(1) << b) < cdims[a]:
            b += 1
        bits += b
    ck = np.empty(n_cells, np.int64)
    for c in range(n_cells):
        x, y, z = unkey(keys[c], dims)
        ck[c] = ((x // factor) * cdims[1] + y // factor) * cdims[2] + z // factor
    cells, ck = _radix_argsort(ck, bits)
    n_coarse = 0
    for u in range(n_cells):
        if u == 0 or ck[u] != ck[u - 1]:
            n_coarse += 1
    ckeys = np.empty(n_coarse, np.int64)
    cstart = np.empty(n_coarse + 1, np.int64)
    c = 0
    for u in range(n_cells):
        if u == 0 or ck[u] != ck[u - 1]:
            ckeys[c] = ck[u]
            cstart[c] = u
            c += 1
    cstart[n_coarse] = n_cells
    return ckeys, cstart, cells, cdims


@njit(cache=True, nogil=True)
def coarse_query(spts, start, keys, dims, base, cell, eps, ckeys, cstart, cells, cdims, factor, q, k,
                 max_shell, out_d2, out_i):
    """:func:`grid_query` (no radius) through the coarse cells of :func:`build_coarse`: shells of
    coarse cells, and within a coarse cell the cells that may hold a point nearer than the k-th
    distance; for a point far from the others, whose shells of cells would be many and mostly
    empty. Returns how many are listed, or -1 when ``max_shell`` coarse shells do not settle them."""
    inv = 1.0 / cell
    big = factor * cell
    f = np.empty(3)
    cq = np.empty(3, np.int64)
    for a in range(3):
        x = np.int64(np.floor(q[a] * inv)) - base[a] + PAD
        cq[a] = x // factor
        f[a] = q[a] - (cq[a] * factor + base[a] - PAD) * cell
    csy = cdims[2]
    csx = cdims[1] * cdims[2]
    count = 0
    worst = np.inf
    for r in range(max_shell + 1):
        for dx in range(-r, r + 1):
            x = cq[0] + dx
            bx = axis_bound(dx, f[0], big, eps)
            if x < 0 or x >= cdims[0] or bx >= worst:
                continue
            for dy in range(-r, r + 1):
                y = cq[1] + dy
                by = bx + axis_bound(dy, f[1], big, eps)
                if y < 0 or y >= cdims[1] or by >= worst:
                    continue
                step = 1 if abs(dx) == r or abs(dy) == r else 2 * r
                for dz in range(-r, r + 1, step):
                    z = cq[2] + dz
                    if z < 0 or z >= cdims[2] or by + axis_bound(dz, f[2], big, eps) >= worst:
                        continue
                    cc = find_cell(ckeys, x * csx + y * csy + z)
                    if cc < 0:
                        continue
                    for u in range(cstart[cc], cstart[cc + 1]):
                        j = cells[u]
                        fx, fy, fz = unkey(keys[j], dims)
                        b = (_box_bound(q[0], (fx + base[0] - PAD) * cell, cell, eps)
                             + _box_bound(q[1], (fy + base[1] - PAD) * cell, cell, eps)
                             + _box_bound(q[2], (fz + base[2] - PAD) * cell, cell, eps))
                        if b < worst:
                            count, worst = scan(spts, start[j], start[j + 1], q[0], q[1], q[2], k,
                                                count, worst, out_d2, out_i)
        if covered(f, big, eps, r, worst):
            return count
    return -1


@njit(cache=True, nogil=True, inline="always")
def _box_bound(v, lo, size, eps):
    """Lower bound of the distance from coordinate ``v`` to the interval ``[lo, lo + size)``
    along one axis, squared."""
    if v < lo:
        d = lo - v - eps
    else:
        d = v - lo - size - eps
    return d * d if d > 0.0 else 0.0
