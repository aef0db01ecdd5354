"""Scan matching on a map's likelihood field: the public API of the sub-cell matcher.

The ``likelihood-field`` observation model and the ``pose-graph`` loop closure both align a scan
to an occupancy map with the same machinery; this module is what they share, so that neither
reaches into the other's internals.

* :class:`FieldMatchSettings` -- how a match is done (the field's spread, the Gauss-Newton steps
  and their damping, which endpoints count, the residual, the field cache, an optional
  whole-cell correlation search before refining).
* :class:`FieldMatcher` -- matches one scan against a :class:`~pfslam.types.MapView` from many
  poses at once: each pose is refined in place and scored. The score of a pose is the number of
  the scan's endpoints on occupied cells, counted smoothly (``sum_k exp(-r_k^2 / (2 sigma^2))``,
  0..K). The kernels and the maths are described in :mod:`.field_kernels`.
* :class:`PathChooser` -- whether a kernel runs on one numba thread or all of them, by which has
  been faster lately (``parallel_auto``; the results are the same).
* :func:`match_from_starts` -- the best pose of a scan near a guess, from a set of start offsets
  around it (what a loop closure does to match a scan against an older submap).
* :func:`surface_normals` -- the endpoints' surface normals from their neighbours in the scan.

The field is the Euclidean distance (OpenCV's exact distance transform) from each cell centre of
a crop of the map's bitmap to the nearest occupied cell centre, clipped at 3 sigma. The crop
covers every pose's scan with a margin and is kept for ``refresh_every`` matches (the map changes
little in a few scans), or until a pose's scan would leave it; a refresh recomputes only the
cells near changed ones (:mod:`.field_cache`). The whole-cell search is :mod:`.field_search`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numba
import numpy as np

from pfslam.se2 import compose_poses
from pfslam.types import MapView, Scan

from pfslam.plugins.observation.correlation import check_yaw_steps
from pfslam.plugins.observation.field_cache import EXACT_CUT, FieldCache, as_bytes
from pfslam.plugins.observation.field_kernels import (common_known, map_normals, refine,
                                                      refine_serial, scan_normals)
from pfslam.plugins.observation.field_search import (MAX_PACKED_LANES, coarse_search,
                                                     coarse_search_parallel)
from pfslam.plugins.observation.information_kernels import match_information
from pfslam.plugins.observation.kernels import candidate_ranks

__all__ = ["FieldMatchSettings", "FieldMatcher", "PathChooser", "StartsMatch", "match_from_starts",
           "surface_normals"]


@dataclass(frozen=True, kw_only=True)
class FieldMatchSettings:
    """How :class:`FieldMatcher` matches. The defaults are those of the ``likelihood-field``
    observation model, whose ``Params`` documents each one (``pfslam config defaults observation
    likelihood-field``); a matcher also accepts those ``Params`` directly."""

    sigma: float | None = None  # spread of the field around occupied cells, metres (None: a cell)
    iterations: int = 5  # Gauss-Newton steps per pose
    prior_xy: float = 0.05  # damping toward the start position, metres
    prior_yaw_deg: float = 0.5  # and yaw, degrees
    max_step: float = 0.5  # largest position change of one step, cells
    max_step_yaw_deg: float = 0.5  # largest yaw change of one step, degrees
    refine: bool = True  # move the poses (else only score them where they are)
    endpoints: Literal["common", "own"] = "common"  # known under every pose / under each pose
    residual: Literal["point", "surface"] = "point"  # distance to the wall / along its normal
    normal_source: Literal["scan", "map", "both"] = "both"  # 'surface': where normals come from
    normal_radius: float = 1.0  # 'surface': neighbourhood of a normal, metres
    normal_min_points: int = 3  # 'surface': fewest neighbours for a normal
    normal_max_flatness: float = 0.3  # 'surface': largest spread across / along for a normal
    refresh_every: int = 10  # recompute the field after this many matches
    margin: float = 10.0  # extra metres of field around what the scans need
    parallel_min_particles: int = 16  # all numba threads may be used from this many poses on
    parallel_auto: bool = True  # and are, while clearly faster than one (same results)
    incremental_field: bool = True  # recompute only the field cells the map changed (same field)
    coarse_search_xy: int = 0  # whole-cell correlation search half-width before refining
    coarse_search_yaw_deg: float = 0.0  # its yaw half-range, degrees
    coarse_yaw_steps: int = 5  # its yaw candidates (odd)
    coarse_min_gain: int = 1  # hits the search's best offset must gain to move a pose
    degenerate_ratio: float = 0.0  # weak/strong translation information below it: keep odometry
    degenerate_min_endpoints: float = 0.0  # weak information below this many endpoints: the same

    def __post_init__(self) -> None:
        check_yaw_steps(self.coarse_search_yaw_deg, self.coarse_yaw_steps,
                        "coarse_search_yaw_deg", "coarse_yaw_steps")


def surface_normals(points: np.ndarray, radius: float, min_points: int = 3,
                    max_flatness: float = 0.3) -> np.ndarray:
    """``(K, 2)`` unit surface normals of a scan's endpoints (vehicle frame, beam order) from
    their neighbours within ``radius`` metres; ``(0, 0)`` where there is none (fewer than
    ``min_points`` neighbours, a corner or clutter: spread across over spread along above
    ``max_flatness``). See :func:`.field_kernels.scan_normals`."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    normals = np.zeros_like(pts)
    if pts.shape[0]:
        scan_normals(pts, radius, min_points, max_flatness, normals)
    return normals


