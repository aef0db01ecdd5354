"""Likelihood fields on the rbpf mapper's copy-on-write tiles, and scan refinement on them.

A particle's likelihood field is the distance from each cell centre of its map to the centre of
the nearest occupied cell, clipped at ``cut`` cells (3 sigma). The distance to the nearest
occupied cell is the minimum, over the tiles, of the distance to the nearest occupied cell *of
that tile*; and a tile's occupied cells lie within ``cut`` of a cell only if that cell is within
a halo of ``H >= cut`` cells around the tile. So each pool tile keeps its **own field**: the
squared distances (whole cells, exact integers, uint8) from every cell of the tile and of an
``H``-cell halo around it to the nearest occupied cell of the tile, ``FAR`` where that exceeds
``H^2``. The field of a particle's map at a cell is the minimum of the own fields of the (up to
four) tiles of the particle's table whose halo-extended square holds the cell.

A tile's own field therefore depends on that tile's occupancy alone. It is shared by every
particle that holds the tile, and survives a copy-on-write copy of the tile (the copy has the same
occupancy: it takes a reference to the same field). A log-odds update that keeps every cell on
its side of the threshold (the common case) keeps it; a cell that becomes occupied is stamped
into the tile's field (into a copy of it when other tiles share it); a cell that becomes free
drops the field, which is rebuilt when a match next reads that tile (:func:`build_field`). The
fields live in a pool of their own with reference counts and a free list, like the tiles.

Per pool tile ``t``, ``field_of[t]`` is the index of its field in ``fields`` (``(F, T + 2H,
T + 2H)`` uint8, ``fields[f, H + lr, H + lc]`` for tile-local cell ``(lr, lc)``, ``lr`` in
``-H .. T + H - 1``), or ``NONE`` (not built, or dropped) or ``EMPTY`` (the tile has no occupied
cell, so nothing to build). ``frc[f]`` counts the tiles holding field ``f``; ``fmeta`` is
``[high, n_free, live, built]``: slots ever used, the free list's length (``ffree[:n_free]``),
fields held, fields built so far.

:func:`refine_one` aligns a scan to a particle's field by Gauss-Newton steps: the same maths as the
likelihood-field model's :func:`pfslam.plugins.observation.field_kernels.refine` with
point residuals (:mod:`.field_kernels` explains it), sampling the tiles instead of a dense crop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pfslam.plugins.observation.field_kernels import gauss_newton_step

NONE, EMPTY = -1, -2
_LIMIT = 4.0e15  # |coordinate / res| above this is not a cell (non-finite or absurd input)
F_HIGH, F_NFREE, F_LIVE, F_BUILT = 0, 1, 2, 3
FAR = 255  # squared distance stored where the tile has no occupied cell within the halo


def disk(halo: int) -> np.ndarray:
    """``span[H + dr]`` (int64, ``2H + 1``): the largest ``|dc|`` with ``dr^2 + dc^2 <= H^2``,
    the half-width of row ``dr`` of the disk of radius ``halo``."""
    dr = np.arange(-halo, halo + 1)
    return np.floor(np.sqrt(halo * halo - dr * dr) + 1e-9).astype(np.int64)


def sqrt_table(cut: float) -> np.ndarray:
    """``lut[d2]`` = the field value (cells) of a squared distance: ``min(sqrt(d2), cut)`` in
    float32 (the precision of a distance transform), ``cut`` for ``FAR``."""
    lut = np.minimum(np.sqrt(np.arange(256, dtype=np.float64)).astype(np.float32), np.float32(cut))
    lut[FAR] = np.float32(cut)
    return lut


@njit(cache=True, inline="always")
def _stamp(out, a, b, span, halo):
    """Cell ``(a, b)`` of a tile is occupied: its disk lowers ``out`` (the tile's own field)."""
    for dr in range(-halo, halo + 1):
        w = span[dr + halo]
        row = out[a + halo + dr]
        base = dr * dr
        for dc in range(-w, w + 1):
            d2 = base + dc * dc
            j = b + halo + dc
            if d2 < row[j]:
                row[j] = d2


@njit(cache=True)
def tile_sqdist(occ_tile, span, halo, out):
    """The own field of one tile (``occ_tile`` ``(T, T)`` of 0/1) into ``out`` ``(T + 2H,
    T + 2H)`` uint8: the least squared distance to an occupied cell of the tile, ``FAR`` beyond
    ``halo`` (``span`` from :func:`disk`). Returns the number of occupied cells (0: the field
    is all ``FAR``)."""
    out[:] = FAR
    t = occ_tile.shape[0]
    n = 0
    for a in range(t):
        for b in range(t):
            if occ_tile[a, b] != 0:
                n += 1
                _stamp(out, a, b, span, halo)
    return n


@njit(cache=True, inline="always")
def _take_slot(ffree, fmeta, capacity):
    """A field slot off the free list, else the next never-used one (below ``capacity``), else
    -1: the pool is full."""
    if fmeta[F_NFREE] > 0:
        fmeta[F_NFREE] -= 1
        return np.int64(ffree[fmeta[F_NFREE]])
    if fmeta[F_HIGH] < capacity:
        fmeta[F_HIGH] += 1
        return np.int64(fmeta[F_HIGH] - 1)
    return np.int64(-1)


@njit(cache=True)
def occupancy_changed(field_of, fields, frc, ffree, fmeta, span, halo, t, lr, lc, occupied):
    """Cell ``(lr, lc)`` of tile ``t`` changed occupancy (to ``occupied``). A newly occupied
    cell is stamped into the tile's field (the field stays exact): in place when the tile alone
    holds it, else into a copy of it that the tile takes for its own (a shared field serves
    tiles whose occupancy did not change; a copy is a few kilobytes, a rebuild a disk per
    occupied cell). A cell that became free may have been some cell's nearest: the tile drops
    its field, as it does when the field pool has no free slot for the copy."""
    f = field_of[t]
    if f == NONE:
        return
    if occupied and f >= 0:
        if frc[f] > 1:
            g = _take_slot(ffree, fmeta, fields.shape[0])
            if g < 0:
                drop_field(field_of, frc, ffree, fmeta, t)
                return
            fields[g] = fields[f]
            frc[f] -= 1
            frc[g] = 1
            fmeta[F_LIVE] += 1
            field_of[t] = g
            f = g
        _stamp(fields[f], lr, lc, span, halo)
    else:
        drop_field(field_of, frc, ffree, fmeta, t)


@njit(cache=True, inline="always")
def drop_field(field_of, frc, ffree, fmeta, t):
    """Tile ``t`` lets go of its field (which returns to the free list when no tile holds it)."""
    f = field_of[t]
    if f >= 0:
        frc[f] -= 1
        if frc[f] == 0:
            ffree[fmeta[F_NFREE]] = f
            fmeta[F_NFREE] += 1
            fmeta[F_LIVE] -= 1
    field_of[t] = NONE


@njit(cache=True, inline="always")
def share_field(field_of, frc, src, dst):
    """Tile ``dst``, a copy of tile ``src``, takes a reference to ``src``'s field."""
    f = field_of[src]
    field_of[dst] = f
    if f >= 0:
        frc[f] += 1


@njit(cache=True)
def fields_needed(table, field_of, r0, r1, c0, c1):
    """Upper bound of the fields that sampling may build on table rows ``r0..r1``, columns
    ``c0..c1`` (inclusive, clipped to the table): its tiles without one (``NONE``)."""
    rows, cols = table.shape
    n = 0
    for a in range(max(r0, 0), min(r1, rows - 1) + 1):
        for b in range(max(c0, 0), min(c1, cols - 1) + 1):
            t = table[a, b]
            if t >= 0 and field_of[t] == NONE:
                n += 1
    return n


@njit(cache=True)
def fields_needed_all(tables, particles, rects, field_of):
    """:func:`fields_needed` summed over table ``particles[k]``'s rectangle ``rects[k]``."""
    n = 0
    for k in range(particles.shape[0]):
        n += fields_needed(tables[particles[k]], field_of, rects[k, 0], rects[k, 1], rects[k, 2],
                           rects[k, 3])
    return n


@njit(cache=True)
def build_field(t, occ, field_of, fields, frc, ffree, fmeta, span, halo):
    """Tile ``t``'s own field, built if it has none (``NONE``): into a free field slot, or
    ``EMPTY`` for a tile with no occupied cell. Returns ``field_of[t]`` (``EMPTY`` also when
    the field pool is full, which the callers' capacity checks rule out)."""
    f = field_of[t]
    if f != NONE:
        return f
    f = _take_slot(ffree, fmeta, fields.shape[0])
    if f < 0:
        return EMPTY
    if tile_sqdist(occ[t], span, halo, fields[f]) == 0:
        ffree[fmeta[F_NFREE]] = f  # nothing occupied: give the slot back
        fmeta[F_NFREE] += 1
        field_of[t] = EMPTY
        return EMPTY
    frc[f] = 1
    fmeta[F_LIVE] += 1
    fmeta[F_BUILT] += 1
    field_of[t] = f
    return f


@njit(cache=True, inline="always")
def _block_d2(table, field_of, fields, shift, halo, i, j, miss):
    """Squared distances (``FAR``: none within the halo) from the table-relative cells ``(i,
    j), (i, j + 1), (i + 1, j), (i + 1, j + 1)`` to the nearest occupied cell of the table: per
    cell, the least own-field value of the tiles whose halo holds it. A tile without a field
    (``NONE``) counts as empty and adds one to ``miss[0]``."""
    rows = table.shape[0]
    cols = table.shape[1]
    ext = fields.shape[1]
    d00 = FAR
    d01 = FAR
    d10 = FAR
    d11 = FAR
    for a in range(max((i - halo) >> shift, 0), min((i + 1 + halo) >> shift, rows - 1) + 1):
        li = i - (a << shift) + halo  # the block's first row in tile a's field
        r0 = li >= 0 and li < ext
        r1 = li + 1 >= 0 and li + 1 < ext
        for b in range(max((j - halo) >> shift, 0), min((j + 1 + halo) >> shift, cols - 1) + 1):
            t = table[a, b]
            if t < 0:
                continue
            f = field_of[t]
            if f < 0:
                if f == NONE:
                    miss[0] += 1
                continue
            lj = j - (b << shift) + halo
            c0 = lj >= 0 and lj < ext
            c1 = lj + 1 >= 0 and lj + 1 < ext
            if r0 and c0:
                d00 = min(d00, fields[f, li, lj])
            if r0 and c1:
                d01 = min(d01, fields[f, li, lj + 1])
            if r1 and c0:
                d10 = min(d10, fields[f, li + 1, lj])
            if r1 and c1:
                d11 = min(d11, fields[f, li + 1, lj + 1])
    return d00, d01, d10, d11


@njit(cache=True, inline="always")
def _sample(table, field_of, fields, shift, halo, lut, u, v, miss):
    """Bilinear value and gradient (per cell) of the clipped field at table-relative fractional
    cell-centre coordinates ``(v, u)`` (cell ``(i, j)``'s centre is ``(i, j)``)."""
    fj = math.floor(u)
    fi = math.floor(v)
    a = u - fj
    b = v - fi
    d00, d01, d10, d11 = _block_d2(table, field_of, fields, shift, halo, np.int64(fi),
                                   np.int64(fj), miss)
    f00 = lut[d00]
    f01 = lut[d01]
    f10 = lut[d10]
    f11 = lut[d11]
    val = (1.0 - b) * ((1.0 - a) * f00 + a * f01) + b * ((1.0 - a) * f10 + a * f11)
    du = (1.0 - b) * (f01 - f00) + b * (f11 - f10)
    dv = (1.0 - a) * (f10 - f00) + a * (f11 - f01)
    return val, du, dv


@njit(cache=True)
def build_rect(table, rect, fs, halo):
    """:func:`build_field` for every tile on table rows ``rect[0]..rect[1]``, columns
    ``rect[2]..rect[3]`` (inclusive, clipped). ``fs = (field_of, fields, occ, frc, ffree, fmeta,
    span, logodds)``; the pool has room for :func:`fields_needed` more fields."""
    rows, cols = table.shape
    for a in range(max(rect[0], 0), min(rect[1], rows - 1) + 1):
        for b in range(max(rect[2], 0), min(rect[3], cols - 1) + 1):
            t = table[a, b]
            if t >= 0 and fs[0][t] == NONE:
                build_field(t, fs[2], fs[0], fs[1], fs[3], fs[4], fs[5], fs[6], halo)


@njit(cache=True, inline="always")
def _known(table, logodds, shift, u, v):
    """Whether the cell under table-relative fractional coordinates ``(v, u)`` was ever observed
    (its log-odds are not 0; a missing tile was not)."""
    i = np.int64(math.floor(v + 0.5))
    j = np.int64(math.floor(u + 0.5))
    a = i >> shift
    b = j >> shift
    if a < 0 or b < 0 or a >= table.shape[0] or b >= table.shape[1]:
        return False
    t = table[a, b]
    if t < 0:
        return False
    mask = (np.int64(1) << shift) - 1
    return logodds[t, i & mask, j & mask] != 0.0


@njit(cache=True)
def field_values(table, rect, fs, shift, halo, lut, uv, out):
    """``out[k]`` = the bilinear field value at ``uv[k] = (u, v)`` (what :func:`refine_one`
    samples), the fields of the tiles in ``rect`` built first. For tests and diagnostics."""
    build_rect(table, rect, fs, halo)
    miss = np.zeros(1, dtype=np.int64)
    for k in range(uv.shape[0]):
        out[k] = _sample(table, fs[0], fs[1], shift, halo, lut, uv[k, 0], uv[k, 1], miss)[0]


@njit(cache=True)
def _build_near(table, pose, points, u0, v0, inv_res, rect, fs, shift, halo):
    """Build the fields of the tiles (within ``rect``) around each endpoint under ``pose``: the
    endpoint's tile and its eight neighbours, which hold every cell a refinement near the pose
    samples."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    rows, cols = table.shape
    r0 = max(rect[0], 0)
    r1 = min(rect[1], rows - 1)
    c0 = max(rect[2], 0)
    c1 = min(rect[3], cols - 1)
    last_a = np.int64(-(1 << 40))
    last_b = np.int64(-(1 << 40))
    for k in range(points.shape[0]):
        u = (c * points[k, 0] - s * points[k, 1] + pose[0]) * inv_res - u0
        v = (s * points[k, 0] + c * points[k, 1] + pose[1]) * inv_res - v0
        if not (abs(u) < _LIMIT and abs(v) < _LIMIT):
            continue
        ta = np.int64(math.floor(v)) >> shift
        tb = np.int64(math.floor(u)) >> shift
        if ta == last_a and tb == last_b:
            continue  # consecutive endpoints mostly share a tile
        last_a = ta
        last_b = tb
        for a in range(max(ta - 1, r0), min(ta + 1, r1) + 1):
            for b in range(max(tb - 1, c0), min(tb + 1, c1) + 1):
                t = table[a, b]
                if t >= 0 and fs[0][t] == NONE:
                    build_field(t, fs[2], fs[0], fs[1], fs[3], fs[4], fs[5], fs[6], halo)




@njit(cache=True)
def _score(pose, points, table, field_of, fields, logodds, known_only, shift, halo, lut, u0, v0,
           inv_res, inv_two_sigma2, cut, miss):
    """``sum_k exp(-d_k^2 / (2 sigma^2))`` over the endpoints nearer than ``cut`` cells (with
    ``known_only``: and on observed cells)."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    total = 0.0
    for k in range(points.shape[0]):
        px = points[k, 0]
        py = points[k, 1]
        u = (c * px - s * py + pose[0]) * inv_res - u0
        v = (s * px + c * py + pose[1]) * inv_res - v0
        if not (abs(u) < _LIMIT and abs(v) < _LIMIT):
            continue
        if known_only and not _known(table, logodds, shift, u, v):
            continue
        d = _sample(table, field_of, fields, shift, halo, lut, u, v, miss)[0]
        if d < cut:
            total += math.exp(-d * d * inv_two_sigma2)
    return total


@njit(cache=True)
def refine_one(pose, points, table, rect, fs, known_only, shift, halo, lut, u0, v0, inv_res,
               inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw):
    """:func:`_refine` with the fields it reads: those around the endpoints are built first;
    should the refinement read a tile without one (it moved the scan by most of a tile), all of
    ``rect``'s are built and it starts again, so the result is that of fields built everywhere
    in ``rect``."""
    start = pose.copy()
    _build_near(table, pose, points, u0, v0, inv_res, rect, fs, shift, halo)
    miss = np.zeros(1, dtype=np.int64)
    score = _refine(pose, points, table, fs[0], fs[1], fs[7], known_only, shift, halo, lut, u0,
                    v0, inv_res, inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy,
                    max_step_yaw, miss)
    if miss[0] == 0:
        return score, 0
    build_rect(table, rect, fs, halo)
    pose[:] = start
    miss[0] = 0
    score = _refine(pose, points, table, fs[0], fs[1], fs[7], known_only, shift, halo, lut, u0,
                    v0, inv_res, inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy,
                    max_step_yaw, miss)
    return score, 1


@njit(cache=True)
def _refine(pose, points, table, field_of, fields, logodds, known_only, shift, halo, lut, u0, v0,
            inv_res, inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw,
            miss):
    """Gauss-Newton on one pose (in place) against one particle's tile fields; returns the field
    score at the final pose.

    ``(u0, v0)``: the world-to-table offset in cells (a point ``(x, y)`` is at ``u = x / res -
    u0``, ``v = y / res - v0``; ``u0 = tc0 * T + 0.5`` puts cell centres on integers). Minimises
    ``sum_k w_k d_k^2 + (xi - xi0)' diag(lam_xy, lam_xy, lam_yaw) (xi - xi0)``, ``w_k =
    exp(-d_k^2 / (2 sigma^2))`` recomputed at each step, endpoints at ``cut`` or more left out
    (with ``known_only`` also those on cells never observed, at every step: an endpoint beyond
    the mapped end of a wall would pull the pose back along it, toward the mapped part); a step
    is limited to ``max_step_xy`` metres and ``max_step_yaw`` radians.
    """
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
            px = points[k, 0]
            py = points[k, 1]
            rx = c * px - s * py
            ry = s * px + c * py
            u = (rx + pose[0]) * inv_res - u0
            v = (ry + pose[1]) * inv_res - v0
            if not (abs(u) < _LIMIT and abs(v) < _LIMIT):
                continue
            if known_only and not _known(table, logodds, shift, u, v):
                continue
            d, du, dv = _sample(table, field_of, fields, shift, halo, lut, u, v, miss)
            if d >= cut:
                continue
            jx = du * inv_res
            jy = dv * inv_res
            jt = jx * (-ry) + jy * rx
            w = math.exp(-d * d * inv_two_sigma2)
            wd = w * d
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
    a = pose[2] + math.pi
    pose[2] = a - 2.0 * math.pi * math.floor(a / (2.0 * math.pi)) - math.pi
    return _score(pose, points, table, field_of, fields, logodds, known_only, shift, halo, lut,
                  u0, v0, inv_res, inv_two_sigma2, cut, miss)


class TileFields:
    """One particle's likelihood field on its tiles (from :meth:`RbpfMapper.fields_of`), valid
    until the maps change: what the correlation model's sub-cell refinement matches against.
    ``fs`` is the mapper's ``(field_of, fields, occ, frc, ffree, fmeta, span, logodds)``; the tiles of
    ``rect`` (table rows ``rect[0]..rect[1]``, columns ``rect[2]..rect[3]``) get their fields
    when a refinement needs them (the pool has room for all of them)."""

    def __init__(self, table: np.ndarray, rect: np.ndarray, fs: tuple, shift: int, halo: int,
                 lut: np.ndarray, origin_cells: tuple[int, int], resolution: float, cut: float):
        self.table, self.rect, self.fs = table, rect, fs
        self.rebuilds = 0  # refinements that had to build every field of rect and start again
        self.shift, self.halo, self.lut, self.cut = shift, halo, lut, float(cut)
        self.resolution = float(resolution)
        # a world point (x, y) is at table-relative cell-centre coordinates (x/res - u0, y/res - v0)
        self.u0 = origin_cells[1] + 0.5
        self.v0 = origin_cells[0] + 0.5

    def values(self, xy: np.ndarray) -> np.ndarray:
        """The field (cells, bilinear, clipped at ``cut``) at the ``(K, 2)`` world points."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        uv = np.ascontiguousarray(np.stack([xy[:, 0] / self.resolution - self.u0,
                                            xy[:, 1] / self.resolution - self.v0], axis=1))
        out = np.zeros(uv.shape[0], dtype=np.float64)
        field_values(self.table, self.rect, self.fs, self.shift, self.halo, self.lut, uv, out)
        return out

    def refine(self, pose: np.ndarray, points: np.ndarray, *, sigma_cells: float, iterations: int,
               prior_xy: float, prior_yaw: float, max_step_xy: float, max_step_yaw: float,
               known_only: bool = False) -> float:
        """Refine the ``(3,)`` ``pose`` in place (:func:`refine_one`; priors in metres and
        radians, steps in metres and radians; with ``known_only``, on the endpoints that fall on
        observed cells) and return its field score."""
        score, again = refine_one(pose, points, self.table, self.rect, self.fs, known_only,
                                  self.shift, self.halo, self.lut, self.u0, self.v0, 1.0 / self.resolution,
                                  0.5 / (sigma_cells * sigma_cells), self.cut,
                                  1.0 / prior_xy ** 2, 1.0 / prior_yaw ** 2, iterations,
                                  max_step_xy, max_step_yaw)
        self.rebuilds += again
        return score
