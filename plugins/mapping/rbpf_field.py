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
occupancy: it takes a reference to the same field). It is dropped when a cell of its tile changes
occupancy (a log-odds update that keeps every cell on its side of the threshold, the common case
for free-space updates, keeps it), and rebuilt when a match next reads that tile
(:func:`build_fields`). The fields live in a pool of their own with reference counts and a free
list, like the tiles.

Per pool tile ``t``, ``field_of[t]`` is the index of its field in ``fields`` (``(F, T + 2H,
T + 2H)`` uint8, ``fields[f, H + lr, H + lc]`` for tile-local cell ``(lr, lc)``, ``lr`` in
``-H .. T + H - 1``), or ``NONE`` (not built, or dropped) or ``EMPTY`` (the tile has no occupied
cell, so nothing to build). ``frc[f]`` counts the tiles holding field ``f``; ``fmeta`` is
``[high, n_free, live, built]``: slots ever used, the free list's length (``ffree[:n_free]``),
fields held, fields built so far.

:func:`refine` aligns a scan to a particle's field by Gauss-Newton steps: the same maths as the
likelihood-field model's :func:`pfslam.plugins.observation.field_kernels.refine` with
point residuals (:mod:`.field_kernels` explains it), sampling the tiles instead of a dense crop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NONE, EMPTY = -1, -2
F_HIGH, F_NFREE, F_LIVE, F_BUILT = 0, 1, 2, 3
FAR = 255  # squared distance stored where the tile has no occupied cell within the halo


def disk(halo: int) -> np.ndarray:
    """``(K, 3)`` int64 rows ``(dr, dc, dr^2 + dc^2)`` of the offsets within ``halo`` cells."""
    r = np.arange(-halo, halo + 1)
    dr, dc = np.meshgrid(r, r, indexing="ij")
    d2 = dr * dr + dc * dc
    keep = d2 <= halo * halo
    return np.ascontiguousarray(np.stack([dr[keep], dc[keep], d2[keep]], axis=1), dtype=np.int64)


def sqrt_table(cut: float) -> np.ndarray:
    """``lut[d2]`` = the field value (cells) of a squared distance: ``min(sqrt(d2), cut)`` in
    float32 (the precision of a distance transform), ``cut`` for ``FAR``."""
    lut = np.minimum(np.sqrt(np.arange(256, dtype=np.float64)).astype(np.float32), np.float32(cut))
    lut[FAR] = np.float32(cut)
    return lut


@njit(cache=True)
def tile_sqdist(occ_tile, offsets, halo, out):
    """The own field of one tile (``occ_tile`` ``(T, T)`` of 0/1) into ``out`` ``(T + 2H,
    T + 2H)`` uint8: the least squared distance to an occupied cell of the tile, ``FAR`` beyond
    ``halo``. Returns the number of occupied cells (0: the field is all ``FAR``)."""
    out[:] = FAR
    t = occ_tile.shape[0]
    n = 0
    for a in range(t):
        for b in range(t):
            if occ_tile[a, b] == 0:
                continue
            n += 1
            for k in range(offsets.shape[0]):
                i = a + halo + offsets[k, 0]
                j = b + halo + offsets[k, 1]
                d2 = offsets[k, 2]
                if d2 < out[i, j]:
                    out[i, j] = d2
    return n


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
    """Upper bound of the fields :func:`build_fields` allocates on table rows ``r0..r1``,
    columns ``c0..c1`` (inclusive, clipped to the table): its tiles without one (``NONE``)."""
    rows, cols = table.shape
    n = 0
    for a in range(max(r0, 0), min(r1, rows - 1) + 1):
        for b in range(max(c0, 0), min(c1, cols - 1) + 1):
            t = table[a, b]
            if t >= 0 and field_of[t] == NONE:
                n += 1
    return n


