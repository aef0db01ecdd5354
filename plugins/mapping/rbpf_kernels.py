"""Numba kernels of the Rao-Blackwellized mapper: per-particle maps on copy-on-write tiles.

Every particle has a tile table (``tables[i]``, all particles' tables cover the same tile
rectangle: ``tables[i, tr - tr0, tc - tc0]``) of indices into one pool of ``T x T`` tiles
(``T = 1 << shift``): float32 log-odds ``tiles`` and their uint8 occupancy ``occ`` (1 where the
log-odds exceed the threshold), kept equal cell by cell. ``refcount[t]`` is the number of
particle tables that hold tile ``t``. A tile is shared after resampling (two copies of a particle
hold the same tiles) and copied on the first write by a particle that does not own it alone
(``refcount > 1``); a tile no table holds is pushed on the free list.

``meta`` is an int64 array ``[high, n_free, live, copies]``: pool slots ever used (slots
``>= high`` were never handed out), the length of the free list (``free[:n_free]``), tiles held
by at least one table, and tiles copied on write so far.

``field_of, frc, ffree, fmeta`` are the tiles' likelihood fields (:mod:`.rbpf_field`): a copy
on write shares its source's field, a change of a cell's occupancy drops the tile's field, and a
tile that returns to the free list lets go of its field.

Cells are global integer indices as in :mod:`.kernels` (``gr = floor(y / res)``,
``gc = floor(x / res)``), and rays follow :func:`.kernels.integrate`'s rule exactly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pfslam.plugins.mapping.kernels import scan_cells
from pfslam.plugins.mapping.rbpf_field import (EMPTY, NONE, drop_field, occupancy_changed,
                                               share_field)

HIGH, N_FREE, LIVE, COPIES = 0, 1, 2, 3
#: why :func:`integrate_particles` returned: all done, a bad pose or scan, the tables or the
#: pool too small for the next particle
DONE, BAD_INPUT, NEED_TABLES, NEED_POOL = 0, 1, 2, 3


@njit(cache=True)
def tiles_needed(table, refcount, rt0, rt1, ct0, ct1):
    """Upper bound of the pool slots one scan can take from a table: the tiles in table rows
    ``rt0..rt1``, columns ``ct0..ct1`` (inclusive) that are missing or shared."""
    n = 0
    for i in range(rt0, rt1 + 1):
        for j in range(ct0, ct1 + 1):
            t = table[i, j]
            if t < 0 or refcount[t] > 1:
                n += 1
    return n


@njit(cache=True)
def _own_tile(tiles, occ, nsat, table, refcount, free, meta, field_of, frc, tr, tc):
    """Pool index of table entry ``(tr, tc)`` that this table owns alone: a missing tile is
    allocated (zeroed: none of its cells is at ``clip_min``, which is negative), a shared one
    copied (its reference count drops by one)."""
    t = table[tr, tc]
    if t >= 0 and refcount[t] == 1:
        return t
    if meta[N_FREE] > 0:
        meta[N_FREE] -= 1
        nt = free[meta[N_FREE]]
    else:
        nt = np.int32(meta[HIGH])
        meta[HIGH] += 1
    if t < 0:
        tiles[nt] = 0.0
        occ[nt] = 0
        nsat[nt] = 0
        field_of[nt] = EMPTY
    else:
        tiles[nt] = tiles[t]
        occ[nt] = occ[t]
        nsat[nt] = nsat[t]
        share_field(field_of, frc, t, nt)
        refcount[t] -= 1
        meta[COPIES] += 1
    refcount[nt] = 1
    meta[LIVE] += 1
    table[tr, tc] = nt
    return nt


@njit(cache=True, inline="always")
def _floor_div(num, den, inv):
    """``num // den`` for ``num >= 0, den > 0`` and ``inv = 1 / den``: the product's quotient,
    corrected by the remainder (it is off by at most one for these magnitudes), which is cheaper
    than an integer division."""
    q = np.int64(num * inv)
    if q * den > num:
        q -= 1
    elif (q + 1) * den <= num:
        q += 1
    return q


@njit(cache=True)
def integrate_cow(tiles, occ, nsat, table, refcount, free, meta, field_of, fields, frc, ffree,
                  fmeta, span, halo, cells, n_pts, n_free, tr0, tc0, shift, l_occ, l_free, lmin,
                  lmax, thr):
    """Integrate one scan (cells from :func:`.kernels.scan_cells`) into one particle's table.

    The same updates as :func:`.kernels.integrate` (hit rays free up to the endpoint, no-return
    rays free including their end, then every endpoint ``l_occ``; clipped to ``[lmin, lmax]``),
    written to tiles the table owns: a missing tile is allocated when the scan first touches it,
    a shared one copied when the scan first changes one of its cells (rays through cells already
    at their clamp leave it shared: after a resampling most of the cells a scan crosses are);
    a change of occupancy updates or drops the tile's field
    (:func:`.rbpf_field.occupancy_changed`). The caller guarantees
    that the table covers the scan and that the pool has a free slot for every tile
    :func:`tiles_needed` counts.

    A ray is walked one tile at a time: where it leaves the tile follows from the closed form of
    its cells, so the cells inside are stepped without tile lookups. ``nsat[t]`` counts tile
    ``t``'s cells at ``float32(lmin)``; a free increment (``l_free < 0``) leaves such a cell as
    it is, so a free ray skips a tile whose every cell is there (on a long drive, most of the
    free space its rays cross) without reading it.
    """
    tsize = np.int64(1) << shift
    mask = tsize - 1
    area = tsize * tsize
    flat = tiles.reshape(tiles.size)
    oflat = occ.reshape(occ.size)
    sat = np.float32(lmin)
    sr0 = cells[0, 0]
    sc0 = cells[0, 1]
    n_rays = n_pts + n_free
    for q in range(n_rays + n_pts):
        if q < n_rays:
            r0 = sr0
            c0 = sc0
            dr = cells[1 + q, 0] - r0
            dc = cells[1 + q, 1] - c0
            inc = l_free
        else:
            r0 = cells[1 + q - n_rays, 0]
            c0 = cells[1 + q - n_rays, 1]
            dr = 0
            dc = 0
            inc = l_occ
        skip_sat = inc < 0.0
        step_r = 1 if dr > 0 else -1
        step_c = 1 if dc > 0 else -1
        ar = abs(dr)
        ac = abs(dc)
        row_major = ar >= ac
        big = ar if row_major else ac
        small = ac if row_major else ar
        s_maj = step_r if row_major else step_c
        s_min = step_c if row_major else step_r
        # flat-index steps of a major and of a minor step inside a tile
        d_maj = s_maj * tsize if row_major else s_maj
        d_min = s_min if row_major else s_min * tsize
        n_steps = big if q < n_pts else big + 1
        inv_big = 1.0 / (2 * big) if big > 0 else 0.0
        inv_small = 1.0 / (2 * small) if small > 0 else 0.0
        k = np.int64(0)  # cells walked
        mn = np.int64(0)  # minor steps taken
        e = -big
        while k < n_steps:
            if row_major:
                r = r0 + k * step_r
                c = c0 + mn * step_c
            else:
                r = r0 + mn * step_r
                c = c0 + k * step_c
            tr = (r >> shift) - tr0
            tc = (c >> shift) - tc0
            lr = r & mask
            lc = c & mask
            # the first cell past this tile: along the major axis, or where the minor one
            # crosses (the least k with (2 small k + big) // (2 big) >= mstar, the minor steps
            # after k major ones: kernels.py's rule)
            l_maj = lr if row_major else lc
            l_min = lc if row_major else lr
            k_end = k + 1 + ((mask - l_maj) if s_maj > 0 else l_maj)
            if small > 0:
                mstar = mn + 1 + ((mask - l_min) if s_min > 0 else l_min)
                k_end = min(k_end, _floor_div(2 * big * mstar - big + 2 * small - 1, 2 * small,
                                              inv_small))
            k_end = min(k_end, n_steps)
            t = table[tr, tc]
            if skip_sat and t >= 0 and nsat[t] == area:
                k = k_end
                mn = _floor_div(2 * small * k + big, 2 * big, inv_big) if big > 0 else 0
                e = -big + 2 * small * k - 2 * big * mn
                continue
            # a missing tile is allocated at once (every increment changes a 0); a shared one is
            # read in place and copied on the first cell whose value changes
            if t < 0:
                t = _own_tile(tiles, occ, nsat, table, refcount, free, meta, field_of, frc, tr, tc)
            own = refcount[t] == 1
            idx = t * area + lr * tsize + lc
            for _ in range(k_end - k):
                old = flat[idx]
                # a free increment leaves a cell at lmin as it is
                if not (skip_sat and old == sat):
                    v = np.float32(min(max(np.float64(old) + inc, lmin), lmax))
                else:
                    v = old
                if v != old:
                    if not own:
                        nt = _own_tile(tiles, occ, nsat, table, refcount, free, meta, field_of,
                                       frc, tr, tc)
                        idx += (nt - t) * area
                        t = nt
                        own = True
                    flat[idx] = v
                    if old == sat:
                        nsat[t] -= 1
                    elif v == sat:
                        nsat[t] += 1
                    o = np.uint8(1) if np.float64(v) > thr else np.uint8(0)
                    if o != oflat[idx]:
                        oflat[idx] = o
                        if field_of[t] != NONE:
                            cell = idx - t * area
                            occupancy_changed(field_of, fields, frc, ffree, fmeta, span, halo, t,
                                              cell >> shift, cell & mask, o != 0)
                e += 2 * small
                if e >= 0:
                    e -= 2 * big
                    mn += 1
                    idx += d_min
                idx += d_maj
            k = k_end


@njit(cache=True)
def shifted(poses, last, points, origin, min_shift, out):
    """``out[i] = 1`` where particle ``i`` has moved enough since the last scan it integrated
    (its pose then: ``last[i]``, NaN for none) to integrate this one: the scan's ``points``
    (vehicle frame) lie on average at least ``min_shift`` metres from where they lay under the
    last pose (the ``origin``'s displacement for a scan without points); else 0."""
    n_pts = points.shape[0]
    for i in range(poses.shape[0]):
        if not last[i, 0] == last[i, 0]:
            out[i] = 1
            continue
        c1 = math.cos(poses[i, 2])
        s1 = math.sin(poses[i, 2])
        c0 = math.cos(last[i, 2])
        s0 = math.sin(last[i, 2])
        dx = poses[i, 0] - last[i, 0]
        dy = poses[i, 1] - last[i, 1]
        total = 0.0
        for j in range(max(n_pts, 1)):
            px = points[j, 0] if n_pts else origin[0]
            py = points[j, 1] if n_pts else origin[1]
            ex = (c1 - c0) * px - (s1 - s0) * py + dx
            ey = (s1 - s0) * px + (c1 - c0) * py + dy
            total += math.sqrt(ex * ex + ey * ey)
        # (a pose that is not finite integrates, and is refused there)
        out[i] = 0 if total < min_shift * max(n_pts, 1) else 1


@njit(cache=True)
def integrate_particles(start, mask, poses, points, origin, free_pts, use_free, res, cells, tiles,
                        occ, nsat, tables, refcount, free, meta, field_of, fields, frc, ffree, fmeta, span,
                        halo, tr0, tc0, shift, l_occ, l_free, lmin, lmax, thr, out):
    """Particles ``start, start + 1, ...`` with ``mask[i] != 0`` integrate the scan from their
    own poses, one after the other (:func:`.kernels.scan_cells`, then :func:`integrate_cow` into ``tables[i]``),
    until all have or one needs what only the caller can give. ``out`` (int64, 6) tells which:
    ``(DONE, n, ...)``; ``(BAD_INPUT, i, ...)``: particle ``i``'s pose or scan is not finite;
    ``(NEED_TABLES, i, rt0, rt1, ct0, ct1)``: its scan's tiles (inclusive) are not all in the
    tables; ``(NEED_POOL, i, needed)``: the pool may lack a slot for :func:`tiles_needed`'s
    bound. The caller grows what is needed and calls again from particle ``i``; each particle
    then meets the same checks at the same point as a loop over particles would."""
    n_pts = points.shape[0]
    n_free = free_pts.shape[0] if use_free else 0
    rows = tables.shape[1]
    cols = tables.shape[2]
    for i in range(start, poses.shape[0]):
        if mask[i] == 0:
            continue
        n, rmin, rmax, cmin, cmax = scan_cells(poses[i], points, origin, free_pts, use_free, res,
                                               cells)
        out[1] = i
        if n < 0:
            out[0] = BAD_INPUT
            return
        rt0 = rmin >> shift
        rt1 = rmax >> shift
        ct0 = cmin >> shift
        ct1 = cmax >> shift
        if rows == 0 or rt0 < tr0 or rt1 >= tr0 + rows or ct0 < tc0 or ct1 >= tc0 + cols:
            out[0] = NEED_TABLES
            out[2] = rt0
            out[3] = rt1
            out[4] = ct0
            out[5] = ct1
            return
        table = tables[i]
        avail = meta[N_FREE] + tiles.shape[0] - meta[HIGH]
        # the scan's tile rectangle bounds what tiles_needed counts: count only when it may not fit
        if (rt1 - rt0 + 1) * (ct1 - ct0 + 1) > avail:
            needed = tiles_needed(table, refcount, rt0 - tr0, rt1 - tr0, ct0 - tc0, ct1 - tc0)
            if needed > avail:
                out[0] = NEED_POOL
                out[2] = needed
                return
        integrate_cow(tiles, occ, nsat, table, refcount, free, meta, field_of, fields, frc, ffree,
                      fmeta, span, halo, cells, n_pts, n_free, tr0, tc0, shift, l_occ, l_free,
                      lmin, lmax, thr)
    out[0] = DONE
    out[1] = poses.shape[0]


@njit(cache=True)
def retable(tables, counts, refcount, free, meta, field_of, frc, ffree, fmeta):
    """Reference counts after resampling: old particle ``j`` is now held ``counts[j]`` times.

    Each tile of particle ``j`` gains ``counts[j] - 1`` holders. The gains are applied before
    the losses, so that a count reaching zero is final: that tile goes on the free list (and
    lets go of its field). The caller then sets ``tables = tables[indices]``. ``free`` has room
    for every pool slot.
    """
    n, rows, cols = tables.shape
    for j in range(n):
        if counts[j] > 1:
            g = counts[j] - 1
            for a in range(rows):
                for b in range(cols):
                    t = tables[j, a, b]
                    if t >= 0:
                        refcount[t] += g
    for j in range(n):
        if counts[j] == 0:
            for a in range(rows):
                for b in range(cols):
                    t = tables[j, a, b]
                    if t >= 0:
                        refcount[t] -= 1
                        if refcount[t] == 0:
                            drop_field(field_of, frc, ffree, fmeta, t)
                            free[meta[N_FREE]] = t
                            meta[N_FREE] += 1
                            meta[LIVE] -= 1


@njit(cache=True)
def crop(occ, table, shift, r0, c0, out):
    """``out[a, b]`` = the occupancy of table-relative cell ``(r0 + a, c0 + b)`` (0 where the
    tile is missing or the cell lies outside the table), copied tile row by tile row."""
    tsize = np.int64(1) << shift
    mask = tsize - 1
    h, w = out.shape
    rows, cols = table.shape
    for a in range(h):
        r = r0 + a
        tr = r >> shift
        inside_r = r >= 0 and tr < rows
        lr = r & mask
        b = 0
        while b < w:
            c = c0 + b
            tc = c >> shift
            lc = c & mask
            run = min(tsize - lc, w - b)
            t = -1
            if inside_r and c >= 0 and tc < cols:
                t = table[tr, tc]
            if t >= 0:
                for q in range(run):
                    out[a, b + q] = occ[t, lr, lc + q]
            else:
                for q in range(run):
                    out[a, b + q] = 0
            b += run
