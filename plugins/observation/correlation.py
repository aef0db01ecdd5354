"""Laser-correlation observation model (and the ``none`` model for dead reckoning).

``p(z | x, m) ∝ exp(corr(x, z, m) / temperature)`` where ``corr`` is the number of scan endpoints
that fall on occupied cells, maximised over a window of cell offsets (and optionally yaw offsets)
around each particle's pose. The best offset refines the particle's pose (x, y by whole cells,
yaw by the yaw step); ties go to the offset nearest zero (see ``kernels.candidate_ranks``).

Refinement. Whole-cell moves at every scan (100 Hz on KAIST) are biased: along a wall the score
is flat except for the few points at the edge of the mapped part, which favour the offsets that
pull the particle back onto the mapped part (and the map, built from the refined pose, follows).
A particle therefore moves only when its best offset beats its own pose by ``refine_min_gain``
hits; every particle is weighted by the best score of its window (a smoothed likelihood). The
default gain of 40 suits 0.1 m cells and a KAIST scan of up to 286 points: a whole-cell move is
then a 0.1 m jump, more than navigation-grade sensors drift in a minute, so only a clear gain
justifies it; a gain of a few hits moves particles on noise and lets the map drift with them.

Temperature. The score is a count of endpoints (a KAIST scan has up to 286), so ``exp(score)``
(temperature 1, the course's choice) makes one particle take all the weight whenever it hits a
single wall cell more than the others. On city scans of ~260 points, the best scores of 100
particles spread over ±0.3 m / 0.6 deg have a standard deviation of about 20 hits; the default
temperature 5 turns that into a log-weight spread of about 4: the good particles dominate, but
several survive each resampling.

Per-particle maps (a mapper with ``per_particle``, e.g. ``rbpf``): :meth:`update_per_particle`
scores each particle against a crop of its own map around its scan (the scan's endpoints under
the particle's pose, widened by the search window and by the arc the yaw search sweeps), so the
cost does not grow with the map. This is the scan-matched proposal of a Rao-Blackwellized
filter: each particle moves to its best offset in its own map (with ``refine_min_gain`` small),
and is weighted by the best score around that match.

Sub-cell refinement (``subcell``). A whole-cell search moves a pose by whole cells and whole yaw
steps; the remainder (up to half a cell, half a step) is left in the pose, the map is extended
from it, and the next scan is matched against that map: on a long run the heading error adds up
and the map bends. With ``subcell``, each pose is then refined from its best offset by a few
Gauss-Newton steps on the likelihood field of its own map, and the particle is weighted by the
field score at the refined pose (its endpoints on occupied cells, counted smoothly) in place of
the whole-cell hit count. A view that carries its mapper's own field (``view.fields(cut)``, as
the ``rbpf`` mapper's do: built once per copy-on-write tile and shared by the particles holding
the tile, :mod:`pfslam.plugins.mapping.rbpf_field`) is refined on that; any other view on the
clipped distance transform of its crop (:class:`.scanmatch.FieldMatcher`, recomputed per crop).
A view that names its mapper (``view.maps``, as the ``rbpf`` mapper's do) has all particles
matched in one kernel call on the mapper's tiles (:mod:`.tilematch`), with the result of the
loop over ``view_of``.

Match information (:meth:`last_match_information`, the run's health record). At the best
particle's best candidate, the endpoints that fall on occupied cells (those the map explains)
make a least-squares normal matrix: an endpoint with a surface normal (from its neighbours in the
scan, :func:`.field_kernels.scan_normals`) pins the position across its surface, one without (a
corner, clutter) pins both directions, and a sparse far one whose neighbours are too far apart to
show a surface counts nothing (:func:`.information_kernels.hit_information`). With the yaw
eliminated, the translation block's smaller over larger eigenvalue is the information ratio and
its minor eigenvector the direction the scan pins least: in a straight corridor the ratio is ~0
with the weak direction along the walls, in a room or among clutter it is of the order of 1. It
is the geometry of the likelihood-field model's ``degenerate_ratio`` test, for a model that has
no field; the whole-cell score itself cannot give it (its drops over one-cell offsets are not
quadratic, and no offset lies along a wall that is not axis-aligned). The cost is the scan's
normals and one pass over its endpoints, once per scan.

The view's bitmap is read as bytes of 0 or 1 (``MapView``'s contract); bool bitmaps are viewed
as bytes and other dtypes converted (``!= 0``) per call.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numba
import numpy as np
from pydantic import Field, model_validator

from pfslam.components import Component, Params as _Params
from pfslam.types import MapView, Scan

from pfslam.plugins.observation.field_kernels import scan_normals
from pfslam.plugins.observation.information_kernels import hit_information, scan_support
from pfslam.plugins.observation.kernels import (
    apply_best,
    buffer_width,
    candidate_ranks,
    correlate,
    correlate_serial,
)
from pfslam.plugins.observation.tilematch import match_particles, particle_boxes


#: the scan normals of the match information: neighbours within this many metres, at least
#: this many of them, spread across the surface at most this fraction of that along it (the
#: likelihood-field model's defaults for its surface residual)
INFO_NORMALS = (1.0, 3, 0.3)


def _occupied_bytes(view: MapView) -> np.ndarray:
    """The view's bitmap as bytes of 0 or 1 (a bool bitmap viewed, another dtype converted)."""
    occ = view.occupied
    if occ.dtype == np.bool_:
        return occ.view(np.uint8)
    if occ.dtype != np.uint8:
        return (occ != 0).astype(np.uint8)
    return occ


