"""Benchmark of the filter's per-scan stages, against a course-style reference of the two kernels.

    python tools/bench.py [--quick] [--json out.json]
    python tools/bench.py --particles 100,1000 --repeat 7 --scans 300 --threads 2
    python tools/bench.py --end-to-end configs/<name>.yaml   # also time a whole `pfslam run`

What is measured, per scan, for N = 30, 100, 300, 1000, 3000 particles (9x9 window, 286 beams,
a weight update on every scan), exactly as the runner's loop does it:

* ``predict``     the ``diffdrive-fog`` motion model (skipped if pfslam.plugins.motion is absent)
* ``project``     lidar ranges -> vehicle-frame endpoints (pfslam.geometry.ScanProjector)
* ``correlate``   the ``correlation`` observation model + log-weight normalization
* ``resample``    weights, N_eff and, when due, ``systematic`` resampling (copies)
* ``map``         best particle + the ``logodds`` mapper's update
* ``bookkeeping`` trajectory row, step record, the (empty) ``pfslam_step_end`` hook call

Each configuration runs ``--repeat`` times from the same map snapshot; the table shows the median
per-scan time over the repeats and the JSON also holds min / max. The world is synthetic but
city-like: Manhattan blocks of buildings with gaps and setbacks, parked cars and poles along the
curbs, ray-cast for a KAIST-like LMS511 (286 beams, -5..185 deg, 80 m, 100 Hz) on a car driving
8 m/s around the blocks; the map is first built along the loop, then the filter runs on it.

Also measured in the same run: a course-style implementation of the same two kernels (the
ECE276A helper's way: a Python loop over the 9x9 offsets with a numpy expression per offset, per
particle; a per-beam numpy Bresenham into a dense array) and the speedup; a linear fit of the
correlation cost over N = 100..3000; the start-up time with a cold numba cache (a fresh
NUMBA_CACHE_DIR in a subprocess) and a warm one; the numba thread count; and the mapper's memory
after a long random drive through a ~1.7 km square city (``--drive-km``, default 8 km: more than
a KAIST sequence; memory follows the area seen, so a scan every 0.5 m stands in for 100 Hz).

``--end-to-end CONFIG`` additionally runs ``pfslam.runner.run`` on a config (without writing
outputs) and reports its metrics' timing; it is skipped with a message if the runner is absent.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
STAGES = ("predict", "project", "correlate", "resample", "map", "bookkeeping")
SCAN_HZ = 100.0
SPEED = 8.0  # m/s
N_BEAMS = 286


# --------------------------------------------------------------------------- synthetic world


def make_city(rng: np.random.Generator, nx: int = 4, ny: int = 3, block: float = 90.0,
              street: float = 18.0) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned boxes ``(M, 4)`` = xmin, ymin, xmax, ymax, and the street-centre grid lines.

    Blocks of ``block`` m separated by ``street`` m streets; each block side is lined with
    buildings of random width, depth and setback (with gaps); cars and poles line the curbs.
    """
    boxes = []
    pitch = block + street
    for i in range(nx):
        for j in range(ny):
            bx0, by0 = i * pitch + street / 2, j * pitch + street / 2
            bx1, by1 = bx0 + block, by0 + block
            for side in range(4):
                u = 0.0
                while u < block - 6.0:
                    w = rng.uniform(8.0, 30.0)
                    if rng.random() < 0.15:  # a gap between buildings
                        u += rng.uniform(3.0, 10.0)
                        continue
                    w = min(w, block - u)
                    d = rng.uniform(10.0, 35.0)
                    s = rng.uniform(1.0, 4.0)  # setback from the sidewalk
                    if side == 0:  # south side, facing -y
                        boxes.append((bx0 + u, by0 + s, bx0 + u + w, by0 + s + d))
                    elif side == 1:  # north
                        boxes.append((bx0 + u, by1 - s - d, bx0 + u + w, by1 - s))
                    elif side == 2:  # west
                        boxes.append((bx0 + s, by0 + u, bx0 + s + d, by0 + u + w))
                    else:  # east
                        boxes.append((bx1 - s - d, by0 + u, bx1 - s, by0 + u + w))
                    u += w + rng.uniform(0.0, 1.5)
            # curbside: parked cars (4.5 x 1.8) and poles (0.3 x 0.3) just outside the block
            for side in range(4):
                for u in np.arange(5.0, block - 5.0, 7.0):
                    kind = rng.random()
                    if kind < 0.35:
                        a, b = 4.5, 1.8
                    elif kind < 0.55:
                        a, b = 0.3, 0.3
                    else:
                        continue
                    o = -1.0 - b  # in the parking lane
                    if side == 0:
                        boxes.append((bx0 + u, by0 + o, bx0 + u + a, by0 + o + b))
                    elif side == 1:
                        boxes.append((bx0 + u, by1 - o - b, bx0 + u + a, by1 - o))
                    elif side == 2:
                        boxes.append((bx0 + o, by0 + u, bx0 + o + b, by0 + u + a))
                    else:
                        boxes.append((bx1 - o - b, by0 + u, bx1 - o, by0 + u + a))
    lines = np.arange(max(nx, ny) + 1) * pitch
    return np.asarray(boxes, dtype=np.float64), lines


