"""The incremental distance-field refresh gives exactly the field of a whole recomputation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pfslam.types import GridGeometry, MapView

from pfslam.plugins.observation.field_cache import EXACT_CUT, FieldCache
from pfslam.plugins.observation.field_cache_kernels import disc_offsets, refresh_cells, root_table


def _full(occ: np.ndarray, cut: float) -> np.ndarray:
    f = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.minimum(f, cut)


def test_opencv_transform_is_exact_up_to_36_squared_cells():
    """What the incremental refresh relies on: OpenCV's precise transform gives the correctly
    rounded float32 root of the exact squared distance wherever that is at most 36 cells."""
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(1)
    for _ in range(60):
        shape = tuple(int(v) for v in rng.integers(20, 300, 2))
        occ = (rng.random(shape) < rng.choice([0.0005, 0.002, 0.01, 0.05])).astype(np.uint8)
        if not occ.any():
            continue
        got = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        _, idx = distance_transform_edt(occ == 0, return_indices=True)
        ii, jj = np.indices(shape)
        d2 = (idx[0] - ii) ** 2 + (idx[1] - jj) ** 2
        near = d2 <= 36
        np.testing.assert_array_equal(got[near], np.sqrt(d2[near].astype(np.float32)))
        assert (got[~near] > 6.05).all()


def test_disc_offsets_and_roots():
    di, dj, q = disc_offsets()
    assert len(q) == 113 and q[0] == 0 and (np.diff(q) >= 0).all()
    np.testing.assert_array_equal(q, di * di + dj * dj)
    assert q.max() == 36
    roots = root_table()
    assert roots.dtype == np.float32 and roots[36] == 6.0 and roots[2] == np.float32(math.sqrt(2))


def _full_of(bitmap, box, cut):
    r0, r1, c0, c1 = box
    return _full(bitmap[r0:r1, c0:c1], cut)


def _interior(box, shape, cut):
    """The cells of the crop ``box`` farther than ``cut`` from every crop edge that is not an edge
    of the bitmap: where the crop's own field and the field of any block around it agree."""
    r0, r1, c0, c1 = box
    m = int(math.ceil(cut))
    return (slice(0 if r0 == 0 else m, (r1 - r0) if r1 == shape[0] else (r1 - r0) - m),
            slice(0 if c0 == 0 else m, (c1 - c0) if c1 == shape[1] else (c1 - c0) - m))


@pytest.mark.parametrize("sigma_cells", [1.0, 2.0, 3.3])
def test_incremental_field_equals_whole_recomputation(sigma_cells):
    """Cells appear and disappear (some near the crop's and the block's edges) and the crop
    moves: the kept block's field stays OpenCV's transform of the block, and the crop's field
    agrees with the crop's own transform wherever the matcher reads it."""
    rng = np.random.default_rng(int(sigma_cells * 10))
    res = 0.05
    shape = (400, 360)
    bitmap = (rng.random(shape) < 0.01).astype(np.uint8)
    bitmap[100:104, 20:200] = 1  # a wall
    cache = FieldCache()
    geom = GridGeometry(x0=-1.0, y0=2.0, resolution=res, shape=shape)
    key = (geom.x0, geom.y0, res)
    cut = 3.0 * sigma_cells
    box = (140, 260, 130, 240)
    for step in range(40):
        n = 30
        idx = rng.integers(0, shape[0], n), rng.integers(0, shape[1], n)
        bitmap[idx] ^= 1
        if step % 3 == 0:
            bitmap[box[0]:box[0] + 3, box[2] + 5:box[2] + 40] = 1
            s0, s1, t0, t1 = cache.block
            if s1 > s0:  # cells on the block's own edges
                bitmap[s0, t0:t1:7] ^= 1
                bitmap[s0:s1:5, t1 - 1] ^= 1
        dr, dc = rng.integers(-12, 13, 2)
        box = (max(0, box[0] + dr), min(shape[0], box[1] + dr + rng.integers(-2, 3)),
               max(0, box[2] + dc), min(shape[1], box[3] + dc))
        view = MapView(geometry=geom, occupied=bitmap)
        field = cache.field(view, box, key, cut)
        expect = _full_of(bitmap, box, cut)
        assert field.dtype == expect.dtype and field.shape == expect.shape
        if cut < EXACT_CUT:
            inner = _interior(box, shape, cut)
            np.testing.assert_array_equal(field[inner], expect[inner])
            np.testing.assert_array_equal(cache.values, _full_of(bitmap, cache.block, cut))
            np.testing.assert_array_equal(cache.snap, bitmap[cache.block[0]:cache.block[1],
                                                             cache.block[2]:cache.block[3]])
        else:
            # the crop's own transform; beyond 36 squared cells OpenCV's root may differ by one
            # float32 step between two transforms of the same image (its SIMD paths depend on
            # the buffers), which is why wider fields are not refreshed incrementally
            np.testing.assert_array_max_ulp(field, expect, maxulp=1)
    # fields clipped at 3 sigma = 3 or 6 cells refresh incrementally: the block is transformed
    # whole only when the crop leaves it
    if cut < EXACT_CUT:
        assert 1 <= cache.rebuilds <= 12
    else:
        assert cache.rebuilds == 0


