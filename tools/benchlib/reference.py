"""A course-style implementation of the two kernels, as a speed reference (it is not the filter).

The ECE276A helper's way: for the correlation, a Python loop per particle over the 9x9 cell
offsets with a numpy expression per offset; for the map update, a numpy Bresenham per beam into
a dense log-odds array. :func:`reference_comparison` times them against the ``correlation``
observation model (9x9 window, no refinement) and the config's ``logodds`` mapper on the same
scans, particles and map, taken from a real filter run, and checks that the best scores agree.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from pfslam.filter import component_rngs
from pfslam.types import ParticleSet

from benchlib.filterbench import Case, make_filter, run_filter

SEARCH = 4  # cells each side: the 9x9 window


def course_correlation(poses, points, occ, geom, search):
    """The course helper's way: per particle, a Python loop over the offsets, numpy per offset."""
    rows, cols = occ.shape
    res = geom.resolution
    offs = np.arange(-search, search + 1) * res
    best = np.empty(len(poses))
    for i, (x, y, yaw) in enumerate(poses):
        c, s = math.cos(yaw), math.sin(yaw)
        wx = c * points[:, 0] - s * points[:, 1] + x
        wy = s * points[:, 0] + c * points[:, 1] + y
        cpr = np.zeros((len(offs), len(offs)))
        for jy, oy in enumerate(offs):
            iy = np.floor((wy + oy - geom.y0) / res).astype(np.int64)
            for jx, ox in enumerate(offs):
                ix = np.floor((wx + ox - geom.x0) / res).astype(np.int64)
                valid = (iy >= 0) & (iy < rows) & (ix >= 0) & (ix < cols)
                cpr[jy, jx] = np.sum(occ[iy[valid], ix[valid]])
        best[i] = cpr.max()
    return best


def course_bresenham(r0, c0, r1, c1):
    """Cells of one ray, numpy: rounded points along the major axis (a per-beam call)."""
    n = int(max(abs(r1 - r0), abs(c1 - c0))) + 1
    rr = np.round(np.linspace(r0, r1, n)).astype(np.int64)
    cc = np.round(np.linspace(c0, c1, n)).astype(np.int64)
    return rr, cc


def course_map_update(lo, geom, pose, scan, l_occ, l_free, lmin, lmax):
    """Per-beam Bresenham into a dense log-odds array, clipping the cells each beam touched."""
    res = geom.resolution
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ox = c * scan.origin[0] - s * scan.origin[1] + pose[0]
    oy = s * scan.origin[0] + c * scan.origin[1] + pose[1]
    r0, c0 = int((oy - geom.y0) // res), int((ox - geom.x0) // res)
    rows, cols = lo.shape
    for px, py in scan.points:
        wx, wy = c * px - s * py + pose[0], s * px + c * py + pose[1]
        r1, c1 = int((wy - geom.y0) // res), int((wx - geom.x0) // res)
        if not (0 <= r1 < rows and 0 <= c1 < cols):
            continue  # beyond the dense array (the tiled map grows; this one does not)
        rr, cc = course_bresenham(r0, c0, r1, c1)
        lo[rr[:-1], cc[:-1]] = np.clip(lo[rr[:-1], cc[:-1]] + l_free, lmin, lmax)
        lo[r1, c1] = min(max(lo[r1, c1] + l_occ, lmin), lmax)


def reference_comparison(case: Case, scans: int, n_ref: int, particles: int = 100) -> dict[str, Any]:
    """Ours against the course-style kernels on the last ``n_ref`` of ``scans`` scans of a real
    filter run of ``case``: the run's map, its poses perturbed (0.3 m, 0.01 rad) for
    ``particles`` particles; each implementation runs over all the scans in a row, ours first."""
    filt = make_filter(case, case.cfg.particles, scans)
    run_filter(filt, case.plugins)
    reg = case.plugins.registry
    mapper_spec = case.cfg.mapper
    rngs = component_rngs(case.cfg.seed)
    snapshot = filt.c.mapper.state_dict()
    view = filt.c.mapper.view()
    obs = reg.build("observation", {"name": "correlation", "params": {"search_xy": SEARCH, "refine": False}},
                    rngs["observation"])
    ks = list(range(max(1, filt.k - n_ref), filt.k))
    traj = filt.trajectory()
    full = [filt.project(int(traj.t[k]), case.seq.lidar.ranges[k]) for k in ks]
    obs_scans = [s.for_observation() for s in full]
    rng = np.random.default_rng(1)
    cases = []
    for k in ks:
        poses = ParticleSet.at(traj.poses[k], particles).poses
        poses[:, :2] += rng.normal(0.0, 0.3, (particles, 2))
        poses[:, 2] += rng.normal(0.0, 0.01, particles)
        cases.append(poses)
    ours_c, ref_c, ours_best = [], [], []
    obs.update(cases[0].copy(), np.zeros(particles), obs_scans[0], view)  # buffers allocated
    for poses, sc in zip(cases, obs_scans):
        lw = np.zeros(particles)
        t0 = time.perf_counter()
        obs.update(poses.copy(), lw, sc, view)
        ours_c.append(time.perf_counter() - t0)
        ours_best.append(lw * obs.params.temperature)
    agree = True
    for poses, sc, best in zip(cases, obs_scans, ours_best):
        t0 = time.perf_counter()
        best_ref = course_correlation(poses, sc.points, view.occupied, view.geometry, SEARCH)
        ref_c.append(time.perf_counter() - t0)
        agree &= bool(np.allclose(best_ref, best, rtol=0, atol=1e-6))
    med = lambda v: 1e3 * float(np.median(v))  # noqa: E731
    out: dict[str, Any] = {
        "particles": particles, "scans": len(ks), "points_per_scan": float(np.mean([len(s.points) for s in obs_scans])),
        "correlate_ms": {"ours": med(ours_c), "course": med(ref_c), "speedup": med(ref_c) / med(ours_c)},
        "correlation_scores_agree": agree,
    }
    if mapper_spec.name != "logodds":
        out["map_ms"] = None
        return out
    mapper = reg.build("mapper", mapper_spec, rngs["mapper"])
    mapper.load_state_dict(snapshot)
    p = mapper.params
    ours_m, ref_m = [], []
    for k, sc in zip(ks, full):
        t0 = time.perf_counter()
        mapper.update(traj.poses[k], sc)
        ours_m.append(time.perf_counter() - t0)
    mapper.load_state_dict(snapshot)
    grid = mapper.grid()
    dense = grid.log_odds.astype(np.float64)
    for k, sc in zip(ks, full):
        t0 = time.perf_counter()
        course_map_update(dense, grid.geometry, traj.poses[k], sc, p.l_occ, p.l_free, p.clip_min,
                          p.clip_max)
        ref_m.append(time.perf_counter() - t0)
    out["map_ms"] = {"ours": med(ours_m), "course": med(ref_m), "speedup": med(ref_m) / med(ours_m)}
    return out
