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
def _own_tile(tiles, occ, table, refcount, free, meta, field_of, frc, tr, tc):
    """Pool index of table entry ``(tr, tc)`` that this table owns alone: a missing tile is
    allocated (zeroed), a shared one copied (its reference count drops by one)."""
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
        field_of[nt] = EMPTY
    else:
        tiles[nt] = tiles[t]
        occ[nt] = occ[t]
        share_field(field_of, frc, t, nt)
        refcount[t] -= 1
        meta[COPIES] += 1
    refcount[nt] = 1
    meta[LIVE] += 1
    table[tr, tc] = nt
    return nt


@njit(cache=True)
def integrate_cow(tiles, occ, table, refcount, free, meta, field_of, fields, frc, ffree, fmeta,
                  span, halo, cells, n_pts, n_free, tr0, tc0, shift, l_occ, l_free, lmin, lmax,
                  thr):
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
    """
    tsize = np.int64(1) << shift
    mask = tsize - 1
    sr0 = cells[0, 0]
    sc0 = cells[0, 1]
    n_rays = n_pts + n_free
    cur_r = np.int64(-1)  # the table entry last visited, its tile, and whether the table owns it
    cur_c = np.int64(-1)
    cur_t = np.int32(-1)
    own = False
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
        n_steps = big if q < n_pts else big + 1
        e = -big
        for _ in range(n_steps):
            tr = (r >> shift) - tr0
            tc = (c >> shift) - tc0
            if tr != cur_r or tc != cur_c:
                # a missing tile is allocated at once (every increment changes a 0); a shared
                # one is read in place and copied on the first cell whose value changes; a tile
                # this table owns stays its own for the rest of the scan
                t = table[tr, tc]
                if t < 0:
                    t = _own_tile(tiles, occ, table, refcount, free, meta, field_of, frc, tr, tc)
                own = refcount[t] == 1
                cur_r = tr
                cur_c = tc
                cur_t = t
            t = cur_t
            lr = r & mask
            lc = c & mask
            old = tiles[t, lr, lc]
            v = np.float32(min(max(np.float64(old) + inc, lmin), lmax))
            if v != old:
                if not own:
                    t = _own_tile(tiles, occ, table, refcount, free, meta, field_of, frc, tr, tc)
                    cur_t = t
                    own = True
                tiles[t, lr, lc] = v
                o = np.uint8(1) if np.float64(v) > thr else np.uint8(0)
                if o != occ[t, lr, lc]:
                    occ[t, lr, lc] = o
                    if field_of[t] != NONE:
                        occupancy_changed(field_of, fields, frc, ffree, fmeta, span, halo, t, lr,
                                          lc, o != 0)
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
def integrate_particles(start, poses, points, origin, free_pts, use_free, res, cells, tiles, occ,
                        tables, refcount, free, meta, field_of, fields, frc, ffree, fmeta, span,
                        halo, tr0, tc0, shift, l_occ, l_free, lmin, lmax, thr, out):
    """Particles ``start, start + 1, ...`` integrate the scan from their own poses, one after
    the other (:func:`.kernels.scan_cells`, then :func:`integrate_cow` into ``tables[i]``),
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
        needed = tiles_needed(table, refcount, rt0 - tr0, rt1 - tr0, ct0 - tc0, ct1 - tc0)
        if needed > meta[N_FREE] + tiles.shape[0] - meta[HIGH]:
            out[0] = NEED_POOL
            out[2] = needed
            return
        integrate_cow(tiles, occ, table, refcount, free, meta, field_of, fields, frc, ffree,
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