def loop_route(lines: np.ndarray, i0: int, i1: int, j0: int, j1: int, lane: float = -3.0,
               hz: float = SCAN_HZ, speed: float = SPEED) -> np.ndarray:
    """``(P, 3)`` poses at ``hz`` driving counter-clockwise around the street rectangle
    ``lines[i0..i1] x lines[j0..j1]`` (``lane`` m right of the centre line), rounded corners."""
    x0, x1, y0, y1 = lines[i0] - lane, lines[i1] + lane, lines[j0] - lane, lines[j1] + lane
    rad = 6.0
    pts = []
    corners = [(x1, y0, -np.pi / 2), (x1, y1, 0.0), (x0, y1, np.pi / 2), (x0, y0, np.pi)]
    # straight segments between rounded corners, sampled finely, then resampled by arc length
    segs = [((x0 + rad, y0), (x1 - rad, y0)), ((x1, y0 + rad), (x1, y1 - rad)),
            ((x1 - rad, y1), (x0 + rad, y1)), ((x0, y1 - rad), (x0, y0 + rad))]
    for (a, b), (cx, cy, th0) in zip(segs, corners):
        t = np.linspace(0.0, 1.0, 400, endpoint=False)
        pts.append(np.stack([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t], 1))
        ccx = cx - rad if cx == x1 else cx + rad
        ccy = cy + rad if cy == y0 else cy - rad
        ang = th0 + np.linspace(0.0, np.pi / 2, 60, endpoint=False)
        pts.append(np.stack([ccx + rad * np.cos(ang), ccy + rad * np.sin(ang)], 1))
    xy = np.concatenate(pts)
    seg = np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    closed = np.vstack([xy, xy[:1]])
    q = np.arange(0.0, s[-1], speed / hz)
    x, y = np.interp(q, s, closed[:, 0]), np.interp(q, s, closed[:, 1])
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return np.stack([x, y, yaw], 1)


def calibration():
    """A KAIST-like LMS511 on a car: 286 beams from -5 deg at 0.666 deg, slightly rolled/pitched."""
    from pfslam.types import Calibration, EncoderModel, Extrinsic, LidarModel, rpy_to_matrix

    lidar = LidarModel.from_fov(-5.0, 0.666, N_BEAMS, max_range=80.0)
    ext = Extrinsic(rpy_to_matrix(0.004, 0.008, -np.pi / 2), np.array([0.83, -0.01, 1.76]))
    enc = EncoderModel(resolution=4096.0, d_left=0.623479, d_right=0.622806, wheel_base=1.52439)
    return Calibration(vehicle_from_lidar=ext, lidar=lidar, encoder=enc,
                       vehicle_from_fog=Extrinsic.identity())