class PathChooser:
    """Picks a kernel's one-thread or all-thread version (the same results) by their median time
    per pose over their last ``keep`` calls on this machine: all threads only when that is below
    ``margin`` times one thread's (one thread leaves the other cores to other work), the other
    path timed again every ``probe_every`` calls (until both are timed, it alternates).

    On a machine whose cores other sessions keep busy, a second thread buys no CPU time (Linux
    shares the cores between sessions, not threads: ``sched_autogroup``) and the parallel loop
    waits for whichever thread was descheduled, so one thread is faster; on an idle machine the
    parallel loop is. Each path's first call (compilation, the thread pool's start) is not
    counted."""

    def __init__(self, keep: int = 7, probe_every: int = 25, margin: float = 0.75):
        self.times: dict[bool, deque] = {False: deque(maxlen=keep), True: deque(maxlen=keep)}
        self.calls = {False: 0, True: 0}
        self.probe_every = probe_every
        self.margin = margin
        self._n = 0

    def pick(self) -> bool:
        """Whether the next call should run on all threads."""
        self._n += 1
        ser, par = self.times[False], self.times[True]
        if len(par) < 2 or len(ser) < 2:
            return len(par) <= len(ser)
        fast = float(np.median(par)) < self.margin * float(np.median(ser))
        return (not fast) if self._n % self.probe_every == 0 else fast

    def record(self, parallel: bool, seconds: float, poses: int) -> None:
        """A call's time on the path it took."""
        self.calls[parallel] += 1
        if self.calls[parallel] > 1:
            self.times[parallel].append(seconds / max(poses, 1))


