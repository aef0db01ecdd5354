"""Dataset ``carmen``: CARMEN laser logs (FLASER / RLASER / ROBOTLASER1 + ODOM), plain or gzipped.

The format of the classic 2D SLAM data sets (Intel, ACES, Freiburg 079, MIT CSAIL, ...). One
message per line, whitespace separated, timestamps in seconds::

    FLASER n r_1..r_n x y theta odom_x odom_y odom_theta [ipc_timestamp ipc_host logger_timestamp]
    RLASER (the same, rear laser)
    ROBOTLASER1 laser_type start_angle fov angular_resolution maximum_range accuracy remission_mode
                n r_1..r_n n_rem rem_1..rem_n_rem laser_x laser_y laser_theta robot_x robot_y
                robot_theta tv rv forward_safety_dist side_safety_dist turn_axis [ts host logger_ts]
    ODOM x y theta tv rv accel [ipc_timestamp ipc_host logger_timestamp]
    PARAM name value [ts host logger_ts]                    (kept: ``CarmenLog.params``)
    NEFF ..., # comments, any other message                 (counted in ``Sequence.skipped``)

What this loader does, and why (every rule was checked on the Radish/Freiburg "corrected" logs):

* **Beam angles.** FLASER/RLASER carry none: like CARMEN's ``carmen_laser_guess_angle_increment``
  the step is 1 deg for 180/181 beams, 0.5 deg for 360/361, 0.25 deg for 400/401 (else
  ``fov_deg / (n - 1)``), starting at ``start_deg`` (default ``-fov_deg / 2`` = -90 deg, the robot's
  right) and turning counter-clockwise. ROBOTLASER1 lines carry their own angles (radians). The rear
  laser (RLASER) is mounted facing backwards: ``vehicle_from_lidar`` has yaw pi.
* **Max-range readings** (SICK: 50, 81.83, 81.91, 32.77 ... m, depending on the log) become
  ``0.0`` = no return. By default the threshold is 0.99 x the largest reading of the log; set
  ``max_range`` to choose it (readings >= ``max_range`` are no returns).
* **Corrected logs.** In GMapping-corrected logs (the ``*-corrected.log`` files) the FLASER pose is
  the corrected pose, every laser line is followed by an ``ODOM`` line that repeats it (the "echo",
  timestamp 0 or not), and ``NEFF`` lines hold the filter's effective sample size. Echo lines --
  an ODOM directly after a laser line whose pose equals that laser line's pose -- are dropped
  (counted). The laser poses become ``Sequence.reference`` (``reference_kind="reference"``: a SLAM
  estimate, not ground truth); a raw log (no echo and no NEFF) has no reference, since its laser
  poses are odometry.
* **Odometry is re-anchored in corrected logs.** Between two scans the logged ODOM poses are not
  raw odometry: they are the previous scan's *corrected* pose composed with the odometry increment
  since that scan (checked: the step from the echo to the next ODOM is as smooth as the steps within
  a segment, the step from the ODOM before the scan is not). Used as logged they carry GMapping's
  corrections: dead reckoning on them stays within ~0.07 m of the reference over a whole log.
  ``odometry: raw`` (the default) undoes this: each segment's increments relative to its anchor
  (the echo) are chained onto the odometry pose at that scan, which gives back one continuous
  wheel-odometry track with its real drift. ``odometry: logged`` keeps the lines as written. In a
  raw log there are no echoes and both give the same track.
* **Association by line order.** ``LidarStream.odometry_index[k]`` is the index (into
  ``Sequence.odometry``) of the last odometry line before scan k in the file, -1 if none. In every
  log checked that line has exactly the scan's timestamp: it *is* the scan's odometry reading, so no
  interpolation is needed, and clocks are never needed to pair the two.
* **Time stamps** (``timestamps``). ``log``: the ipc timestamps, which must be finite, >= 0, strictly
  increasing over the scans and over the odometry lines (else a ``DataError`` names
  the line). ``synthetic``: scan k at ``(k + 1) * scan_period``; the odometry lines between scans
  k-1 and k are spread evenly over ``(t[k-1], t[k]]`` (the one just before scan k gets ``t[k]``).
  ``auto`` (default): ``log`` if the log clock passes those checks, else ``synthetic``. (Intel's
  clock steps back by up to 0.9 s, 6 significant digits make csail/belgioioso stamps identical,
  orebro/freiburg-campus write 0, infinite-corridor wraps to 4.29e9: all of these get synthetic
  stamps; ACES and Freiburg 079 keep theirs.)
* **Malformed lines** (wrong token count for the declared beam count, a non-numeric or non-finite
  number, a laser line whose beam count or angles differ from the earlier lines of its kind, a first
  token that is not a message name) raise ``DataError(path, message, line)``, except a *lone* bad
  line: one whose neighbouring lines are both good (e.g. a log truncated in its last line, or one
  garbled line). Up to ``max_bad_lines`` lone bad lines are skipped and counted ("malformed line");
  an ODOM line directly after a skipped line is dropped too (it may be the echo of a lost scan). Two
  adjacent bad lines, or more than ``max_bad_lines``, raise ``DataError`` naming the first.
"""