def cast_ranges(boxes: np.ndarray, poses: np.ndarray, calib, rng: np.random.Generator,
                noise: float = 0.02) -> np.ndarray:
    """``(P, B)`` float32 lidar ranges (0.0 = no return) by slab intersection with the boxes."""
    ext, lidar = calib.vehicle_from_lidar, calib.lidar
    d_l = np.stack([np.cos(lidar.angles), np.sin(lidar.angles), np.zeros(lidar.n_beams)], 1)
    d_v = d_l @ ext.R.T
    h = np.hypot(d_v[:, 0], d_v[:, 1])
    out = np.zeros((len(poses), lidar.n_beams), dtype=np.float32)
    cx, cy = 0.5 * (boxes[:, 0] + boxes[:, 2]), 0.5 * (boxes[:, 1] + boxes[:, 3])
    for k, (x, y, yaw) in enumerate(poses):
        c, s = math.cos(yaw), math.sin(yaw)
        ox, oy = x + c * ext.T[0] - s * ext.T[1], y + s * ext.T[0] + c * ext.T[1]
        near = np.hypot(cx - ox, cy - oy) < lidar.max_range + 40.0
        b = boxes[near]
        dx = (c * d_v[:, 0] - s * d_v[:, 1]) / h
        dy = (s * d_v[:, 0] + c * d_v[:, 1]) / h
        with np.errstate(divide="ignore", invalid="ignore"):
            ix, iy = 1.0 / dx, 1.0 / dy
            tx1, tx2 = (b[None, :, 0] - ox) * ix[:, None], (b[None, :, 2] - ox) * ix[:, None]
            ty1, ty2 = (b[None, :, 1] - oy) * iy[:, None], (b[None, :, 3] - oy) * iy[:, None]
            tnear = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
            tfar = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
        hit = (tfar >= tnear) & (tnear > 0.0)
        t = np.where(hit, tnear, np.inf).min(axis=1)  # horizontal distance to the first wall
        r = t / h + rng.normal(0.0, noise, len(t))
        r[~np.isfinite(t) | (r > lidar.max_range)] = 0.0
        out[k] = r
    return out


def motion_sequence(calib, poses: np.ndarray, t_lidar: np.ndarray, ranges: np.ndarray):
    """A Sequence with 100 Hz encoders and a 1 kHz FOG that reproduce ``poses`` (for predict)."""
    from pfslam.types import EncoderStream, FogStream, LidarStream, Sequence

    enc = calib.encoder
    ds = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    s = np.concatenate([[0.0], np.cumsum(ds)])
    yaw = np.unwrap(poses[:, 2])
    tl = (t_lidar - t_lidar[0]).astype(np.float64)
    t_enc = t_lidar[0] + np.arange(0, t_lidar[-1] - t_lidar[0] + 1, 10_000_000, dtype=np.int64)
    q = (t_enc - t_lidar[0]).astype(np.float64)
    s_e, yaw_e = np.interp(q, tl, s), np.interp(q, tl, yaw) - yaw[0]
    half = 0.5 * enc.wheel_base
    mpt_l, mpt_r = enc.metres_per_tick()
    ticks = np.stack([np.floor((s_e - half * yaw_e) / mpt_l), np.floor((s_e + half * yaw_e) / mpt_r)], 1)
    t_fog = t_lidar[0] + np.arange(0, t_lidar[-1] - t_lidar[0] + 1, 1_000_000, dtype=np.int64)
    yaw_f = np.interp((t_fog - t_lidar[0]).astype(np.float64), tl, yaw)
    delta = np.zeros((len(t_fog), 3))
    delta[1:, 2] = np.diff(yaw_f)
    return Sequence(name="bench-city", calibration=calib,
                    lidar=LidarStream(t=t_lidar, ranges=ranges),
                    encoder=EncoderStream(t=t_enc, ticks=ticks.astype(np.int64)),
                    fog=FogStream(t=t_fog, delta=delta))


