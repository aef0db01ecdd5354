"""Rao-Blackwellized mapper: a log-odds map per particle, on copy-on-write tiles.

Every particle carries its own map, so a wrong hypothesis is judged against (and dies with) its
own map instead of corrupting the one map all particles share. Memory grows with the *distinct*
tiles: the maps live in one pool of ``tile_size``² tiles, each particle holds a tile table of
indices into it, and resampling only copies tables (a tile then has several holders: its
reference count). A particle's first write to a tile it shares copies the tile; a tile no
particle holds any more returns to a free list. The kernels are in :mod:`.rbpf_kernels`.

The particles' history is a table of parents: the poses of all particles at every scan and, per
scan, the index each particle had at the previous one. The best particle's whole path is read
back from it (:meth:`RbpfMapper.particle_path`); ``trajectory.tum`` is that path. This keeps
``N x 28`` bytes per scan (3 float64 and an int32 per particle).

The filter drives it through the mapper's per-particle members (``per_particle``,
``update_particles``, ``view_of``, ``resampled``, ``particle_path``); the observation model scores
each particle against :meth:`RbpfMapper.view_of` (a crop of that particle's occupancy around its
scan, whose ``fields`` give the particle's likelihood field: each tile's own field is built once
and shared by the particles that hold the tile, :mod:`.rbpf_field`). :meth:`update` / :meth:`view` / :meth:`grid` (the single-map contract, used by a loop
closure's rebuild and by outputs) act on the best particle's map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, ClassVar

import numpy as np
from pydantic import Field

from pfslam.components import Component
from pfslam.errors import ConfigError, PluginError
from pfslam.guards import check_allocation
from pfslam.types import GridGeometry, MapView, OccupancyGrid, Scan

from pfslam.plugins.mapping.kernels import scan_cells
from pfslam.plugins.mapping.logodds import LogOddsMapper, grown_table_extent, tiled_grid
from pfslam.plugins.mapping.rbpf_field import (F_BUILT, F_HIGH, F_LIVE, F_NFREE, NONE, TileFields,
                                               disk, fields_needed_all, sqrt_table)
from pfslam.plugins.mapping.rbpf_kernels import (BAD_INPUT, COPIES, DONE, HIGH, LIVE, N_FREE,
                                                 NEED_TABLES, crop, integrate_cow,
                                                 integrate_particles, retable, shifted,
                                                 tiles_needed)

#: version 2 adds each particle's pose at the last scan it integrated (``last``); a version-1
#: state has none, and every particle integrates its next scan
_STATE_VERSION = 2


@dataclass
class ParticleView(MapView):
    """A crop of one particle's map (:meth:`RbpfMapper.view_of`); ``fields(cut)`` is that
    particle's likelihood field around the crop (:meth:`RbpfMapper.fields_of`); ``maps`` the
    mapper, whose tiles a model may match all particles on at once
    (:func:`pfslam.plugins.observation.tilematch.match_particles`)."""

    fields: Callable[[float], TileFields] | None = None
    maps: "RbpfMapper | None" = None


class RbpfMapper(Component):
    """One log-odds map per particle on reference-counted copy-on-write tiles, with ancestry."""

    name: ClassVar[str] = "rbpf"
    summary: ClassVar[str] = "a log-odds map per particle on shared copy-on-write tiles (RBPF)"
    per_particle: ClassVar[bool] = True

    class Params(LogOddsMapper.Params):
        """The log-odds mapper's params (the same update per cell), with the tile as the unit of
        sharing between particles."""

        resolution: float = Field(0.05, gt=0.0, le=10.0, description="cell size in metres")
        tile_size: int = Field(
            32, description="cells per tile side, a power of two in 8..512: the unit of sharing "
                            "(a first write to a shared tile copies tile_size² x 5 bytes)")
        margin_tiles: int = Field(
            8, ge=1, le=1024,
            description="when the tables grow, they grow by at least this many tiles on that side "
                        "(and by a quarter of their size)")
        integrate_min_shift: float = Field(
            1.0, ge=0.0,
            description="in cells: a particle integrates a scan into its map only when, since the "
                        "last scan it integrated, its motion moved the scan's endpoints by at "
                        "least this much on average (0: every scan). Below one cell the rays "
                        "end in the cells the last scan's did; the scans in between still weight "
                        "and refine the particles")

        #: smaller tiles than the single map's: the tile is the unit of copy-on-write
        MIN_TILE: ClassVar[int] = 8

    def __init__(self, params: Params, *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        p = self.params
        self.resolution = float(p.resolution)
        self.tile = int(p.tile_size)
        self.shift = self.tile.bit_length() - 1
        self._thr = float(p.occupied_threshold)
        self._reset(1)

    # ------------------------------------------------------------------ storage

    def _reset(self, n: int) -> None:
        t = self.tile
        self.n = n
        self.tr0 = 0
        self.tc0 = 0
        self.tables = np.full((n, 0, 0), -1, dtype=np.int32)
        self.tiles = np.zeros((0, t, t), dtype=np.float32)
        self.occ = np.zeros((0, t, t), dtype=np.uint8)
        self.nsat = np.zeros(0, dtype=np.int32)  # cells at clip_min per tile (rbpf_kernels)
        self.refcount = np.zeros(0, dtype=np.int32)
        self.free = np.zeros(0, dtype=np.int32)
        self.meta = np.zeros(4, dtype=np.int64)  # [high, n_free, live, copies]
        self.best = 0
        self.n_updates = 0  # scans integrated into any map
        self.k = 0  # rows of the ancestry (scans of update_particles)
        self.peak_live = 0
        self._hist_poses = np.zeros((0, n, 3), dtype=np.float64)
        self._hist_parents = np.zeros((0, n), dtype=np.int32)
        self._pending = None  # parents of the next recorded scan (set by resampled)
        # each particle's pose at the last scan it integrated (NaN: none yet)
        self._last = np.full((n, 3), np.nan, dtype=np.float64)
        self._mask = np.ones(n, dtype=np.uint8)
        self._cells = np.zeros((0, 2), dtype=np.int64)
        self._no_free = np.zeros((0, 2), dtype=np.float64)
        self._reset_fields(0)

    def _reset_fields(self, halo: int) -> None:
        """No likelihood field built (a tile known to be empty stays ``EMPTY``); the next ones
        get ``halo`` cells around their tile."""
        self.halo = halo
        t = self.tile + 2 * halo
        if not hasattr(self, "field_of") or self.field_of.shape[0] != self.tiles.shape[0]:
            self.field_of = np.full(self.tiles.shape[0], NONE, dtype=np.int32)
        else:
            self.field_of[self.field_of >= 0] = NONE
        self.fields = np.zeros((0, t, t), dtype=np.uint8)
        self.frc = np.zeros(0, dtype=np.int32)
        self.ffree = np.zeros(0, dtype=np.int32)
        self.fmeta = np.zeros(4, dtype=np.int64)  # [high, n_free, live, built]
        self._disk = disk(halo)
        self._luts: dict[float, np.ndarray] = {}

    @property
    def live_tiles(self) -> int:
        """Distinct tiles held by at least one particle."""
        return int(self.meta[LIVE])

    def table_tiles(self) -> int:
        """Tile references over all particles (what N separate maps would hold)."""
        return int(np.count_nonzero(self.tables >= 0))

    def nbytes(self) -> int:
        """Bytes held: tile pool capacity (log-odds + occupancy), tables, counts, ancestry, the
        tiles' likelihood fields."""
        return int(self.tiles.nbytes + self.occ.nbytes + self.nsat.nbytes + self.tables.nbytes
                   + self.refcount.nbytes
                   + self.free.nbytes + self._hist_poses.nbytes + self._hist_parents.nbytes
                   + self.field_of.nbytes + self.fields.nbytes + self.frc.nbytes
                   + self.ffree.nbytes)

    def memory(self) -> dict[str, Any]:
        """Sharing figures for metrics: distinct tiles against N x tiles per particle; the scans
        integrated, summed over the particles (``integrate_min_shift`` skips some)."""
        refs = self.table_tiles()
        return {"particles": self.n, "distinct_tiles": self.live_tiles, "table_tiles": refs,
                "sharing": refs / max(self.live_tiles, 1), "peak_distinct_tiles": self.peak_live,
                "tile_copies": int(self.meta[COPIES]), "pool_slots": int(self.tiles.shape[0]),
                "fields": int(self.fmeta[F_LIVE]), "fields_built": int(self.fmeta[F_BUILT]),
                "integrations": self.n_updates, "mbytes": self.nbytes() / 1e6}

    def _cause(self, at: tuple | None = None) -> str:
        """The keys (and with ``at = (t, particle, pose)``, the scan) that made a pool large."""
        where = ""
        if at is not None:
            t, i, pose = at
            where = (f" (scan at t={t} ns, particle {i}, pose x={pose[0]:.6g} m, "
                     f"y={pose[1]:.6g} m)")
        return f"mapper.params.resolution={self.resolution:g}, particles={self.n}{where}"

    def _ensure_tables(self, rt_min: int, rt_max: int, ct_min: int, ct_max: int,
                       at: tuple | None = None) -> None:
        """Grow every particle's tile table to cover tiles ``rt_min..rt_max`` x
        ``ct_min..ct_max``. Tables past the memory limit (:func:`pfslam.guards.check_allocation`)
        are refused before they are allocated, naming the resolution, the particle count and
        ``at`` (the scan that needed them: :meth:`_cause`)."""
        _, rows, cols = self.tables.shape
        grown = grown_table_extent(rows, cols, self.tr0, self.tc0, rt_min, rt_max, ct_min, ct_max,
                                   int(self.params.margin_tiles))
        if grown is None:
            return
        r0, r1, c0, c1 = grown
        nr, nc = r1 - r0 + 1, c1 - c0 + 1
        span = self.tile * self.resolution
        check_allocation(4.0 * self.n * nr * nc,
                         f"the {self.n} particles' tile tables over {nr * span:.4g} x "
                         f"{nc * span:.4g} m ({nr:,} x {nc:,} tiles each)", self._cause(at))
        tables = np.full((self.n, nr, nc), -1, dtype=np.int32)
        if rows:
            i, j = self.tr0 - r0, self.tc0 - c0
            tables[:, i:i + rows, j:j + cols] = self.tables
        self.tables = tables
        self.tr0, self.tc0 = r0, c0

    def _ensure_pool(self, needed: int, at: tuple | None = None) -> None:
        """Room for ``needed`` more tiles (free list plus never-used slots); a pool past the
        memory limit is refused before it is allocated."""
        cap = self.tiles.shape[0]
        avail = int(self.meta[N_FREE]) + cap - int(self.meta[HIGH])
        if needed <= avail:
            return
        new_cap = max(cap + needed - avail, cap + cap // 2, 64)
        t = self.tile
        # log-odds (4 bytes) and occupancy (1) per cell; count, free slot, field index and
        # saturated cells per tile
        check_allocation(float(new_cap) * (5 * t * t + 16),
                         f"the particles' tile pool of {new_cap:,} tiles of {t} x {t} cells",
                         self._cause(at))
        tiles = np.zeros((new_cap, t, t), dtype=np.float32)
        occ = np.zeros((new_cap, t, t), dtype=np.uint8)
        tiles[:cap] = self.tiles
        occ[:cap] = self.occ
        nsat = np.zeros(new_cap, dtype=np.int32)
        nsat[:cap] = self.nsat
        refcount = np.zeros(new_cap, dtype=np.int32)
        refcount[:cap] = self.refcount
        free = np.zeros(new_cap, dtype=np.int32)
        free[:cap] = self.free
        field_of = np.full(new_cap, NONE, dtype=np.int32)
        field_of[:cap] = self.field_of
        self.tiles, self.occ, self.nsat, self.refcount, self.free = tiles, occ, nsat, refcount, free
        self.field_of = field_of

    def _ensure_field_pool(self, needed: int) -> None:
        """Room for ``needed`` more fields."""
        cap = self.fields.shape[0]
        avail = int(self.fmeta[F_NFREE]) + cap - int(self.fmeta[F_HIGH])
        if needed <= avail:
            return
        new_cap = max(cap + needed - avail, cap + cap // 2, 64)
        ext = self.fields.shape[1]
        check_allocation(float(new_cap) * (ext * ext + 8),
                         f"the tiles' likelihood-field pool of {new_cap:,} fields of {ext} x "
                         f"{ext} cells", self._cause())
        fields = np.zeros((new_cap,) + self.fields.shape[1:], dtype=np.uint8)
        fields[:cap] = self.fields
        frc = np.zeros(new_cap, dtype=np.int32)
        frc[:cap] = self.frc
        ffree = np.zeros(new_cap, dtype=np.int32)
        ffree[:cap] = self.ffree
        self.fields, self.frc, self.ffree = fields, frc, ffree

    def _set_particles(self, n: int) -> None:
        """The first per-particle call fixes the particle count (all start from particle 0's map)."""
        if n == self.n:
            return
        if self.k > 0 and self.n != 1:
            raise PluginError(f"mapper {self.name!r}: {n} particles, but the maps hold {self.n}")
        counts = np.zeros(self.n, dtype=np.int64)
        counts[0] = n
        self._retable(counts)
        self.tables = np.ascontiguousarray(self.tables[np.zeros(n, dtype=np.int64)])
        hist = self._hist_poses.shape[0]
        self._hist_poses = np.repeat(self._hist_poses[:, :1], n, axis=1)
        self._hist_parents = np.zeros((hist, n), dtype=np.int32)
        self._last = np.ascontiguousarray(np.repeat(self._last[:1], n, axis=0))
        self._mask = np.ones(n, dtype=np.uint8)
        self.n = n
        self.best = 0

    # ------------------------------------------------------------------ writing

    def _scan_arrays(self, scan: Scan) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        points = np.ascontiguousarray(scan.points, dtype=np.float64).reshape(-1, 2)
        free = scan.free
        use_free = bool(self.params.mark_free_for_no_return) and free is not None and len(free) > 0
        free = np.ascontiguousarray(free, dtype=np.float64).reshape(-1, 2) if use_free else self._no_free
        n_cells = 1 + points.shape[0] + free.shape[0]
        if self._cells.shape[0] < n_cells:
            self._cells = np.zeros((max(n_cells, 2 * self._cells.shape[0]), 2), dtype=np.int64)
        origin = np.ascontiguousarray(scan.origin, dtype=np.float64).reshape(2)
        return points, free, use_free, origin

    def _integrate(self, i: int, pose: np.ndarray, arrays: tuple, t: int) -> None:
        """Particle ``i``'s map integrates the scan (``arrays`` from :meth:`_scan_arrays`)."""
        points, free, use_free, origin = arrays
        pose = np.ascontiguousarray(pose, dtype=np.float64).reshape(3)
        n, rmin, rmax, cmin, cmax = scan_cells(pose, points, origin, free, use_free,
                                               self.resolution, self._cells)
        if n < 0:
            self._bad_input(t, i, pose)
        s = self.shift
        rt0, rt1, ct0, ct1 = rmin >> s, rmax >> s, cmin >> s, cmax >> s
        at = (t, i, pose)
        self._ensure_tables(rt0, rt1, ct0, ct1, at)
        table = self.tables[i]
        i0, j0 = rt0 - self.tr0, ct0 - self.tc0
        self._ensure_pool(tiles_needed(table, self.refcount, i0, rt1 - self.tr0, j0, ct1 - self.tc0),
                          at)
        p = self.params
        integrate_cow(self.tiles, self.occ, self.nsat, table, self.refcount, self.free, self.meta,
                      self.field_of, self.fields, self.frc, self.ffree, self.fmeta, self._disk,
                      self.halo, self._cells, points.shape[0], free.shape[0], self.tr0, self.tc0,
                      s, float(p.l_occ), float(p.l_free), float(p.clip_min), float(p.clip_max),
                      self._thr)
        self._last[i] = pose
        self.n_updates += 1

    def _bad_input(self, t: int, i: int, pose: np.ndarray) -> None:
        raise PluginError(f"mapper {self.name!r}: non-finite or out-of-range pose/scan at "
                          f"t={t} (particle {i}, pose {pose.tolist()})")

    def update_particles(self, poses: np.ndarray, scan: Scan, best: int) -> None:
        """Integrate ``scan`` into every particle's map from its own pose; record the poses (and
        the parents set by :meth:`resampled`) as this scan's row of the ancestry; ``best`` is the
        particle whose map :meth:`grid` returns and whose path :meth:`particle_path` reads.

        A particle integrates the scan only when it moved enough since the last scan it
        integrated (``integrate_min_shift``, :func:`.rbpf_kernels.shifted`). The particles are
        integrated in one kernel call (:func:`.rbpf_kernels.integrate_particles`), which returns
        only when a particle needs larger tables or pool: they grow as they would for that
        particle alone, and the call resumes there."""
        poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 3))
        self._set_particles(poses.shape[0])
        points, free, use_free, origin = self._scan_arrays(scan)
        p = self.params
        mask = self._mask
        if p.integrate_min_shift > 0.0:
            shifted(poses, self._last, points, origin, p.integrate_min_shift * self.resolution,
                    mask)
        out = np.zeros(6, dtype=np.int64)
        start = 0
        while True:
            integrate_particles(start, mask, poses, points, origin, free, use_free, self.resolution,
                                self._cells, self.tiles, self.occ, self.nsat, self.tables,
                                self.refcount, self.free, self.meta, self.field_of, self.fields,
                                self.frc, self.ffree, self.fmeta, self._disk, self.halo, self.tr0,
                                self.tc0, self.shift, float(p.l_occ), float(p.l_free),
                                float(p.clip_min), float(p.clip_max), self._thr, out)
            code, i = int(out[0]), int(out[1])
            self.n_updates += int(np.count_nonzero(mask[start:i]))
            if code == DONE:
                break
            at = (scan.t, i, poses[i])
            if code == BAD_INPUT:
                self._bad_input(scan.t, i, poses[i])
            elif code == NEED_TABLES:
                self._ensure_tables(int(out[2]), int(out[3]), int(out[4]), int(out[5]), at)
            else:
                self._ensure_pool(int(out[2]), at)
            start = i
        moved = mask != 0
        self._last[moved] = poses[moved]
        k = self.k
        if self._hist_poses.shape[0] <= k:
            cap = max(64, 2 * k)
            hp = np.zeros((cap, self.n, 3), dtype=np.float64)
            hq = np.zeros((cap, self.n), dtype=np.int32)
            hp[:k] = self._hist_poses[:k]
            hq[:k] = self._hist_parents[:k]
            self._hist_poses, self._hist_parents = hp, hq
        self._hist_poses[k] = poses
        self._hist_parents[k] = (np.arange(self.n, dtype=np.int32) if self._pending is None
                                 else self._pending)
        self._pending = None
        if not 0 <= best < self.n:
            raise PluginError(f"mapper {self.name!r}: best particle {best} not in [0, {self.n})")
        self.best = int(best)
        self.k = k + 1
        self.peak_live = max(self.peak_live, self.live_tiles)

    def resampled(self, indices: np.ndarray) -> None:
        """New particle ``i`` takes old particle ``indices[i]``'s map (its tiles gain holders)."""
        idx = np.asarray(indices, dtype=np.int64)
        self._set_particles(idx.shape[0])
        counts = np.bincount(idx, minlength=self.n).astype(np.int64)
        self._retable(counts)
        self.tables = np.ascontiguousarray(self.tables[idx])
        self._last = np.ascontiguousarray(self._last[idx])
        prev = (np.arange(self.n, dtype=np.int32) if self._pending is None else self._pending)
        self._pending = np.ascontiguousarray(prev[idx], dtype=np.int32)

    def update_one(self, i: int, pose: np.ndarray, scan: Scan) -> None:
        """Integrate ``scan`` into particle ``i``'s map only (no ancestry row)."""
        if not 0 <= i < self.n:
            raise PluginError(f"mapper {self.name!r}: particle {i} not in [0, {self.n})")
        self._integrate(i, pose, self._scan_arrays(scan), scan.t)

    def update(self, pose: np.ndarray, scan: Scan) -> None:
        """The single-map contract: integrate into the best particle's map only (a loop
        closure's rebuild uses a fresh mapper with one particle)."""
        self.update_one(self.best, pose, scan)

    def release(self) -> None:
        """Drop every particle's map: all tiles return to the free list (their counts to 0)."""
        self._retable(np.zeros(self.n, dtype=np.int64))
        self.tables[:] = -1

    def _retable(self, counts: np.ndarray) -> None:
        retable(self.tables, counts, self.refcount, self.free, self.meta, self.field_of, self.frc,
                self.ffree, self.fmeta)

    # ------------------------------------------------------------------ reading

    def particle_path(self) -> np.ndarray:
        """``(scans, 3)`` poses of the best particle's ancestors, scan by scan."""
        k = self.k
        out = np.zeros((k, 3), dtype=np.float64)
        i = self.best
        for s in range(k - 1, -1, -1):
            out[s] = self._hist_poses[s, i]
            i = int(self._hist_parents[s, i])
        return out

    def view_of(self, i: int, box: tuple[float, float, float, float] | None = None) -> MapView:
        """Particle ``i``'s occupancy bitmap over the world box ``(x0, y0, x1, y1)`` (whole
        cells, the box's cells included), or over the tables' whole area. A fresh array."""
        t, r = self.tile, self.resolution
        _, rows, cols = self.tables.shape
        if rows == 0 or self.n_updates == 0:
            return MapView(GridGeometry(0.0, 0.0, r, (1, 1)), np.zeros((1, 1), np.uint8), empty=True)
        if box is None:
            r0, c0, h, w = 0, 0, rows * t, cols * t
        else:
            c0 = math.floor(box[0] / r) - self.tc0 * t
            r0 = math.floor(box[1] / r) - self.tr0 * t
            w = max(1, math.floor(box[2] / r) - self.tc0 * t - c0 + 1)
            h = max(1, math.floor(box[3] / r) - self.tr0 * t - r0 + 1)
        out = np.empty((h, w), dtype=np.uint8)
        crop(self.occ, self.tables[i], self.shift, r0, c0, out)
        geom = GridGeometry(x0=(self.tc0 * t + c0) * r, y0=(self.tr0 * t + r0) * r, resolution=r,
                            shape=(h, w))
        return ParticleView(geometry=geom, occupied=out, empty=False,
                            fields=lambda cut: self.fields_of(i, (r0, r0 + h - 1, c0, c0 + w - 1),
                                                              cut), maps=self)

    def fields_of(self, i: int, cells: tuple[int, int, int, int], cut: float) -> TileFields:
        """Particle ``i``'s likelihood field (clipped at ``cut`` cells) around the table-relative
        cells ``(r0, r1, c0, c1)`` (inclusive): the field pool gets room for the own field of
        every tile there (and one tile around) that has none, built when a refinement needs it.
        Valid until the maps change."""
        s = self.shift
        rect = np.array([[(cells[0] >> s) - 1, (cells[1] >> s) + 1,
                          (cells[2] >> s) - 1, (cells[3] >> s) + 1]], dtype=np.int64)
        fs, halo, lut = self.reserve_fields(cut, np.array([i]), rect)
        return TileFields(self.tables[i], rect[0], fs, s, halo, lut,
                          (self.tr0 * self.tile, self.tc0 * self.tile), self.resolution, cut)

    def reserve_fields(self, cut: float, particles: np.ndarray,
                       rects: np.ndarray) -> tuple[tuple, int, np.ndarray]:
        """Room in the field pool for every tile without a field in tile rectangle ``rects[k]``
        (table rows ``r0..r1``, columns ``c0..c1``, inclusive) of particle ``particles[k]``'s
        table, for fields clipped at ``cut`` cells; returns the kernels' ``fs`` tuple
        (:class:`.rbpf_field.TileFields`), the halo and the value table."""
        halo = max(1, math.ceil(cut - 1e-9))
        if halo > min(self.tile, 15):
            raise PluginError(f"mapper {self.name!r}: a likelihood field clipped at {cut:g} cells "
                              f"needs a halo of {halo} cells; at most {min(self.tile, 15)} "
                              "(tile_size and 15): use a smaller sigma or a coarser resolution")
        if halo != self.halo:
            self._reset_fields(halo)
        self._ensure_field_pool(fields_needed_all(
            self.tables, np.ascontiguousarray(particles, dtype=np.int64),
            np.ascontiguousarray(rects, dtype=np.int64), self.field_of))
        lut = self._luts.get(cut)
        if lut is None:
            lut = self._luts[cut] = sqrt_table(cut)
        return self.field_state(), halo, lut

    def field_state(self) -> tuple:
        """The field kernels' ``fs``: ``(field_of, fields, occ, frc, ffree, fmeta, span,
        logodds)``."""
        return (self.field_of, self.fields, self.occ, self.frc, self.ffree, self.fmeta, self._disk,
                self.tiles)

    def view(self) -> MapView:
        """The best particle's whole bitmap (a fresh array)."""
        return self.view_of(self.best)

    def grid(self) -> OccupancyGrid:
        """The best particle's log-odds map over the bounding box of its tiles."""
        return self.grid_of(self.best)

    def grid_of(self, i: int) -> OccupancyGrid:
        """Particle ``i``'s log-odds map over the bounding box of its tiles."""
        table = self.tables[i] if self.tables.shape[1] else np.full((0, 0), -1, np.int32)
        return tiled_grid(table, self.tiles, self.tr0, self.tc0, self.tile, self.resolution)

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        high = int(self.meta[HIGH])
        k = self.k
        return {
            "version": np.array(_STATE_VERSION, dtype=np.int64),
            "resolution": np.array(self.resolution, dtype=np.float64),
            "tile_size": np.array(self.tile, dtype=np.int64),
            "origin": np.array([self.tr0, self.tc0], dtype=np.int64),
            "tables": self.tables.copy(),
            "tiles": self.tiles[:high].copy(),
            "refcount": self.refcount[:high].copy(),
            "free": self.free[:int(self.meta[N_FREE])].copy(),
            "meta": self.meta.copy(),
            "hist_poses": self._hist_poses[:k].copy(),
            "hist_parents": self._hist_parents[:k].copy(),
            "pending": (np.zeros(0, np.int32) if self._pending is None else self._pending.copy()),
            "last": self._last.copy(),
            "counters": np.array([k, self.best, self.peak_live, self.n_updates], dtype=np.int64),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        try:
            version = int(state["version"])
            res = float(state["resolution"])
            tile = int(state["tile_size"])
            origin = np.asarray(state["origin"], dtype=np.int64)
            tables = np.array(state["tables"], dtype=np.int32)
            tiles = np.array(state["tiles"], dtype=np.float32)
            refcount = np.array(state["refcount"], dtype=np.int32)
            free = np.array(state["free"], dtype=np.int32)
            meta = np.array(state["meta"], dtype=np.int64)
            hist_poses = np.array(state["hist_poses"], dtype=np.float64)
            hist_parents = np.array(state["hist_parents"], dtype=np.int32)
            pending = np.array(state["pending"], dtype=np.int32)
            k, best, peak, n_updates = (int(v) for v in np.asarray(state["counters"]))
            if version not in (1, _STATE_VERSION):
                raise ConfigError(f"mapper {self.name!r}: checkpoint state version {version}, "
                                  f"expected {_STATE_VERSION} (or 1)")
            n = tables.shape[0]
            last = (np.array(state["last"], dtype=np.float64) if version >= 2
                    else np.full((n, 3), np.nan))
        except KeyError as e:
            raise ConfigError(f"mapper {self.name!r}: checkpoint state lacks {e.args[0]!r}") from None
        if res != self.resolution or tile != self.tile:
            raise ConfigError(f"mapper.params: checkpoint has resolution {res}, tile_size {tile}; "
                              f"the config has resolution {self.resolution}, tile_size {self.tile}")
        high = tiles.shape[0]
        if (tiles.shape[1:] != (tile, tile) or refcount.shape != (high,) or meta.shape != (4,)
                or int(meta[HIGH]) != high or free.shape != (int(meta[N_FREE]),)
                or (tables.size and int(tables.max()) >= high) or hist_poses.shape != (k, n, 3)
                or hist_parents.shape != (k, n) or pending.shape not in ((0,), (n,))
                or last.shape != (n, 3)):
            raise ConfigError(f"mapper {self.name!r}: inconsistent checkpoint state (pool/tables)")
        self._reset(n)
        self.tr0, self.tc0 = int(origin[0]), int(origin[1])
        self.tables = np.ascontiguousarray(tables)
        self._ensure_pool(high)
        self.tiles[:high] = tiles
        self.occ[:high] = tiles.astype(np.float64) > self._thr
        self.nsat[:high] = np.count_nonzero(tiles == np.float32(self.params.clip_min), axis=(1, 2))
        self.refcount[:high] = refcount
        self.free[:free.shape[0]] = free
        self.meta[:] = meta
        self._hist_poses, self._hist_parents = hist_poses, hist_parents
        self._pending = pending if pending.shape[0] else None
        self._last = np.ascontiguousarray(last)
        self.k, self.best, self.peak_live, self.n_updates = k, best, peak, n_updates
