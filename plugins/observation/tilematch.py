"""The correlation model's scan-matched proposal on the ``rbpf`` mapper's tiles, all particles in
one kernel call.

For each particle ``i``, :func:`match_particles` does what
:meth:`.correlation.CorrelationObservation.update_per_particle` does through ``view_of`` one
particle at a time: crop the particle's own map around its scan
(:func:`pfslam.plugins.mapping.rbpf_kernels.crop`; here :func:`crop_read`), search the
whole-cell window on the crop (:func:`.kernels.correlate`'s per-particle scoring), move the
particle by its best offset (:func:`.kernels.apply_best`), and, with ``subcell``, refine it on
its likelihood field (:func:`pfslam.plugins.mapping.rbpf_field.refine_one`) and weight it by the
field score there.
The same operations in the same order on the same numbers: the result is that of the loop over
``view_of``, without a Python call per particle.

A large crop is filled only where the search reads it (:func:`crop_read`): a scan's box can be
mostly cells no endpoint window touches (on the simulator's city ~550,000 cells per particle for
~100 endpoints), and copying whole boxes then cost far more than the search itself. Cells of the
crop buffer that no window reads keep whatever an earlier particle left there; the search never
reads them, so the scores are those of the whole crop. A box of fewer than ``LAZY_CROP`` cells
per endpoint and yaw candidate (CARMEN's indoor scans: ~70,000 cells for 175 x 13) is copied
whole, which is then cheaper than finding the tiles the windows read.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pfslam.plugins.mapping.rbpf_field import refine_one
from pfslam.plugins.mapping.rbpf_kernels import crop
from pfslam.plugins.observation.kernels import _FAR, _score_chunk, apply_best

LAZY_CROP = 64  # box cells per endpoint and yaw candidate above which a crop is filled lazily


@njit(cache=True)
def _copy_tile(occ, table, shift, r0, c0, view, ta, tb):
    """The cells of table tile ``(ta, tb)`` that lie in the crop ``view`` (whose cell ``(0, 0)``
    is table-relative cell ``(r0, c0)``) copied into it; 0 where the tile is missing or outside
    the table (as :func:`.rbpf_kernels.crop`)."""
    h, w = view.shape
    rows, cols = table.shape
    tsize = np.int64(1) << shift
    a0 = max((ta << shift) - r0, 0)
    a1 = min(((ta + 1) << shift) - r0, h)
    b0 = max((tb << shift) - c0, 0)
    b1 = min(((tb + 1) << shift) - c0, w)
    t = -1
    if ta >= 0 and tb >= 0 and ta < rows and tb < cols:
        t = table[ta, tb]
    mask = tsize - 1
    for a in range(a0, a1):
        if t >= 0:
            lr = (r0 + a) & mask
            lc = (c0 + b0) & mask
            for b in range(b1 - b0):
                view[a, b0 + b] = occ[t, lr, lc + b]
        else:
            for b in range(b0, b1):
                view[a, b] = 0


@njit(cache=True)
def crop_read(occ, table, shift, r0, c0, view, pose, points, x0, y0, res, yaw_offsets, search,
              width, mark):
    """Fill the crop ``view`` of ``table`` (table-relative cells from ``(r0, c0)``, as
    :func:`.rbpf_kernels.crop`) on every tile that the correlation search of ``points`` at
    ``pose`` reads: each endpoint's window under each yaw candidate (:func:`.kernels._score_chunk`:
    rows ``row .. row + 2S``, columns ``col .. col + width - 1`` from its base cell), widened by a
    cell on each side. Other cells of ``view`` are left as they are. ``mark`` is a work buffer
    of at least the crop's tiles. Returns the number of tiles copied."""
    h, w = view.shape
    n = 2 * search + 1
    tr0 = r0 >> shift
    tc0 = c0 >> shift
    n_tr = ((r0 + h - 1) >> shift) - tr0 + 1
    n_tc = ((c0 + w - 1) >> shift) - tc0 + 1
    marks = mark[:n_tr * n_tc].reshape(n_tr, n_tc)
    marks[:] = 0
    x = pose[0]
    y = pose[1]
    yaw = pose[2]
    for j in range(yaw_offsets.shape[0]):
        th = yaw + yaw_offsets[j]
        c = math.cos(th)
        s = math.sin(th)
        for k in range(points.shape[0]):
            px = points[k, 0]
            py = points[k, 1]
            fc = (c * px - s * py + x - x0) / res
            fr = (s * px + c * py + y - y0) / res
            if not (fc > -_FAR and fc < _FAR and fr > -_FAR and fr < _FAR):
                continue
            ra = max(np.int64(math.floor(fr)) - search - 1, 0)
            rb = min(np.int64(math.floor(fr)) - search + n, h - 1)
            ca = max(np.int64(math.floor(fc)) - search - 1, 0)
            cb = min(np.int64(math.floor(fc)) - search + width, w - 1)
            if ra > rb or ca > cb:
                continue
            for ta in range(((r0 + ra) >> shift) - tr0, ((r0 + rb) >> shift) - tr0 + 1):
                for tb in range(((c0 + ca) >> shift) - tc0, ((c0 + cb) >> shift) - tc0 + 1):
                    marks[ta, tb] = 1
    copied = 0
    for ta in range(n_tr):
        for tb in range(n_tc):
            if marks[ta, tb] != 0:
                _copy_tile(occ, table, shift, r0, c0, view, tr0 + ta, tc0 + tb)
                copied += 1
    return copied