@njit(cache=True)
def build_fields(table, r0, r1, c0, c1, occ, field_of, fields, frc, ffree, fmeta, offsets, halo):
    """Build the own field of every tile on table rows ``r0..r1``, columns ``c0..c1`` (inclusive,
    clipped) that has none: into a free field slot, or ``EMPTY`` for a tile with no occupied
    cell. The pool has room for :func:`fields_needed` more fields."""
    rows, cols = table.shape
    for a in range(max(r0, 0), min(r1, rows - 1) + 1):
        for b in range(max(c0, 0), min(c1, cols - 1) + 1):
            t = table[a, b]
            if t < 0 or field_of[t] != NONE:
                continue
            if fmeta[F_NFREE] > 0:
                fmeta[F_NFREE] -= 1
                f = ffree[fmeta[F_NFREE]]
            else:
                f = fmeta[F_HIGH]
                fmeta[F_HIGH] += 1
            if tile_sqdist(occ[t], offsets, halo, fields[f]) == 0:
                ffree[fmeta[F_NFREE]] = f  # nothing occupied: give the slot back
                fmeta[F_NFREE] += 1
                field_of[t] = EMPTY
                continue
            frc[f] = 1
            fmeta[F_LIVE] += 1
            fmeta[F_BUILT] += 1
            field_of[t] = f


@njit(cache=True, inline="always")
def _cell_d2(table, field_of, fields, shift, halo, r, c):
    """Squared distance (``FAR``: none within the halo) from table-relative cell ``(r, c)`` to
    the nearest occupied cell of the table: the least own-field value of the tiles whose halo
    holds the cell. Tiles without a field (``NONE``) count as empty."""
    rows = table.shape[0]
    cols = table.shape[1]
    t_size = np.int64(1) << shift
    mask = t_size - 1
    tr = r >> shift
    tc = c >> shift
    lr = r & mask
    lc = c & mask
    a0 = -1 if lr < halo else 0
    a1 = 1 if lr >= t_size - halo else 0
    b0 = -1 if lc < halo else 0
    b1 = 1 if lc >= t_size - halo else 0
    best = FAR
    for da in range(a0, a1 + 1):
        a = tr + da
        if a < 0 or a >= rows:
            continue
        for db in range(b0, b1 + 1):
            b = tc + db
            if b < 0 or b >= cols:
                continue
            t = table[a, b]
            if t < 0:
                continue
            f = field_of[t]
            if f < 0:
                continue
            v = fields[f, halo + lr - da * t_size, halo + lc - db * t_size]
            if v < best:
                best = v
    return best


@njit(cache=True, inline="always")
def _sample(table, field_of, fields, shift, halo, lut, u, v):
    """Bilinear value and gradient (per cell) of the clipped field at table-relative fractional
    cell-centre coordinates ``(v, u)`` (cell ``(i, j)``'s centre is ``(i, j)``)."""
    fj = math.floor(u)
    fi = math.floor(v)
    a = u - fj
    b = v - fi
    j = np.int64(fj)
    i = np.int64(fi)
    f00 = lut[_cell_d2(table, field_of, fields, shift, halo, i, j)]
    f01 = lut[_cell_d2(table, field_of, fields, shift, halo, i, j + 1)]
    f10 = lut[_cell_d2(table, field_of, fields, shift, halo, i + 1, j)]
    f11 = lut[_cell_d2(table, field_of, fields, shift, halo, i + 1, j + 1)]
    val = (1.0 - b) * ((1.0 - a) * f00 + a * f01) + b * ((1.0 - a) * f10 + a * f11)
    du = (1.0 - b) * (f01 - f00) + b * (f11 - f10)
    dv = (1.0 - a) * (f10 - f00) + a * (f11 - f01)
    return val, du, dv


@njit(cache=True)
def field_values(table, field_of, fields, shift, halo, lut, uv, out):
    """``out[k]`` = the bilinear field value at ``uv[k] = (u, v)`` (what :func:`refine` samples;
    for tests and diagnostics)."""
    for k in range(uv.shape[0]):
        out[k] = _sample(table, field_of, fields, shift, halo, lut, uv[k, 0], uv[k, 1])[0]