# --------------------------------------------------------------------------- course-style reference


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
    for px, py in scan.points:
        wx, wy = c * px - s * py + pose[0], s * px + c * py + pose[1]
        r1, c1 = int((wy - geom.y0) // res), int((wx - geom.x0) // res)
        rr, cc = course_bresenham(r0, c0, r1, c1)
        lo[rr[:-1], cc[:-1]] = np.clip(lo[rr[:-1], cc[:-1]] + l_free, lmin, lmax)
        lo[r1, c1] = min(max(lo[r1, c1] + l_occ, lmin), lmax)


# --------------------------------------------------------------------------- the pipeline


class Scene:
    def __init__(self, quick: bool, seed: int = 0):
        from pfslam.geometry import ScanProjector

        rng = np.random.default_rng(seed)
        self.boxes, lines = make_city(rng)
        self.calib = calibration()
        route = loop_route(lines, 1, 3, 1, 2)  # around two blocks: ~470 m
        self.route = route
        self.project = ScanProjector(self.calib, min_range=1.0, z_min=0.5, z_max=30.0)
        # the map is built along the whole loop (a scan every ~1 m), then the filter runs on
        # consecutive 100 Hz scans of one stretch of it
        self.build_idx = np.arange(0, len(route), int(SCAN_HZ / SPEED))
        self.build_ranges = cast_ranges(self.boxes, route[self.build_idx], self.calib, rng)
        n_timed = 60 if quick else 200
        start = len(route) // 3
        self.timed = route[start:start + n_timed]
        self.t = 1_500_000_000_000_000_000 + (np.arange(n_timed) * (1e9 / SCAN_HZ)).astype(np.int64)
        self.ranges = cast_ranges(self.boxes, self.timed, self.calib, rng)
        self.scans = [self.project(int(t), r) for t, r in zip(self.t, self.ranges)]
        self.k_mean = float(np.mean([len(s.points) for s in self.scans]))

    def build_map(self, mapper) -> None:
        for k, i in enumerate(self.build_idx):
            mapper.update(self.route[i], self.project(0, self.build_ranges[k]))


def build(role, name, params=None, seed=0):
    reg = _plugins().registry
    return reg.build(role, {"name": name, "params": params or {}}, np.random.default_rng(seed))


_PLUGINS = None


def _plugins():
    global _PLUGINS
    if _PLUGINS is None:
        from pfslam.manager import load_plugins

        _PLUGINS = load_plugins(autoload=False)
    return _PLUGINS


def run_pipeline(scene: Scene, n_particles: int, repeat: int, snapshot: dict, motion_ok: bool,
                 seed: int = 0, obs_params: dict | None = None) -> dict[str, Any]:
    from pfslam.types import ParticleSet

    obs = build("observation", "correlation", {"search_xy": 4, **(obs_params or {})})
    mapper = build("mapper", "logodds")
    try:
        resampler = build("resampler", "systematic", {"neff_threshold": 0.5}, seed)
    except Exception:  # resampling plugin absent: an equivalent numpy systematic resampler
        resampler = _FallbackSystematic(np.random.default_rng(seed))
    motion = None
    if motion_ok:
        motion = build("motion", "diffdrive-fog", {}, seed)
        motion.bind(motion_sequence(scene.calib, scene.timed, scene.t, scene.ranges), scene.t)
    hook = _plugins().hook.pfslam_step_end
    step_cls = _step_info_cls()
    per_repeat = {s: [] for s in STAGES}
    errors = []
    n = len(scene.scans)
    for rep in range(repeat + 1):  # the first run warms caches and is discarded
        mapper.load_state_dict(snapshot)
        p = ParticleSet.at(scene.timed[0], n_particles)
        traj = np.zeros((n, 3))
        acc = dict.fromkeys(STAGES, 0.0)
        for k in range(n):
            t0 = time.perf_counter()
            if k > 0 and motion is not None:
                motion.predict(p.poses, k)
            elif k > 0:  # no motion plugin: move the particles with the truth (not timed)
                p.poses[:] += scene.timed[k] - scene.timed[k - 1]
            t1 = time.perf_counter()
            scan = scene.project(int(scene.t[k]), scene.ranges[k])
            t2 = time.perf_counter()
            view = mapper.view()
            if not view.empty and len(scan.points):
                obs.update(p.poses, p.log_weights, scan, view)
                p.normalize()
            t3 = time.perf_counter()
            w = p.weights()
            neff = float(1.0 / np.dot(w, w))
            best = p.poses[int(np.argmax(w))].copy()  # before resampling equalizes the weights, as the runner
            if len(p) > 1 and resampler.should_resample(w):
                p.take(np.asarray(resampler.indices(w)))
            t4 = time.perf_counter()
            mapper.update(best, scan)
            t5 = time.perf_counter()
            traj[k] = best
            if step_cls is not None:
                hook(step=step_cls(k=k, n_scans=n, t=int(scene.t[k]), pose=best, neff=neff,
                                   resampled=False))
            t6 = time.perf_counter()
            acc["predict"] += t1 - t0
            acc["project"] += t2 - t1
            acc["correlate"] += t3 - t2
            acc["resample"] += t4 - t3
            acc["map"] += t5 - t4
            acc["bookkeeping"] += t6 - t5
        if rep == 0:
            continue
        for s in STAGES:
            per_repeat[s].append(1e3 * acc[s] / n)
        errors.append(float(np.max(np.hypot(*(traj[:, :2] - scene.timed[:, :2]).T))))
    out: dict[str, Any] = {}
    for s in STAGES:
        v = np.asarray(per_repeat[s])
        out[s] = {"median_ms": float(np.median(v)), "min_ms": float(v.min()), "max_ms": float(v.max())}
    if motion is None:
        out["predict"] = None
    tot = np.sum([per_repeat[s] for s in STAGES if out[s] is not None], axis=0)
    out["total"] = {"median_ms": float(np.median(tot)), "min_ms": float(tot.min()),
                    "max_ms": float(tot.max())}
    out["max_position_error_m"] = float(np.median(errors))
    return out


class _FallbackSystematic:
    name = "systematic (bench fallback)"

    def __init__(self, rng):
        self.rng = rng

    def should_resample(self, w):
        return 1.0 / float(np.dot(w, w)) < 0.5 * len(w)

    def indices(self, w):
        c = np.cumsum(w)
        c[-1] = 1.0
        return np.searchsorted(c, (self.rng.random() + np.arange(len(w))) / len(w))


def _step_info_cls():
    try:
        from pfslam.types import StepInfo
    except Exception:
        return None
    return StepInfo


def motion_available() -> tuple[bool, str]:
    try:
        import pfslam.plugins.motion  # noqa: F401
    except Exception as e:
        return False, f"pfslam.plugins.motion not importable ({type(e).__name__})"
    if "diffdrive-fog" not in _plugins().registry.names("motion"):
        return False, "no diffdrive-fog motion model registered"
    return True, ""


def reference_comparison(scene: Scene, snapshot: dict, n_scans: int) -> dict[str, Any]:
    """The course-style kernels vs ours on the same scans, N = 100, 9x9 window."""
    from pfslam.types import ParticleSet

    n = 100
    obs = build("observation", "correlation", {"search_xy": 4, "refine": False})
    mapper = build("mapper", "logodds")
    mapper.load_state_dict(snapshot)
    view = mapper.view()
    rng = np.random.default_rng(1)
    p = mapper.params
    # the same perturbed particles for both; each implementation runs over all the scans in a
    # row (as in the filter loop), ours first
    cases = []
    for k in range(n_scans):
        poses = ParticleSet.at(scene.timed[k], n).poses
        poses[:, :2] += rng.normal(0.0, 0.3, (n, 2))
        poses[:, 2] += rng.normal(0.0, 0.01, n)
        cases.append(poses)
    ours_c, ref_c, ours_m, ref_m, ours_best = [], [], [], [], []
    obs.update(cases[0].copy(), np.zeros(n), scene.scans[0], view)  # buffers allocated
    for k in range(n_scans):
        lw = np.zeros(n)
        t0 = time.perf_counter()
        obs.update(cases[k].copy(), lw, scene.scans[k], view)
        ours_c.append(time.perf_counter() - t0)
        ours_best.append(lw * obs.params.temperature)
    agree = True
    for k in range(n_scans):
        t0 = time.perf_counter()
        best_ref = course_correlation(cases[k], scene.scans[k].points, view.occupied, view.geometry, 4)
        ref_c.append(time.perf_counter() - t0)
        agree &= bool(np.allclose(best_ref, ours_best[k], rtol=0, atol=1e-6))
    for k in range(n_scans):
        t0 = time.perf_counter()
        mapper.update(scene.timed[k], scene.scans[k])
        ours_m.append(time.perf_counter() - t0)
    lo = build("mapper", "logodds")
    lo.load_state_dict(snapshot)
    grid = lo.grid()
    dense = grid.log_odds.astype(np.float64)
    for k in range(n_scans):
        t0 = time.perf_counter()
        course_map_update(dense, grid.geometry, scene.timed[k], scene.scans[k], p.l_occ, p.l_free,
                          p.clip_min, p.clip_max)
        ref_m.append(time.perf_counter() - t0)
    med = lambda v: 1e3 * float(np.median(v))  # noqa: E731
    return {
        "particles": n, "scans": n_scans,
        "correlate_ms": {"ours": med(ours_c), "course": med(ref_c),
                         "speedup": med(ref_c) / med(ours_c)},
        "map_ms": {"ours": med(ours_m), "course": med(ref_m), "speedup": med(ref_m) / med(ours_m)},
        "correlation_scores_agree": agree,
    }


def street_walk(lines: np.ndarray, length: float, rng: np.random.Generator, step: float) -> np.ndarray:
    """``(P, 3)`` poses every ``step`` m of a random walk of ``length`` m along the street grid
    (turning at intersections, never straight back)."""
    n = len(lines)
    i, j = n // 2, n // 2
    d = (1, 0)
    pts = [(lines[i], lines[j])]
    walked = 0.0
    while walked < length:
        opts = [o for o in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if o != (-d[0], -d[1]) and 0 <= i + o[0] < n and 0 <= j + o[1] < n]
        d = opts[rng.integers(len(opts))] if rng.random() < 0.5 or d not in opts else d
        i, j = i + d[0], j + d[1]
        pts.append((lines[i], lines[j]))
        walked += lines[1] - lines[0]
    xy = np.asarray(pts)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1], step)
    x, y = np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])
    k = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(seg) - 1)
    yaw = np.arctan2(np.diff(xy[:, 1])[k], np.diff(xy[:, 0])[k])
    return np.stack([x, y, yaw], 1)


