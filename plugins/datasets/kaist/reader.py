"""Readers of ``sensor_data/encoder.csv``, ``fog.csv`` and ``lidar.csv`` (parsed, checked, cached).

Time stamps are integer nanoseconds that must not decrease; a row whose stamp equals the previous
row's is dropped (the earlier row is kept) and counted in ``skipped["<file>:duplicate_timestamps"]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.plugins.datasets.kaist.cache import load_table
from pfslam.plugins.datasets.kaist.parse import parse_csv
from pfslam.types import EncoderStream, FogStream, LidarStream

MIN_NS_SPACING = 1000  # median spacing below 1 us: these are not nanoseconds


def validate_times(path: Path, t: np.ndarray, lines: np.ndarray,
                   skipped: dict[str, int] | None) -> np.ndarray | None:
    """Check ns time stamps; returns the rows to keep (None = all) after dropping duplicates."""
    d = np.diff(t)
    back = d < 0
    if back.any():
        i = int(np.argmax(back)) + 1
        raise DataError(path, f"time stamp {int(t[i])} is earlier than the previous row's "
                        f"{int(t[i - 1])} (time stamps must not decrease)", int(lines[i]))
    if t.shape[0] and t[0] < 0:
        raise DataError(path, f"negative time stamp {int(t[0])} (expected nanoseconds)", int(lines[0]))
    if t.shape[0] < 2:
        return None
    pos = d[d > 0]
    if pos.size and np.median(pos) < MIN_NS_SPACING:
        i = int(np.argmax((d > 0) & (d < MIN_NS_SPACING))) + 1
        raise DataError(
            path,
            f"time stamps do not look like nanoseconds: median spacing {float(np.median(pos)):g} "
            f"(a 1 kHz sensor is 1e6 ns apart); seconds or milliseconds?",
            int(lines[i]),
        )
    dup = d == 0
    n_dup = int(dup.sum())
    if n_dup == 0:
        return None
    if skipped is not None:
        key = f"{path.name}:duplicate_timestamps"
        skipped[key] = skipped.get(key, 0) + n_dup
    return np.concatenate([[True], ~dup])


def _timed_rows(path: Path, n_int: int, n_float: int | None, dtype, columns: str):
    ints, floats, lines = parse_csv(path, n_int, n_float, dtype, columns)
    counts: dict[str, int] = {}
    keep = validate_times(path, ints[:, 0], lines, counts)
    if keep is not None:
        ints, floats, lines = ints[keep], floats[keep], lines[keep]
    return ints, floats, lines, sum(counts.values())


# --------------------------------------------------------------------------- CSV readers


def read_encoder(path: Path, *, skipped: dict[str, int] | None = None,
                 cache: bool = True) -> EncoderStream:
    """``encoder.csv``: ``t_ns, left ticks, right ticks`` (cumulative integer counts)."""
    path = Path(path)

    def parse():
        ints, _, _, n = _timed_rows(path, 3, 0, np.float64, "t_ns, left ticks, right ticks")
        return {"t": ints[:, 0].copy(), "ticks": ints[:, 1:].copy()}, n

    a = load_table(path, cache=cache, extra=0, names=("t", "ticks"), skipped=skipped, parse=parse)
    return EncoderStream(t=a["t"], ticks=a["ticks"])


def read_fog(path: Path, *, skipped: dict[str, int] | None = None, cache: bool = True) -> FogStream:
    """``fog.csv``: ``t_ns, d_roll, d_pitch, d_yaw`` (rad increments per sample)."""
    path = Path(path)

    def parse():
        ints, floats, _, n = _timed_rows(path, 1, 3, np.float64, "t_ns, d_roll, d_pitch, d_yaw")
        return {"t": ints[:, 0].copy(), "delta": floats}, n

    a = load_table(path, cache=cache, extra=0, names=("t", "delta"), skipped=skipped, parse=parse)
    return FogStream(t=a["t"], delta=a["delta"])


def read_lidar(path: Path, n_beams: int | None = None, *, skipped: dict[str, int] | None = None,
               cache: bool = True) -> LidarStream:
    """``lidar.csv``: ``t_ns`` + one range per beam (m, float32; 0.0 = no return).

    ``n_beams`` (from ``lidar_param.txt``) fixes the column count; ``None`` takes it from the
    first row. Negative ranges are errors; ranges above the max range are kept.
    """
    path = Path(path)
    columns = f"t_ns + {n_beams} ranges" if n_beams else "t_ns + one range per beam"

    def parse():
        ints, ranges, lines, n = _timed_rows(path, 1, n_beams, np.float32, columns)
        neg = ranges < 0
        if neg.any():
            r, c = np.argwhere(neg)[0]
            raise DataError(path, f"column {c + 2}: negative range {float(ranges[r, c]):g} m "
                            "(0.0 marks a no-return)", int(lines[r]))
        return {"t": ints[:, 0].copy(), "ranges": ranges}, n

    a = load_table(path, cache=cache, extra=int(n_beams or -1), names=("t", "ranges"),
                   skipped=skipped, parse=parse)
    return LidarStream(t=a["t"], ranges=a["ranges"])