from __future__ import annotations

import gzip
import logging
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from pfslam import hookimpl
from pfslam.components import Component, Params as BaseParams
from pfslam.errors import DataError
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

LASER_KINDS = ("FLASER", "RLASER", "ROBOTLASER1")
_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")
_ECHO_TOL_XY = 1e-3  # m; the logs print 6 significant digits
_ECHO_TOL_YAW = 1e-3  # rad


# --------------------------------------------------------------------------- bad-line rule


class BadLines:
    """The lone-bad-line rule shared by the text loaders (see the module docstring)."""

    def __init__(self, path: Path, max_bad: int):
        self.path = path
        self.max_bad = max_bad
        self.lines: list[tuple[int, str]] = []

    def add(self, line: int, message: str) -> None:
        self.lines.append((line, message))

    def check(self) -> int:
        """Raise ``DataError`` unless every bad line is lone and there are few; return the count."""
        for (l0, m0), (l1, _) in zip(self.lines, self.lines[1:]):
            if l1 == l0 + 1:
                raise DataError(self.path, f"{m0} (and the next line is malformed too)", l0)
        if len(self.lines) > self.max_bad:
            l0, m0 = self.lines[0]
            if self.max_bad > 0:
                m0 += (f" ({len(self.lines)} malformed lines in the file, more than max_bad_lines="
                       f"{self.max_bad})")
            raise DataError(self.path, m0, l0)
        for l0, m0 in self.lines:
            log.warning("%s:%d: skipped a lone malformed line: %s", self.path, l0, m0)
        return len(self.lines)


class _Bad(Exception):
    """A malformed line (internal: collected by ``BadLines``)."""


def _floats(tokens: list[str], what: str) -> np.ndarray:
    try:
        a = np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next((t for t in tokens if not _is_float(t)), "?")
        raise _Bad(f"{what}: non-numeric value {bad!r}") from None
    if not np.all(np.isfinite(a)):
        raise _Bad(f"{what}: non-finite value")
    return a


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def _int(token: str, what: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise _Bad(f"{what}: expected an integer, got {token!r}") from None


def _stamp(tail: list[str], what: str) -> float | None:
    """The ipc timestamp of an optional ``ts host logger_ts`` tail (None when absent)."""
    if not tail:
        return None
    a = _floats([tail[0], tail[2]], f"{what} timestamps")
    return float(a[0])


# --------------------------------------------------------------------------- parsing


@dataclass
class LaserMsg:
    kind: str
    line: int
    ranges: np.ndarray  # (n,) float64, as logged
    pose: np.ndarray  # (3,) FLASER/RLASER x y theta; ROBOTLASER1 robot pose
    ts: float | None
    n_raw_odom_before: int  # how many raw (non-echo) ODOM lines precede it
    laser_pose: np.ndarray | None = None  # ROBOTLASER1 only
    angles: tuple[float, float] | None = None  # ROBOTLASER1: (start, resolution) rad
    max_range: float | None = None  # ROBOTLASER1 maximum_range field


@dataclass
class OdomMsg:
    line: int
    pose: np.ndarray  # (3,)
    ts: float | None
    echo: bool  # repeats the preceding laser line's pose (corrected logs)


@dataclass
class CarmenLog:
    """Everything read from a CARMEN file, in file order."""

    path: Path
    lasers: dict[str, list[LaserMsg]]
    odometry: list[OdomMsg]  # all ODOM lines (raw and echoes), in file order
    params: dict[str, str]
    skipped: Counter = field(default_factory=Counter)
    n_neff: int = 0

    @property
    def raw_odometry(self) -> list[OdomMsg]:
        return [o for o in self.odometry if not o.echo]

    @property
    def n_echo(self) -> int:
        return sum(1 for o in self.odometry if o.echo)

    @property
    def corrected(self) -> bool:
        """A GMapping-corrected log: laser poses are corrected poses, ODOM is re-anchored."""
        return self.n_echo > 0 or self.n_neff > 0


def open_text(path: Path):
    """Open a plain or gzipped text file (by the gzip magic, not the name)."""
    try:
        with open(path, "rb") as f:
            magic = f.read(2)
    except FileNotFoundError:
        raise DataError(path, "no such file") from None
    except IsADirectoryError:
        raise DataError(path, "is a directory, expected a CARMEN log file") from None
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="latin-1")
    return open(path, "rt", encoding="latin-1")


