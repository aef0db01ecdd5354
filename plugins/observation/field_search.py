"""Numba kernel of the field matcher's whole-cell search (``coarse_search_xy`` / ``_yaw_deg``).

The search is the ``correlation`` model's (:mod:`.kernels`): for each pose, yaw candidate ``j``
and cell offset ``(dy, dx)`` in ``[-S, S]^2``, the number of scan endpoints on occupied cells,

    score[j, dy, dx] = #{ k : occupied[row_k + dy, col_k + dx] & 1 },

``(row_k, col_k)`` the base cell of endpoint ``k`` under the pose turned by ``yaw_offsets[j]``
(the same float expressions, in the same order), cells outside the bitmap counting 0; the best
candidate has the highest score, ties going to the lowest ``rank`` (:func:`.kernels.candidate_ranks`),
and a pose moves to it only when it scores ``min_gain`` more than the pose itself. The result is
:func:`.kernels.correlate` followed by :func:`.kernels.apply_best`, bit for bit.

What differs is where a window is read from. The field cache (:mod:`.field_cache`) can keep the
columns of its block of the bitmap *packed*: the word at cell ``(i, j)`` holds the cells
``(i, j) .. (i + 8, j)`` in 7-bit lanes (:func:`pack_columns`), refreshed with the field. A
window column of up to nine cells is then one load and one add per endpoint (127 endpoints per
word before it is unpacked), where the bitmap's bytes take two loads and two masks per row; and
the window's columns are consecutive words, so an endpoint's whole window is read from one or two
cache lines, summed into nine registers in a single pass over the endpoints. Windows outside the
block, and every window without packed columns, are read from the bitmap as the correlation
kernel reads them. The particles are scored one after the other or, from ``parallel`` on, on all
numba threads (the same result).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from pfslam.plugins.observation.kernels import _load_u64, _pick_best

_FAR = 1.0e9  # as kernels._FAR: base cells beyond it are outside (guards the float->int cast)
_LOW_BITS = np.uint64(0x0101010101010101)
_BYTE = np.uint64(0xFF)
_CHUNK = 255  # points summed per packed word before it is unpacked (a byte lane holds <= 255)
_LANE7 = np.uint64(0x7F)
_CHUNK7 = 127  # the same for the 7-bit lanes of a packed row
MAX_PACKED_LANES = 9  # 9 lanes of 7 bits fill a 64-bit word


@njit(cache=True)
def pack_columns(snap, lanes, packed):
    """``packed[i, j] = sum_b (snap[i + b, j] & 1) << (7 b)`` for ``b < lanes`` (``lanes <= 9``;
    lanes past the bottom edge hold 0): a window column of ``lanes`` cells in one word. Rows are
    packed from the bottom up, a word being the one below it moved up a lane."""
    rows = snap.shape[0]
    cols = snap.shape[1]
    mask = (np.uint64(1) << np.uint64(7 * lanes)) - np.uint64(1)
    if rows == 0:
        return
    for j in range(cols):
        packed[rows - 1, j] = np.uint64(snap[rows - 1, j] & 1)
    for i in range(rows - 2, -1, -1):
        for j in range(cols):
            packed[i, j] = ((packed[i + 1, j] << np.uint64(7)) | np.uint64(snap[i, j] & 1)) & mask


@njit(cache=True, inline="always")
def _base_cells(px, py, c, s, x, y, x0, y0, res, fc, fr):
    """Fractional bitmap column and row of every endpoint under one candidate pose."""
    for k in range(px.shape[0]):
        fc[k] = (c * px[k] - s * py[k] + x - x0) / res
        fr[k] = (s * px[k] + c * py[k] + y - y0) / res


@njit(cache=True, inline="always")
def _count_cells(occ, r0, c0, n, acc):
    """Score one window cell by cell, with bounds checks (outside the bitmap: 0)."""
    n_rows = occ.shape[0]
    n_cols = occ.shape[1]
    if r0 + n > 0 and r0 < n_rows and c0 + n > 0 and c0 < n_cols:
        for iy in range(n):
            rr = r0 + iy
            if rr >= 0 and rr < n_rows:
                for ix in range(n):
                    cc = c0 + ix
                    if cc >= 0 and cc < n_cols:
                        acc[iy, ix] += occ[rr, cc] & 1


@njit(cache=True, inline="always")
def _sum_columns(pflat, base, k0, k1, n, cols):
    """``cols[ix] = sum_{k0 <= k < k1} pflat[base[k] + ix]`` for ``ix < n``: the packed window
    columns of endpoints ``k0 .. k1`` summed lane by lane. For the widest window (nine columns)
    the sums are held in registers over one pass through the endpoints."""
    if n == 9:
        w0 = w1 = w2 = w3 = w4 = w5 = w6 = w7 = w8 = np.uint64(0)
        for k in range(k0, k1):
            q = base[k]
            w0 += pflat[q]
            w1 += pflat[q + 1]
            w2 += pflat[q + 2]
            w3 += pflat[q + 3]
            w4 += pflat[q + 4]
            w5 += pflat[q + 5]
            w6 += pflat[q + 6]
            w7 += pflat[q + 7]
            w8 += pflat[q + 8]
        cols[0] = w0
        cols[1] = w1
        cols[2] = w2
        cols[3] = w3
        cols[4] = w4
        cols[5] = w5
        cols[6] = w6
        cols[7] = w7
        cols[8] = w8
        return
    for ix in range(n):
        w = np.uint64(0)
        for k in range(k0, k1):
            w += pflat[base[k] + ix]
        cols[ix] = w


@njit(cache=True)
def _search_pose(p, poses, px, py, occ, packed, s0, t0, x0, y0, res, yaw_offsets, search, rank,
                 min_gain, acc, base, fc, fr, cols):
    """The whole-cell search of pose ``p`` (moved in place). Windows inside the block of
    ``packed`` (its cell ``(0, 0)`` is bitmap cell ``(s0, t0)``; empty: none) are read from it a
    column at a time; the others from the bitmap ``occ``, eight byte lanes at a time when they lie
    inside it. ``acc`` ``(2S+1, >= 8 * ceil((2S+1) / 8))`` int32, ``base`` int64 and ``fc``, ``fr``
    float64 (``>= K``) and ``cols`` uint64 (``>= 2S+1``) are work buffers."""
    n_rows = occ.shape[0]
    n_cols = occ.shape[1]
    flat = occ.reshape(-1)
    pk_rows = packed.shape[0]
    pk_cols = packed.shape[1]
    pflat = packed.reshape(-1)
    use_packed = packed.size > 0
    n_yaw = yaw_offsets.shape[0]
    n = 2 * search + 1
    width = 8 * ((n + 7) // 8)
    n_words = width // 8
    x = poses[p, 0]
    y = poses[p, 1]
    yaw = poses[p, 2]
    best_score = -1
    zero_score = 0
    best_rank = 1 << 30
    best_j = 0
    best_dy = 0
    best_dx = 0
    for j in range(n_yaw):
        for iy in range(n):
            for ix in range(n):
                acc[iy, ix] = 0
        th = yaw + yaw_offsets[j]
        _base_cells(px, py, math.cos(th), math.sin(th), x, y, x0, y0, res, fc, fr)
        n_fast = 0
        for k in range(px.shape[0]):
            a = fc[k]
            b = fr[k]
            if not (a > -_FAR and a < _FAR and b > -_FAR and b < _FAR):
                continue
            r0 = np.int64(math.floor(b)) - search
            c0 = np.int64(math.floor(a)) - search
            if use_packed:
                i0 = r0 - s0
                j0 = c0 - t0
                if i0 >= 0 and i0 + n <= pk_rows and j0 >= 0 and j0 + n <= pk_cols:
                    base[n_fast] = i0 * pk_cols + j0
                    n_fast += 1
                    continue
            elif r0 >= 0 and r0 + n <= n_rows and c0 >= 0 and c0 + width <= n_cols:
                base[n_fast] = r0 * n_cols + c0
                n_fast += 1
                continue
            _count_cells(occ, r0, c0, n, acc)
        if use_packed:
            k0 = 0
            while k0 < n_fast:
                k1 = min(n_fast, k0 + _CHUNK7)
                _sum_columns(pflat, base, k0, k1, n, cols)
                for ix in range(n):
                    w = cols[ix]
                    for b7 in range(n):
                        acc[b7, ix] += np.int32((w >> np.uint64(7 * b7)) & _LANE7)
                k0 = k1
        else:
            for iy in range(n):
                for wi in range(n_words):
                    off = iy * n_cols + 8 * wi
                    k0 = 0
                    while k0 < n_fast:
                        k1 = min(n_fast, k0 + _CHUNK)
                        w = np.uint64(0)
                        for k in range(k0, k1):
                            w += _load_u64(flat, base[k] + off) & _LOW_BITS
                        for b8 in range(8):
                            acc[iy, 8 * wi + b8] += np.int32((w >> np.uint64(8 * b8)) & _BYTE)
                        k0 = k1
        if j == (n_yaw - 1) // 2:
            zero_score = acc[search, search]
        top = -1
        for iy in range(n):
            for ix in range(n):
                top = max(top, acc[iy, ix])
        if top < best_score:
            continue  # no candidate of this yaw wins or ties
        best_score, best_rank, best_j, best_dy, best_dx = _pick_best(
            acc, rank, j, n, search, best_score, best_rank, best_j, best_dy, best_dx)
    if best_score - zero_score >= min_gain:
        poses[p, 0] += best_dx * res
        poses[p, 1] += best_dy * res
        off = yaw_offsets[best_j]
        if off != 0.0:
            two_pi = 2.0 * math.pi
            a = poses[p, 2] + off + math.pi
            poses[p, 2] = a - two_pi * math.floor(a / two_pi) - math.pi


@njit(cache=True)
def _search_range(p0, p1, poses, points, occ, packed, s0, t0, x0, y0, res, yaw_offsets, search,
                  rank, min_gain):
    n_pts = points.shape[0]
    px = np.ascontiguousarray(points[:, 0])
    py = np.ascontiguousarray(points[:, 1])
    n = 2 * search + 1
    acc = np.zeros((n, 8 * ((n + 7) // 8)), dtype=np.int32)
    base = np.zeros(n_pts, dtype=np.int64)
    fc = np.zeros(n_pts)
    fr = np.zeros(n_pts)
    cols = np.zeros(n, dtype=np.uint64)
    for p in range(p0, p1):
        _search_pose(p, poses, px, py, occ, packed, s0, t0, x0, y0, res, yaw_offsets, search,
                     rank, min_gain, acc, base, fc, fr, cols)


@njit(cache=True)
def coarse_search(poses, points, occ, packed, s0, t0, x0, y0, res, yaw_offsets, search, rank,
                  min_gain):
    """Move every pose of ``poses`` ``(N, 3)`` to its best whole-cell candidate (see the module
    docstring), on the calling thread. ``occ``: the bitmap (uint8, C order); ``packed``: the
    columns of its block whose cell ``(0, 0)`` is bitmap cell ``(s0, t0)``, packed by
    :func:`pack_columns` with ``2 * search + 1`` lanes (or empty)."""
    _search_range(0, poses.shape[0], poses, points, occ, packed, s0, t0, x0, y0, res,
                  yaw_offsets, search, rank, min_gain)


@njit(cache=True, parallel=True)
def coarse_search_parallel(poses, points, occ, packed, s0, t0, x0, y0, res, yaw_offsets, search,
                           rank, min_gain):
    """:func:`coarse_search` on all numba threads (chunks of poses; the same result)."""
    n_part = poses.shape[0]
    n_chunks = min(n_part, 64)
    for ch in prange(n_chunks):
        _search_range((ch * n_part) // n_chunks, ((ch + 1) * n_part) // n_chunks, poses, points,
                      occ, packed, s0, t0, x0, y0, res, yaw_offsets, search, rank, min_gain)
