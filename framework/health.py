"""The filter's own health: per-scan bookkeeping and per-segment verdicts ("a run that knows when
it is lost").

After each scan the filter records four numbers (a few O(N) numpy operations, negligible next to
the scan match):

* ``neff``: the effective sample size before resampling, as a fraction of the particles;
* ``quality``: the observation model's ``last_match_quality()`` (the fraction of the scan's
  endpoints the map explains at the best particle), NaN where the scan was not matched;
* ``along`` / ``across``: the weighted standard deviation (m) of the particle positions along and
  across the heading of the map pose. A cloud that is long along the track and thin across it is
  the signature of a degenerate direction (a corridor, a straight street): the scans pin the cross
  position and the heading, not the position along the walls.

``HealthLog.summary`` cuts the run into segments of ``SEGMENT_SCANS`` scans and flags each one:

* ``degenerate``: the median along-track spread is ``DEGENERATE_RATIO`` times the across-track one
  and at least ``DEGENERATE_MIN_M`` (1 cm: a tighter cloud is no direction to worry about);
* ``bad``: the segment's median match quality fell below ``LOST_RATIO`` of the run's own median
  (relative, since what fraction of endpoints lands on the map depends on the sensor and the scene:
  ground hits, trees, glass), or below ``LOST_ABS``. A scan that no longer fits a map the filter
  built itself means the pose left the map's frame: the run has lost track there.

The first bad segment is where the run lost track (``lost_at``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

SEGMENT_SCANS = 100
DEGENERATE_RATIO = 3.0
DEGENERATE_MIN_M = 0.01
LOST_RATIO = 0.6
LOST_ABS = 0.2
FIELDS = ("neff", "quality", "along", "across")


class HealthLog:
    """Per-scan health numbers of one run (``(n, 4)`` float64, NaN until recorded)."""

    def __init__(self, n: int):
        self.rows = np.full((n, len(FIELDS)), np.nan)

    def record(self, k: int, neff_fraction: float, quality: float | None, poses: np.ndarray,
               weights: np.ndarray, pose: np.ndarray) -> None:
        """Scan ``k``'s numbers: ``poses`` / ``weights`` before resampling, ``pose`` the map pose."""
        row = self.rows[k]
        row[0] = neff_fraction
        row[1] = np.nan if quality is None else quality
        if poses.shape[0] > 1:
            d = poses[:, :2] - pose[:2]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            along = d[:, 0] * c + d[:, 1] * s
            across = d[:, 1] * c - d[:, 0] * s
            ma, mc = float(weights @ along), float(weights @ across)
            row[2] = math.sqrt(max(float(weights @ (along * along)) - ma * ma, 0.0))
            row[3] = math.sqrt(max(float(weights @ (across * across)) - mc * mc, 0.0))
        else:
            row[2] = row[3] = 0.0

    # ------------------------------------------------------------------ checkpoints
    def state(self, k: int) -> np.ndarray:
        return self.rows[:k].copy()

    def restore(self, rows: np.ndarray | None) -> None:
        if rows is not None:
            rows = np.asarray(rows, dtype=np.float64)
            self.rows[: rows.shape[0]] = rows

    # ------------------------------------------------------------------ verdicts
    def summary(self, k: int, distance_m: np.ndarray | None = None,
                segment: int = SEGMENT_SCANS) -> dict[str, Any]:
        """Per-segment health of scans ``0..k-1`` and the run's verdict. ``distance_m``: the
        distance travelled at each scan (for where a segment starts, in metres)."""
        rows = self.rows[:k]
        q_all = rows[:, 1][np.isfinite(rows[:, 1])]
        q_run = float(np.median(q_all)) if q_all.size else None
        segs: list[dict[str, Any]] = []
        for a in range(0, k, segment):
            b = min(a + segment, k)
            r = rows[a:b]
            q = r[:, 1][np.isfinite(r[:, 1])]
            qm = float(np.median(q)) if q.size else None
            along, across = float(np.median(r[:, 2])), float(np.median(r[:, 3]))
            degenerate = along >= DEGENERATE_MIN_M and along >= DEGENERATE_RATIO * across
            bad = qm is not None and q_run is not None and (qm < LOST_RATIO * q_run or qm < LOST_ABS)
            segs.append({
                "scans": [a, b],
                "start_m": None if distance_m is None else round(float(distance_m[a]), 2),
                "match_quality": None if qm is None else round(qm, 4),
                "neff_mean": round(float(np.mean(r[:, 0])), 4),
                "neff_min": round(float(np.min(r[:, 0])), 4),
                "spread_along_m": round(along, 4),
                "spread_across_m": round(across, 4),
                "degenerate": bool(degenerate),
                "bad": bool(bad),
            })
        first_bad = next((s for s in segs if s["bad"]), None)
        return {
            "segment_scans": segment,
            "match_quality_median": None if q_run is None else round(q_run, 4),
            "segments_bad": sum(s["bad"] for s in segs),
            "segments_degenerate": sum(s["degenerate"] for s in segs),
            "lost": first_bad is not None,
            "lost_at": None if first_bad is None else {
                "scan": first_bad["scans"][0], "start_m": first_bad["start_m"],
                "match_quality": first_bad["match_quality"]},
            "thresholds": {"lost_ratio": LOST_RATIO, "lost_abs": LOST_ABS,
                           "degenerate_ratio": DEGENERATE_RATIO, "degenerate_min_m": DEGENERATE_MIN_M},
            "segments": segs,
        }


def health_line(h: dict[str, Any]) -> str:
    """One line of a run's summary: lost or not, where, and the degenerate segments."""
    n = len(h["segments"])
    segs = f"{n} segment" + ("" if n == 1 else "s")
    q = h.get("match_quality_median")
    deg = f", {h['segments_degenerate']} of {segs} degenerate (spread along track)" \
        if h["segments_degenerate"] else ""
    if h["lost"]:
        at = h["lost_at"]
        where = f"scan {at['scan']:,}" + (f" ({at['start_m']:.0f} m)" if at.get("start_m") is not None else "")
        return (f"LOST TRACK at {where}: match quality {at['match_quality']:.2f} vs the run's "
                f"{q:.2f}; {h['segments_bad']} of {segs} bad{deg}")
    return f"ok ({segs}, match quality {q:.2f})" + deg if q is not None else f"not scored{deg}"