def map_memory(length_km: float, step: float = 0.5, seed: int = 3) -> dict[str, Any]:
    """Map a long random drive through a 16 x 16 block city (~1.7 km square) with the default
    ``logodds`` mapper and report its memory. Memory depends on the area seen, not on the scan
    rate, so a scan every ``step`` m stands in for the 100 Hz of a real drive."""
    import resource

    from pfslam.geometry import ScanProjector

    rng = np.random.default_rng(seed)
    boxes, lines = make_city(rng, nx=16, ny=16)
    route = street_walk(lines, 1e3 * length_km, rng, step)
    route[:, :2] += rng.normal(0.0, 0.05, (len(route), 2))
    calib = calibration()
    proj = ScanProjector(calib, min_range=1.0, z_min=0.5, z_max=30.0)
    mapper = build("mapper", "logodds")
    t_map = 0.0
    for a in range(0, len(route), 500):
        chunk = route[a:a + 500]
        ranges = cast_ranges(boxes, chunk, calib, rng)
        t0 = time.perf_counter()
        for pose, r in zip(chunk, ranges):
            mapper.update(pose, proj(0, r))
        t_map += time.perf_counter() - t0
    grid = mapper.grid()
    tile_bytes = mapper.n_tiles * mapper.tile ** 2 * 4
    return {
        "drive_km": length_km, "scans": len(route), "map_ms_per_scan": 1e3 * t_map / len(route),
        "tiles": mapper.n_tiles, "tiles_MB": tile_bytes / 1e6, "tile_pool_MB": mapper.tiles.nbytes / 1e6,
        "area_seen_km2": tile_bytes / 4 * mapper.resolution ** 2 / 1e6,
        "bitmap_MB": mapper.bitmap.nbytes / 1e6, "bitmap_shape": list(mapper.bitmap.shape),
        "known_MB": mapper.known.nbytes / 1e6,
        "grid_MB": grid.log_odds.nbytes / 1e6, "grid_shape": list(grid.log_odds.shape),
        "mapper_total_MB": mapper.nbytes() / 1e6,
        "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
    }


