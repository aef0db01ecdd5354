"""Lidar ranges -> vehicle-frame endpoints, once per scan (particle independent).

``p_vehicle = R_vl @ (r * [cos a, sin a, 0]) + T_vl`` with the full 3x3 extrinsic (the KAIST lidar
is rolled/pitched), then ``p_world = R_wv(yaw) @ p_vehicle[:2] + (x, y)`` per particle, which the
observation and mapping kernels do themselves.
"""

from __future__ import annotations

import numpy as np

from pfslam.types import Calibration, Scan


def range_edges(r: np.ndarray, valid: np.ndarray, jump: float) -> np.ndarray:
    """Beams next to a range discontinuity: a neighbouring beam (in beam order) returned nothing
    usable or a range differing by more than ``jump`` times the beam's own range. The first and
    last beams have one neighbour."""
    rr = np.where(valid, r, np.inf)
    edge = np.zeros(r.shape[0], dtype=bool)
    if r.shape[0] < 2:
        return edge
    with np.errstate(invalid="ignore"):
        gap = ~(np.abs(rr[1:] - rr[:-1]) <= jump * np.minimum(rr[1:], rr[:-1]))
    edge[:-1] |= gap
    edge[1:] |= gap
    return edge


class ScanProjector:
    def __init__(self, calibration: Calibration, *, min_range: float = 0.0,
                 max_range: float | None = None, z_min: float | None = None,
                 z_max: float | None = None, free_range: float = 0.0, beam_stride: int = 1,
                 observe_margin: float = 0.0, edge_jump: float = 0.0):
        lidar = calibration.lidar
        ext = calibration.vehicle_from_lidar
        self.beams = np.arange(0, lidar.n_beams, beam_stride)
        a = lidar.angles[self.beams]
        dirs = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
        self.dirs_v = dirs @ ext.R.T  # (B, 3) unit beam directions in the vehicle frame
        self.origin3 = np.asarray(ext.T, dtype=np.float64)
        self.origin = self.origin3[:2].copy()
        self.min_range = max(float(min_range), float(lidar.min_range))
        self.max_range = float(lidar.max_range if max_range is None else min(max_range, lidar.max_range))
        self.no_return = float(lidar.no_return)
        self.z_min = z_min
        self.z_max = z_max
        self.free_range = float(free_range)
        self.observe_margin = float(observe_margin)
        self.edge_jump = float(edge_jump)

    def __call__(self, t: int, ranges: np.ndarray) -> Scan:
        r = np.asarray(ranges, dtype=np.float64)[self.beams]
        finite = np.isfinite(r)
        valid = finite & (r >= self.min_range) & (r <= self.max_range) & (r != self.no_return)
        pts = self.origin3 + r[valid, None] * self.dirs_v[valid]
        keep = np.ones(pts.shape[0], dtype=bool)
        if self.z_min is not None:
            keep &= pts[:, 2] >= self.z_min
        if self.z_max is not None:
            keep &= pts[:, 2] <= self.z_max
        pts = pts[keep]
        observe = None
        if self.observe_margin > 0.0:
            m = self.observe_margin
            inner = r[valid][keep] <= self.max_range - m
            if self.z_max is not None:
                inner &= pts[:, 2] <= self.z_max - m
            observe = inner
        if self.edge_jump > 0.0:
            steady = ~range_edges(r, valid, self.edge_jump)[valid][keep]
            observe = steady if observe is None else observe & steady
        if self.free_range > 0.0:
            nr = finite & ((r == self.no_return) | (r > self.max_range))
            free = self.origin3 + self.free_range * self.dirs_v[nr]
            free2 = np.ascontiguousarray(free[:, :2])
        else:
            free2 = np.empty((0, 2))
        return Scan(
            t=int(t),
            points=np.ascontiguousarray(pts[:, :2]),
            origin=self.origin,
            free=free2,
            heights=pts[:, 2].copy(),
            observe=observe,
        )