def test_refresh_of_an_unchanged_bitmap_changes_nothing():
    rng = np.random.default_rng(3)
    bitmap = (rng.random((200, 150)) < 0.03).astype(np.uint8)
    geom = GridGeometry(x0=0.0, y0=0.0, resolution=0.05, shape=bitmap.shape)
    cache = FieldCache()
    view = MapView(geometry=geom, occupied=bitmap)
    first = cache.field(view, (20, 180, 10, 140), (0.0, 0.0, 0.05), 6.0).copy()
    again = cache.field(view, (20, 180, 10, 140), (0.0, 0.0, 0.05), 6.0)
    np.testing.assert_array_equal(first, again)
    assert cache.rebuilds == 1


def test_bool_bitmap_refreshes_like_bytes():
    rng = np.random.default_rng(4)
    bitmap = rng.random((120, 130)) < 0.02
    geom = GridGeometry(x0=0.0, y0=0.0, resolution=0.05, shape=bitmap.shape)
    cache = FieldCache()
    cache.field(MapView(geometry=geom, occupied=bitmap), (0, 120, 0, 130), (0.0, 0.0, 0.05), 4.0)
    bitmap[60, 60] = not bitmap[60, 60]
    field = cache.field(MapView(geometry=geom, occupied=bitmap), (0, 120, 0, 130),
                        (0.0, 0.0, 0.05), 4.0)
    np.testing.assert_array_equal(field, _full(bitmap.astype(np.uint8), 4.0))
    assert cache.rebuilds == 1


def test_a_new_geometry_recomputes_the_block():
    bitmap = np.zeros((100, 100), dtype=np.uint8)
    bitmap[50, 50] = 1
    cache = FieldCache()
    geom = GridGeometry(x0=0.0, y0=0.0, resolution=0.05, shape=bitmap.shape)
    cache.field(MapView(geometry=geom, occupied=bitmap), (10, 90, 10, 90), (0.0, 0.0, 0.05), 6.0)
    grown = np.zeros((164, 100), dtype=np.uint8)
    grown[64:] = bitmap
    grown[70, 20] = 1
    geom2 = GridGeometry(x0=0.0, y0=-3.2, resolution=0.05, shape=grown.shape)
    field = cache.field(MapView(geometry=geom2, occupied=grown), (74, 154, 10, 90),
                        (0.0, -3.2, 0.05), 6.0)
    np.testing.assert_array_equal(field[6:-6, 6:-6], _full(grown[74:154, 10:90], 6.0)[6:-6, 6:-6])
    assert cache.rebuilds == 2


def test_incremental_field_off_is_the_whole_recomputation():
    rng = np.random.default_rng(5)
    bitmap = (rng.random((80, 90)) < 0.02).astype(np.uint8)
    cache = FieldCache()
    geom = GridGeometry(x0=0.0, y0=0.0, resolution=0.1, shape=bitmap.shape)
    field = cache.field(MapView(geometry=geom, occupied=bitmap), (5, 70, 3, 88),
                        (0.0, 0.0, 0.1), 3.0, incremental=False)
    np.testing.assert_array_equal(field, _full(bitmap[5:70, 3:88], 3.0))
    assert math.isclose(float(field.max()), 3.0) and cache.rebuilds == 0


@pytest.mark.parametrize("cap", [4, 60, 1 << 14])
def test_refresh_cells_against_opencv_and_its_limit(cap):
    """Cells appear and disappear next to each other (a freed cell's neighbours recomputed, a new
    one spread): the field is OpenCV's; with a small work buffer the refresh gives up (-1)."""
    rng = np.random.default_rng(cap)
    occ = (rng.random((90, 110)) < 0.04).astype(np.uint8)
    occ[30:33, 10:100] = 1
    snap = occ.copy()
    field = _full(snap, 6.0)
    live = occ.copy()
    live[31, 20:60] = 0  # part of the wall goes
    live[50:52, 40:45] = 1  # a new block appears
    idx = rng.integers(0, 90, 40), rng.integers(0, 110, 40)
    live[idx] ^= 1
    mark = np.zeros(snap.shape, dtype=np.uint8)
    todo = np.zeros((cap, 2), dtype=np.int64)
    empty = np.zeros((0, 0), dtype=np.uint64)
    n = refresh_cells(live, 0, 0, snap, field, empty, 0, *disc_offsets(), root_table(),
                      np.float32(6.0), mark, todo)
    if cap < 1000:
        assert n == -1
    else:
        assert n == int((live != occ).sum())
        np.testing.assert_array_equal(snap, live)
        np.testing.assert_array_equal(field, _full(live, 6.0))
        assert not mark.any()


def test_a_refresh_past_the_limit_recomputes_the_block():
    rng = np.random.default_rng(9)
    bitmap = (rng.random((400, 400)) < 0.02).astype(np.uint8)
    geom = GridGeometry(x0=0.0, y0=0.0, resolution=0.05, shape=bitmap.shape)
    cache = FieldCache()
    box, key = (50, 350, 50, 350), (0.0, 0.0, 0.05)
    cache.field(MapView(geometry=geom, occupied=bitmap), box, key, 6.0)
    bitmap[:] = (rng.random(bitmap.shape) < 0.5).astype(np.uint8)  # ~80,000 cells change
    field = cache.field(MapView(geometry=geom, occupied=bitmap), box, key, 6.0)
    assert cache.rebuilds == 2 and not cache._mark.any()
    np.testing.assert_array_equal(cache.values, _full_of(bitmap, cache.block, 6.0))
    inner = _interior(box, bitmap.shape, 6.0)
    np.testing.assert_array_equal(field[inner], _full_of(bitmap, box, 6.0)[inner])
