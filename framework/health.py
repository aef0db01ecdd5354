"""The filter's own health: per-scan bookkeeping and per-segment verdicts ("a run that knows when
it is lost").

After each scan the filter records six numbers (a few O(N) numpy operations, negligible next to
the scan match):

* ``neff``: the effective sample size before resampling, as a fraction of the particles;
* ``quality``: the observation model's ``last_match_quality()`` (the fraction of the scan's
  endpoints the map explains at the best particle), NaN where the scan was not matched;
* ``along`` / ``across``: the weighted standard deviation (m) of the particle positions along and
  across the heading of the map pose. A cloud that is long along the track and thin across it is
  the signature of a degenerate direction (a corridor, a straight street): the scans pin the cross
  position and the heading, not the position along the walls. The cloud's shape is a proxy,
  though: it is what the motion noise did as much as what the scans pinned;
* ``info_ratio`` / ``weak_angle``: the observation model's ``last_match_information()``, from the
  scan matched against the map itself: the smaller over the larger eigenvalue of the
  translation's information at the best particle's match (0: a straight corridor, ~1: a room),
  and the angle (degrees, 0-90) between the direction of the smaller one and the map pose's
  heading (0: the scan does not pin the position along the track). NaN where not computed.

``HealthLog.summary`` cuts the run into segments of ``SEGMENT_SCANS`` scans and flags each one:

* ``degenerate``: the segment's median information ratio is below ``DEGENERATE_INFO_RATIO``. The
  information is the inverse of the match's covariance (the Gaussian approximation of the
  likelihood around its peak), so the ratio is the inverse square of the ratio of the position's
  standard deviations along the weak and the strong direction: below 1/9 the scan leaves the
  position at least 3 times as uncertain along the weak direction as across it, the same shape
  as the cloud's test below. The threshold comes from that meaning, not from runs. A model that
  gives no information (``None`` throughout the segment) falls back on the cloud's shape: the
  median along-track spread is ``DEGENERATE_RATIO`` times the across-track one and at least
  ``DEGENERATE_MIN_M`` (1 cm: a tighter cloud is no direction to worry about). The segment's
  ``degenerate_from`` says which (``"match"`` or ``"cloud"``);
* ``bad``: the segment's median match quality fell below ``LOST_RATIO`` of the run's own median
  (relative, since what fraction of endpoints lands on the map depends on the sensor and the scene:
  ground hits, trees, glass), or below ``LOST_ABS``. A scan that no longer fits a map the filter
  built itself means the pose left the map's frame: the run has lost track there.

The first bad segment is where the run lost track (``lost_at``). Each segment also reports its
``residual`` (one minus its median match quality: the fraction of the endpoints the map does not
explain at the match), and consecutive degenerate segments make the summary's
``degenerate_stretches`` (scans and metres travelled), which :func:`health_line` names.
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
#: the segment's median information ratio below which its scans leave a direction open: the
#: position's standard deviation along it at least DEGENERATE_RATIO times that across it
DEGENERATE_INFO_RATIO = 1.0 / DEGENERATE_RATIO ** 2
FIELDS = ("neff", "quality", "along", "across", "info_ratio", "weak_angle")


def _median(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else None


def _round(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(x, digits)


class HealthLog:
    """Per-scan health numbers of one run (``(n, len(FIELDS))`` float64, NaN until recorded)."""

    def __init__(self, n: int):
        self.rows = np.full((n, len(FIELDS)), np.nan)

    def record(self, k: int, neff_fraction: float, quality: float | None, poses: np.ndarray,
               weights: np.ndarray, pose: np.ndarray,
               information: tuple[float, float, float] | None = None) -> None:
        """Scan ``k``'s numbers: ``poses`` / ``weights`` before resampling, ``pose`` the map pose,
        ``information`` the observation model's ``(ratio, vx, vy)`` (``None``: not computed)."""
        row = self.rows[k]
        row[0] = neff_fraction
        row[1] = np.nan if quality is None else quality
        if information is None:
            row[4] = row[5] = np.nan
        else:
            ratio, vx, vy = information
            row[4] = ratio
            # the acute angle between the weak direction (a line: either sign) and the heading;
            # none where the information is the same in every direction
            norm = math.hypot(vx, vy)
            if norm > 0.0:
                cos = abs(vx * math.cos(pose[2]) + vy * math.sin(pose[2])) / norm
                row[5] = math.degrees(math.acos(min(cos, 1.0)))
            else:
                row[5] = np.nan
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
            # a checkpoint written before the later columns were kept leaves them NaN
            rows = np.asarray(rows, dtype=np.float64)
            self.rows[: rows.shape[0], : rows.shape[1]] = rows

    # ------------------------------------------------------------------ verdicts
    def summary(self, k: int, distance_m: np.ndarray | None = None,
                segment: int = SEGMENT_SCANS) -> dict[str, Any]:
        """Per-segment health of scans ``0..k-1`` and the run's verdict. ``distance_m``: the
        distance travelled at each scan (for where a segment starts and ends, in metres)."""
        rows = self.rows[:k]
        q_run = _median(rows[:, 1])

        def at(i: int) -> float | None:
            return None if distance_m is None else round(float(distance_m[min(i, k - 1)]), 2)

        segs: list[dict[str, Any]] = []
        for a in range(0, k, segment):
            b = min(a + segment, k)
            r = rows[a:b]
            qm = _median(r[:, 1])
            along, across = float(np.median(r[:, 2])), float(np.median(r[:, 3]))
            ratio = _median(r[:, 4])
            if ratio is not None:
                degenerate, source = ratio < DEGENERATE_INFO_RATIO, "match"
                # the weak direction where it is one: on the scans whose ratio is below the threshold
                weak = r[:, 5][r[:, 4] < DEGENERATE_INFO_RATIO]
                angle = _median(weak)
            else:
                degenerate = along >= DEGENERATE_MIN_M and along >= DEGENERATE_RATIO * across
                source, angle = "cloud", None
            bad = qm is not None and q_run is not None and (qm < LOST_RATIO * q_run or qm < LOST_ABS)
            segs.append({
                "scans": [a, b],
                "start_m": at(a),
                "end_m": at(b),
                "match_quality": _round(qm),
                "residual": None if qm is None else round(1.0 - qm, 4),
                "neff_mean": round(float(np.mean(r[:, 0])), 4),
                "neff_min": round(float(np.min(r[:, 0])), 4),
                "info_ratio": _round(ratio),
                "weak_angle_deg": _round(angle, 1),
                "spread_along_m": round(along, 4),
                "spread_across_m": round(across, 4),
                "degenerate": bool(degenerate),
                "degenerate_from": source,
                "bad": bool(bad),
            })
        first_bad = next((s for s in segs if s["bad"]), None)
        stretches: list[dict[str, Any]] = []
        for s in segs:
            if not s["degenerate"]:
                continue
            if stretches and stretches[-1]["scans"][1] == s["scans"][0]:
                stretches[-1]["scans"][1], stretches[-1]["end_m"] = s["scans"][1], s["end_m"]
            else:
                stretches.append({"scans": list(s["scans"]), "start_m": s["start_m"],
                                  "end_m": s["end_m"]})
        return {
            "segment_scans": segment,
            "match_quality_median": _round(q_run),
            "segments_bad": sum(s["bad"] for s in segs),
            "segments_degenerate": sum(s["degenerate"] for s in segs),
            "degenerate_stretches": stretches,
            "lost": first_bad is not None,
            "lost_at": None if first_bad is None else {
                "scan": first_bad["scans"][0], "start_m": first_bad["start_m"],
                "match_quality": first_bad["match_quality"]},
            "thresholds": {"lost_ratio": LOST_RATIO, "lost_abs": LOST_ABS,
                           "degenerate_info_ratio": round(DEGENERATE_INFO_RATIO, 6),
                           "degenerate_ratio": DEGENERATE_RATIO, "degenerate_min_m": DEGENERATE_MIN_M},
            "segments": segs,
        }