STARTUP_CODE = r"""
import json, time
t0 = time.perf_counter()
import numpy as np
from pfslam.plugins.observation.correlation import CorrelationObservation
from pfslam.plugins.mapping.logodds import LogOddsMapper
from pfslam.types import Scan
t1 = time.perf_counter()
rng = np.random.default_rng(0)
m = LogOddsMapper(LogOddsMapper.Params(), rng=rng)
a = np.linspace(0, 2 * np.pi, 286)
scan = Scan(0, np.stack([20 * np.cos(a), 20 * np.sin(a)], 1), np.zeros(2), np.empty((0, 2)))
m.update(np.zeros(3), scan)
t2 = time.perf_counter()
obs = CorrelationObservation(CorrelationObservation.Params(), rng=rng)
obs.update(np.zeros((10, 3)), np.zeros(10), scan, m.view())
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_map_update_s": t2 - t1,
                  "first_correlation_s": t3 - t2, "in_process_s": t3 - t0}))
"""


def startup() -> dict[str, Any]:
    out = {}
    with tempfile.TemporaryDirectory(prefix="pfslam-bench-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold_cache", "warm_cache"):
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-c", STARTUP_CODE], env=env, capture_output=True,
                               text=True, cwd=str(REPO))
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                out[label] = {"error": r.stderr.strip().splitlines()[-1] if r.stderr else "failed"}
                continue
            d = json.loads(r.stdout.strip().splitlines()[-1])
            d["process_wall_s"] = wall
            out[label] = d
    return out


