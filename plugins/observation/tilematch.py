"""The correlation model's scan-matched proposal on the ``rbpf`` mapper's tiles, all particles in
one kernel call.

For each particle ``i``, :func:`match_particles` does what
:meth:`.correlation.CorrelationObservation.update_per_particle` does through ``view_of`` one
particle at a time: crop the particle's own map around its scan
(:func:`pfslam.plugins.mapping.rbpf_kernels.crop`), search the whole-cell window on the crop
(:func:`.kernels.correlate`'s per-particle scoring), move the particle by its best offset
(:func:`.kernels.apply_best`), and, with ``subcell``, refine it on its likelihood field
(:func:`pfslam.plugins.mapping.rbpf_field.refine_one`) and weight it by the field score there.
The same operations in the same order on the same numbers: the result is that of the loop over
``view_of``, without a Python call per particle.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pfslam.plugins.mapping.rbpf_field import refine_one
from pfslam.plugins.mapping.rbpf_kernels import crop
from pfslam.plugins.observation.kernels import _score_chunk, apply_best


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
    for i in range(poses.shape[0]):
        r0 = boxes[i, 0]
        c0 = boxes[i, 1]
        h = boxes[i, 2]
        w = boxes[i, 3]
        view = buf[:h * w].reshape(h, w)
        crop(occ, tables[i], shift, r0, c0, view)
        x0 = (org_c + c0) * res
        y0 = (org_r + r0) * res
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
