"""Plausibility checks of a KAIST layout's motion streams against its lidar: a well-formed log
can still be wrong (cut short, or counts that jump), and then SLAM runs to ``complete`` with a
meaningless trajectory. Each check names the file and the 1-based row among the rows kept (the
files have no header: row k is line k unless blank lines or duplicate time stamps come before).

* **Coverage.** The encoder and FOG logs must cover the lidar's time span with no gap longer than
  ``max_gap_s`` (the KAIST encoders log at 100 Hz, the FOG at 1 kHz): 3 encoder rows for a 10 s
  drive leave the motion model nothing to predict with.
* **Speed.** The distance a wheel's count implies between two rows, over their time difference,
  must stay within ``max_speed`` (m/s) forwards or backwards: an encoder count that jumps back by
  200,000 ticks in 10 ms, or forward by 10^9, is a corrupt row, not a drive.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.types import NS_PER_S, EncoderModel, EncoderStream, LidarStream

#: defaults (the ``kaist`` component's ``max_gap_s`` and ``max_speed`` params)
MAX_GAP_S = 2.0
MAX_SPEED = 60.0  # m/s, 216 km/h: beyond any drive the data sets hold


def check_coverage(path: Path, t: np.ndarray, lidar: LidarStream, max_gap_s: float | None) -> None:
    """``t`` (a motion stream's stamps) covers the lidar's span with gaps of at most ``max_gap_s``."""
    if max_gap_s is None or lidar.t.shape[0] < 2:
        return
    lo, hi = int(lidar.t[0]), int(lidar.t[-1])
    gap_ns = max_gap_s * NS_PER_S
    span_s = (hi - lo) / NS_PER_S
    if t.shape[0] == 0:
        raise DataError(path, "no rows")
    if int(t[0]) - lo > gap_ns:
        raise DataError(path, f"starts {(int(t[0]) - lo) / NS_PER_S:.3g} s after the first lidar "
                        f"scan (max_gap_s={max_gap_s:g}); the log is too short for the lidar's "
                        f"{span_s:.3g} s", 1)
    if hi - int(t[-1]) > gap_ns:
        raise DataError(path, f"ends {(hi - int(t[-1])) / NS_PER_S:.3g} s before the last lidar "
                        f"scan ({t.shape[0]} rows for the lidar's {span_s:.3g} s; "
                        f"max_gap_s={max_gap_s:g}): the log is too short", int(t.shape[0]))
    inside = np.flatnonzero((t[1:] > lo) & (t[:-1] < hi))
    if inside.size:
        d = np.diff(t)[inside]
        k = int(np.argmax(d))
        if d[k] > gap_ns:
            row = int(inside[k]) + 2
            raise DataError(path, f"{d[k] / NS_PER_S:.3g} s without a row before this one, within "
                            f"the lidar's time span ({t.shape[0]} rows for {span_s:.3g} s; "
                            f"max_gap_s={max_gap_s:g})", row)


def check_speed(path: Path, enc: EncoderStream, model: EncoderModel | None,
                max_speed: float | None) -> None:
    """No wheel moves faster than ``max_speed`` (m/s) between two encoder rows."""
    if max_speed is None or model is None or enc.t.shape[0] < 2:
        return
    ticks = enc.ticks.astype(np.float64)
    dt = np.diff(enc.t).astype(np.float64) / NS_PER_S
    per_tick = np.array(model.metres_per_tick())
    dist = np.abs(np.diff(ticks, axis=0)) * per_tick  # (N-1, 2) metres per wheel
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(dt[:, None] > 0, dist / dt[:, None], 0.0)
    bad = speed > max_speed
    if bad.any():
        i, w = np.argwhere(bad)[0]
        jump = int(enc.ticks[i + 1, w]) - int(enc.ticks[i, w])
        raise DataError(path, f"the {'left' if w == 0 else 'right'} count jumps by {jump:+,} ticks "
                        f"in {dt[i] * 1e3:.3g} ms ({speed[i, w]:.3g} m/s, max_speed={max_speed:g}): "
                        "a corrupt row", int(i) + 2)