class FieldMatcher:
    """Sub-cell scan-to-map matching on a likelihood field, for many poses at once.

    ``settings`` is a :class:`FieldMatchSettings` or any object with its attributes (the
    ``likelihood-field`` model passes its ``Params``); it is read at every match. ``rng`` is
    the component's generator (the matching draws no random numbers). The matcher caches the
    field between matches (:mod:`.field_cache`): use one matcher per sequence of matches against
    one growing map.
    """

    def __init__(self, settings: Any, *, rng: np.random.Generator):
        self.settings = settings
        self._field = np.zeros((0, 0), dtype=np.float32)
        self._known = np.zeros((0, 0), dtype=np.uint8)
        self._cache = FieldCache()
        self._box = (0, 0, 0, 0)  # field rows r0..r1, cols c0..c1 (bitmap cells, half-open)
        self._key: tuple | None = None  # (x0, y0, resolution) of the bitmap the field came from
        self._age = 0
        self._scores = np.zeros(0, dtype=np.float64)
        self._use = np.zeros(0, dtype=np.uint8)
        self._normals = np.zeros((0, 2), dtype=np.float64)
        self._last: tuple | None = None  # the last match's endpoints and field frame (information)
        # seconds spent in the whole-cell search, the field's refreshes and the refinement (with
        # the normals and the scores), summed over the matches: for benchmarks
        self.stage_s = {"search": 0.0, "field": 0.0, "refine": 0.0}
        # one thread or all, per kernel (see PathChooser)
        self.paths = {"search": PathChooser(), "refine": PathChooser()}
        # the whole-cell search's candidates, as the correlation model's: yaw offsets evenly
        # spaced with zero in the middle, and their tie-break ranks
        self._yaw_offsets: np.ndarray | None = None
        p = settings
        if p.coarse_search_xy > 0 or p.coarse_search_yaw_deg > 0:
            check_yaw_steps(p.coarse_search_yaw_deg, p.coarse_yaw_steps,
                            "coarse_search_yaw_deg", "coarse_yaw_steps")
            if p.coarse_search_yaw_deg > 0.0:
                half = math.radians(p.coarse_search_yaw_deg)
                offs = np.linspace(-half, half, p.coarse_yaw_steps)
                offs[(p.coarse_yaw_steps - 1) // 2] = 0.0
            else:
                offs = np.zeros(1)
            self._yaw_offsets = np.ascontiguousarray(offs, dtype=np.float64)
            self._rank = candidate_ranks(len(offs), int(p.coarse_search_xy))

    def _sigma_cells(self, res: float) -> float:
        return 1.0 if self.settings.sigma is None else float(self.settings.sigma) / res

    def _cut(self, res: float) -> float:
        """Distance (cells) from which an endpoint counts as off the map: 3 sigma."""
        return 3.0 * self._sigma_cells(res)

    def _needed_box(self, poses: np.ndarray, reach: float, view: MapView) -> tuple[int, int, int, int]:
        """Bitmap rows r0..r1, cols c0..c1 (half-open) within ``reach`` of every pose, clipped to
        the map: the scans reach beyond a growing map's edge, and a box that is not clipped is
        never inside the (clipped) cached crop, which would then be recomputed every match."""
        g = view.geometry
        rows, cols = view.occupied.shape
        xmin, ymin = poses[:, 0].min() - reach, poses[:, 1].min() - reach
        xmax, ymax = poses[:, 0].max() + reach, poses[:, 1].max() + reach
        return (max(0, math.floor((ymin - g.y0) / g.resolution)),
                min(rows, math.ceil((ymax - g.y0) / g.resolution)),
                max(0, math.floor((xmin - g.x0) / g.resolution)),
                min(cols, math.ceil((xmax - g.x0) / g.resolution)))

    def _packed_lanes(self, res: float) -> int:
        """Cells per word of the packed bitmap columns the whole-cell search reads (0: it reads
        the bitmap): with a window of at most 9 cells, a field refreshed incrementally at every
        match (the packed columns are refreshed with it, so they are the live bitmap's)."""
        p = self.settings
        n = 2 * int(p.coarse_search_xy) + 1
        if (self._yaw_offsets is None or not p.refine or n > MAX_PACKED_LANES
                or p.refresh_every != 1 or not getattr(p, "incremental_field", False)
                or self._cut(res) >= EXACT_CUT):
            return 0
        return n

    def _reach(self, scan: Scan, res: float) -> float:
        """Metres around a pose that its scan's field reads: the farthest endpoint, plus the
        field's clip and two cells (see :mod:`.field_cache`)."""
        return float(np.sqrt((scan.points ** 2).sum(axis=1)).max()) + (self._cut(res) + 2.0) * res

    def _coarse_search(self, poses: np.ndarray, scan: Scan, view: MapView) -> bool:
        """Move each pose to its best whole-cell candidate (:mod:`.field_search`). Where the
        search can read packed columns, the field cache is refreshed first over the crop that
        the moved poses can need (they move by ``coarse_search_xy`` cells at most); returns whether
        it was."""
        p = self.settings
        g = view.geometry
        res = float(g.resolution)
        lanes = self._packed_lanes(res)
        packed = np.zeros((0, 0), dtype=np.uint64)
        s0 = t0 = 0
        synced = False
        if lanes:
            rows, cols = view.occupied.shape
            need = self._needed_box(poses, self._reach(scan, res), view)
            m = int(math.ceil(p.margin / res)) + int(p.coarse_search_xy) + 1
            box = (max(0, need[0] - m), min(rows, need[1] + m),
                   max(0, need[2] - m), min(cols, need[3] + m))
            if box[1] - box[0] >= 2 and box[3] - box[2] >= 2:
                t = time.perf_counter()
                self._cache.field(view, box, (float(g.x0), float(g.y0), res), self._cut(res),
                                  True, True, lanes)
                self.stage_s["field"] += time.perf_counter() - t
                packed, (s0, _, t0, _) = self._cache.packed, self._cache.block
                synced = True
        t = time.perf_counter()
        work = np.ascontiguousarray(poses, dtype=np.float64)
        parallel = self._parallel("search", poses.shape[0])
        kernel = coarse_search_parallel if parallel else coarse_search
        tk = time.perf_counter()
        kernel(work, np.ascontiguousarray(scan.points, dtype=np.float64), as_bytes(view.occupied),
               packed, s0, t0, float(g.x0), float(g.y0), res, self._yaw_offsets,
               int(p.coarse_search_xy), self._rank, int(p.coarse_min_gain))
        t1 = time.perf_counter()
        self.paths["search"].record(parallel, t1 - tk, poses.shape[0])
        if work is not poses:
            poses[:] = work
        self.stage_s["search"] += time.perf_counter() - t
        return synced

    def _parallel(self, kernel: str, n: int) -> bool:
        """Whether ``kernel`` ('search' or 'refine') runs on all numba threads for ``n`` poses:
        from ``parallel_min_particles`` on, and with ``parallel_auto`` only while that has been
        the faster path (:class:`PathChooser`)."""
        p = self.settings
        if n < p.parallel_min_particles or numba.get_num_threads() < 2:
            return False
        return self.paths[kernel].pick() if getattr(p, "parallel_auto", False) else True

    def _update_field(self, poses: np.ndarray, scan: Scan, view: MapView,
                      synced: bool = False) -> None:
        """Bring the field up to date for ``poses`` (``synced``: the cache was refreshed against
        ``view`` in this match already)."""
        g = view.geometry
        res = float(g.resolution)
        rows, cols = view.occupied.shape
        need = self._needed_box(poses, self._reach(scan, res), view)
        key = (float(g.x0), float(g.y0), res)
        r0, r1, c0, c1 = self._box
        fresh = (self._key == key and self._age < self.settings.refresh_every
                 and need[0] >= r0 and need[1] <= r1 and need[2] >= c0 and need[3] <= c1)
        self._age += 1
        if fresh:
            return
        m = int(math.ceil(self.settings.margin / res))
        r0, r1 = max(0, need[0] - m), min(rows, need[1] + m)
        c0, c1 = max(0, need[2] - m), min(cols, need[3] + m)
        if r1 - r0 < 2 or c1 - c0 < 2:
            r0, r1, c0, c1 = 0, 0, 0, 0
            field = np.zeros((0, 0), dtype=np.float32)
            known = np.zeros((0, 0), dtype=np.uint8)
        else:
            field = self._cache.field(view, (r0, r1, c0, c1), key, self._cut(res),
                                      getattr(self.settings, "incremental_field", False),
                                      not synced, self._packed_lanes(res))
            if view.known is not None:
                # a view of the live cells is valid for this match; a field kept for later
                # matches keeps the cells it was computed with
                known = view.known[r0:r1, c0:c1]
                if self.settings.refresh_every > 1:
                    known = known.copy()
            else:
                known = np.ones(field.shape, dtype=np.uint8)
        self._field, self._known = field, known
        self._box, self._key, self._age = (r0, r1, c0, c1), key, 1

    def match(self, poses: np.ndarray, scan: Scan, view: MapView,
              log_weights: np.ndarray | None = None) -> np.ndarray | None:
        """Match ``scan`` (vehicle-frame endpoints) against ``view`` from each of the ``(N, 3)``
        ``poses``: refine them in place (with ``refine``; the whole-cell search, if any, moves
        them first) and return their ``(N,)`` scores at the final poses. ``None`` when there is
        nothing to match (an empty map, scan or pose set, or no field around the poses).
        ``log_weights`` picks the most likely pose, around which the map gives the endpoints'
        normals (``residual: surface`` with map normals); ``None``: the first pose."""
        self._last = None
        if view.empty or scan.points.shape[0] == 0 or poses.shape[0] == 0:
            return None
        p = self.settings
        synced = False
        ratio = float(getattr(p, "degenerate_ratio", 0.0))
        min_info = (float(getattr(p, "degenerate_min_endpoints", 0.0))
                    / float(view.geometry.resolution) ** 2)
        # the predictions, to which a pose returns along a direction the scan leaves open
        anchors = poses.copy() if (ratio > 0.0 or min_info > 0.0) and p.refine else poses
        if self._yaw_offsets is not None and p.refine:
            # moves only: the score comes from the field at the refined pose
            synced = self._coarse_search(poses, scan, view)
        t = time.perf_counter()
        self._update_field(poses, scan, view, synced)
        t1 = time.perf_counter()
        self.stage_s["field"] += t1 - t
        if self._field.size == 0:
            return None
        g = view.geometry
        res = float(g.resolution)
        r0, _, c0, _ = self._box
        ox = g.x0 + (c0 + 0.5) * res
        oy = g.y0 + (r0 + 0.5) * res
        n = poses.shape[0]
        if self._scores.shape[0] < n:
            self._scores = np.zeros(n, dtype=np.float64)
        scores = self._scores[:n]
        work = poses if p.refine else poses.copy()
        parallel = self._parallel("refine", n)
        kernel = refine if parallel else refine_serial
        iterations = int(p.iterations) if p.refine else 0
        s = self._sigma_cells(res)
        points = np.ascontiguousarray(scan.points, dtype=np.float64)
        if self._use.shape[0] < points.shape[0]:
            self._use = np.zeros(points.shape[0], dtype=np.uint8)
        use = self._use[: points.shape[0]]
        if self._normals.shape[0] < points.shape[0]:
            self._normals = np.zeros((points.shape[0], 2), dtype=np.float64)
        normals = self._normals[: points.shape[0]]
        if p.residual == "surface" and p.normal_source != "map":
            scan_normals(points, p.normal_radius, p.normal_min_points, p.normal_max_flatness, normals)
        else:
            normals[:] = 0.0
        if p.residual == "surface" and p.normal_source != "scan":
            # the map around the most likely pose (the poses are cells apart at most)
            ref = poses[int(np.argmax(log_weights))] if log_weights is not None else poses[0]
            map_normals(points, ref, self._field, float(ox), float(oy), 1.0 / res,
                        self._cut(res), p.normal_radius / res, p.normal_min_points,
                        p.normal_max_flatness, normals)
        own = p.endpoints == "own"
        if not own:
            common_known(poses, points, self._known, float(ox), float(oy), 1.0 / res, use)
        self._last = (points, normals, use, own, float(ox), float(oy), 1.0 / res, 0.5 / (s * s),
                      self._cut(res))
        tk = time.perf_counter()
        kernel(work, anchors, points, normals, use, self._known, own, self._field,
               float(ox), float(oy), 1.0 / res, 0.5 / (s * s), self._cut(res), 1.0 / p.prior_xy ** 2,
               1.0 / math.radians(p.prior_yaw_deg) ** 2, iterations, p.max_step * res,
               math.radians(p.max_step_yaw_deg), ratio, min_info, scores)
        self.paths["refine"].record(parallel, time.perf_counter() - tk, n)
        self.stage_s["refine"] += time.perf_counter() - t1
        return scores.copy()

    def information(self, pose: np.ndarray) -> tuple[float, float, float] | None:
        """``(ratio, vx, vy)`` of the last :meth:`match`'s endpoints at ``pose`` (one of its
        final poses): the translation information's weak over strong eigenvalue with the yaw
        free, and the weak direction (:func:`.information_kernels.match_information`, what the
        ``degenerate_ratio`` test reads). ``None`` before a match or without information. Valid
        until the next match."""
        if self._last is None:
            return None
        points, normals, use, own, ox, oy, inv_res, inv_two_sigma2, cut = self._last
        ratio, vx, vy = match_information(np.ascontiguousarray(pose, dtype=np.float64), points,
                                          normals, use, self._known, own, self._field, ox, oy,
                                          inv_res, inv_two_sigma2, cut)
        return None if ratio < 0.0 else (float(ratio), float(vx), float(vy))


@dataclass
class StartsMatch:
    """The result of :func:`match_from_starts`."""

    pose: np.ndarray  # (3,) the best-scoring final pose
    score: float  # its score: the query's endpoints on occupied cells, counted smoothly
    poses: np.ndarray  # (S, 3) the final pose from every start
    scores: np.ndarray  # (S,) and its score (0 where nothing could be matched)


def match_from_starts(matcher: FieldMatcher, view: MapView, scan: Scan, guess: np.ndarray,
                      starts: np.ndarray) -> StartsMatch:
    """Match ``scan`` against ``view`` from ``guess`` composed with each of the ``(S, 3)``
    ``starts`` offsets (in the guess's frame) and keep the best-scoring result: a search wider
    than the matcher's capture range, as a loop closure needs against an older submap. The
    first of equal best scores wins."""
    poses = compose_poses(np.repeat(np.asarray(guess, dtype=np.float64)[None, :], starts.shape[0],
                                    axis=0), starts)
    got = matcher.match(poses, scan, view)
    scores = got if got is not None else np.zeros(poses.shape[0])
    b = int(np.argmax(scores))
    return StartsMatch(pose=poses[b].copy(), score=float(scores[b]), poses=poses, scores=scores)