def check_yaw_steps(half_range_deg: float, steps: int, range_key: str, steps_key: str) -> None:
    """A yaw search needs an odd number (>= 3) of candidates, so that zero is one of them."""
    if half_range_deg > 0.0 and (steps < 3 or steps % 2 == 0):
        raise ValueError(f"{steps_key} must be odd and >= 3 when {range_key} > 0 (got {steps})")


class CorrelationObservation(Component):
    """Scan-to-map correlation over a window of cell (and yaw) offsets; refines each pose."""

    name: ClassVar[str] = "correlation"
    summary: ClassVar[str] = "laser correlation over a window of x/y(/yaw) offsets; refines poses"
    weights_particles: ClassVar[bool] = True

    class Params(_Params):
        search_xy: int = Field(
            4, ge=0, le=32,
            description="half-width of the x/y search window in map cells (4 -> 9x9 offsets)",
        )
        search_yaw_deg: float = Field(
            0.0, ge=0.0, le=45.0,
            description="half-range of the yaw search in degrees; 0 searches x/y only",
        )
        yaw_steps: int = Field(
            5, ge=1, le=101,
            description="number of yaw candidates in [-search_yaw_deg, +search_yaw_deg] (odd, so "
                        "that zero is one); ignored when search_yaw_deg is 0",
        )
        temperature: float = Field(
            5.0, gt=0.0,
            description="log_weight += best_score / temperature, the score being a count of "
                        "endpoints on occupied cells: a particle 5 hits better gets e x the weight",
        )
        refine: bool = Field(
            True, description="move each particle by its best offset (else only weight it, by "
                              "the best score of the window)",
        )
        refine_min_gain: int = Field(
            40, ge=1,
            description="move a particle only if its best offset scores at least this many hits "
                        "more than its pose: along a wall the score is flat but for the points at "
                        "the map's edge, which otherwise drag particles back a cell per scan",
        )
        subcell: bool = Field(
            False,
            description="after the whole-cell search, refine each pose by Gauss-Newton steps on "
                        "the likelihood field of the map (or of the particle's own crop) and "
                        "weight it by the field score at the refined pose; needs refine",
        )
        subcell_sigma: float = Field(
            0.1, gt=0.0, description="subcell: spread of the field around occupied cells, metres",
        )
        subcell_iterations: int = Field(
            10, ge=1, le=50, description="subcell: Gauss-Newton steps per pose and scan",
        )
        subcell_prior_xy: float = Field(
            0.1, gt=0.0,
            description="subcell: damping toward the whole-cell pose, metres (as the "
                        "likelihood-field model's prior_xy)",
        )
        subcell_prior_yaw_deg: float = Field(
            1.0, gt=0.0, description="subcell: damping toward the whole-cell yaw, degrees",
        )
        subcell_known: bool = Field(
            True,
            description="subcell on a mapper's own fields (rbpf): refine and score on the endpoints "
                        "that fall on observed cells only; an endpoint beyond the mapped end of a "
                        "wall would pull the pose back toward the mapped part at every scan",
        )
        subcell_max_range: float | None = Field(
            None, gt=0.0,
            description="subcell: refine on the endpoints within this many metres only (None: "
                        "all); the field's crop, whose distance transform is the refinement's "
                        "cost, shrinks with the square of the range",
        )
        parallel_min_particles: int = Field(
            256, ge=1,
            description="score on all numba threads from this many particles on, below it on one "
                        "(same result; at 100 particles one thread takes ~0.4 ms, and a parallel "
                        "region can stall ~10 ms when other processes keep the cores busy)",
        )

        @model_validator(mode="after")
        def _odd_yaw_steps(self):
            check_yaw_steps(self.search_yaw_deg, self.yaw_steps, "search_yaw_deg", "yaw_steps")
            if self.subcell and not self.refine:
                raise ValueError("subcell needs refine (it refines the moved pose)")
            return self

    def __init__(self, params: Params, *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        p = self.params
        if p.search_yaw_deg > 0.0:
            half = math.radians(p.search_yaw_deg)
            offs = np.linspace(-half, half, p.yaw_steps)
            offs[(p.yaw_steps - 1) // 2] = 0.0
        else:
            offs = np.zeros(1)
        self.yaw_offsets = np.ascontiguousarray(offs, dtype=np.float64)
        self.search = int(p.search_xy)
        n = 2 * self.search + 1
        self.width = buffer_width(self.search)
        self.rank = candidate_ranks(len(self.yaw_offsets), self.search)
        self.inv_temperature = 1.0 / float(p.temperature)
        # work buffers, one row per chunk of particles (chunks run in parallel), grown (never
        # shrunk) when more chunks or more points are needed
        self.chunks_per_thread = 4
        self._acc = np.zeros((0, n, self.width), dtype=np.int32)
        self._base = np.zeros((0, 0), dtype=np.int64)
        self._best = np.zeros((0, 5), dtype=np.int32)
        self._crop = np.zeros(0, dtype=np.uint8)  # the tiled path's crop of one particle's map
        # the match information's work buffers: the scan's normals and neighbour counts
        self._normals = np.zeros((0, 2), dtype=np.float64)
        self._support = np.zeros(0, dtype=np.int64)
        self._quality: float | None = None
        self._information: tuple[float, float, float] | None = None
        # refinements on rbpf's tiles that read a tile without a field and started again with
        # every field of the crop built (a diagnostic: the result is the same either way)
        self.field_rebuilds = 0
        self.matcher = None
        if p.subcell:
            # imported here: scanmatch builds on this module (its whole-cell search)
            from pfslam.plugins.observation.scanmatch import FieldMatcher, FieldMatchSettings

            # one field per match (refresh_every 1, no margin): every call may bring another
            # particle's crop, so nothing is cached between calls
            self.matcher = FieldMatcher(FieldMatchSettings(
                sigma=p.subcell_sigma, iterations=p.subcell_iterations,
                prior_xy=p.subcell_prior_xy, prior_yaw_deg=p.subcell_prior_yaw_deg,
                endpoints="own", refresh_every=1, margin=0.0, incremental_field=False,
                parallel_min_particles=p.parallel_min_particles), rng=rng)

    def _parallel(self, n_particles: int) -> bool:
        return n_particles >= self.params.parallel_min_particles and numba.get_num_threads() > 1

    def _buffers(self, n_particles: int, n_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        chunks = 1
        if self._parallel(n_particles):
            chunks = max(1, min(n_particles, self.chunks_per_thread * numba.get_num_threads()))
        if self._acc.shape[0] < chunks:
            self._acc = np.zeros((chunks, 2 * self.search + 1, self.width), dtype=np.int32)
        if self._base.shape[0] < chunks or self._base.shape[1] < n_points:
            self._base = np.zeros((max(chunks, self._base.shape[0]),
                                   max(n_points, self._base.shape[1])), dtype=np.int64)
        if self._best.shape[0] < n_particles:
            self._best = np.zeros((n_particles, 5), dtype=np.int32)
        return self._acc[:chunks], self._base[:chunks], self._best[:n_particles]

    def score(self, poses: np.ndarray, scan: Scan, view: MapView) -> np.ndarray:
        """``(N, 5)`` int32 ``(best score, yaw index, dy, dx, score at the pose itself)`` per
        particle, without side effects.

        The returned array is a work buffer: valid until the next call.
        """
        acc, base, best = self._buffers(poses.shape[0], scan.points.shape[0])
        occ = _occupied_bytes(view)
        g = view.geometry
        kernel = correlate if self._parallel(poses.shape[0]) else correlate_serial
        kernel(np.ascontiguousarray(poses, dtype=np.float64),
               np.ascontiguousarray(scan.points, dtype=np.float64),
               np.ascontiguousarray(occ), float(g.x0), float(g.y0), float(g.resolution),
               self.yaw_offsets, self.search, self.rank, acc, base, best)
        return best

    def update(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan, view: MapView) -> None:
        self._quality = self._information = None
        if view.empty or scan.points.shape[0] == 0 or poses.shape[0] == 0:
            return
        best = self.score(poses, scan, view)
        # the best window's hits: the endpoints on occupied cells at the best particle's best offset
        i = int(np.argmax(best[:, 0]))
        self._quality = float(best[i, 0]) / scan.points.shape[0]
        self._information = self._match_information(poses[i], best[i], scan, view)
        self._apply(poses, log_weights, best, self._subcell_scan(scan), view)

    def _match_information(self, pose: np.ndarray, row: np.ndarray, scan: Scan,
                           view: MapView) -> tuple[float, float, float] | None:
        """:meth:`last_match_information` at ``pose`` moved by its search result ``row`` (the
        best candidate): the normal matrix of the endpoints on occupied cells there (module
        docstring)."""
        g = view.geometry
        res = float(g.resolution)
        centre = np.array([pose[0] + int(row[3]) * res, pose[1] + int(row[2]) * res,
                           pose[2] + self.yaw_offsets[int(row[1])]])
        points = np.ascontiguousarray(scan.points, dtype=np.float64)
        k = points.shape[0]
        if self._normals.shape[0] < k:
            self._normals = np.zeros((k, 2), dtype=np.float64)
            self._support = np.zeros(k, dtype=np.int64)
        normals, support = self._normals[:k], self._support[:k]
        radius, min_points, flatness = INFO_NORMALS
        scan_normals(points, radius, min_points, flatness, normals)
        scan_support(points, radius, support)
        ratio, vx, vy, _ = hit_information(centre, points, normals, support, min_points,
                                           np.ascontiguousarray(_occupied_bytes(view)),
                                           float(g.x0), float(g.y0), res)
        return None if ratio < 0.0 else (float(ratio), float(vx), float(vy))

    def _subcell_scan(self, scan: Scan) -> Scan:
        """The scan the sub-cell refinement matches: its endpoints within ``subcell_max_range``."""
        r = self.params.subcell_max_range
        if self.matcher is None or r is None:
            return scan
        keep = np.sum(scan.points * scan.points, axis=1) <= r * r
        return Scan(t=scan.t, points=np.ascontiguousarray(scan.points[keep]), origin=scan.origin,
                    free=scan.free)

    def _apply(self, poses: np.ndarray, log_weights: np.ndarray, best: np.ndarray, scan: Scan,
               view: MapView) -> None:
        """Move the poses by their best offsets and weight them: by the best hit count, or with
        ``subcell`` by the field score after the Gauss-Newton refinement (the hit count where
        there is no field to refine on)."""
        res = float(view.geometry.resolution)
        p = self.params
        if self.matcher is None:
            apply_best(poses, log_weights, best, self.yaw_offsets, res, self.inv_temperature,
                       bool(p.refine), int(p.refine_min_gain))
            return
        cell = np.zeros(poses.shape[0])
        apply_best(poses, cell, best, self.yaw_offsets, res, self.inv_temperature, True,
                   int(p.refine_min_gain))
        scores = self.matcher.match(poses, scan, view)
        log_weights += cell if scores is None else scores * self.inv_temperature

    def last_match_quality(self) -> float | None:
        return self._quality

    def last_match_information(self) -> tuple[float, float, float] | None:
        return self._information

    def update_per_particle(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan,
                            view_of) -> None:
        """:meth:`update` with particle ``i`` scored against ``view_of(i, box)``, a crop of its
        own map that holds every candidate cell of its scan. A particle whose map is empty is
        left alone."""
        self._quality = self._information = None
        n_pts = scan.points.shape[0]
        if n_pts == 0 or poses.shape[0] == 0:
            return
        pts = np.ascontiguousarray(scan.points, dtype=np.float64)
        fine = self._subcell_scan(scan)
        fine_pts = np.ascontiguousarray(fine.points, dtype=np.float64)
        # a one-cell crop tells the maps' resolution (and whether they hold anything yet)
        probe = view_of(0, (float(poses[0, 0]), float(poses[0, 1])) * 2)
        if probe.empty:
            return
        res = float(probe.geometry.resolution)
        # every particle's crop: its endpoints under each yaw candidate, widened by the x/y
        # search (plus the 8-byte word the kernel reads at once and a cell of rounding)
        m = (self.search + 9) * res + res
        maps = getattr(probe, "maps", None)
        if maps is not None:
            before = poses.copy()  # the search's offsets are from these poses
            i, row, box = self._match_on_tiles(maps, poses, log_weights, pts, fine_pts, m, res)
            self._quality = int(row[0]) / n_pts
            self._information = self._match_information(before[i], row, scan, view_of(i, box))
            return
        yaw = poses[:, 2:3] + self.yaw_offsets[None, :]
        c, s = np.cos(yaw)[:, :, None], np.sin(yaw)[:, :, None]
        wx = c * pts[:, 0] - s * pts[:, 1]
        wy = s * pts[:, 0] + c * pts[:, 1]
        boxes = np.stack([wx.min(axis=(1, 2)) - m, wy.min(axis=(1, 2)) - m,
                          wx.max(axis=(1, 2)) + m, wy.max(axis=(1, 2)) + m], axis=1)
        boxes += np.concatenate([poses[:, :2], poses[:, :2]], axis=1)
        hits = -1
        top = None  # (pose before the update, search result, view) of the best-scoring particle
        for i in range(poses.shape[0]):
            view = view_of(i, tuple(boxes[i].tolist()))
            if view.empty:
                continue
            best = self.score(poses[i:i + 1], scan, view)
            if int(best[0, 0]) > hits:
                hits = int(best[0, 0])
                top = (poses[i].copy(), best[0].copy(), view)
            fields = getattr(view, "fields", None) if self.matcher is not None else None
            if fields is None:
                self._apply(poses[i:i + 1], log_weights[i:i + 1], best, fine, view)
            else:
                self._apply_tiled(poses, log_weights, i, best, fine_pts, res, fields)
        if top is not None:
            self._quality = hits / n_pts
            self._information = self._match_information(*top[:2], scan, top[2])

    def _match_on_tiles(self, maps, poses: np.ndarray, log_weights: np.ndarray, pts: np.ndarray,
                        fine_pts: np.ndarray, margin: float,
                        res: float) -> tuple[int, np.ndarray, tuple[float, float, float, float]]:
        """The loop of :meth:`update_per_particle` in one kernel call
        (:func:`.tilematch.match_particles`) on the ``rbpf`` mapper's tiles (``maps``), each
        particle's crop the box of its endpoints widened by ``margin`` metres
        (:func:`.tilematch.particle_boxes`, the cells ``view_of`` takes for that box); returns
        the particle with the best whole-cell hit count, its search result (a copy) and the world
        box of its crop (cell centres: ``view_of`` takes the same cells for it)."""
        p = self.params
        n = poses.shape[0]
        t = maps.tile
        org_r, org_c = maps.tr0 * t, maps.tc0 * t
        s = maps.shift
        cells = np.zeros((n, 4), dtype=np.int64)
        rects = np.zeros((n, 4), dtype=np.int64)
        size = particle_boxes(poses, pts, self.yaw_offsets, margin, res, org_r, org_c, s, cells,
                              rects)
        if self._crop.shape[0] < size:
            self._crop = np.zeros(max(size, 2 * self._crop.shape[0]), dtype=np.uint8)
        acc, base, best = self._buffers(n, pts.shape[0])
        m = self.matcher.settings if self.matcher is not None else None
        sigma = float(m.sigma) / res if m is not None else 1.0
        if m is not None:
            fs, halo, lut = maps.reserve_fields(3.0 * sigma, np.arange(n), rects)
        else:
            fs, halo, lut = maps.field_state(), 1, np.zeros(256, dtype=np.float32)
        rebuilds = np.zeros(1, dtype=np.int64)
        match_particles(
            poses, log_weights, pts, fine_pts, maps.tables, maps.occ, s, org_r, org_c, res,
            cells, self._crop, self.yaw_offsets, self.search, self.rank, acc[:1], base[:1],
            best, self.inv_temperature, bool(p.refine), int(p.refine_min_gain), m is not None,
            rects, fs, bool(p.subcell_known), halo, lut, 0.5 / (sigma * sigma), 3.0 * sigma,
            1.0 / float(m.prior_xy) ** 2 if m else 1.0,
            1.0 / math.radians(m.prior_yaw_deg) ** 2 if m else 1.0,
            int(m.iterations) if m else 0, float(m.max_step) * res if m else 0.0,
            math.radians(m.max_step_yaw_deg) if m else 0.0, rebuilds)
        self.field_rebuilds += int(rebuilds[0])
        i = int(np.argmax(best[:n, 0]))
        r0, c0, h, w = (int(v) for v in cells[i])
        box = ((c0 + org_c + 0.5) * res, (r0 + org_r + 0.5) * res,
               (c0 + org_c + w - 0.5) * res, (r0 + org_r + h - 0.5) * res)
        return i, best[i].copy(), box

    def _apply_tiled(self, poses: np.ndarray, log_weights: np.ndarray, i: int, best: np.ndarray,
                     points: np.ndarray, res: float, fields) -> None:
        """:meth:`_apply` for particle ``i`` on the mapper's own likelihood field of its map
        (``fields(cut)``, built per map tile and shared between the particles that hold the
        tile) instead of a distance transform of its crop."""
        p, m = self.params, self.matcher.settings
        cell = np.zeros(1)
        apply_best(poses[i:i + 1], cell, best, self.yaw_offsets, res, self.inv_temperature, True,
                   int(p.refine_min_gain))
        sigma = float(m.sigma) / res
        score = fields(3.0 * sigma).refine(
            poses[i], points, sigma_cells=sigma, iterations=int(m.iterations),
            prior_xy=float(m.prior_xy), prior_yaw=math.radians(m.prior_yaw_deg),
            max_step_xy=float(m.max_step) * res, max_step_yaw=math.radians(m.max_step_yaw_deg),
            known_only=bool(p.subcell_known))
        log_weights[i] += score * self.inv_temperature


class NoObservation(Component):
    """No weighting and no refinement: dead reckoning through the same filter loop."""

    name: ClassVar[str] = "none"
    summary: ClassVar[str] = "no-op observation model (dead reckoning: no weighting, no refinement)"
    # tells the runner that calling update() is pointless (it may skip it and count no update)
    weights_particles: ClassVar[bool] = False

    class Params(_Params):
        pass

    def update(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan, view: MapView) -> None:
        return None
