"""Numba kernels of the distance-field cache (:mod:`.field_cache`).

The cache holds the clipped distance field of a block ``S`` of the occupancy bitmap together with
the copy of the block's bitmap it was computed from. :func:`refresh_cells` brings it up to date
with the live bitmap: it finds the cells whose occupancy changed (32 bytes at a time), and
updates the field only at the cells within ``sqrt(36)`` cells of one of them: a new occupied
cell lowers their values to its distance; around a freed one, the cells whose nearest occupied
cell it may have been are recomputed from the occupied cells of ``S`` around them. That is the
same field as OpenCV's exact transform of the whole block, clipped at ``cut`` < sqrt(37) cells:
OpenCV returns the correctly rounded float32 root of the exact squared distance wherever that is
at most 36 (a value clipped below sqrt(37) cells is one function of the squared distance to the
nearest occupied cell, wherever it is computed), so a cell's clipped value depends only on the
occupied cells within six cells of it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pfslam.plugins.observation.kernels import _load_u64

MAX_Q = 36  # largest squared distance (cells) at which the field is recomputed exactly


def disc_offsets() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(di, dj, q)`` int64 of every cell offset with ``q = di^2 + dj^2 <= MAX_Q``, nearest
    first (ties in row-major order)."""
    r = int(np.floor(np.sqrt(MAX_Q)))
    di, dj = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    di, dj = di.ravel(), dj.ravel()
    q = di * di + dj * dj
    keep = q <= MAX_Q
    di, dj, q = di[keep], dj[keep], q[keep]
    order = np.argsort(q, kind="stable")
    return (np.ascontiguousarray(di[order], dtype=np.int64),
            np.ascontiguousarray(dj[order], dtype=np.int64),
            np.ascontiguousarray(q[order], dtype=np.int64))


def root_table() -> np.ndarray:
    """``(MAX_Q + 1,)`` float32: the correctly rounded float32 root of each squared distance."""
    return np.sqrt(np.arange(MAX_Q + 1, dtype=np.float32))


@njit(cache=True)
def refresh_cells(occ, s0, t0, snap, field, packed, lanes, di, dj, q, roots, cut, mark, todo):
    """Update ``field`` (float32, the clipped distance field of ``snap``) and ``snap`` (uint8, the
    copy of the bitmap block ``occ[s0:s0+rows, t0:t0+cols]`` it was computed from) to the live
    ``occ``; and ``packed`` (uint64, the block's columns packed ``lanes`` cells a word by
    :func:`.field_search.pack_columns`; empty: none) with them.

    Each cell whose value differs from ``snap`` is copied into ``snap``. A cell that became
    free marks the cells of the block within ``MAX_Q`` (squared cells) of it whose value it may
    have given (``field >= roots[q]``: a cell with a smaller value has a nearer occupied cell);
    each marked cell then gets ``min(roots[q], cut)`` for the smallest ``q`` of an occupied cell
    of the block around it (offsets ``di, dj, q``, nearest first), or ``cut`` if there is none.
    A cell that became occupied can only bring the cells around it nearer: they get
    ``min(field, roots[q])``. ``mark`` (uint8, the block's shape, all 0) and ``todo`` (``(M, 2)``
    int64) are work buffers; ``mark`` is all 0 again on return. Returns the number of changed
    cells, or -1 when more than ``M`` cells would have to be recorded (``field`` is then stale,
    ``snap`` partly updated and ``mark`` not cleared: recompute all three whole).
    """
    rows = snap.shape[0]
    cols = snap.shape[1]
    occ_cols = occ.shape[1]
    flat = occ.reshape(-1)
    sflat = snap.reshape(-1)
    n_off = di.shape[0]
    if packed.size > 0 and (packed.shape[0] != rows or packed.shape[1] != cols):
        return -1
    n_todo = 0
    n_added = 0
    changed = 0
    cap = todo.shape[0]
    for i in range(rows):
        src = (s0 + i) * occ_cols + t0
        dst = i * cols
        j = 0
        while j < cols:
            if j + 32 <= cols:  # 32 bytes at a time: most of a row is unchanged
                x = ((_load_u64(flat, src + j) ^ _load_u64(sflat, dst + j))
                     | (_load_u64(flat, src + j + 8) ^ _load_u64(sflat, dst + j + 8))
                     | (_load_u64(flat, src + j + 16) ^ _load_u64(sflat, dst + j + 16))
                     | (_load_u64(flat, src + j + 24) ^ _load_u64(sflat, dst + j + 24)))
                if x == 0:
                    j += 32
                    continue
            stop = min(cols, j + 32)
            for jj in range(j, stop):
                if flat[src + jj] == sflat[dst + jj]:
                    continue
                changed += 1
                v = flat[src + jj]
                old = sflat[dst + jj]
                sflat[dst + jj] = v
                if packed.size > 0:
                    for b in range(min(lanes, i + 1)):
                        bit = np.uint64(1) << np.uint64(7 * b)
                        w = packed[i - b, jj] & ~bit
                        if v & 1:
                            w |= bit
                        packed[i - b, jj] = w
                if (v != 0) == (old != 0):
                    continue  # occupied before and after: the field does not change
                if n_todo + n_added == cap:
                    return -1
                if v != 0:
                    # became occupied: spread it after the recomputation (from the end of todo)
                    n_added += 1
                    todo[cap - n_added, 0] = i
                    todo[cap - n_added, 1] = jj
                    continue
                for o in range(n_off):
                    a = i + di[o]
                    b = jj + dj[o]
                    if (a < 0 or b < 0 or a >= rows or b >= cols or mark[a, b] != 0
                            or field[a, b] < roots[q[o]]):
                        continue
                    if n_todo + n_added == cap:
                        return -1
                    mark[a, b] = 1
                    todo[n_todo, 0] = a
                    todo[n_todo, 1] = b
                    n_todo += 1
            j = stop
    for t in range(n_todo):
        a = todo[t, 0]
        b = todo[t, 1]
        mark[a, b] = 0
        value = cut
        for o in range(n_off):
            ii = a + di[o]
            jj = b + dj[o]
            if ii < 0 or jj < 0 or ii >= rows or jj >= cols or snap[ii, jj] == 0:
                continue
            r = roots[q[o]]
            if r < value:
                value = r
            break
        field[a, b] = value
    for t in range(cap - n_added, cap):
        i = todo[t, 0]
        jj = todo[t, 1]
        for o in range(n_off):
            a = i + di[o]
            b = jj + dj[o]
            if a < 0 or b < 0 or a >= rows or b >= cols:
                continue
            r = roots[q[o]]
            if r < field[a, b]:
                field[a, b] = r
    return changed
