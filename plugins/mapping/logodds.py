"""Log-odds occupancy mapper on a grid that grows with the drive.

Storage is proportional to the area seen: log-odds live in ``tile_size``² float32 tiles allocated
on first touch (a tile table indexed by tile row/column grows by whole tiles plus a margin when
the vehicle leaves it). The observation model reads a dense uint8 occupied bitmap over the tile
table's area (1 byte per cell of the bounding box), updated incrementally for the touched cells
only, so :meth:`LogOddsMapper.view` is free (no copy).

Memory at the default 0.1 m: 400 MB of float32 log-odds per km² *seen* (whole tiles), plus the
bitmap's and the known-cells bitmap's 100 MB each per km² of the bounding box (plus its growth
margin); at 0.25 m, 64 and 16 MB. One :meth:`grid` is a dense float32 array over the touched
tiles' bounding box, materialised for outputs only.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, model_validator

from pfslam.components import Component, Params as _Params
from pfslam.errors import ConfigError, PluginError
from pfslam.guards import check_allocation
from pfslam.types import GridGeometry, MapView, OccupancyGrid, Scan

from pfslam.plugins.mapping.kernels import (
    integrate,
    missing_tiles,
    rebuild_bitmap,
    scan_cells,
)

_STATE_VERSION = 1


def grown_table_extent(rows: int, cols: int, tr0: int, tc0: int, rt_min: int, rt_max: int,
                       ct_min: int, ct_max: int, margin: int) -> tuple[int, int, int, int] | None:
    """The tile rows and columns ``(r0, r1, c0, c1)``, inclusive, of a tile table that must cover
    tiles ``rt_min..rt_max`` x ``ct_min..ct_max``; None when the current table (``rows`` x
    ``cols`` from tile ``(tr0, tc0)``) already does. A first table gets ``margin`` tiles around
    them; a growing one grows by a quarter of its size on the sides it must (at least
    ``margin``), so that a drive's tables are reallocated a logarithmic number of times."""
    if rows == 0:
        return rt_min - margin, rt_max + margin, ct_min - margin, ct_max + margin
    r1, c1 = tr0 + rows - 1, tc0 + cols - 1
    if rt_min >= tr0 and rt_max <= r1 and ct_min >= tc0 and ct_max <= c1:
        return None
    mr, mc = max(margin, rows // 4), max(margin, cols // 4)
    return (rt_min - mr if rt_min < tr0 else tr0, rt_max + mr if rt_max > r1 else r1,
            ct_min - mc if ct_min < tc0 else tc0, ct_max + mc if ct_max > c1 else c1)


def tiled_grid(table: np.ndarray, tiles: np.ndarray, tr0: int, tc0: int, tile: int,
               resolution: float) -> OccupancyGrid:
    """One dense float32 grid over the bounding box of a tile table's allocated tiles.

    ``table[i, j]`` is the index into ``tiles`` of the tile at tile row ``tr0 + i`` and column
    ``tc0 + j`` (-1: none); an empty table gives one empty tile at the origin.
    """
    t, r = tile, resolution
    used = table >= 0
    if not used.any():
        return OccupancyGrid(GridGeometry(0.0, 0.0, r, (t, t)), np.zeros((t, t), np.float32))
    rows = np.flatnonzero(used.any(axis=1))
    cols = np.flatnonzero(used.any(axis=0))
    i0, i1, j0, j1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    sub = table[i0:i1, j0:j1]
    out = np.zeros(((i1 - i0) * t, (j1 - j0) * t), dtype=np.float32)
    # (tile rows, T, tile cols, T) view of the output, filled tile by tile
    blocks = out.reshape(i1 - i0, t, j1 - j0, t)
    ti, tj = np.nonzero(sub >= 0)
    blocks[ti, :, tj, :] = tiles[sub[ti, tj]]
    geom = GridGeometry(x0=(tc0 + j0) * t * r, y0=(tr0 + i0) * t * r, resolution=r, shape=out.shape)
    return OccupancyGrid(geom, out)


class LogOddsMapper(Component):
    """Bresenham log-odds occupancy grid in tiles allocated on first touch; grows with the drive."""

    name: ClassVar[str] = "logodds"
    summary: ClassVar[str] = "log-odds occupancy grid (Bresenham rays, clipped), tiled, grows as needed"

    class Params(_Params):
        resolution: float = Field(
            0.1, gt=0.0, le=10.0,
            description="cell size in metres (0.1: a 9x9 correlation window searches ±0.4 m; "
                        "400 MB of float32 log-odds per km² seen)",
        )
        l_occ: float = Field(
            0.85, gt=0.0,
            description="log-odds added to a beam's end cell (0.85 = log(0.7/0.3), a hit "
                        "probability of 0.7)",
        )
        l_free: float = Field(
            -0.4, lt=0.0,
            description="log-odds added to each cell a beam passes through (-0.4 = log(0.4/0.6))",
        )
        clip_min: float = Field(
            -2.0, lt=0.0,
            description="lower clamp of the log-odds (-2.0: p = 0.12), so a cell can become "
                        "occupied again after a few hits",
        )
        clip_max: float = Field(
            3.5, gt=0.0,
            description="upper clamp of the log-odds (3.5: p = 0.97), so a moved obstacle is "
                        "cleared after a few passes",
        )
        occupied_threshold: float = Field(
            0.0, ge=0.0,
            description="a cell is occupied in the view when its log-odds exceed this "
                        "(0.0: p > 0.5; one hit suffices)",
        )
        mark_free_for_no_return: bool = Field(
            True,
            description="trace the runner's no-return beams (scan.free, see scan.free_range) as "
                        "free space without an occupied end",
        )
        tile_size: int = Field(
            64, description="cells per tile side, a power of two in 16..512",
        )
        margin_tiles: int = Field(
            4, ge=1, le=1024,
            description="when the grid grows, it grows by at least this many tiles on that side "
                        "(and by a quarter of its size), so growth is rare",
        )

        #: the smallest tile the mapper accepts (its kernels' fixed costs are per tile)
        MIN_TILE: ClassVar[int] = 16

        @model_validator(mode="after")
        def _check(self):
            t = self.tile_size
            if t < self.MIN_TILE or t > 512 or t & (t - 1):
                raise ValueError(f"tile_size must be a power of two in {self.MIN_TILE}..512 (got {t})")
            if self.clip_min >= self.clip_max:
                raise ValueError("clip_min must be below clip_max")
            if self.occupied_threshold >= self.clip_max:
                raise ValueError("occupied_threshold must be below clip_max, or nothing is occupied")
            return self

    def __init__(self, params: Params, *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        p = self.params
        self.resolution = float(p.resolution)
        self.tile = int(p.tile_size)
        self.shift = int(self.tile).bit_length() - 1
        self._thr = float(p.occupied_threshold)
        self._clear()

    # ------------------------------------------------------------------ storage

    def _clear(self) -> None:
        self.tr0 = 0  # tile coordinates of table[0, 0]
        self.tc0 = 0
        self.table = np.full((0, 0), -1, dtype=np.int32)
        self.tiles = np.zeros((0, self.tile, self.tile), dtype=np.float32)
        self.bitmap = np.zeros((0, 0), dtype=np.uint8)
        self.known = np.zeros((0, 0), dtype=np.uint8)
        self.state = np.zeros(2, dtype=np.int64)  # [tiles used, occupied cells]
        self.n_updates = 0
        self._cells = np.zeros((0, 2), dtype=np.int64)
        self._no_free = np.zeros((0, 2), dtype=np.float64)

    @property
    def n_tiles(self) -> int:
        """Tiles allocated so far (memory is ``n_tiles * tile_size² * 4`` bytes of log-odds)."""
        return int(self.state[0])

    @property
    def n_occupied(self) -> int:
        return int(self.state[1])

    def nbytes(self) -> int:
        """Bytes held by the map (tile pool capacity + table + bitmap + known cells)."""
        return int(self.tiles.nbytes + self.table.nbytes + self.bitmap.nbytes + self.known.nbytes)

    def _ensure_table(self, rt_min: int, rt_max: int, ct_min: int, ct_max: int,
                      scan_t: int | None = None, pose: np.ndarray | None = None) -> None:
        """Grow the tile table (and the bitmap) to cover tiles rt_min..rt_max x ct_min..ct_max.

        A table past the memory limit (:func:`pfslam.guards.check_allocation`) is refused before
        it is allocated, naming the resolution and the scan that needed it (``scan_t``, ``pose``)."""
        rows, cols = self.table.shape
        grown = grown_table_extent(rows, cols, self.tr0, self.tc0, rt_min, rt_max, ct_min, ct_max,
                                   int(self.params.margin_tiles))
        if grown is None:
            return
        new_r0, new_r1, new_c0, new_c1 = grown
        nr, nc = new_r1 - new_r0 + 1, new_c1 - new_c0 + 1
        cells = float(nr) * nc * self.tile * self.tile
        extent = f"{nr * self.tile * self.resolution:.4g} x {nc * self.tile * self.resolution:.4g} m"
        where = ("" if pose is None else
                 f" (scan at t={scan_t} ns, pose x={pose[0]:.6g} m, y={pose[1]:.6g} m)")
        check_allocation(4.0 * nr * nc + 2.0 * cells,  # the table, the bitmap and the known cells
                         f"the map's tile table over {extent} ({cells:.3g} cells)",
                         f"mapper.params.resolution={self.resolution:g}{where}")
        table = np.full((nr, nc), -1, dtype=np.int32)
        bitmap = np.zeros((nr * self.tile, nc * self.tile), dtype=np.uint8)
        known = np.zeros_like(bitmap)
        if rows:
            i, j = self.tr0 - new_r0, self.tc0 - new_c0
            table[i:i + rows, j:j + cols] = self.table
            t = self.tile
            bitmap[i * t:(i + rows) * t, j * t:(j + cols) * t] = self.bitmap
            known[i * t:(i + rows) * t, j * t:(j + cols) * t] = self.known
        self.table, self.bitmap, self.known = table, bitmap, known
        self.tr0, self.tc0 = new_r0, new_c0

    def _ensure_pool(self, needed: int) -> None:
        cap = self.tiles.shape[0]
        if needed <= cap:
            return
        new_cap = max(needed, cap + cap // 2, 16)
        pool = np.zeros((new_cap, self.tile, self.tile), dtype=np.float32)
        pool[:cap] = self.tiles
        self.tiles = pool

    # ------------------------------------------------------------------ the contract

    def update(self, pose: np.ndarray, scan: Scan) -> None:
        """Trace the scan's beams from the sensor (``pose`` applied to ``scan.origin``)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64).reshape(3)
        points = np.ascontiguousarray(scan.points, dtype=np.float64).reshape(-1, 2)
        free = scan.free
        use_free = bool(self.params.mark_free_for_no_return) and free is not None and len(free) > 0
        free = (np.ascontiguousarray(free, dtype=np.float64).reshape(-1, 2) if use_free
                else self._no_free)
        n_cells = 1 + points.shape[0] + free.shape[0]
        if self._cells.shape[0] < n_cells:
            self._cells = np.zeros((max(n_cells, 2 * self._cells.shape[0]), 2), dtype=np.int64)
        origin = np.ascontiguousarray(scan.origin, dtype=np.float64).reshape(2)
        n, rmin, rmax, cmin, cmax = scan_cells(pose, points, origin, free, use_free,
                                               self.resolution, self._cells)
        if n < 0:
            raise PluginError(
                f"mapper {self.name!r}: non-finite or out-of-range pose/scan at t={scan.t} "
                f"(pose {pose.tolist()})"
            )
        s = self.shift
        rt0, rt1, ct0, ct1 = rmin >> s, rmax >> s, cmin >> s, cmax >> s
        self._ensure_table(rt0, rt1, ct0, ct1, scan.t, pose)
        i0, j0 = rt0 - self.tr0, ct0 - self.tc0
        miss = missing_tiles(self.table, i0, rt1 - self.tr0, j0, ct1 - self.tc0)
        self._ensure_pool(self.n_tiles + miss)
        p = self.params
        integrate(self.tiles, self.table, self.bitmap, self.known, self.state, self._cells,
                  points.shape[0], free.shape[0], self.tr0, self.tc0, s,
                  float(p.l_occ), float(p.l_free), float(p.clip_min), float(p.clip_max), self._thr)
        self.n_updates += 1

    def geometry(self) -> GridGeometry:
        """Geometry of the view's bitmap (the tile table's area)."""
        t, r = self.tile, self.resolution
        return GridGeometry(x0=self.tc0 * t * r, y0=self.tr0 * t * r, resolution=r,
                            shape=(int(self.bitmap.shape[0]), int(self.bitmap.shape[1])))

    def view(self) -> MapView:
        """The live occupied and known bitmaps (no copy): valid until the next :meth:`update`."""
        return MapView(geometry=self.geometry(), occupied=self.bitmap, empty=self.n_occupied == 0,
                       known=self.known)

    def grid(self) -> OccupancyGrid:
        """One dense float32 log-odds grid over the bounding box of the allocated tiles."""
        return tiled_grid(self.table, self.tiles, self.tr0, self.tc0, self.tile, self.resolution)

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        n = self.n_tiles
        return {
            "version": np.array(_STATE_VERSION, dtype=np.int64),
            "resolution": np.array(self.resolution, dtype=np.float64),
            "tile_size": np.array(self.tile, dtype=np.int64),
            "origin": np.array([self.tr0, self.tc0], dtype=np.int64),
            "table": self.table.copy(),
            "tiles": self.tiles[:n].copy(),
            "n_updates": np.array(self.n_updates, dtype=np.int64),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        try:
            version = int(state["version"])
            res = float(state["resolution"])
            tile = int(state["tile_size"])
            origin = np.asarray(state["origin"], dtype=np.int64)
            table = np.array(state["table"], dtype=np.int32)
            tiles = np.array(state["tiles"], dtype=np.float32)
            n_updates = int(state["n_updates"])
        except KeyError as e:
            raise ConfigError(f"mapper {self.name!r}: checkpoint state lacks {e.args[0]!r}") from None
        if version != _STATE_VERSION:
            raise ConfigError(f"mapper {self.name!r}: checkpoint state version {version}, "
                              f"expected {_STATE_VERSION}")
        if not math.isclose(res, self.resolution, rel_tol=0, abs_tol=0) or tile != self.tile:
            raise ConfigError(
                f"mapper.params: checkpoint has resolution {res}, tile_size {tile}; the config has "
                f"resolution {self.resolution}, tile_size {self.tile}"
            )
        n = tiles.shape[0]
        if tiles.shape[1:] != (tile, tile) or (table.size and int(table.max()) >= n):
            raise ConfigError(f"mapper {self.name!r}: inconsistent checkpoint state (tiles/table)")
        check_allocation(2.0 * table.size * tile * tile, "the map's bitmaps restored from the checkpoint",
                         f"mapper.params.resolution={self.resolution:g}")
        self.tr0, self.tc0 = int(origin[0]), int(origin[1])
        self.table = table
        self.tiles = np.ascontiguousarray(tiles)
        self.bitmap = np.zeros((table.shape[0] * tile, table.shape[1] * tile), dtype=np.uint8)
        self.known = np.zeros_like(self.bitmap)
        n_occ = rebuild_bitmap(self.tiles, self.table, self.bitmap, self.known, self.shift, self._thr)
        self.state = np.array([n, n_occ], dtype=np.int64)
        self.n_updates = n_updates