def _stretch(s: dict[str, Any]) -> str:
    if s.get("start_m") is not None and s.get("end_m") is not None:
        return f"{s['start_m']:.0f}-{s['end_m']:.0f} m"
    return f"scans {s['scans'][0]:,}-{s['scans'][1]:,}"


def health_line(h: dict[str, Any], most: int = 4) -> str:
    """One line of a run's summary: lost or not, where, and the degenerate stretches by metres
    travelled (the first ``most`` of them)."""
    n = len(h["segments"])
    segs = f"{n} segment" + ("" if n == 1 else "s")
    q = h.get("match_quality_median")
    st = h.get("degenerate_stretches") or []
    deg = ""
    if st:
        names = ", ".join(_stretch(s) for s in st[:most])
        more = f" and {len(st) - most} more" if len(st) > most else ""
        deg = f"; degenerate {names}{more} ({h['segments_degenerate']} of {segs})"
    if h["lost"]:
        at = h["lost_at"]
        where = f"scan {at['scan']:,}" + (f" ({at['start_m']:.0f} m)" if at.get("start_m") is not None else "")
        return (f"LOST TRACK at {where}: match quality {at['match_quality']:.2f} vs the run's "
                f"{q:.2f}; {h['segments_bad']} of {segs} bad{deg}")
    return f"ok ({segs}, match quality {q:.2f})" + deg if q is not None else f"not scored{deg}"
