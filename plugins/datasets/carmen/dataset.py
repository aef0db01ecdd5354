"""The ``carmen`` dataset component: a parsed CARMEN log as a ``Sequence`` (scans, odometry,
calibration, time stamps and the corrected-pose reference), with the helpers for odometry
de-anchoring, the log clock and beam angles."""

from __future__ import annotations

import logging
import math
from collections import Counter
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from pfslam.components import Component, Params as BaseParams
from pfslam.errors import DataError
from pfslam.plugins.datasets.carmen.parse import CarmenLog, LaserMsg, OdomMsg, parse_carmen
from pfslam.plugins.datasets.odometry_noise import OdometryNoise, corrupt
from pfslam.types import (
    NS_PER_S,
    Calibration,
    Extrinsic,
    LidarModel,
    LidarStream,
    OdometryStream,
    Sequence,
    Trajectory,
    rot_z,
)

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- odometry & time


def _compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1],
                     math.remainder(float(a[2] + d[2]), 2 * math.pi)])


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b``."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(float(b[2] - a[2]), 2 * math.pi)])


def deanchor_odometry(odometry: list[OdomMsg]) -> np.ndarray:
    """The continuous odometry track of the raw ODOM lines, undoing re-anchoring at echoes.

    Returns ``(R, 3)`` for the raw (non-echo) lines in order. Before the first echo the poses are
    the logged ones; after an echo ``e`` the logged pose ``o`` becomes ``base * (e^-1 * o)``, where
    ``base`` is the track's pose at the last raw line before the echo (the scan's odometry).
    """
    out: list[np.ndarray] = []
    anchor: np.ndarray | None = None
    base: np.ndarray | None = None
    for o in odometry:
        if o.echo:
            anchor = o.pose
            base = out[-1] if out else o.pose
            continue
        out.append(o.pose.copy() if anchor is None else _compose(base, _between(anchor, o.pose)))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _to_ns(seconds: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(seconds, dtype=np.float64) * NS_PER_S).astype(np.int64)


def log_clock_problem(scans: list[LaserMsg], raw: list[OdomMsg]) -> tuple[int, str] | None:
    """(line, reason) of the first problem with the log's own clock, or None when it is usable."""
    prev = None
    for m in scans:
        if m.ts is None:
            return m.line, f"{m.kind} line has no timestamp"
        if not (m.ts >= 0.0):
            return m.line, f"{m.kind} timestamp {m.ts} < 0"
        if prev is not None and not (m.ts > prev.ts):
            return m.line, (f"{m.kind} timestamp {m.ts!r} does not increase (line {prev.line} has "
                            f"{prev.ts!r})")
        prev = m
    prev = None
    for o in raw:
        if o.ts is None:
            return o.line, "ODOM line has no timestamp"
        if not (o.ts >= 0.0):
            return o.line, f"ODOM timestamp {o.ts} < 0"
        if prev is not None and not (o.ts > prev.ts):
            return o.line, f"ODOM timestamp {o.ts!r} does not increase (line {prev.line} has {prev.ts!r})"
        prev = o
    return None