def end_to_end(config: str) -> dict[str, Any]:
    """Hook for the lead's KAIST-length measurement: a whole run through pfslam.runner.run."""
    try:
        from pfslam.config import load_config
        from pfslam.runner import run
    except Exception as e:
        return {"skipped": f"pfslam.runner.run unavailable ({type(e).__name__}: {e})"}
    cfg, source = load_config(config)
    t0 = time.perf_counter()
    result = run(cfg, source=source, write=False)
    wall = time.perf_counter() - t0
    timing = result.metrics.get("timing", {})
    return {"config": str(config), "wall_s": wall, "scans": result.metrics.get("scans"),
            "timing": timing}


# --------------------------------------------------------------------------- main


def fit(ns, ms):
    slope, icpt = np.polyfit(np.asarray(ns, float), np.asarray(ms, float), 1)
    return {"per_particle_us": 1e3 * float(slope), "intercept_ms": float(icpt),
            "range": [int(min(ns)), int(max(ns))]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer scans and repeats (~1 min)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument("--particles", default="30,100,300,1000,3000", help="comma-separated N")
    ap.add_argument("--repeat", type=int, default=None, help="timed runs per N (default 5, quick 3)")
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--no-startup", action="store_true", help="skip the cold/warm start-up runs")
    ap.add_argument("--drive-km", type=float, default=None,
                    help="length of the mapper-memory drive (default 8 km, quick 2 km; 0 skips)")
    ap.add_argument("--end-to-end", metavar="CONFIG", default=None,
                    help="also time `pfslam run` on CONFIG via pfslam.runner.run (no outputs)")
    args = ap.parse_args(argv)

    os.environ.setdefault("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", "1")
    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    repeat = args.repeat or (3 if args.quick else 5)
    ns = [int(v) for v in args.particles.split(",") if v.strip()]

    t_setup = time.perf_counter()
    scene = Scene(args.quick)
    mapper = build("mapper", "logodds")
    scene.build_map(mapper)
    snapshot = mapper.state_dict()
    print(f"scene: {len(scene.boxes)} boxes, map {mapper.view().geometry.shape} cells at "
          f"{mapper.resolution} m ({mapper.n_tiles} tiles, {mapper.nbytes() / 1e6:.1f} MB), "
          f"{len(scene.scans)} timed scans, {scene.k_mean:.0f} points/scan "
          f"(setup {time.perf_counter() - t_setup:.1f} s)")
    motion_ok, why = motion_available()
    if not motion_ok:
        print(f"predict: skipped ({why})")

    results: dict[str, Any] = {"per_n": {}}
    # compile everything once before timing
    run_pipeline(scene, 10, 1, snapshot, motion_ok)
    run_pipeline(scene, 10, 1, snapshot, motion_ok, obs_params={"parallel_min_particles": 1})
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel region ran (one thread)
        layer = "none"
    for n in ns:
        results["per_n"][str(n)] = run_pipeline(scene, n, repeat, snapshot, motion_ok)
        r = results["per_n"][str(n)]
        print(f"  N={n:5d}: total {r['total']['median_ms']:.3f} ms/scan", flush=True)

    # the default scores small particle sets on one thread; the same N=100 on all threads:
    forced = None
    if numba.get_num_threads() > 1 and 100 in ns:
        forced = run_pipeline(scene, 100, repeat, snapshot, motion_ok,
                              obs_params={"parallel_min_particles": 1})
        results["n100_all_threads"] = forced
    ref = reference_comparison(scene, snapshot, 3 if args.quick else 10)
    fit_ns = [n for n in ns if 100 <= n <= 3000]
    fits = {}
    if len(fit_ns) >= 2:
        fits["correlate"] = fit(fit_ns, [results["per_n"][str(n)]["correlate"]["median_ms"] for n in fit_ns])
        fits["total"] = fit(fit_ns, [results["per_n"][str(n)]["total"]["median_ms"] for n in fit_ns])
    st = {} if args.no_startup else startup()
    drive_km = args.drive_km if args.drive_km is not None else (2.0 if args.quick else 8.0)
    mem = map_memory(drive_km) if drive_km > 0 else {}

    results.update({
        "machine": {"python": platform.python_version(), "numba": numba.__version__,
                    "numpy": np.__version__, "cpu_count": os.cpu_count(),
                    "numba_threads": numba.get_num_threads(), "threading_layer": layer,
                    "platform": platform.platform()},
        "setup": {"quick": args.quick, "repeat": repeat, "scans_per_run": len(scene.scans),
                  "points_per_scan": scene.k_mean, "beams": N_BEAMS, "window": "9x9",
                  "resolution_m": mapper.resolution, "map_shape": list(mapper.view().geometry.shape),
                  "update_every": 1, "predict": "diffdrive-fog" if motion_ok else f"skipped: {why}"},
        "reference": ref, "fit": fits, "startup": st, "map_memory": mem,
    })
    if args.end_to_end:
        results["end_to_end"] = end_to_end(args.end_to_end)

    # ------------------------------------------------------------------ table
    print()
    print(f"per-scan cost, ms (median of {repeat} runs x {len(scene.scans)} scans; "
          f"{numba.get_num_threads()} numba threads, {layer}; err = max distance of the best "
          f"particle from the truth)")
    head = f"{'N':>6} " + " ".join(f"{s:>11}" for s in STAGES) + f" {'total':>9} {'scans/s':>8} {'min-max':>13} {'err m':>6}"
    print(head)
    for n in ns:
        r = results["per_n"][str(n)]
        cells = [(f"{r[s]['median_ms']:11.3f}" if r[s] is not None else f"{'-':>11}") for s in STAGES]
        tot = r["total"]
        print(f"{n:6d} " + " ".join(cells) + f" {tot['median_ms']:9.3f} {1e3 / tot['median_ms']:8.0f}"
              f" {tot['min_ms']:6.2f}-{tot['max_ms']:<6.2f} {r['max_position_error_m']:6.2f}")
    if forced is not None:
        par = build("observation", "correlation").params.parallel_min_particles
        print(f"(correlate runs on one thread below N={par}; N=100 on {numba.get_num_threads()} "
              f"threads: correlate {forced['correlate']['median_ms']:.3f} ms "
              f"[{forced['correlate']['min_ms']:.3f}-{forced['correlate']['max_ms']:.3f}], "
              f"total {forced['total']['median_ms']:.3f} ms)")
    print()
    c, m = ref["correlate_ms"], ref["map_ms"]
    print(f"course-style reference (N={ref['particles']}, {ref['scans']} scans):")
    print(f"  correlation  ours {c['ours']:.3f} ms   course {c['course']:.1f} ms   "
          f"speedup {c['speedup']:.0f}x   (same best scores: {ref['correlation_scores_agree']})")
    print(f"  map update   ours {m['ours']:.3f} ms   course {m['course']:.1f} ms   "
          f"speedup {m['speedup']:.0f}x")
    for k, f in fits.items():
        print(f"fit {k:9s}: {f['per_particle_us']:.2f} us/particle + {f['intercept_ms']:.3f} ms "
              f"(N {f['range'][0]}..{f['range'][1]})")
    for k, d in st.items():
        if "error" in d:
            print(f"startup {k}: failed: {d['error']}")
        else:
            print(f"startup {k:10s}: process {d['process_wall_s']:.2f} s (import {d['import_s']:.2f} s, "
                  f"first map update {d['first_map_update_s']:.2f} s, first correlation "
                  f"{d['first_correlation_s']:.2f} s)")
    if mem:
        print(f"map memory, {mem['drive_km']:.0f} km drive ({mem['scans']} scans, "
              f"{mem['map_ms_per_scan']:.3f} ms/scan): {mem['tiles']} tiles = {mem['tiles_MB']:.0f} MB "
              f"({mem['area_seen_km2']:.2f} km2 seen; pool {mem['tile_pool_MB']:.0f} MB), bitmap "
              f"{mem['bitmap_MB']:.0f} MB {tuple(mem['bitmap_shape'])} + known cells "
              f"{mem['known_MB']:.0f} MB, grid() {mem['grid_MB']:.0f} MB, "
              f"peak RSS {mem['peak_rss_MB']:.0f} MB")
    if "end_to_end" in results:
        print(f"end-to-end: {json.dumps(results['end_to_end'], default=str)}")
    if args.json:
        from pfslam.results import write_json

        write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
