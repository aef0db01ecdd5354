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
or when a particle's scan would leave the crop. A recomputation redoes only the cells near cells
whose occupancy changed (``incremental_field``, :mod:`.field_cache`): the same field.

The matching itself is :class:`.scanmatch.FieldMatcher` (shared with the ``pose-graph`` loop
closure); this model adds each particle's score, over ``temperature``, to its log-weight.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from pfslam.components import Component, Params as _Params
from pfslam.types import MapView, Scan

from pfslam.plugins.observation.correlation import check_yaw_steps
from pfslam.plugins.observation.scanmatch import FieldMatcher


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
        incremental_field: bool = Field(
            True,
            description="at a refresh, recompute the field only at the cells within six cells of "
                        "a cell whose occupancy changed (the same field as a whole recomputation, "
                        "much faster with refresh_every: 1; for sigma up to two cells, a wider "
                        "field is recomputed whole)",
        )
        margin: float = Field(
            10.0, ge=0.0, description="extra metres of field computed around what the scans need",
        )
        parallel_min_particles: int = Field(
            16, ge=1,
            description="search and refine on all numba threads from this many particles on "
                        "(same result; with parallel_auto, only while that is faster)",
        )
        parallel_auto: bool = Field(
            True,
            description="from parallel_min_particles on, use all numba threads only while they "
                        "have been clearly faster than one (median time of the last 7 updates "
                        "under 0.75 of one thread's, timed again every 25): on a machine whose "
                        "cores other work keeps busy, one thread is faster; the results are the "
                        "same either way",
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

        degenerate_ratio: float = Field(
            0.0, ge=0.0, lt=1.0,
            description="degenerate geometry (a corridor): where the scan's information on the "
                        "position along its weakest direction (yaw free) is below this fraction "
                        "of that along the strongest, a particle keeps its predicted position "
                        "along that direction (the odometry's), and the whole-cell search's move "
                        "along it is undone; 0: off",
        )
        degenerate_min_endpoints: float = Field(
            0.0, ge=0.0,
            description="the same test on the weakest direction's information itself, in "
                        "endpoints (n endpoints on a wall square to that direction give n): "
                        "below it, the particle keeps its predicted position along it; 0: off",
        )

        @model_validator(mode="after")
        def _odd_yaw_steps(self):
            check_yaw_steps(self.coarse_search_yaw_deg, self.coarse_yaw_steps,
                            "coarse_search_yaw_deg", "coarse_yaw_steps")
            return self

    def __init__(self, params: Params, *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        # the matcher reads this model's params at every update (they hold its settings)
        self.matcher = FieldMatcher(self.params, rng=rng)
        self._quality: float | None = None
        self._information: tuple[float, float, float] | None = None

    def update(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan, view: MapView) -> None:
        scores = self.matcher.match(poses, scan, view, log_weights)
        self._quality = self._information = None
        if scores is not None:
            log_weights += scores / self.params.temperature
            # the scores count the endpoints on mapped surfaces smoothly: per endpoint at most 1
            i = int(np.argmax(scores))
            self._quality = min(max(float(scores[i]) / scan.points.shape[0], 0.0), 1.0)
            # the endpoints' normal matrix at that particle's final pose (as the degeneracy test)
            self._information = self.matcher.information(poses[i])

    def last_match_quality(self) -> float | None:
        return self._quality

    def last_match_information(self) -> tuple[float, float, float] | None:
        return self._information