def synthetic_times(odometry_index: np.ndarray, n_odometry: int, period_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Scan and odometry time stamps from line order (see ``timestamps: synthetic``)."""
    m = odometry_index.shape[0]
    t_scan = (np.arange(m, dtype=np.int64) + 1) * period_ns
    t_odo = np.empty(n_odometry, dtype=np.int64)
    lo_t, lo_i = 0, 0  # segment (lo_t, t_k]; odometry lines lo_i .. odometry_index[k]
    for k in range(m):
        hi_i = int(odometry_index[k]) + 1
        cnt = hi_i - lo_i
        if cnt > 0:
            j = np.arange(1, cnt + 1, dtype=np.int64)
            t_odo[lo_i:hi_i] = lo_t + (int(t_scan[k]) - lo_t) * j // cnt
        lo_t, lo_i = int(t_scan[k]), max(lo_i, hi_i)
    cnt = n_odometry - lo_i
    if cnt > 0:  # after the last scan
        t_odo[lo_i:] = lo_t + period_ns * np.arange(1, cnt + 1, dtype=np.int64) // cnt
    return t_scan, t_odo


def carmen_angle_step_deg(n: int, fov_deg: float) -> float:
    """CARMEN's guess of a SICK's beam spacing from its beam count."""
    if n in (180, 181):
        return 1.0
    if n in (360, 361):
        return 0.5
    if n in (400, 401):
        return 0.25
    return fov_deg / max(n - 1, 1)


# --------------------------------------------------------------------------- the component


class CarmenDataset(Component):
    """CARMEN logs (FLASER/RLASER/ROBOTLASER1 + ODOM): Intel, ACES, Freiburg 079, ..."""

    name: ClassVar[str] = "carmen"
    summary: ClassVar[str] = "CARMEN laser logs (FLASER/ROBOTLASER1 + ODOM; .log/.clf, plain or .gz)"

    class Params(BaseParams):
        path: str = Field(description="CARMEN log file (.log/.clf, plain or gzipped)")
        laser: Literal["auto", "FLASER", "RLASER", "ROBOTLASER1"] = Field(
            "auto", description="which laser messages form the scan stream; auto: FLASER, else "
            "ROBOTLASER1, else RLASER")
        fov_deg: float = Field(180.0, gt=0.0, le=360.0, description="FLASER/RLASER field of view "
                               "(deg); used for start_deg's default and unusual beam counts")
        start_deg: float | None = Field(None, description="FLASER/RLASER angle of the first beam "
                                        "(deg, CCW, 0 = ahead); default -fov_deg/2")
        angle_step_deg: float | None = Field(None, gt=0.0, description="FLASER/RLASER beam spacing "
                                             "(deg); default CARMEN's guess from the beam count")
        max_range: float | None = Field(None, gt=0.0, description="readings >= this are no returns "
                                        "(m); default: ROBOTLASER1's maximum_range, else 0.99 x the largest reading in the log")
        lidar_offset_x: float | None = Field(None, description="lidar position ahead of the vehicle "
                                             "origin (m); default 0 for FLASER/RLASER (the corrected "
                                             "poses are laser poses), from the line for ROBOTLASER1")
        odometry: Literal["raw", "logged"] = Field(
            "raw", description="raw: undo the re-anchoring of ODOM at each corrected scan pose "
            "(corrected logs); logged: the ODOM poses as written")
        odometry_noise: OdometryNoise | None = Field(
            None, description="corrupt the odometry with this protocol (null: off); see "
            "pfslam.plugins.datasets.odometry_noise")
        timestamps: Literal["auto", "log", "synthetic"] = Field(
            "auto", description="log: the log's clock (must be monotonic); synthetic: from line "
            "order, scan_period apart; auto: log if usable, else synthetic")
        scan_period: float = Field(0.1, gt=0.0, description="seconds between scans for synthetic "
                                   "time stamps")
        reference: Literal["auto", "laser", "none"] = Field(
            "auto", description="laser: the laser lines' poses are the reference trajectory; auto: "
            "only in corrected logs (echo ODOM or NEFF lines present)")
        max_bad_lines: int = Field(10, ge=0, description="lone malformed lines skipped (counted) "
                                   "before the file is rejected")

    def __init__(self, params: "CarmenDataset.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self.time_source: str | None = None  # "log" or "synthetic", set by load()
        self.log: CarmenLog | None = None

    # ------------------------------------------------------------------ load

    def load(self) -> Sequence:
        p = self.params
        path = Path(p.path).expanduser()
        clog = parse_carmen(path, max_bad_lines=p.max_bad_lines)
        self.log = clog
        kind = p.laser
        if kind == "auto":
            kind = next((k for k in ("FLASER", "ROBOTLASER1", "RLASER") if clog.lasers[k]), "FLASER")
        scans = clog.lasers[kind]
        if not scans:
            found = ", ".join(f"{k} x{len(v)}" for k, v in clog.lasers.items() if v) or "none"
            raise DataError(path, f"no {kind} laser lines (laser messages found: {found})")
        skipped = Counter(clog.skipped)
        for k, v in clog.lasers.items():
            if k != kind and v:
                skipped[f"{k} (not the selected laser)"] = len(v)

        # ---------------------------------------------------------------- lidar
        ranges = np.stack([m.ranges for m in scans]).astype(np.float32)
        n = ranges.shape[1]
        first = scans[0]
        if first.angles is not None:
            angles = first.angles[0] + first.angles[1] * np.arange(n)
        else:
            step = p.angle_step_deg if p.angle_step_deg is not None else carmen_angle_step_deg(n, p.fov_deg)
            start = p.start_deg if p.start_deg is not None else -p.fov_deg / 2.0
            angles = np.deg2rad(start + step * np.arange(n))
        if p.max_range is not None:
            threshold = float(p.max_range)
        elif first.max_range is not None and first.max_range > 0.0:
            threshold = float(first.max_range)  # ROBOTLASER1 states its maximum range
        else:
            largest = float(np.max(ranges)) if ranges.size else 0.0
            threshold = 0.99 * largest if largest > 0.0 else 1.0
        ranges[~(ranges < threshold)] = 0.0  # max-range readings: no return
        ranges[ranges < 0.0] = np.nan  # never seen; invalid, not "no return"

        if p.lidar_offset_x is not None:
            offset = float(p.lidar_offset_x)
        elif first.laser_pose is not None:
            offset = float(np.median([_between(m.pose, m.laser_pose)[0] for m in scans[:50]]))
        else:
            offset = 0.0
        R = rot_z(np.pi) if kind == "RLASER" else np.eye(3)
        calibration = Calibration(
            vehicle_from_lidar=Extrinsic(R, np.array([offset, 0.0, 0.0])),
            lidar=LidarModel(angles=angles, max_range=threshold, min_range=0.0, no_return=0.0),
        )

        # ---------------------------------------------------------------- odometry
        raw = clog.raw_odometry
        if len(raw) < len(scans) / 2:
            echoes = clog.skipped.get("ODOM echo of the corrected pose", 0)
            log.warning(
                "%s: only %d odometry readings for %d scans (%d ODOM lines echo a corrected pose): "
                "a scan with no new reading since the previous one is predicted as no motion, so "
                "this log cannot show how odometry drift is corrected", path, len(raw), len(scans),
                echoes)
        odometry_index = np.array([m.n_raw_odom_before - 1 for m in scans], dtype=np.int64)
        if p.odometry == "raw":
            odo_poses = deanchor_odometry(clog.odometry)
        else:
            odo_poses = np.array([o.pose for o in raw], dtype=np.float64).reshape(-1, 3)
        if p.odometry_noise is not None and odo_poses.shape[0] > 1:
            odo_poses = corrupt(odo_poses, p.odometry_noise)

        # ---------------------------------------------------------------- time
        problem = log_clock_problem(scans, raw)
        mode = p.timestamps
        if mode == "log" and problem is not None:
            raise DataError(path, f"{problem[1]}; use timestamps: synthetic (or auto)", problem[0])
        if mode == "log" or (mode == "auto" and problem is None):
            t_scan = _to_ns([m.ts for m in scans])
            t_odo = _to_ns([o.ts for o in raw]) if raw else np.zeros(0, dtype=np.int64)
            self.time_source = "log"
        else:
            t_scan, t_odo = synthetic_times(odometry_index, len(raw), int(round(p.scan_period * NS_PER_S)))
            self.time_source = "synthetic"
            if mode == "auto":
                log.info("%s: log clock unusable (line %d: %s); synthetic time stamps from line "
                         "order, %.3g s per scan", path, problem[0], problem[1], p.scan_period)

        # ---------------------------------------------------------------- reference
        ref = None
        if p.reference == "laser" or (p.reference == "auto" and clog.corrected):
            poses = np.stack([m.pose for m in scans]).astype(np.float64)
            poses[:, 2] = (poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
            ref = Trajectory(t=t_scan.copy(), poses=poses)

        seq = Sequence(
            name=path.name.split(".")[0],
            calibration=calibration,
            lidar=LidarStream(t=t_scan, ranges=ranges, odometry_index=odometry_index),
            odometry=OdometryStream(t=t_odo, poses=odo_poses) if odo_poses.shape[0] else None,
            reference=ref,
            reference_kind="reference",
            source=path,
            skipped=dict(skipped),
        )
        log.info(
            "%s: %d %s scans x %d beams, %d odometry lines (%s), time stamps: %s, reference: %s; "
            "skipped: %s", path, len(scans), kind, n, len(raw), p.odometry, self.time_source,
            "corrected laser poses" if ref is not None else "none",
            ", ".join(f"{k} x{v}" for k, v in sorted(skipped.items())) or "nothing",
        )
        return seq
