"""The distance field of a map's bitmap, kept up to date from one match to the next.

:class:`FieldCache` gives :class:`.scanmatch.FieldMatcher` the clipped distance field of a crop of
the occupancy bitmap: at each cell centre, the Euclidean distance in cells to the centre of the
nearest occupied cell of the crop (OpenCV's exact transform), clipped at ``cut``.

Incremental refresh (``incremental``, for a clip below sqrt(37) cells: 3 sigma with sigma up to
two cells). The cache keeps the field of a *block* of the bitmap that holds the crop with room
around it, and the copy of the block's bitmap it was computed from. A refresh compares the live
bitmap with that copy and recomputes the field only at the cells within six cells of a cell whose
occupancy changed (:func:`.field_cache_kernels.refresh_cells`): on a lidar log a scan changes a
few dozen cells, so a refresh costs a pass over the block's bytes and a few thousand cells, not a
transform of the whole crop. The block is recomputed whole (OpenCV) when the crop leaves it or the
bitmap's geometry changes.

With ``lanes``, the cache also keeps the block's columns packed for the whole-cell search
(:func:`.field_search.pack_columns`), refreshed at the same cells.

The crop's field is then a view of the block's. The two agree wherever a cell is more than ``cut``
from an edge of the crop that is not an edge of the bitmap (a clipped value depends only on the
occupied cells within ``cut`` of it); nearer such an edge, the crop's own transform would not see
the occupied cells beyond it. The matcher reads the field only there: every endpoint lies at
least ``cut + 2`` cells inside the area it needs (see ``FieldMatcher._update_field``), and the map
normals read only which cells are occupied (a field value of 0).
"""

from __future__ import annotations

import cv2
import numpy as np

from pfslam.types import MapView

from pfslam.plugins.observation.field_cache_kernels import disc_offsets, refresh_cells, root_table
from pfslam.plugins.observation.field_search import pack_columns

__all__ = ["EXACT_CUT", "FieldCache", "as_bytes", "whole_field"]

# fields clipped below sqrt(37) cells refresh incrementally (see the module docstring)
EXACT_CUT = 6.05
_GROW = 64  # fewest cells of room the block leaves around the crop on every side
_TODO = 1 << 16  # cells one refresh recomputes at most (beyond: the block is recomputed whole)
_OFFSETS = disc_offsets()
_ROOTS = root_table()


def as_bytes(occupied: np.ndarray) -> np.ndarray:
    """The bitmap as C-contiguous bytes (the view's contract: uint8, 0 or 1)."""
    if occupied.dtype == np.bool_:
        occupied = occupied.view(np.uint8)
    elif occupied.dtype != np.uint8:
        occupied = (occupied != 0).astype(np.uint8)
    return np.ascontiguousarray(occupied)


def whole_field(occ: np.ndarray, cut: float) -> np.ndarray:
    """float32 distance field of the bitmap ``occ`` (cells to the nearest nonzero cell), clipped
    at ``cut``: OpenCV's exact transform."""
    field = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    np.minimum(field, cut, out=field)
    return field


class FieldCache:
    """The clipped distance field of crops of one growing bitmap (see the module docstring)."""

    def __init__(self) -> None:
        self.key: tuple | None = None  # ((x0, y0, resolution) of the bitmap, cut, lanes)
        self.block = (0, 0, 0, 0)  # rows s0..s1, cols t0..t1 of the bitmap (half-open)
        self.snap = np.zeros((0, 0), dtype=np.uint8)  # the block's bitmap the field came from
        self.values = np.zeros((0, 0), dtype=np.float32)  # the block's field
        self.lanes = 0  # the packed columns' cells per word (0: none)
        self.packed = np.zeros((0, 0), dtype=np.uint64)  # the block's columns (pack_columns)
        self._mark = np.zeros((0, 0), dtype=np.uint8)
        self._todo = np.zeros((0, 2), dtype=np.int64)
        self.rebuilds = 0  # whole transforms of a block (for tests and benchmarks)

    def field(self, view: MapView, box: tuple[int, int, int, int], key: tuple, cut: float,
              incremental: bool = True, refresh: bool = True, lanes: int = 0) -> np.ndarray:
        """The field of the bitmap's crop ``box`` (rows r0..r1, cols c0..c1, half-open) of
        ``view`` whose geometry is ``key``, clipped at ``cut`` cells; valid until the next call.
        With ``incremental`` (and ``cut`` < :data:`EXACT_CUT`), a view of the kept block's
        field, refreshed where the bitmap changed (not with ``refresh``: the caller knows that
        the bitmap has not changed since the last call), and the block's columns packed ``lanes``
        cells a word (:attr:`packed`, for the whole-cell search; 0: none); else the crop's own
        transform."""
        r0, r1, c0, c1 = box
        if not (incremental and cut < EXACT_CUT):
            self.key = None
            return whole_field(view.occupied[r0:r1, c0:c1], cut)
        occ = as_bytes(view.occupied)
        s0, s1, t0, t1 = self.block
        if (self.key != (key, cut, lanes) or not (s0 <= r0 and r1 <= s1 and t0 <= c0 and c1 <= t1)
                or s1 > occ.shape[0] or t1 > occ.shape[1]):
            self._rebuild(occ, box, key, cut, lanes)
        elif refresh and refresh_cells(occ, s0, t0, self.snap, self.values, self.packed, lanes,
                                       *_OFFSETS, _ROOTS, np.float32(cut), self._mark,
                                       self._todo) < 0:
            self._mark[:] = 0
            self._rebuild(occ, box, key, cut, lanes)
        s0, _, t0, _ = self.block
        return self.values[r0 - s0:r1 - s0, c0 - t0:c1 - t0]

    def _rebuild(self, occ: np.ndarray, box: tuple[int, int, int, int], key: tuple,
                 cut: float, lanes: int) -> None:
        r0, r1, c0, c1 = box
        g = max(_GROW, max(r1 - r0, c1 - c0) // 4)
        s0, s1 = max(0, r0 - g), min(occ.shape[0], r1 + g)
        t0, t1 = max(0, c0 - g), min(occ.shape[1], c1 + g)
        self.snap = occ[s0:s1, t0:t1].copy()
        self.values = whole_field(self.snap, cut)
        if self._mark.shape != self.snap.shape:
            self._mark = np.zeros(self.snap.shape, dtype=np.uint8)
        if self._todo.shape[0] == 0:
            self._todo = np.zeros((_TODO, 2), dtype=np.int64)
        if lanes > 0:
            if self.packed.shape != self.snap.shape:
                self.packed = np.zeros(self.snap.shape, dtype=np.uint64)
            pack_columns(self.snap, lanes, self.packed)
        else:
            self.packed = np.zeros((0, 0), dtype=np.uint64)
        self.block, self.key, self.lanes = (s0, s1, t0, t1), (key, cut, lanes), lanes
        self.rebuilds += 1

