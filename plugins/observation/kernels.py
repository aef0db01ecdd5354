"""Numba kernel of the laser-correlation observation model.

For particle ``p`` with pose ``(x, y, yaw)``, yaw candidate ``j`` (``yaw + yaw_offsets[j]``) and
cell offset ``(dy, dx)`` in ``[-S, S]^2`` the score is

    score[p, j, dy, dx] = #{ k : occupied[row_k + dy, col_k + dx] & 1 }

where ``(row_k, col_k)`` is the *base cell* of scan point ``k`` under the rotated pose::

    c, s = cos(yaw + off_j), sin(yaw + off_j)
    wx = c * px - s * py + x          wy = s * px + c * py + y
    col = floor((wx - x0) / res)      row = floor((wy - y0) / res)

(cells outside the bitmap count 0). The best candidate is the one with the highest score; ties go
to the lowest ``rank[j, dy, dx]`` (see :func:`candidate_ranks`: closest to the zero offset first,
then scan order). The float expressions above are evaluated in exactly this order so that the
numpy reference in the tests reproduces every cell bit for bit.

The transform is hoisted out of the offset loop: each point's base cell is computed once per yaw
candidate, and the ``(2S+1)^2`` window is then ``2S+1`` rows of consecutive bytes, read eight at
a time as one 64-bit word and summed in registers (SWAR: one byte lane per x offset), then
unpacked into a small integer array. Work buffers belong to chunks of particles (kept on the
model object and reused, so nothing is allocated per scan).
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

# A base cell further than this from the bitmap origin is "outside" (guards the float->int cast
# against non-finite or absurd poses).
_FAR = 1.0e9


def candidate_ranks(n_yaw: int, search: int) -> np.ndarray:
    """``(n_yaw, 2S+1, 2S+1)`` int32 tie-break rank of each (yaw, dy, dx) candidate.

    Lower rank wins a tie. Order: the yaw step nearest the middle (zero) yaw, then the smallest
    squared cell offset ``dx^2 + dy^2``, then scan order (yaw index, dy, dx ascending, i.e. from the
    most negative offset).
    """
    mid = (n_yaw - 1) // 2
    n = 2 * search + 1
    keys = []
    for j in range(n_yaw):
        for iy in range(n):
            for ix in range(n):
                dy, dx = iy - search, ix - search
                keys.append((abs(j - mid), dy * dy + dx * dx, j, iy, ix))
    order = sorted(range(len(keys)), key=keys.__getitem__)
    rank = np.empty(len(keys), dtype=np.int32)
    rank[np.asarray(order)] = np.arange(len(keys), dtype=np.int32)
    return rank.reshape(n_yaw, n, n)


@intrinsic
def _load_u64(typingctx, arr, idx):
    """Unaligned little-endian load of the 8 bytes ``arr[idx:idx+8]`` (no bounds check)."""
    sig = types.uint64(arr, types.intp)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        return builder.load(builder.bitcast(ptr, ir.IntType(64).as_pointer()), align=1)

    return sig, codegen


_LOW_BITS = np.uint64(0x0101010101010101)
_BYTE = np.uint64(0xFF)
_CHUNK = 255  # points summed per packed word before it is unpacked (a byte lane holds <= 255)


def buffer_width(search: int) -> int:
    """Lanes per accumulator row: ``2*search + 1`` rounded up to whole 8-byte words."""
    return 8 * ((2 * search + 1 + 7) // 8)


@njit(cache=True, parallel=True)
def correlate(poses, points, occ, x0, y0, res, yaw_offsets, search, rank, acc, base, best):
    """Score every particle over the offset window; write ``best[p] = (score, j, dy, dx, zero)``
    (the best candidate, and the score of the particle's own pose: zero offset, middle yaw).

    Work buffers (kept by the caller, reused): ``acc`` ``(C, 2S+1, buffer_width(S))`` int32 and
    ``base`` ``(C, >=K)`` int64, one row per *chunk* of particles; output ``best`` ``(>=N, 5)``
    int32. The ``C`` chunks (contiguous particle ranges) run in parallel, each reusing its own
    buffer rows, which stay in cache. A particle's result depends only on its own pose, never on
    the chunking or on the number of threads.

    Per yaw candidate, pass 1 computes each point's window origin; windows fully inside the
    bitmap are queued in ``base`` (as a flat byte index), the others are scored cell by cell with
    bounds checks. Pass 2 scores the queued windows eight offsets at a time: for each window row
    and 8-byte word, a register sums the words of all queued points (``& 0x0101..`` keeps one
    bit per byte; a byte lane cannot overflow within 255 points), then unpacks into ``acc``.
    Only bit 0 of a bitmap byte is read: the view's bytes are 0 or 1 by contract.
    """
    n_part = poses.shape[0]
    n_pts = points.shape[0]
    n_rows = occ.shape[0]
    n_cols = occ.shape[1]
    flat = occ.reshape(-1)
    n_yaw = yaw_offsets.shape[0]
    n = 2 * search + 1
    width = acc.shape[2]
    n_words = width // 8
    n_chunks = min(acc.shape[0], n_part)
    for ch in prange(n_chunks):
        _score_chunk(ch, (ch * n_part) // n_chunks, ((ch + 1) * n_part) // n_chunks, poses,
                     points, occ, flat, x0, y0, res, yaw_offsets, search, rank, acc, base, best,
                     n_pts, n_rows, n_cols, n_yaw, n, width, n_words)


@njit(cache=True)
def correlate_serial(poses, points, occ, x0, y0, res, yaw_offsets, search, rank, acc, base, best):
    """:func:`correlate` on the calling thread only (one chunk): the same result, bit for bit.

    For small particle sets: a parallel region costs tens of microseconds to start and, on a
    machine whose other cores are busy, can wait a whole scheduler time slice (~10 ms) for a
    worker thread.
    """
    n_part = poses.shape[0]
    n = 2 * search + 1
    width = acc.shape[2]
    _score_chunk(0, 0, n_part, poses, points, occ, occ.reshape(-1), x0, y0, res, yaw_offsets,
                 search, rank, acc, base, best, points.shape[0], occ.shape[0], occ.shape[1],
                 yaw_offsets.shape[0], n, width, width // 8)


@njit(cache=True, inline="always")
def _pick_best(acc, rank, j, n, search, best_score, best_rank, best_j, best_dy, best_dx):
    """The running best over yaw ``j``'s ``n x n`` window scores ``acc``: a higher score wins, a
    tie goes to the lower ``rank`` (the nearer offset); returns the updated ``(score, rank, j,
    dy, dx)``. The correlation search and the field matcher's whole-cell search share it, so
    that both choose the same moves."""
    for iy in range(n):
        for ix in range(n):
            sc = acc[iy, ix]
            rk = rank[j, iy, ix]
            if sc > best_score or (sc == best_score and rk < best_rank):
                best_score = sc
                best_rank = rk
                best_j = j
                best_dy = iy - search
                best_dx = ix - search
    return best_score, best_rank, best_j, best_dy, best_dx


@njit(cache=True)
def _score_chunk(ch, p0, p1, poses, points, occ, flat, x0, y0, res, yaw_offsets, search, rank,
                 acc, base, best, n_pts, n_rows, n_cols, n_yaw, n, width, n_words):
    """Particles ``p0..p1-1`` with the buffer rows of chunk ``ch`` (see :func:`correlate`)."""
    for p in range(p0, p1):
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
                for ix in range(width):
                    acc[ch, iy, ix] = 0
            th = yaw + yaw_offsets[j]
            c = math.cos(th)
            s = math.sin(th)
            n_fast = 0
            for k in range(n_pts):
                px = points[k, 0]
                py = points[k, 1]
                wx = c * px - s * py + x
                wy = s * px + c * py + y
                fc = (wx - x0) / res
                fr = (wy - y0) / res
                if fc > -_FAR and fc < _FAR and fr > -_FAR and fr < _FAR:
                    r0 = np.int64(math.floor(fr)) - search
                    c0 = np.int64(math.floor(fc)) - search
                    if r0 >= 0 and r0 + n <= n_rows and c0 >= 0 and c0 + width <= n_cols:
                        base[ch, n_fast] = r0 * n_cols + c0
                        n_fast += 1
                    elif r0 + n > 0 and r0 < n_rows and c0 + n > 0 and c0 < n_cols:
                        for iy in range(n):
                            rr = r0 + iy
                            if rr >= 0 and rr < n_rows:
                                for ix in range(n):
                                    cc = c0 + ix
                                    if cc >= 0 and cc < n_cols:
                                        acc[ch, iy, ix] += occ[rr, cc] & 1
            for iy in range(n):
                for wi in range(n_words):
                    off = iy * n_cols + 8 * wi
                    k0 = 0
                    while k0 < n_fast:
                        k1 = min(n_fast, k0 + _CHUNK)
                        w = np.uint64(0)
                        for k in range(k0, k1):
                            w += _load_u64(flat, base[ch, k] + off) & _LOW_BITS
                        for b in range(8):
                            acc[ch, iy, 8 * wi + b] += np.int32((w >> np.uint64(8 * b)) & _BYTE)
                        k0 = k1
            if j == (n_yaw - 1) // 2:
                zero_score = acc[ch, search, search]
            best_score, best_rank, best_j, best_dy, best_dx = _pick_best(
                acc[ch], rank, j, n, search, best_score, best_rank, best_j, best_dy, best_dx)
        best[p, 0] = best_score
        best[p, 1] = best_j
        best[p, 2] = best_dy
        best[p, 3] = best_dx
        best[p, 4] = zero_score


@njit(cache=True)
def apply_best(poses, log_weights, best, yaw_offsets, res, inv_temperature, refine, min_gain):
    """Weight and (optionally) move each particle from its row ``best[p] = (score, j, dy, dx,
    zero_score)``.

    Every particle is weighted by the best score of its window (a smoothed likelihood). With
    ``refine`` a particle also moves by its best offset, but only when that scores at least
    ``min_gain`` more than its current pose (``zero_score``).
    """
    two_pi = 2.0 * math.pi
    for p in range(poses.shape[0]):
        log_weights[p] += best[p, 0] * inv_temperature
        if refine and best[p, 0] - best[p, 4] >= min_gain:
            poses[p, 0] += best[p, 3] * res
            poses[p, 1] += best[p, 2] * res
            off = yaw_offsets[best[p, 1]]
            if off != 0.0:
                a = poses[p, 2] + off + math.pi
                poses[p, 2] = a - two_pi * math.floor(a / two_pi) - math.pi