@njit(cache=True)
def particle_boxes(poses, points, yaw_offsets, margin, res, org_r, org_c, shift, boxes, rects):
    """Each particle's crop for :func:`match_particles`: the world box of its ``points`` under
    each yaw candidate, widened by ``margin`` metres, as table-relative cells ``boxes[i] = (r0,
    c0, h, w)`` (the box's cells included, as
    :meth:`pfslam.plugins.mapping.rbpf.RbpfMapper.view_of` takes a box) and the tile rectangle
    one tile around it, ``rects[i] = (tr0, tr1, tc0, tc1)`` (inclusive). Returns the largest
    ``h * w``."""
    n_pts = points.shape[0]
    size = 0
    for i in range(poses.shape[0]):
        x0 = y0 = math.inf
        x1 = y1 = -math.inf
        for k in range(yaw_offsets.shape[0]):
            yaw = poses[i, 2] + yaw_offsets[k]
            c = math.cos(yaw)
            s = math.sin(yaw)
            for j in range(n_pts):
                wx = c * points[j, 0] - s * points[j, 1]
                wy = s * points[j, 0] + c * points[j, 1]
                x0 = min(x0, wx)
                x1 = max(x1, wx)
                y0 = min(y0, wy)
                y1 = max(y1, wy)
        c0 = np.int64(math.floor(((x0 - margin) + poses[i, 0]) / res)) - org_c
        r0 = np.int64(math.floor(((y0 - margin) + poses[i, 1]) / res)) - org_r
        w = max(1, np.int64(math.floor(((x1 + margin) + poses[i, 0]) / res)) - org_c - c0 + 1)
        h = max(1, np.int64(math.floor(((y1 + margin) + poses[i, 1]) / res)) - org_r - r0 + 1)
        boxes[i, 0] = r0
        boxes[i, 1] = c0
        boxes[i, 2] = h
        boxes[i, 3] = w
        rects[i, 0] = (r0 >> shift) - 1
        rects[i, 1] = ((r0 + h - 1) >> shift) + 1
        rects[i, 2] = (c0 >> shift) - 1
        rects[i, 3] = ((c0 + w - 1) >> shift) + 1
        size = max(size, h * w)
    return size


@njit(cache=True)
def match_particles(poses, log_weights, points, fine, tables, occ, shift, org_r, org_c, res,
                    boxes, buf, yaw_offsets, search, rank, acc, base, best, inv_temperature,
                    refine, min_gain, subcell, rects, fs, known_only, halo, lut, inv_two_sigma2,
                    cut, lam_xy, lam_yaw, iterations, max_step_xy, max_step_yaw, rebuilds):
    """Match every particle against its own map (in place: ``poses``, ``log_weights``).

    ``boxes[i] = (r0, c0, h, w)``: particle ``i``'s crop in table-relative cells (``buf`` holds
    at least ``h * w`` bytes); ``(org_r, org_c)``: the global cell of table cell ``(0, 0)``.
    ``acc``, ``base``, ``best`` are the correlation's work buffers (one chunk). With
    ``subcell``, ``rects[i]`` is the tile rectangle whose fields the refinement may build
    (``fs``, ``halo``, ``lut`` as in :class:`pfslam.plugins.mapping.rbpf_field.TileFields`;
    ``known_only``: on the endpoints on observed cells);
    ``rebuilds[0]`` counts the refinements that had to build all of it.
    """
    n_pts = points.shape[0]
    n_yaw = yaw_offsets.shape[0]
    n = 2 * search + 1
    width = acc.shape[2]
    n_words = width // 8
    cell = np.zeros(1)
    u0 = org_c + 0.5
    v0 = org_r + 0.5
    inv_res = 1.0 / res
    n_marks = 0
    for i in range(poses.shape[0]):
        r0 = boxes[i, 0]
        c0 = boxes[i, 1]
        n_marks = max(n_marks, (((r0 + boxes[i, 2] - 1) >> shift) - (r0 >> shift) + 1)
                      * (((c0 + boxes[i, 3] - 1) >> shift) - (c0 >> shift) + 1))
    mark = np.zeros(n_marks, dtype=np.uint8)
    for i in range(poses.shape[0]):
        r0 = boxes[i, 0]
        c0 = boxes[i, 1]
        h = boxes[i, 2]
        w = boxes[i, 3]
        view = buf[:h * w].reshape(h, w)
        x0 = (org_c + c0) * res
        y0 = (org_r + r0) * res
        if h * w > LAZY_CROP * n_pts * n_yaw:
            crop_read(occ, tables[i], shift, r0, c0, view, poses[i], points, x0, y0, res,
                      yaw_offsets, search, width, mark)
        else:
            crop(occ, tables[i], shift, r0, c0, view)
        _score_chunk(0, i, i + 1, poses, points, view, buf[:h * w], x0, y0, res, yaw_offsets,
                     search, rank, acc, base, best, n_pts, h, w, n_yaw, n, width, n_words)
        if not subcell:
            apply_best(poses[i:i + 1], log_weights[i:i + 1], best[i:i + 1], yaw_offsets, res,
                       inv_temperature, refine, min_gain)
            continue
        cell[0] = 0.0
        apply_best(poses[i:i + 1], cell, best[i:i + 1], yaw_offsets, res, inv_temperature, True,
                   min_gain)
        score, again = refine_one(poses[i], fine, tables[i], rects[i], fs, known_only, shift,
                                  halo, lut, u0, v0, inv_res, inv_two_sigma2, cut, lam_xy, lam_yaw,
                                  iterations, max_step_xy, max_step_yaw)
        rebuilds[0] += again
        log_weights[i] += score * inv_temperature
