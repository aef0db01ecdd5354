"""Writers of ``sensor_data/encoder.csv``, ``fog.csv`` and ``lidar.csv`` (atomic).

The encoder is written as integers, the FOG with the shortest text that reads back exactly
(lossless) and the lidar with a fixed number of decimals (a numba formatter), so the readers give
back what was written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from pfslam.results import atomic_open
from pfslam.types import EncoderStream, FogStream, LidarStream

_CHUNK = 8192


def _check_times_arg(t: np.ndarray, n: int, what: str) -> np.ndarray:
    t = np.asarray(t)
    if t.ndim != 1 or t.shape[0] != n or not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"{what}: t must be a 1-D integer (ns) array of length {n}")
    return t.astype(np.int64, copy=False)


def _write_rows(path: Path, t: np.ndarray, cols: np.ndarray, row_fmt: str) -> None:
    with atomic_open(path, "w") as f:
        for i in range(0, t.shape[0], _CHUNK):
            tt = t[i:i + _CHUNK].tolist()
            cc = cols[i:i + _CHUNK].tolist()
            f.write("".join(row_fmt % (a, *b) for a, b in zip(tt, cc)))


def write_encoder(path: Path, stream: EncoderStream) -> None:
    """Write ``encoder.csv`` (integers, atomically)."""
    ticks = np.asarray(stream.ticks)
    if ticks.ndim != 2 or ticks.shape[1] != 2 or not np.issubdtype(ticks.dtype, np.integer):
        raise ValueError("encoder: ticks must be an (N, 2) integer array")
    t = _check_times_arg(stream.t, ticks.shape[0], "encoder")
    _write_rows(Path(path), t, ticks.astype(np.int64, copy=False), "%d,%d,%d\n")


def write_fog(path: Path, stream: FogStream) -> None:
    """Write ``fog.csv`` with the shortest exact text of each increment (lossless, atomically)."""
    delta = np.asarray(stream.delta, dtype=np.float64)
    if delta.ndim != 2 or delta.shape[1] != 3:
        raise ValueError("fog: delta must be an (N, 3) array")
    if not np.all(np.isfinite(delta)):
        raise ValueError("fog: delta has non-finite values")
    t = _check_times_arg(stream.t, delta.shape[0], "fog")
    _write_rows(Path(path), t, delta, "%d,%r,%r,%r\n")


@njit(cache=True)
def _put_int(out, p, v):
    if v < 0:
        out[p] = 45
        p += 1
        v = -v
    k = 1
    x = v
    while x >= 10:
        x //= 10
        k += 1
    for j in range(k - 1, -1, -1):
        out[p + j] = 48 + v % 10
        v //= 10
    return p + k


@njit(cache=True)
def _format_fixed(t, vals, decimals, out):
    """Rows ``t,v0,v1,...`` with ``decimals`` fixed digits (round half even) into ``out``."""
    scale = 10.0 ** decimals
    unit = 1
    for _ in range(decimals):
        unit *= 10
    p = 0
    for r in range(t.shape[0]):
        p = _put_int(out, p, t[r])
        for c in range(vals.shape[1]):
            out[p] = 44
            p += 1
            q = np.int64(np.rint(np.float64(vals[r, c]) * scale))
            if q < 0:
                out[p] = 45
                p += 1
                q = -q
            p = _put_int(out, p, q // unit)
            if decimals > 0:
                out[p] = 46
                p += 1
                f = q % unit
                for j in range(decimals - 1, -1, -1):
                    out[p + j] = 48 + f % 10
                    f //= 10
                p += decimals
        out[p] = 10
        p += 1
    return p


def write_lidar(path: Path, stream: LidarStream, *, decimals: int = 3) -> None:
    """Write ``lidar.csv`` with ``decimals`` fixed digits per range (0.0 = no return, atomically)."""
    ranges = np.asarray(stream.ranges)
    if ranges.ndim != 2 or ranges.shape[1] < 1:
        raise ValueError("lidar: ranges must be an (M, B) array")
    if not np.all(np.isfinite(ranges)) or np.any(ranges < 0):
        raise ValueError("lidar: ranges must be finite and >= 0 (write 0.0 for a no-return)")
    decimals = int(decimals)
    if not 0 <= decimals <= 9:
        raise ValueError("lidar: decimals must be in 0..9")
    vmax = float(np.max(ranges)) if ranges.size else 0.0
    if vmax * 10.0 ** decimals >= 2.0 ** 62:
        raise ValueError("lidar: ranges too large for fixed-point text")
    t = _check_times_arg(stream.t, ranges.shape[0], "lidar")
    width = len(str(int(vmax))) + decimals + 3  # sign, point, comma
    with atomic_open(Path(path), "wb") as f:
        for i in range(0, t.shape[0], _CHUNK):
            tt = t[i:i + _CHUNK]
            rr = ranges[i:i + _CHUNK]
            out = np.empty(tt.shape[0] * (21 + rr.shape[1] * width), dtype=np.uint8)
            n = _format_fixed(tt, rr, decimals, out)
            f.write(out[:n].tobytes())
