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

Everything is vectorized (``np.bincount`` over the frame's bounding window of cells), no per-point
Python loop. The grid is the geometry given to :meth:`GroundPainter.begin`, or a finer/coarser grid
over the same extent when ``resolution`` is set.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from pfslam.components import Component, Params as BaseParams
from pfslam.errors import PluginError
from pfslam.types import GridGeometry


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
            None, gt=0.0, description="texture cell size (m); null = the geometry given to begin()")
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

    # ------------------------------------------------------------------ contract

    def begin(self, geometry: GridGeometry) -> None:
        res = self.params.resolution
        if res is not None and res != geometry.resolution:
            xmin, xmax, ymin, ymax = geometry.extent()
            shape = (max(1, int(np.ceil((ymax - ymin) / res - 1e-9))),
                     max(1, int(np.ceil((xmax - xmin) / res - 1e-9))))
            geometry = GridGeometry(geometry.x0, geometry.y0, float(res), shape)
        h, w = geometry.shape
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
        z = pts[:, 2]
        sel = np.flatnonzero((z >= p.z_min) & (z <= p.z_max))  # the height band first: few points
        x, y = pts[sel, 0], pts[sel, 1]
        pose = np.asarray(vehicle_pose, dtype=np.float64)
        weighted = p.distance_weight > 0.0
        d2 = None
        if p.max_distance is not None or p.min_distance > 0.0 or weighted:
            dx, dy = x - pose[0], y - pose[1]
            d2 = dx * dx + dy * dy
            near = d2 <= (np.inf if p.max_distance is None else p.max_distance ** 2)
            if p.min_distance > 0.0:
                near &= d2 >= p.min_distance ** 2
            sel, x, y, d2 = sel[near], x[near], y[near], d2[near]
        geo = self.geometry
        col = np.floor((x - geo.x0) / geo.resolution).astype(np.int64)  # as GridGeometry.cell_of
        row = np.floor((y - geo.y0) / geo.resolution).astype(np.int64)
        h, w = geo.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        if not inside.all():
            sel, row, col = sel[inside], row[inside], col[inside]
            d2 = None if d2 is None else d2[inside]
        if sel.shape[0] == 0:
            return
        c = cols[sel]
        # Compact the frame's cells: a bounding window when it is small (one bincount), else unique.
        r0, r1 = int(row.min()), int(row.max()) + 1
        c0, c1 = int(col.min()), int(col.max()) + 1
        ww = c1 - c0
        n_window = (r1 - r0) * ww
        if n_window <= max(4 * sel.shape[0], 1 << 16):
            flat = (row - r0) * ww + (col - c0)
            cnt = np.bincount(flat, minlength=n_window)
            hit = np.flatnonzero(cnt)  # window cells painted by this frame
            full = (hit // ww + r0) * w + (hit % ww + c0)  # their flat index in the grid
        else:
            full, inv = np.unique(row * w + col, return_inverse=True)  # flat grid cells
            flat = inv
            cnt = np.bincount(inv, minlength=full.shape[0])
            hit = np.arange(full.shape[0])
        # per-cell colour sums of this frame: one weighted bincount per channel (exact integers
        # without distance weighting)
        if weighted:
            wt = np.maximum(d2, 1.0) ** (-0.5 * p.distance_weight)
            ws = np.bincount(flat, weights=wt, minlength=cnt.shape[0])[hit]
            s = np.stack([np.bincount(flat, weights=c[:, j] * wt, minlength=cnt.shape[0])[hit]
                          for j in range(3)], axis=1)
        else:
            s = np.stack([np.bincount(flat, weights=c[:, j], minlength=cnt.shape[0])[hit]
                          for j in range(3)], axis=1)
            ws = cnt[hit].astype(np.float64)
        n = cnt[hit].astype(np.int32)
        self._count.reshape(-1)[full] += n  # contiguous: reshape is a view
        self.points_painted += int(sel.shape[0])
        if self._sums is not None:
            self._sums.reshape(-1, 3)[full] += s.astype(np.float32)
            if self._wsum is not None:
                self._wsum.reshape(-1)[full] += ws.astype(np.float32)
        else:
            mean = np.rint(s / ws[:, None])  # (weighted) mean colour of this frame
            self._latest.reshape(-1, 3)[full] = np.clip(mean, 0, 255).astype(np.uint8)

    def result(self) -> tuple[np.ndarray, np.ndarray, GridGeometry]:
        if self.geometry is None:
            raise PluginError("texture 'ground-painter': result() called before begin()")
        count = self._count.copy()
        if self._sums is not None:
            wsum = count if self._wsum is None else self._wsum
            n = np.where(count > 0, wsum, 1).astype(np.float64)[:, :, None]
            mean = np.where(count[:, :, None] > 0, np.rint(self._sums / n), 0)  # 0 where unpainted
            rgb = np.clip(mean, 0, 255).astype(np.uint8)
        else:
            rgb = self._latest.copy()
        return np.ascontiguousarray(rgb.transpose(2, 0, 1)), count, self.geometry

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
