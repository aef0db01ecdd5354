"""The mapper's memory after a long drive through a synthetic city, and the start-up times.

Memory follows the area seen, not the scan rate, so a long random drive (default 8 km: more than
a KAIST sequence) through a ~1.7 km square city, a scan every 0.5 m, stands in for hours of
100 Hz data at a fraction of the cost; only the config's mapper runs (no filter). The city is
Manhattan blocks of buildings with gaps and setbacks, parked cars and poles along the curbs,
ray-cast for a KAIST-like LMS511 (286 beams, -5..185 deg, 80 m).

Start-up: a fresh process imports pfslam and runs the first map update and correlation, with a
cold numba cache (a new NUMBA_CACHE_DIR) and then a warm one.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
N_BEAMS = 286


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


def map_memory(new_mapper, length_km: float, step: float = 0.5, seed: int = 3) -> dict[str, Any]:
    """Map a long random drive through a 16 x 16 block city (~1.7 km square) with the ``logodds``
    mapper ``new_mapper()`` builds and report its memory. Memory depends on the area seen, not on
    the scan rate, so a scan every ``step`` m stands in for the 100 Hz of a real drive."""
    from pfslam.geometry import ScanProjector

    from benchlib.endtoend import peak_rss_mb

    rng = np.random.default_rng(seed)
    boxes, lines = make_city(rng, nx=16, ny=16)
    route = street_walk(lines, 1e3 * length_km, rng, step)
    route[:, :2] += rng.normal(0.0, 0.05, (len(route), 2))
    calib = calibration()
    proj = ScanProjector(calib, min_range=1.0, z_min=0.5, z_max=30.0)
    mapper = new_mapper()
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
        "peak_rss_MB": peak_rss_mb(),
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