def _parse_laser(kind: str, tok: list[str], line: int) -> LaserMsg:
    if kind in ("FLASER", "RLASER"):
        if len(tok) < 2:
            raise _Bad(f"{kind}: truncated line (no beam count)")
        n = _int(tok[1], f"{kind} beam count")
        if n < 1:
            raise _Bad(f"{kind}: beam count {n} < 1")
        rest = len(tok) - 2 - n
        if rest not in (6, 9):
            raise _Bad(
                f"{kind}: {len(tok)} tokens, expected {n + 8} or {n + 11} for {n} beams "
                "(ranges, x y theta odom_x odom_y odom_theta [ts host logger_ts])"
            )
        ranges = _floats(tok[2:2 + n], f"{kind} ranges")
        pose = _floats(tok[2 + n:5 + n], f"{kind} pose")
        _floats(tok[5 + n:8 + n], f"{kind} odometry pose")
        ts = _stamp(tok[8 + n:], kind)
        return LaserMsg(kind, line, ranges, pose, ts, 0)
    # ROBOTLASER1
    if len(tok) < 10:
        raise _Bad(f"{kind}: truncated line ({len(tok)} tokens)")
    _int(tok[1], f"{kind} laser_type")
    head = _floats(tok[2:7], f"{kind} configuration")  # start fov res max_range accuracy
    _int(tok[7], f"{kind} remission_mode")
    n = _int(tok[8], f"{kind} beam count")
    if n < 1 or len(tok) < 10 + n:
        raise _Bad(f"{kind}: truncated line ({len(tok)} tokens for {n} beams)")
    n_rem = _int(tok[9 + n], f"{kind} remission count")
    if n_rem < 0:
        raise _Bad(f"{kind}: negative remission count")
    base = 10 + n + n_rem
    rest = len(tok) - base
    if rest not in (11, 14):
        raise _Bad(
            f"{kind}: {len(tok)} tokens, expected {base + 11} or {base + 14} for {n} beams and "
            f"{n_rem} remissions"
        )
    ranges = _floats(tok[9:9 + n], f"{kind} ranges")
    poses = _floats(tok[base:base + 11], f"{kind} poses/velocities")
    ts = _stamp(tok[base + 11:], kind)
    return LaserMsg(
        kind, line, ranges, poses[3:6].copy(), ts, 0, laser_pose=poses[0:3].copy(),
        angles=(float(head[0]), float(head[2])), max_range=float(head[3]),
    )


def _parse_odom(tok: list[str]) -> tuple[np.ndarray, float | None]:
    if len(tok) not in (7, 10):
        raise _Bad(
            f"ODOM: {len(tok)} tokens, expected 10 (ODOM x y theta tv rv accel ts host logger_ts) or 7"
        )
    v = _floats(tok[1:7], "ODOM values")
    return v[:3].copy(), _stamp(tok[7:], "ODOM")


def _is_echo(pose: np.ndarray, laser: LaserMsg) -> bool:
    d = np.abs(pose - laser.pose)
    dyaw = abs(math.remainder(float(pose[2] - laser.pose[2]), 2 * math.pi))
    tol = _ECHO_TOL_XY + 1e-5 * np.abs(laser.pose[:2])
    return bool(d[0] <= tol[0] and d[1] <= tol[1] and dyaw <= _ECHO_TOL_YAW)


