"""Numba kernels of the tiled log-odds mapper.

Cells are addressed by *global* integer indices ``(gr, gc)``: cell ``(gr, gc)`` covers
``x in [gc*res, (gc+1)*res)``, ``y in [gr*res, (gr+1)*res)``, with
``gc = floor(x / res)``, ``gr = floor(y / res)``. Log-odds live in ``T x T`` float32 tiles
(``T = 1 << shift``) allocated on first touch from a pool; ``table[tr - tr0, tc - tc0]`` is the
pool index of tile ``(tr, tc) = (gr >> shift, gc >> shift)`` or -1. A dense uint8 bitmap covers
exactly the table's area (``bitmap[gr - tr0*T, gc - tc0*T]``) and is kept equal to
``log_odds > threshold`` for every touched cell, incrementally.

Ray tracing (:func:`ray_cells`'s rule): from cell ``a`` to cell ``b``, with ``M`` the larger of
``|Δrow|``, ``|Δcol|`` (the major axis) and ``m`` the smaller, the ray has ``M + 1`` cells; cell
``i`` is ``i`` steps along the major axis and ``floor((2*i*m + M) / (2*M))`` steps along the
minor one (rounding halves away from the start). The kernels walk it incrementally with integers;
the tests check them against that closed form.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_FAR = 4.0e15  # |x / res| above this is not a cell index (non-finite or absurd input)


@njit(cache=True)
def scan_cells(pose, points, origin, free, use_free, res, cells):
    """World cells of a scan: ``cells[0] = sensor``, then the endpoints, then the free points.

    ``cells`` is an ``(>= 1 + K + F, 2)`` int64 buffer of (gr, gc). Returns the number of cells
    written and the (min row, max row, min col, max col) bounding box, or ``n = -1`` when a
    coordinate is not finite / absurdly large.
    """
    x = pose[0]
    y = pose[1]
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    n_pts = points.shape[0]
    n_free = free.shape[0] if use_free else 0
    n = 1 + n_pts + n_free
    rmin = cmin = np.int64(1) << 62
    rmax = cmax = -(np.int64(1) << 62)
    for i in range(n):
        if i == 0:
            px = origin[0]
            py = origin[1]
        elif i <= n_pts:
            px = points[i - 1, 0]
            py = points[i - 1, 1]
        else:
            px = free[i - 1 - n_pts, 0]
            py = free[i - 1 - n_pts, 1]
        wx = c * px - s * py + x
        wy = s * px + c * py + y
        fc = wx / res
        fr = wy / res
        if not (fc > -_FAR and fc < _FAR and fr > -_FAR and fr < _FAR):
            return -1, rmin, rmax, cmin, cmax
        gr = np.int64(math.floor(fr))
        gc = np.int64(math.floor(fc))
        cells[i, 0] = gr
        cells[i, 1] = gc
        rmin = min(rmin, gr)
        rmax = max(rmax, gr)
        cmin = min(cmin, gc)
        cmax = max(cmax, gc)
    return n, rmin, rmax, cmin, cmax


@njit(cache=True)
def integrate(tiles, table, bitmap, known, state, cells, n_pts, n_free, tr0, tc0, shift,
              l_occ, l_free, lmin, lmax, thr):
    """Integrate one scan given its cells (from :func:`scan_cells`).

    First every ray marks free cells: the hit rays ``sensor -> endpoint`` excluding the endpoint,
    then the no-return rays ``sensor -> free point`` including it; then every endpoint gets
    ``l_occ``. Every update clips to ``[lmin, lmax]``, refreshes the cell's bitmap byte and sets
    its ``known`` byte (1: observed at least once).
    ``state = [tiles used, occupied cells]`` is updated in place. The caller guarantees that the
    table covers every cell of the scan and that the pool has room for every tile it can allocate.

    One flat loop over "segments" (hit rays, free rays, endpoint cells) with the cell update
    written inline: helper calls in this loop (even numba-inlined ones) cost ~5x.
    """
    tsize = np.int64(1) << shift
    mask = tsize - 1
    br0 = tr0 * tsize
    bc0 = tc0 * tsize
    sr0 = cells[0, 0]
    sc0 = cells[0, 1]
    n_rays = n_pts + n_free
    for q in range(n_rays + n_pts):
        if q < n_rays:
            r = sr0
            c = sc0
            dr = cells[1 + q, 0] - r
            dc = cells[1 + q, 1] - c
            inc = l_free
        else:
            r = cells[1 + q - n_rays, 0]
            c = cells[1 + q - n_rays, 1]
            dr = 0
            dc = 0
            inc = l_occ
        step_r = 1 if dr > 0 else -1
        step_c = 1 if dc > 0 else -1
        ar = abs(dr)
        ac = abs(dc)
        row_major = ar >= ac
        big = ar if row_major else ac
        small = ac if row_major else ar
        if q < n_pts:
            n_steps = big  # a hit ray: free up to, not including, the endpoint
        else:
            n_steps = big + 1  # a no-return ray includes its end; an endpoint is one cell
        # minor offset at step i is floor((2*i*small + big) / (2*big)), tracked by the error
        # e = 2*i*small + big - 2*big*(offset + 1), which stays in [-2*big, 0)
        e = -big
        for _ in range(n_steps):
            tr = (r >> shift) - tr0
            tc = (c >> shift) - tc0
            t = table[tr, tc]
            if t < 0:
                t = np.int32(state[0])
                state[0] += 1
                table[tr, tc] = t
            lr = r & mask
            lc = c & mask
            v = min(max(np.float64(tiles[t, lr, lc]) + inc, lmin), lmax)
            tiles[t, lr, lc] = v
            occ = np.uint8(1) if np.float64(tiles[t, lr, lc]) > thr else np.uint8(0)
            # unconditional store and count (a conditional one slowed this loop ~4x)
            state[1] += np.int64(occ) - np.int64(bitmap[r - br0, c - bc0])
            bitmap[r - br0, c - bc0] = occ
            known[r - br0, c - bc0] = 1
            e += 2 * small
            minor = e >= 0
            if minor:
                e -= 2 * big
            if row_major:
                r += step_r
                if minor:
                    c += step_c
            else:
                c += step_c
                if minor:
                    r += step_r


@njit(cache=True)
def missing_tiles(table, rt0, rt1, ct0, ct1):
    """Number of unallocated tiles in table rows ``rt0..rt1`` and columns ``ct0..ct1`` (inclusive)."""
    n = 0
    for i in range(rt0, rt1 + 1):
        for j in range(ct0, ct1 + 1):
            if table[i, j] < 0:
                n += 1
    return n


@njit(cache=True)
def rebuild_bitmap(tiles, table, bitmap, known, shift, thr):
    """Recompute the bitmap (and the known cells: log-odds not 0) from the tiles (after a load);
    returns the number of occupied cells."""
    tsize = 1 << shift
    n_occ = 0
    for i in range(table.shape[0]):
        for j in range(table.shape[1]):
            t = table[i, j]
            if t < 0:
                continue
            for a in range(tsize):
                for b in range(tsize):
                    o = np.uint8(1) if np.float64(tiles[t, a, b]) > thr else np.uint8(0)
                    bitmap[i * tsize + a, j * tsize + b] = o
                    known[i * tsize + a, j * tsize + b] = 1 if tiles[t, a, b] != 0.0 else 0
                    n_occ += o
    return n_occ
