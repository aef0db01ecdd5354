"""Loop closure on the filter's trajectory: keyframes, scan-to-submap matching, a pose graph.

The particle filter builds one map from its own pose, so an error it picks up where the scan
cannot fix the pose (along a featureless street or corridor) stays in the trajectory: when the
vehicle comes back, the filter matches against a map that already holds both the old and the new
version of the place. This module corrects the trajectory afterwards, as graph SLAM back ends do
(Grisetti et al. 2010; Hess et al., "Real-time loop closure in 2D LIDAR SLAM", 2016):

1. *Keyframes* every ``keyframe_distance`` metres (or ``keyframe_yaw_deg`` of turning) of the
   filter's trajectory; consecutive keyframes are joined by *odometry edges* carrying the
   filter's relative pose, whose uncertainty grows with the distance between them. Its position
   part is shaped by what the two keyframes' scans constrain (``anisotropy_floor``): loose along
   a street or corridor, where the filter picks up its error, tight across it; its yaw part is
   small, as the map holds the filter's heading (a loop's misfit then moves the poses instead of
   turning the whole trajectory about its start).
2. *Loop candidates*: for each keyframe ``j``, the keyframe ``i`` nearest to it (in the filter's
   estimate) among those at least ``min_loop_path`` metres of driving earlier, if within
   ``candidate_radius``.
3. *Matching*: the scans within ``submap_distance`` metres of driving around ``i`` are mapped
   (a fresh instance of the run's mapper) at the filter's poses, which are locally consistent;
   the scans within ``query_distance`` around ``j`` are merged into one point set in ``j``'s
   frame; that set is matched to the submap from a grid of starting poses covering
   ``search_xy`` / ``search_yaw_deg`` around the filter's relative pose (whole-cell correlation,
   then Gauss-Newton on the likelihood field). The match is kept only if it explains at least
   ``min_overlap`` of the points and every start that scores within ``ambiguity_margin`` of the
   best converged to the same pose (within ``ambiguity_xy`` / ``ambiguity_yaw_deg``): along a
   corridor the starts end at different places with the same score, and that loop is dropped.
4. *Optimisation*: Gauss-Newton on the graph (:mod:`.graph`), loop edges under a Cauchy kernel;
   loop edges whose error stays above ``outlier_chi2`` are removed and the graph solved again.
5. Every pose of the trajectory moves with its two neighbouring keyframes (their corrections
   blended by the distance driven), and the map is rebuilt from the corrected poses.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, model_validator

from pfslam.components import Component, Mapper, Params as _Params
from pfslam.se2 import compose_poses, relative_poses
from pfslam.types import MapView, Scan

from pfslam.plugins.loopclosure.graph import Edges, chi2, optimize
from pfslam.plugins.observation.scanmatch import (FieldMatcher, FieldMatchSettings, match_from_starts,
                                                  surface_normals)

_HALF = 3  # whole cells searched around each start of a loop match
_YAW_HALF_DEG = 1.5  # and degrees (7 yaw steps)


def path_distance(poses: np.ndarray) -> np.ndarray:
    """``(N,)`` metres driven from the first pose to each."""
    d = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    return np.concatenate([[0.0], np.cumsum(d)])


def select_keyframes(poses: np.ndarray, distance: float, yaw: float) -> np.ndarray:
    """Indices of the poses that start a keyframe: the first, then each pose ``distance`` metres
    of driving or ``yaw`` radians of turning after the previous keyframe, and the last."""
    s = path_distance(poses)
    yaw_u = np.unwrap(poses[:, 2])
    out = [0]
    for k in range(1, poses.shape[0]):
        a = out[-1]
        if s[k] - s[a] >= distance or abs(yaw_u[k] - yaw_u[a]) >= yaw:
            out.append(k)
    if out[-1] != poses.shape[0] - 1:
        out.append(poses.shape[0] - 1)
    return np.asarray(out, dtype=np.int64)


@dataclass
class LoopReport:
    keyframes: int = 0
    candidates: int = 0
    matched: int = 0
    rejected_overlap: int = 0
    rejected_ambiguous: int = 0
    outliers: int = 0
    chi2_start: float = 0.0
    chi2_end: float = 0.0
    max_correction_m: float = 0.0
    loops: int = 0


def _spread(lo: int, hi: int, most: int) -> np.ndarray:
    """At most ``most`` indices spread evenly over ``lo..hi`` (inclusive)."""
    n = hi - lo + 1
    if n <= most:
        return np.arange(lo, hi + 1)
    return np.unique(np.round(np.linspace(lo, hi, most)).astype(np.int64))


def merged_scan(poses: np.ndarray, scans: Callable[[int], Scan], center: int,
                idx: np.ndarray) -> Scan:
    """The scans ``idx`` merged into one point set in the frame of pose ``center``."""
    ref = poses[center]
    parts = []
    for k in idx:
        sc = scans(int(k)).for_observation()
        if sc.points.shape[0] == 0:
            continue
        rel = relative_poses(ref[None, :], poses[k][None, :])[0]
        c, s = math.cos(rel[2]), math.sin(rel[2])
        p = sc.points
        parts.append(np.stack([rel[0] + c * p[:, 0] - s * p[:, 1],
                               rel[1] + s * p[:, 0] + c * p[:, 1]], axis=1))
    base = scans(int(center))
    pts = np.concatenate(parts) if parts else np.zeros((0, 2))
    return Scan(t=base.t, points=np.ascontiguousarray(pts), origin=base.origin,
                free=np.zeros((0, 2)))


class PoseGraphLoopClosure(Component):
    """Loop closures matched between scans and older submaps, solved as a pose graph."""

    name: ClassVar[str] = "pose-graph"
    summary: ClassVar[str] = ("loop closures (scan-to-submap matches) and a pose graph correct the "
                              "trajectory; the map is rebuilt from it")
    closes: ClassVar[bool] = True

    class Params(_Params):
        keyframe_distance: float = Field(2.0, gt=0.0, description="metres driven between keyframes")
        keyframe_yaw_deg: float = Field(20.0, gt=0.0, description="or degrees turned")
        submap_distance: float = Field(
            10.0, gt=0.0, description="the submap of an older keyframe holds the scans within this "
                                      "many metres of driving before and after it")
        submap_max_scans: int = Field(40, ge=1, description="at most this many of them (evenly spread)")
        query_distance: float = Field(
            2.0, ge=0.0, description="the points matched for a newer keyframe: its scans within this "
                                     "many metres of driving, merged")
        query_max_scans: int = Field(10, ge=1, description="at most this many of them")
        min_loop_path: float = Field(
            60.0, gt=0.0, description="a loop joins keyframes at least this many metres of driving "
                                      "apart (more than twice submap_distance)")
        candidate_radius: float = Field(
            5.0, gt=0.0, description="and at most this far apart in the filter's estimate")
        search_xy: float = Field(
            3.0, gt=0.0, description="the match searches this far (m) around the filter's relative "
                                     "pose: more than the filter's drift around a loop")
        search_yaw_deg: float = Field(3.0, ge=0.0, description="and this many degrees")
        min_overlap: float = Field(
            0.4, gt=0.0, le=1.0, description="fraction of the query's points on the submap's "
                                             "occupied cells (smoothly counted) a match needs")
        ambiguity_margin: float = Field(
            0.1, ge=0.0, lt=1.0, description="starts scoring within this fraction of the best must "
                                             "converge to the best pose, or the loop is dropped")
        ambiguity_xy: float | None = Field(
            None, gt=0.0, description="... within this many metres (None: two cells)")
        ambiguity_yaw_deg: float = Field(1.0, gt=0.0, description="... and degrees")
        odom_sigma_xy: float = Field(
            0.01, gt=0.0, description="std of the filter's relative position between keyframes, "
                                      "per metre driven (m/m)")
        odom_sigma_yaw_deg: float = Field(
            0.005, gt=0.0,
            description="std of its relative yaw per metre driven (deg/m). Small: a loop's misfit "
                        "is then taken up by moving the poses, not by turning the trajectory "
                        "about its start, which keeps the corrected path in the frame it started in")
        odom_floor_xy: float = Field(0.01, gt=0.0, description="smallest position std of an edge (m)")
        odom_floor_yaw_deg: float = Field(0.005, gt=0.0, description="smallest yaw std of an edge (deg)")
        anisotropy_floor: float | None = Field(
            0.05, gt=0.0, le=1.0,
            description="shape the position uncertainty of an edge by what its scans constrain: "
                        "the mean n n^T of their surface normals (trace 1; I/2 where the scan sees "
                        "every direction), mixed with this share of I/2, so that along a street or "
                        "corridor, where the scans hold the position across but not along, a loop's "
                        "misfit goes along it (0.05: at most 4.5x odom_sigma_xy); None: round")
        normal_radius: float = Field(
            1.0, gt=0.0, description="neighbours within this many metres in the scan give a normal")
        loop_sigma_xy: float = Field(0.1, gt=0.0, description="std of a loop match's position (m)")
        loop_sigma_yaw_deg: float = Field(0.5, gt=0.0, description="std of its yaw (deg)")
        outlier_chi2: float = Field(
            16.0, gt=0.0, description="loop edges whose squared Mahalanobis error stays above this "
                                      "after solving are removed and the graph solved again; also "
                                      "the Cauchy kernel's width squared")
        matcher_iterations: int = Field(15, ge=1, le=50, description="Gauss-Newton steps of a match")

        @model_validator(mode="after")
        def _loop_longer_than_submaps(self):
            if self.min_loop_path <= 2.0 * self.submap_distance:
                raise ValueError("min_loop_path must exceed twice submap_distance, or a submap "
                                 "would hold the scans it is matched against")
            return self

    def _matcher(self) -> FieldMatcher:
        """A likelihood-field matcher without damping: a whole-cell search of ``_HALF`` cells and
        ``_YAW_HALF_DEG`` around each start, then Gauss-Newton; scores the smooth hit count."""
        settings = FieldMatchSettings(
            iterations=self.params.matcher_iterations, prior_xy=100.0, prior_yaw_deg=100.0,
            endpoints="own", refresh_every=1, margin=2.0,
            coarse_search_xy=_HALF, coarse_search_yaw_deg=_YAW_HALF_DEG, coarse_yaw_steps=7,
            coarse_min_gain=1)
        return FieldMatcher(settings, rng=self.rng)

    # ------------------------------------------------------------------ matching
    def _starts(self, resolution: float) -> np.ndarray:
        """Start offsets ``(S, 3)`` (x, y, yaw) covering the search: a grid whose spacing is the
        whole-cell search around each start, within a disc of ``search_xy``."""
        p = self.params
        spacing = 2 * _HALF * resolution
        n_xy = int(math.ceil(p.search_xy / spacing))
        offs = np.arange(-n_xy, n_xy + 1) * spacing
        n_yaw = int(math.ceil(p.search_yaw_deg / (2 * _YAW_HALF_DEG)))
        yaws = np.radians(np.arange(-n_yaw, n_yaw + 1) * 2 * _YAW_HALF_DEG)
        g = np.stack(np.meshgrid(offs, offs, yaws, indexing="ij"), axis=-1).reshape(-1, 3)
        return g[np.hypot(g[:, 0], g[:, 1]) <= p.search_xy + spacing / 2]

    def match(self, view: MapView, query: Scan, guess: np.ndarray, matcher: FieldMatcher,
              starts: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """Best pose of ``query`` in ``view`` near ``guess``, its overlap (fraction of the points
        on occupied cells), and whether it is unique (every start that scored within
        ``ambiguity_margin`` of it converged to it)."""
        p = self.params
        m = match_from_starts(matcher, view, query, guess, starts)
        close = m.scores >= m.score * (1.0 - p.ambiguity_margin)
        d = relative_poses(np.repeat(m.pose[None, :], int(close.sum()), axis=0), m.poses[close])
        tol_xy = p.ambiguity_xy if p.ambiguity_xy is not None else 2.0 * view.geometry.resolution
        unique = bool(np.all(np.hypot(d[:, 0], d[:, 1]) <= tol_xy)
                      and np.all(np.abs(d[:, 2]) <= math.radians(p.ambiguity_yaw_deg)))
        return m.pose, m.score / max(1, query.points.shape[0]), unique

    def _odometry_edges(self, kpose: np.ndarray, kdist: np.ndarray,
                        shapes: np.ndarray | None) -> Edges:
        """Consecutive keyframes, at the filter's relative pose. ``shapes``: each keyframe's
        ``(2, 2)`` constraint shape (see ``anisotropy_floor``), or None for round edges."""
        p = self.params
        d = np.maximum(np.diff(kdist), 0.0)
        sig_xy = np.maximum(p.odom_sigma_xy * d, p.odom_floor_xy)
        sig_yaw = np.radians(np.maximum(p.odom_sigma_yaw_deg * d, p.odom_floor_yaw_deg))
        z = relative_poses(kpose[:-1], kpose[1:])
        info = _diag_info(sig_xy, sig_yaw)
        if shapes is not None:
            # both ends' shapes in the frame of the edge's measurement (the newer keyframe's)
            c, s_ = np.cos(z[:, 2]), np.sin(z[:, 2])
            r = np.stack([np.stack([c, -s_], -1), np.stack([s_, c], -1)], -2)  # R_z
            older = np.einsum("eba,ebc,ecd->ead", r, shapes[:-1], r)  # R_z^T A R_z
            a = 0.5 * (older + shapes[1:])
            f = p.anisotropy_floor
            a = (1.0 - f) * a + f * 0.5 * np.eye(2)
            info[:, :2, :2] = 2.0 * a / sig_xy[:, None, None] ** 2
        i = np.arange(len(d))
        return Edges(i, i + 1, z, info, np.zeros(len(d), dtype=bool))

    def _shapes(self, kf: np.ndarray, scans: Callable[[int], Scan]) -> np.ndarray:
        p = self.params
        out = np.empty((len(kf), 2, 2))
        for a, k in enumerate(kf):
            out[a] = constraint_shape(scans(int(k)).points, p.normal_radius)
        return out

    def _candidates(self, kpose: np.ndarray, kdist: np.ndarray) -> list[tuple[int, int]]:
        """``(older, newer)`` keyframe pairs to match: for each keyframe, the nearest one driven
        at least ``min_loop_path`` before it, if within ``candidate_radius``."""
        p = self.params
        pairs = []
        for j in range(len(kpose)):
            older = np.flatnonzero(kdist <= kdist[j] - p.min_loop_path)
            if older.size == 0:
                continue
            dd = np.hypot(kpose[older, 0] - kpose[j, 0], kpose[older, 1] - kpose[j, 1])
            m = int(np.argmin(dd))
            if dd[m] <= p.candidate_radius:
                pairs.append((int(older[m]), j))
        return pairs

    def _window(self, dist: np.ndarray, k: int, reach: float, most: int) -> np.ndarray:
        lo = int(np.searchsorted(dist, dist[k] - reach))
        hi = int(np.searchsorted(dist, dist[k] + reach, side="right")) - 1
        return _spread(lo, max(lo, hi), most)

    # ------------------------------------------------------------------ the whole pass
    def close(self, poses: np.ndarray, scans: Callable[[int], Scan], new_mapper: Callable[[], Mapper],
              progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        p = self.params
        poses = np.asarray(poses, dtype=np.float64)
        rep = LoopReport()
        if poses.shape[0] < 3:
            return poses.copy(), asdict(rep)
        dist = path_distance(poses)
        kf = select_keyframes(poses, p.keyframe_distance, math.radians(p.keyframe_yaw_deg))
        rep.keyframes = len(kf)
        kpose, kdist = poses[kf], dist[kf]
        shapes = self._shapes(kf, scans) if p.anisotropy_floor is not None else None
        odo = self._odometry_edges(kpose, kdist, shapes)
        pairs = self._candidates(kpose, kdist)
        rep.candidates = len(pairs)
        matcher = self._matcher()
        starts: np.ndarray | None = None
        loop_i, loop_j, loop_z = [], [], []
        for done, (ii, jj) in enumerate(pairs):
            ki, kj = int(kf[ii]), int(kf[jj])
            mapper = new_mapper()
            for k in self._window(dist, ki, p.submap_distance, p.submap_max_scans):
                mapper.update(poses[k], scans(int(k)))
            view = mapper.view()
            query = merged_scan(poses, scans, kj,
                                self._window(dist, kj, p.query_distance, p.query_max_scans))
            if not view.empty and query.points.shape[0] > 0:
                if starts is None:
                    starts = self._starts(float(view.geometry.resolution))
                best, overlap, unique = self.match(view, query, poses[kj], matcher, starts)
                if overlap < p.min_overlap:
                    rep.rejected_overlap += 1
                elif not unique:
                    rep.rejected_ambiguous += 1
                else:
                    loop_i.append(ii)
                    loop_j.append(jj)
                    loop_z.append(relative_poses(poses[ki][None, :], best[None, :])[0])
            if progress is not None:
                progress(done + 1, len(pairs))
        rep.matched = len(loop_i)
        if not loop_i:
            return poses.copy(), asdict(rep)
        n = len(loop_i)
        loops = Edges(np.asarray(loop_i), np.asarray(loop_j), np.asarray(loop_z),
                      _diag_info(np.full(n, p.loop_sigma_xy), np.full(n, math.radians(p.loop_sigma_yaw_deg))),
                      np.ones(n, dtype=bool))
        width = math.sqrt(p.outlier_chi2)
        sol = optimize(kpose, Edges.concat([odo, loops]), cauchy=width)
        bad = chi2(sol.poses, loops) > p.outlier_chi2
        rep.outliers = int(bad.sum())
        if bad.any():
            loops = loops.subset(~bad)
            sol = optimize(kpose, Edges.concat([odo, loops]), cauchy=width)
        rep.chi2_start, rep.chi2_end = sol.chi2_start, sol.chi2_end
        rep.loops = len(loops)
        out = correct(poses, dist, kf, kpose, sol.poses)
        rep.max_correction_m = float(np.max(np.hypot(out[:, 0] - poses[:, 0], out[:, 1] - poses[:, 1])))
        return out, asdict(rep)


def constraint_shape(points: np.ndarray, radius: float, min_normals: int = 10) -> np.ndarray:
    """What a scan's endpoints (in beam order) constrain: the mean ``n n^T`` of their surface
    normals, ``(2, 2)`` with trace 1, in the scan's frame; ``I/2`` (every direction alike) with
    fewer than ``min_normals`` normals. Along a corridor it is about ``diag(0, 1)`` (x along)."""
    normals = surface_normals(points, radius, 3, 0.3)
    n = normals[np.any(normals != 0.0, axis=1)]
    if n.shape[0] < min_normals:
        return 0.5 * np.eye(2)
    return (n.T @ n) / n.shape[0]


def _diag_info(sig_xy: np.ndarray, sig_yaw: np.ndarray) -> np.ndarray:
    info = np.zeros((len(sig_xy), 3, 3))
    info[:, 0, 0] = info[:, 1, 1] = 1.0 / np.asarray(sig_xy) ** 2
    info[:, 2, 2] = 1.0 / np.asarray(sig_yaw) ** 2
    return info


def correct(poses: np.ndarray, dist: np.ndarray, kf: np.ndarray, before: np.ndarray,
            after: np.ndarray) -> np.ndarray:
    """Move every pose with the keyframes around it: pose ``k`` between keyframes ``a`` and
    ``a + 1`` keeps its pose relative to each, and the two results are blended by the distance
    driven from ``a`` (linear in x, y; circular in yaw)."""
    n = poses.shape[0]
    seg = np.clip(np.searchsorted(kf, np.arange(n), side="right") - 1, 0, len(kf) - 1)
    nxt = np.minimum(seg + 1, len(kf) - 1)
    from_a = compose_poses(after[seg], relative_poses(before[seg], poses))
    from_b = compose_poses(after[nxt], relative_poses(before[nxt], poses))
    span = dist[kf[nxt]] - dist[kf[seg]]
    w = np.where(span > 0, (dist - dist[kf[seg]]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    out = np.empty_like(poses)
    out[:, :2] = (1 - w)[:, None] * from_a[:, :2] + w[:, None] * from_b[:, :2]
    out[:, 2] = np.arctan2((1 - w) * np.sin(from_a[:, 2]) + w * np.sin(from_b[:, 2]),
                           (1 - w) * np.cos(from_a[:, 2]) + w * np.cos(from_b[:, 2]))
    return out


class NoLoopClosure(Component):
    """The filter's trajectory and map as they are."""

    name: ClassVar[str] = "none"
    summary: ClassVar[str] = "no back end: the filter's trajectory and map as they are"
    closes: ClassVar[bool] = False

    class Params(_Params):
        pass

    def close(self, poses: np.ndarray, scans: Callable[[int], Scan], new_mapper: Callable[[], Mapper],
              progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        return np.array(poses, dtype=np.float64, copy=True), {}