def parse_carmen(path: str | Path, *, max_bad_lines: int = 10) -> CarmenLog:
    """Read a CARMEN log (plain or gzip) into messages; raises ``DataError`` on malformed input."""
    path = Path(path)
    lasers: dict[str, list[LaserMsg]] = {k: [] for k in LASER_KINDS}
    first_of_kind: dict[str, LaserMsg] = {}
    odometry: list[OdomMsg] = []
    params: dict[str, str] = {}
    skipped: Counter = Counter()
    bad = BadLines(path, max_bad_lines)
    n_neff = 0
    n_raw = 0
    prev_laser: LaserMsg | None = None  # the laser message on the previous line
    prev_bad = False
    with open_text(path) as f:
        try:
            for lineno, text in enumerate(f, start=1):
                tok = text.split()
                if not tok:
                    prev_laser, prev_bad = None, False
                    continue
                name = tok[0]
                this_laser: LaserMsg | None = None
                this_bad = False
                try:
                    if name.startswith("#"):
                        skipped["comment"] += 1
                    elif name == "ODOM":
                        pose, ts = _parse_odom(tok)
                        if prev_bad:
                            skipped["ODOM after a malformed line"] += 1
                        else:
                            echo = prev_laser is not None and _is_echo(pose, prev_laser)
                            odometry.append(OdomMsg(lineno, pose, ts, echo))
                            if echo:
                                skipped["ODOM echo of the corrected pose"] += 1
                            else:
                                n_raw += 1
                    elif name in LASER_KINDS:
                        msg = _parse_laser(name, tok, lineno)
                        first = first_of_kind.get(name)
                        if first is None:
                            first_of_kind[name] = msg
                        elif msg.ranges.shape[0] != first.ranges.shape[0]:
                            raise _Bad(
                                f"{name} has {msg.ranges.shape[0]} beams, the first {name} "
                                f"(line {first.line}) has {first.ranges.shape[0]}"
                            )
                        elif msg.angles is not None and not np.allclose(msg.angles, first.angles,
                                                                        atol=1e-6):
                            raise _Bad(f"{name} beam angles differ from the first {name} "
                                       f"(line {first.line})")
                        msg.n_raw_odom_before = n_raw
                        lasers[name].append(msg)
                        this_laser = msg
                    elif name == "PARAM":
                        if len(tok) < 3:
                            raise _Bad("PARAM: expected PARAM name value")
                        # PARAM name value [ts host logger_ts] | [host ts] (both occur)
                        if len(tok) >= 6:
                            value = tok[2:-3]
                        elif len(tok) == 5:
                            value = tok[2:3]
                        else:
                            value = tok[2:]
                        params[tok[1]] = " ".join(value)
                    elif name == "NEFF":
                        n_neff += 1
                        skipped["NEFF"] += 1
                    elif _NAME.match(name):
                        skipped[f"{name} (unknown message)"] += 1
                    else:
                        raise _Bad(f"not a CARMEN message: first token {name[:20]!r}")
                except _Bad as e:
                    bad.add(lineno, str(e))
                    this_bad = True
                prev_laser, prev_bad = this_laser, this_bad
        except (OSError, EOFError, UnicodeDecodeError) as e:  # e.g. a truncated or corrupt .gz
            raise DataError(path, f"cannot read: {e}") from None
    n_bad = bad.check()
    if n_bad:
        skipped["malformed line"] = n_bad
    return CarmenLog(path, lasers, odometry, params, skipped, n_neff)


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


# --------------------------------------------------------------------------- detection & hooks

_SNIFF = {"FLASER", "RLASER", "ROBOTLASER1", "ODOM", "PARAM"}
_SUFFIXES = (".log", ".log.gz", ".clf", ".clf.gz", ".gfs", ".gfs.gz")


def sniff_carmen(path: Path, max_lines: int = 200) -> bool:
    """True if the first non-comment lines of ``path`` are CARMEN messages."""
    try:
        f = open_text(path)
    except DataError:
        return False
    try:
        with f:
            for i, text in enumerate(f):
                if i >= max_lines:
                    break
                tok = text.split(None, 1)
                if not tok or tok[0].startswith("#"):
                    continue
                return tok[0] in _SNIFF
    except (OSError, EOFError, UnicodeDecodeError):
        return False
    return False


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("dataset", CarmenDataset)


@hookimpl
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    path = Path(path)
    if not path.is_file() or not path.name.lower().endswith(_SUFFIXES):
        return None
    if not sniff_carmen(path):
        return None
    # the shipped config's sensor settings (2D lidar: no height band; indoor cells)
    return {"name": "carmen", "params": {"path": str(path)}, "config": "carmen-intel"}
