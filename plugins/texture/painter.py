"""Texture role ``ground-painter``: colour the map cells under the stereo points that lie on the ground.

The world ground is ``z = 0`` (the vehicle frame's origin is on the road). Of each frame's world
points, those with ``z_min <= z <= z_max`` and (optionally) within ``max_distance`` of the vehicle
paint the cell they fall in:

* ``average`` -- the running mean of every point that ever fell in the cell (per-cell sums are
  kept, so the result does not depend on how the points were split into frames);
* ``latest`` -- the mean colour of the most recent frame that saw the cell.

With ``distance_weight = p > 0`` each point counts ``(1 m / d)^p`` (``d`` its planar distance from
the vehicle, at least 1 m), so that sharp near views outweigh blurred far ones. ``count`` is always
the number of points that painted a cell.

Two numba kernels do the work: one selects the painting points and their cells, the other sums
each cell's colours over the frame (in float64, over the frame's bounding window of cells, or its
distinct cells when that window would be large) and adds them to the map once per cell. The grid
is the geometry given to :meth:`GroundPainter.begin`, or a finer/coarser grid over the same extent
when ``resolution`` is set.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from numba import njit
from pydantic import Field, model_validator

from pfslam.components import Component, Params as BaseParams
from pfslam.errors import PluginError
from pfslam.guards import check_allocation
from pfslam.types import GridGeometry


# --------------------------------------------------------------------------- kernels


@njit(cache=True, nogil=True)
def _select_cells(pts, px, py, z_min, z_max, max_d2, min_d2, x0, y0, res, h, w, sel, row, col, d2):
    """The points that paint: in the height band, within the distances, inside the grid.

    Writes their index, cell (as ``GridGeometry.cell_of``) and squared planar distance to the
    vehicle ``(px, py)`` into the first ``n`` entries of ``sel, row, col, d2``; returns
    ``(n, r0, r1, c0, c1)``, the cells' bounding window (rows ``r0 <= r < r1``).
    """
    n = 0
    r0, r1, c0, c1 = h, 0, w, 0
    for i in range(pts.shape[0]):
        z = pts[i, 2]
        if not (z >= z_min and z <= z_max):
            continue
        x, y = pts[i, 0], pts[i, 1]
        dx, dy = x - px, y - py
        dd = dx * dx + dy * dy
        if not (dd <= max_d2 and dd >= min_d2):
            continue
        cf = np.floor((x - x0) / res)
        rf = np.floor((y - y0) / res)
        if not (cf >= 0.0 and cf < w and rf >= 0.0 and rf < h):
            continue
        r, c = int(rf), int(cf)
        sel[n], row[n], col[n], d2[n] = i, r, c, dd
        n += 1
        r0, r1, c0, c1 = min(r0, r), max(r1, r + 1), min(c0, c), max(c1, c + 1)
    return n, r0, r1, c0, c1


@njit(cache=True, nogil=True)
def _paint_bins(sel, row, col, inv, r0, c0, ww, w, cols, wt, bin_sum, bin_w, bin_cnt, first,
                count, sums, wsum, latest):
    """Add one frame's selected points to the texture (flat ``count``, ``sums``/``wsum`` or ``latest``).

    The frame's per-cell colour sums are formed first in float64 (in point order: exact integers
    without weights) in the zeroed ``bin_*`` arrays -- bin = the cell's place in the window
    ``(row - r0) * ww + col - c0``, or ``inv`` when given --, then added once per cell, and the
    bins used are zeroed again. ``wt`` (empty = 1 each) weighs the points; ``sums``, ``wsum`` or
    ``latest`` may be empty (the mode does not keep them).
    """
    n = sel.shape[0]
    window = inv.shape[0] == 0
    weighted = wt.shape[0] > 0
    n_hit = 0
    for k in range(n):
        b = (row[k] - r0) * ww + (col[k] - c0) if window else inv[k]
        if bin_cnt[b] == 0:
            first[n_hit] = k
            n_hit += 1
        bin_cnt[b] += 1
        i = sel[k]
        if weighted:
            wk = wt[k]
            bin_w[b] += wk
            for j in range(3):
                bin_sum[b, j] += cols[i, j] * wk
        else:
            for j in range(3):
                bin_sum[b, j] += cols[i, j]
    keep_latest = latest.shape[0] > 0
    for m in range(n_hit):
        k = first[m]
        b = (row[k] - r0) * ww + (col[k] - c0) if window else inv[k]
        f = row[k] * w + col[k]
        c = bin_cnt[b]
        wb = bin_w[b] if weighted else np.float64(c)
        count[f] += c
        if keep_latest:  # the (weighted) mean colour of this frame
            for j in range(3):
                latest[f, j] = np.uint8(min(max(np.rint(bin_sum[b, j] / wb), 0.0), 255.0))
        else:
            for j in range(3):
                sums[f, j] += np.float32(bin_sum[b, j])
            if wsum.shape[0] > 0:
                wsum[f] += np.float32(wb)
        for j in range(3):
            bin_sum[b, j] = 0.0
        bin_w[b] = 0.0
        bin_cnt[b] = 0


@njit(cache=True, nogil=True)
def _mean_colors(sums, count, wsum, rgb):
    """``rgb (3, H, W)``: each painted cell's rounded mean colour ``sums / weight`` (``wsum``, or
    ``count`` when ``wsum`` is empty), 0 where unpainted."""
    h, w = count.shape
    weighted = wsum.shape[0] > 0
    for r in range(h):
        for c in range(w):
            n = count[r, c]
            if n <= 0:
                for j in range(3):
                    rgb[j, r, c] = 0
                continue
            wt = np.float64(wsum[r, c]) if weighted else np.float64(n)
            for j in range(3):
                rgb[j, r, c] = np.uint8(min(max(np.rint(np.float64(sums[r, c, j]) / wt), 0.0), 255.0))


class GroundPainter(Component):
    """Paint ground-level stereo points into an RGB texture map (running mean or latest)."""

    name: ClassVar[str] = "ground-painter"
    summary: ClassVar[str] = "paint the cells under near-ground stereo points with their colour (3 x H x W RGB)"

    class Params(BaseParams):
        z_min: float = Field(-0.3, description="lowest world z of a ground point (m)")
        z_max: float = Field(0.3, description="highest world z of a ground point (m)")
        max_distance: float | None = Field(
            25.0, gt=0.0, description="ignore points farther than this from the vehicle (m, planar); "
                                      "null = no limit")
        min_distance: float = Field(0.0, ge=0.0, description="ignore points nearer than this to the vehicle (m)")
        mode: Literal["average", "latest"] = Field("average", description="how a cell's colour is combined")
        resolution: float | None = Field(
            0.25, gt=0.0, description="texture cell size (m): stereo points beyond a few metres "
                                      "are too sparse for finer cells; null = the cells of the "
                                      "geometry given to begin() (the occupancy grid's)")
        distance_weight: float = Field(
            0.0, ge=0.0, le=4.0, description="weigh each point by (1 m / distance to the vehicle)^this "
                                             "(near views are sharper); 0 = a plain mean")

        @model_validator(mode="after")
        def _band(self):
            if self.z_max < self.z_min:
                raise ValueError("z_max must not be below z_min")
            if self.max_distance is not None and self.max_distance <= self.min_distance:
                raise ValueError("max_distance must exceed min_distance")
            return self

    def __init__(self, params: "GroundPainter.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self.geometry: GridGeometry | None = None
        self._sums: np.ndarray | None = None  # (H, W, 3) float32 colour sums (average mode)
        self._latest: np.ndarray | None = None  # (H, W, 3) uint8 (latest mode)
        self._count: np.ndarray | None = None  # (H, W) int32 points per cell
        self._wsum: np.ndarray | None = None  # (H, W) float32 sum of weights (distance weighting)
        self.frames = 0
        self.points_painted = 0
        # per-frame work arrays (grown as needed, never part of the state) and empty stand-ins
        self._sel = self._row = self._col = self._first = np.empty(0, np.int64)
        self._d2 = np.empty(0, np.float64)
        self._bin_sum, self._bin_w = np.zeros((0, 3), np.float64), np.zeros(0, np.float64)
        self._bin_cnt = np.zeros(0, np.int64)
        self._no_index, self._no_weight = np.empty(0, np.int64), np.empty(0, np.float64)
        self._no_sums, self._no_wsum = np.empty((0, 3), np.float32), np.empty(0, np.float32)
        self._no_latest = np.empty((0, 3), np.uint8)

    # ------------------------------------------------------------------ contract

    def begin(self, geometry: GridGeometry) -> None:
        res = self.params.resolution
        if res is not None and res != geometry.resolution:
            xmin, xmax, ymin, ymax = geometry.extent()
            shape = (max(1, int(np.ceil((ymax - ymin) / res - 1e-9))),
                     max(1, int(np.ceil((xmax - xmin) / res - 1e-9))))
            geometry = GridGeometry(geometry.x0, geometry.y0, float(res), shape)
        h, w = geometry.shape
        per_cell = 4 + (12 + 4 * (self.params.distance_weight > 0) if self.params.mode == "average"
                        else 3)
        key = ("texture.params.resolution" + (f"={res:g}" if res is not None else
                                              f" (the map's {geometry.resolution:g})"))
        check_allocation(float(h) * w * per_cell, f"the texture grid of {h:,} x {w:,} cells", key)
        self.geometry = geometry
        self._count = np.zeros((h, w), dtype=np.int32)
        if self.params.mode == "average":
            self._sums = np.zeros((h, w, 3), dtype=np.float32)  # 12 B/cell, cannot overflow
            self._latest = None
            self._wsum = np.zeros((h, w), dtype=np.float32) if self.params.distance_weight > 0 else None
        else:
            self._latest = np.zeros((h, w, 3), dtype=np.uint8)
            self._sums = None
            self._wsum = None
        self.frames = 0
        self.points_painted = 0

    def _buffers(self, n_points: int, n_bins: int) -> None:
        """Grow the per-frame work arrays (kept between frames: no allocation per frame)."""
        if self._sel.shape[0] < n_points:
            cap = max(n_points, 2 * self._sel.shape[0])
            self._sel = np.empty(cap, np.int64)
            self._row = np.empty(cap, np.int64)
            self._col = np.empty(cap, np.int64)
            self._d2 = np.empty(cap, np.float64)
            self._first = np.empty(cap, np.int64)
        if self._bin_cnt.shape[0] < n_bins:  # zero between frames: _paint_bins resets what it used
            cap = max(n_bins, 2 * self._bin_cnt.shape[0])
            self._bin_sum = np.zeros((cap, 3), np.float64)
            self._bin_w = np.zeros(cap, np.float64)
            self._bin_cnt = np.zeros(cap, np.int64)

    def add_frame(self, points_world: np.ndarray, colors: np.ndarray, vehicle_pose: np.ndarray) -> None:
        if self.geometry is None:
            raise PluginError("texture 'ground-painter': add_frame() called before begin()")
        pts = np.asarray(points_world)
        cols = np.asarray(colors)
        if pts.ndim != 2 or pts.shape[1] != 3 or cols.shape != pts.shape:
            raise PluginError(f"texture 'ground-painter': expected (P, 3) points and colours, got "
                              f"{pts.shape} and {cols.shape}")
        self.frames += 1
        if pts.shape[0] == 0:
            return
        p = self.params
        pts = np.ascontiguousarray(pts, dtype=np.float64)
        cols = np.ascontiguousarray(cols, dtype=np.uint8)
        pose = np.asarray(vehicle_pose, dtype=np.float64)
        geo = self.geometry
        h, w = geo.shape
        self._buffers(pts.shape[0], 0)
        max_d2 = np.inf if p.max_distance is None else float(p.max_distance) ** 2
        n, r0, r1, c0, c1 = _select_cells(
            pts, float(pose[0]), float(pose[1]), float(p.z_min), float(p.z_max), max_d2,
            float(p.min_distance) ** 2, float(geo.x0), float(geo.y0), float(geo.resolution), h, w,
            self._sel, self._row, self._col, self._d2)
        if n == 0:
            return
        sel, row, col = self._sel[:n], self._row[:n], self._col[:n]
        # Compact the frame's cells: a bounding window when it is small, else the distinct cells.
        ww = c1 - c0
        n_bins = (r1 - r0) * ww
        inv = self._no_index  # window bins
        if n_bins > max(4 * n, 1 << 16):
            cells, inv = np.unique(row * w + col, return_inverse=True)
            n_bins = cells.shape[0]
        wt = (np.maximum(self._d2[:n], 1.0) ** (-0.5 * p.distance_weight) if p.distance_weight > 0.0
              else self._no_weight)
        self._buffers(0, n_bins)
        _paint_bins(sel, row, col, inv.astype(np.int64, copy=False), r0, c0, ww, w, cols, wt,
                    self._bin_sum, self._bin_w, self._bin_cnt, self._first, self._count.reshape(-1),
                    self._no_sums if self._sums is None else self._sums.reshape(-1, 3),
                    self._no_wsum if self._wsum is None else self._wsum.reshape(-1),
                    self._no_latest if self._latest is None else self._latest.reshape(-1, 3))
        self.points_painted += int(n)

    def result(self) -> tuple[np.ndarray, np.ndarray, GridGeometry]:
        if self.geometry is None:
            raise PluginError("texture 'ground-painter': result() called before begin()")
        count = self._count.copy()
        if self._sums is not None:
            h, w = count.shape
            rgb = np.empty((3, h, w), np.uint8)
            _mean_colors(self._sums, count, self._no_wsum.reshape(0, 0) if self._wsum is None else self._wsum, rgb)
        else:
            rgb = np.ascontiguousarray(self._latest.transpose(2, 0, 1))
        return rgb, count, self.geometry

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        def cp(a):
            return None if a is None else a.copy()

        return {"geometry": None if self.geometry is None else self.geometry.to_dict(),
                "sums": cp(self._sums), "latest": cp(self._latest), "count": cp(self._count),
                "wsum": cp(self._wsum),
                "frames": self.frames, "points_painted": self.points_painted}

    def load_state_dict(self, state: dict) -> None:
        g = state.get("geometry")
        self.geometry = None if g is None else GridGeometry(g["x0"], g["y0"], g["resolution"], tuple(g["shape"]))
        def cp(a):
            return None if a is None else np.array(a, copy=True)

        self._sums, self._latest, self._count = cp(state.get("sums")), cp(state.get("latest")), cp(state.get("count"))
        self._wsum = cp(state.get("wsum"))
        self.frames = int(state.get("frames", 0))
        self.points_painted = int(state.get("points_painted", 0))
