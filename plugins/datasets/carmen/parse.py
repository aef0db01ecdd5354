"""The CARMEN log parser: messages (FLASER / RLASER / ROBOTLASER1, ODOM, PARAM) in file order,
echo detection and the lone-bad-line rule (see the package docstring for the rules)."""

from __future__ import annotations

import gzip
import logging
import math
import re
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.guards import open_regular

log = logging.getLogger(__name__)

LASER_KINDS = ("FLASER", "RLASER", "ROBOTLASER1")
_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")
_ECHO_TOL_XY = 1e-3  # m; the logs print 6 significant digits
_ECHO_TOL_YAW = 1e-3  # rad


# --------------------------------------------------------------------------- bad-line rule


class BadLines:
    """The lone-bad-line rule shared by the text loaders (see the package docstring: "Malformed lines")."""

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
        with open_regular(path, "rb", "a CARMEN log file") as f:  # a FIFO or device: refused
            magic = f.read(2)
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
    lineno = 0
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
                        if (msg.ranges < 0.0).any():  # as the KAIST reader: never a lone bad line
                            b = int(np.argmax(msg.ranges < 0.0))
                            raise DataError(path, f"{name} beam {b}: negative range "
                                            f"{float(msg.ranges[b]):g} m (ranges are >= 0)", lineno)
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
        except (OSError, EOFError, UnicodeDecodeError, zlib.error) as e:  # a truncated or corrupt .gz
            raise DataError(path, f"cannot read (corrupt or truncated?): {e}", lineno + 1) from None
    n_bad = bad.check()
    if n_bad:
        skipped["malformed line"] = n_bad
    return CarmenLog(path, lasers, odometry, params, skipped, n_neff)
