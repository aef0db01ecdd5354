"""Likelihood-field observation model with sub-cell scan matching (``likelihood-field``).

The map is turned into a distance field: at each cell centre, the Euclidean distance to the
centre of the nearest occupied cell (OpenCV's exact distance transform), interpolated bilinearly
between centres. Each particle's pose is refined by a few reweighted Gauss-Newton steps on the
endpoints' squared distances plus a damping toward its predicted pose (see
:mod:`.field_kernels`), and its log-weight grows by ``sum_k exp(-d_k^2 / (2 sigma^2)) /
temperature`` at the refined pose: the number of endpoints on occupied cells, counted smoothly.

Why: the ``correlation`` model scores whole cells, so it cannot see an error below a cell (0.25 m
on the default grid; 0.5 deg of yaw at 30 m range). That error is not noise but drift, and it
adds up: the map ahead is built from the current pose and the next poses are matched against it.
With the field, a pose moves by a fraction of a cell when the scan's points sit off the walls'
centre lines; yaw is seen through the lever arm of every long beam.

Surface residual (``residual: surface``). An endpoint with a surface normal measures its distance
to the nearest occupied cell along that normal only (point-to-plane): the newest, not yet mapped
part of a wall then does not pull the pose back toward the wall's mapped end, at every scan (see
:mod:`.field_kernels`).

Field cache. The field is computed on a crop of the bitmap that covers every particle's scan with
a margin, and recomputed every ``refresh_every`` updates (the map changes little in a few scans)
or when a particle's scan would leave the crop.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import cv2
import numba
import numpy as np
from pydantic import Field, model_validator

from pfslam.components import Component, Params as _Params
from pfslam.types import MapView, Scan

from pfslam.plugins.observation.correlation import CorrelationObservation, check_yaw_steps
from pfslam.plugins.observation.field_kernels import (common_known, map_normals, refine,
                                                      refine_serial, scan_normals)


class LikelihoodFieldObservation(Component):
    """Sub-cell Gauss-Newton scan matching on a likelihood field; weights by the field score."""

    name: ClassVar[str] = "likelihood-field"
    summary: ClassVar[str] = ("likelihood field of the map; Gauss-Newton refines each pose to a "
                              "fraction of a cell")
    weights_particles: ClassVar[bool] = True

    class Params(_Params):
        sigma: float | None = Field(
            None, gt=0.0,
            description="spread of the field around occupied cells in metres (None: one cell); "
                        "the matcher's capture range is about 2 sigma",
        )
        iterations: int = Field(5, ge=0, le=50, description="Gauss-Newton steps per particle and scan")
        prior_xy: float = Field(
            0.05, gt=0.0,
            description="damping toward the predicted position, metres: a shift of prior_xy costs "
                        "as much as one endpoint one cell off a wall; holds the directions the "
                        "scan cannot see (along a straight wall)",
        )
        prior_yaw_deg: float = Field(
            0.5, gt=0.0, description="damping toward the predicted yaw, degrees (as prior_xy)",
        )
        max_step: float = Field(
            0.5, gt=0.0, le=4.0,
            description="largest position change of one Gauss-Newton step, in cells",
        )
        max_step_yaw_deg: float = Field(
            0.5, gt=0.0, le=10.0, description="largest yaw change of one Gauss-Newton step, degrees",
        )
        temperature: float = Field(
            5.0, gt=0.0,
            description="log_weight += field score / temperature (the score counts endpoints on "
                        "occupied cells, smoothly)",
        )
        refine: bool = Field(True, description="move each particle to its refined pose (else "
                                               "only weight it, at its own pose)")
        endpoints: Literal["common", "own"] = Field(
            "common",
            description="which endpoints count: 'common', those on known cells under every "
                        "particle's pose (no bias at the frontier of the map; for dense scans and "
                        "particles within a metre or so of each other); 'own', those on known "
                        "cells under each particle's pose (particles spread over metres, e.g. "
                        "sparse scans with poor odometry, where few endpoints are common)",
        )
        residual: Literal["point", "surface"] = Field(
            "point",
            description="what an endpoint's residual measures: 'point', its distance to the "
                        "nearest occupied cell; 'surface', that distance along the endpoint's "
                        "surface normal (see normal_source; 'point' where there is none): points "
                        "on the not yet mapped continuation of a wall then pull across the wall, "
                        "not back along it to its mapped end",
        )
        normal_source: Literal["scan", "map", "both"] = Field(
            "both",
            description="'surface': where an endpoint's normal comes from: its neighbours in the "
                        "scan, the occupied cells around its nearest occupied cell in the map, "
                        "or the scan where it gives one and else the map",
        )
        normal_radius: float = Field(
            1.0, gt=0.0,
            description="'surface': neighbours within this many metres give the normal (in the "
                        "scan: consecutive endpoints; in the map: occupied cells)",
        )
        normal_min_points: int = Field(
            3, ge=2, description="'surface': fewest neighbours (the endpoint or cell included) for "
                                 "a normal",
        )
        normal_max_flatness: float = Field(
            0.3, gt=0.0, le=1.0,
            description="'surface': largest spread across the surface over the spread along it "
                        "(standard deviations) for a normal; corners and clutter get none",
        )
        refresh_every: int = Field(
            10, ge=1, description="recompute the field after this many updates",
        )
        margin: float = Field(
            10.0, ge=0.0, description="extra metres of field computed around what the scans need",
        )
        parallel_min_particles: int = Field(
            256, ge=1,
            description="refine on all numba threads from this many particles on (same result)",
        )
        coarse_search_xy: int = Field(
            0, ge=0, le=32,
            description="before refining, move each particle to the best whole-cell offset of a "
                        "correlation search of this half-width (0: none); for sparse scans and "
                        "poor odometry, whose error between scans exceeds the field's capture "
                        "range of ~2 sigma",
        )
        coarse_search_yaw_deg: float = Field(
            0.0, ge=0.0, le=45.0, description="yaw half-range of that search (degrees)",
        )
        coarse_yaw_steps: int = Field(5, ge=1, le=101, description="yaw candidates of that search (odd)")
        coarse_min_gain: int = Field(
            1, ge=1,
            description="the search moves a particle only if its best offset scores this many hits "
                        "more than its pose (as correlation's refine_min_gain)",
        )

        @model_validator(mode="after")
        def _odd_yaw_steps(self):
            check_yaw_steps(self.coarse_search_yaw_deg, self.coarse_yaw_steps,
                            "coarse_search_yaw_deg", "coarse_yaw_steps")
            return self

    def __init__(self, params: Params, *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self._field = np.zeros((0, 0), dtype=np.float32)
        self._known = np.zeros((0, 0), dtype=np.uint8)
        self._box = (0, 0, 0, 0)  # field rows r0..r1, cols c0..c1 (bitmap cells, half-open)
        self._key: tuple | None = None  # (x0, y0, resolution) of the bitmap the field came from
        self._age = 0
        self._scores = np.zeros(0, dtype=np.float64)
        self._use = np.zeros(0, dtype=np.uint8)
        self._normals = np.zeros((0, 2), dtype=np.float64)
        self._coarse = None
        p = self.params
        if p.coarse_search_xy > 0 or p.coarse_search_yaw_deg > 0:
            cp = CorrelationObservation.Params(
                search_xy=p.coarse_search_xy, search_yaw_deg=p.coarse_search_yaw_deg,
                yaw_steps=p.coarse_yaw_steps, refine=True, refine_min_gain=p.coarse_min_gain,
                parallel_min_particles=p.parallel_min_particles)
            self._coarse = CorrelationObservation(cp, rng=rng)

    def _sigma_cells(self, res: float) -> float:
        return 1.0 if self.params.sigma is None else float(self.params.sigma) / res

    def _cut(self, res: float) -> float:
        """Distance (cells) from which an endpoint counts as off the map: 3 sigma."""
        return 3.0 * self._sigma_cells(res)

    def _needed_box(self, poses: np.ndarray, reach: float, view: MapView) -> tuple[int, int, int, int]:
        """Bitmap rows r0..r1, cols c0..c1 (half-open) within ``reach`` of every pose, clipped to
        the map: the scans reach beyond a growing map's edge, and a box that is not clipped is
        never inside the (clipped) cached crop, which would then be recomputed every update."""
        g = view.geometry
        rows, cols = view.occupied.shape
        xmin, ymin = poses[:, 0].min() - reach, poses[:, 1].min() - reach
        xmax, ymax = poses[:, 0].max() + reach, poses[:, 1].max() + reach
        return (max(0, math.floor((ymin - g.y0) / g.resolution)),
                min(rows, math.ceil((ymax - g.y0) / g.resolution)),
                max(0, math.floor((xmin - g.x0) / g.resolution)),
                min(cols, math.ceil((xmax - g.x0) / g.resolution)))

    def _update_field(self, poses: np.ndarray, scan: Scan, view: MapView) -> None:
        g = view.geometry
        res = float(g.resolution)
        reach = float(np.sqrt((scan.points ** 2).sum(axis=1)).max()) + (self._cut(res) + 2.0) * res
        rows, cols = view.occupied.shape
        need = self._needed_box(poses, reach, view)
        key = (float(g.x0), float(g.y0), res)
        r0, r1, c0, c1 = self._box
        fresh = (self._key == key and self._age < self.params.refresh_every
                 and need[0] >= r0 and need[1] <= r1 and need[2] >= c0 and need[3] <= c1)
        self._age += 1
        if fresh:
            return
        m = int(math.ceil(self.params.margin / res))
        r0, r1 = max(0, need[0] - m), min(rows, need[1] + m)
        c0, c1 = max(0, need[2] - m), min(cols, need[3] + m)
        if r1 - r0 < 2 or c1 - c0 < 2:
            r0, r1, c0, c1 = 0, 0, 0, 0
            field = np.zeros((0, 0), dtype=np.float32)
            known = np.zeros((0, 0), dtype=np.uint8)
        else:
            free = (view.occupied[r0:r1, c0:c1] == 0).astype(np.uint8)
            field = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            np.minimum(field, self._cut(res), out=field)
            if view.known is not None:
                known = np.ascontiguousarray(view.known[r0:r1, c0:c1])
            else:
                known = np.ones(field.shape, dtype=np.uint8)
        self._field, self._known = field, known
        self._box, self._key, self._age = (r0, r1, c0, c1), key, 1

    def update(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan, view: MapView) -> None:
        if view.empty or scan.points.shape[0] == 0 or poses.shape[0] == 0:
            return
        if self._coarse is not None and self.params.refine:
            # moves only: the weight comes from the field at the refined pose
            self._coarse.update(poses, np.zeros(poses.shape[0]), scan, view)
        self._update_field(poses, scan, view)
        if self._field.size == 0:
            return
        g = view.geometry
        res = float(g.resolution)
        r0, _, c0, _ = self._box
        ox = g.x0 + (c0 + 0.5) * res
        oy = g.y0 + (r0 + 0.5) * res
        p = self.params
        n = poses.shape[0]
        if self._scores.shape[0] < n:
            self._scores = np.zeros(n, dtype=np.float64)
        scores = self._scores[:n]
        work = poses if p.refine else poses.copy()
        parallel = n >= p.parallel_min_particles and numba.get_num_threads() > 1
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
            # the map around the most likely pose (the particles are cells apart at most)
            ref = poses[int(np.argmax(log_weights))]
            map_normals(points, ref, self._field, float(ox), float(oy), 1.0 / res,
                        self._cut(res), p.normal_radius / res, p.normal_min_points,
                        p.normal_max_flatness, normals)
        own = p.endpoints == "own"
        if not own:
            common_known(poses, points, self._known, float(ox), float(oy), 1.0 / res, use)
        kernel(work, points, normals, use, self._known, own, self._field,
               float(ox), float(oy), 1.0 / res, 0.5 / (s * s), self._cut(res), 1.0 / p.prior_xy ** 2,
               1.0 / math.radians(p.prior_yaw_deg) ** 2, iterations, p.max_step * res,
               math.radians(p.max_step_yaw_deg), scores)
        log_weights += scores / p.temperature