_LIMIT = 4.0e15  # |coordinate / res| above this is not a cell (non-finite or absurd input)


@njit(cache=True)
def _score(pose, points, table, field_of, fields, shift, halo, lut, u0, v0, inv_res,
           inv_two_sigma2, cut):
    """``sum_k exp(-d_k^2 / (2 sigma^2))`` over the endpoints nearer than ``cut`` cells."""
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
        d = _sample(table, field_of, fields, shift, halo, lut, u, v)[0]
        if d < cut:
            total += math.exp(-d * d * inv_two_sigma2)
    return total


@njit(cache=True)
def refine_one(pose, points, table, field_of, fields, shift, halo, lut, u0, v0, inv_res,
               inv_two_sigma2, cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw):
    """Gauss-Newton on one pose (in place) against one particle's tile fields; returns the field
    score at the final pose.

    ``(u0, v0)``: the world-to-table offset in cells (a point ``(x, y)`` is at ``u = x / res -
    u0``, ``v = y / res - v0``; ``u0 = tc0 * T + 0.5`` puts cell centres on integers). Minimises
    ``sum_k w_k d_k^2 + (xi - xi0)' diag(lam_xy, lam_xy, lam_yaw) (xi - xi0)``, ``w_k =
    exp(-d_k^2 / (2 sigma^2))`` recomputed at each step, endpoints at ``cut`` or more left out;
    a step is limited to ``max_step_xy`` metres and ``max_step_yaw`` radians.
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
            d, du, dv = _sample(table, field_of, fields, shift, halo, lut, u, v)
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
        # H e = g by Cholesky (H is positive definite: lam > 0)
        l00 = math.sqrt(h00)
        l10 = h01 / l00
        l20 = h02 / l00
        d11 = h11 - l10 * l10
        if d11 <= 0.0:
            break
        l11 = math.sqrt(d11)
        l21 = (h12 - l20 * l10) / l11
        d22 = h22 - l20 * l20 - l21 * l21
        if d22 <= 0.0:
            break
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
        pose[0] += e0
        pose[1] += e1
        pose[2] += e2
        if n < 1e-4 and abs(e2) < 1e-6:
            break
    a = pose[2] + math.pi
    pose[2] = a - 2.0 * math.pi * math.floor(a / (2.0 * math.pi)) - math.pi
    return _score(pose, points, table, field_of, fields, shift, halo, lut, u0, v0, inv_res,
                  inv_two_sigma2, cut)


class TileFields:
    """One particle's likelihood field on its tiles (from :meth:`RbpfMapper.fields_of`), valid
    until the maps change: what the correlation model's sub-cell refinement matches against."""

    def __init__(self, table: np.ndarray, field_of: np.ndarray, fields: np.ndarray, shift: int,
                 halo: int, lut: np.ndarray, origin_cells: tuple[int, int], resolution: float,
                 cut: float):
        self.table, self.field_of, self.fields = table, field_of, fields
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
        field_values(self.table, self.field_of, self.fields, self.shift, self.halo, self.lut, uv,
                     out)
        return out

    def refine(self, pose: np.ndarray, points: np.ndarray, *, sigma_cells: float, iterations: int,
               prior_xy: float, prior_yaw: float, max_step_xy: float, max_step_yaw: float) -> float:
        """Refine the ``(3,)`` ``pose`` in place (:func:`refine_one`; priors in metres and
        radians, steps in metres and radians) and return its field score."""
        return refine_one(pose, points, self.table, self.field_of, self.fields, self.shift,
                          self.halo, self.lut, self.u0, self.v0, 1.0 / self.resolution,
                          0.5 / (sigma_cells * sigma_cells), self.cut, 1.0 / prior_xy ** 2,
                          1.0 / prior_yaw ** 2, iterations, max_step_xy, max_step_yaw)
