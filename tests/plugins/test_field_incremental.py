"""The incremental distance-field refresh gives exactly the field of a whole recomputation."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from pfslam.types import GridGeometry, MapView

from pfslam.plugins.observation.field_kernels import dirty_tiles
from pfslam.plugins.observation.scanmatch import FieldMatchSettings, FieldMatcher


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


def _dirty_reference(occ, old, di, dj, reach, tile, valid):
    """numpy version of dirty_tiles."""
    dirty = 1 - valid
    changed = 0
    for i in range(occ.shape[0]):
        for j in range(occ.shape[1]):
            oi, oj = i + di, j + dj
            if 0 <= oi < old.shape[0] and 0 <= oj < old.shape[1] and occ[i, j] != old[oi, oj]:
                changed += 1
                for ti in range(dirty.shape[0]):
                    for tj in range(dirty.shape[1]):
                        if (ti * tile <= i + reach and (ti + 1) * tile - 1 >= i - reach
                                and tj * tile <= j + reach and (tj + 1) * tile - 1 >= j - reach):
                            dirty[ti, tj] = 1
    return changed, dirty


@pytest.mark.parametrize("seed", range(4))
def test_dirty_tiles_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    old = (rng.random((50, 70)) < 0.05).astype(np.uint8)
    occ = (rng.random((45, 66)) < 0.05).astype(np.uint8)
    occ[:] = old[3:48, 2:68]
    flip = rng.integers(0, 45, 6), rng.integers(0, 66, 6)
    occ[flip] ^= 1
    valid = (rng.random((-(-45 // 8), -(-66 // 8))) < 0.7).astype(np.uint8)
    dirty = np.empty_like(valid)
    n = dirty_tiles(occ, old, 3, 2, 4, 8, valid, dirty)
    n_ref, dirty_ref = _dirty_reference(occ, old, 3, 2, 4, 8, valid)
    assert n == n_ref
    np.testing.assert_array_equal(dirty, dirty_ref)


@pytest.mark.parametrize("sigma_cells", [1.0, 2.0, 3.3])
def test_incremental_field_equals_whole_recomputation(sigma_cells):
    rng = np.random.default_rng(int(sigma_cells * 10))
    res = 0.05
    shape = (300, 260)
    bitmap = (rng.random(shape) < 0.01).astype(np.uint8)
    bitmap[100:104, 20:200] = 1  # a wall
    settings = FieldMatchSettings(sigma=sigma_cells * res, incremental_field=True)
    matcher = FieldMatcher(settings, rng=np.random.default_rng(0))
    geom = GridGeometry(x0=-1.0, y0=2.0, resolution=res, shape=shape)
    key = (geom.x0, geom.y0, res)
    cut = 3.0 * sigma_cells
    box = (40, 220, 30, 200)
    kept = 0
    for step in range(25):
        # the map changes (cells appear and disappear, some near the crop's edges) and the crop moves
        idx = rng.integers(0, shape[0], 30), rng.integers(0, shape[1], 30)
        bitmap[idx] ^= 1
        if step % 3 == 0:
            bitmap[box[0]:box[0] + 3, box[2] + 5:box[2] + 40] = 1
        dr, dc = rng.integers(-6, 7, 2)
        box = (max(0, box[0] + dr), min(shape[0], box[1] + dr + rng.integers(-2, 3)),
               max(0, box[2] + dc), min(shape[1], box[3] + dc))
        view = MapView(geometry=geom, occupied=bitmap)
        field = matcher._distance_field(view, box, key, cut)
        r0, r1, c0, c1 = box
        expect = _full(bitmap[r0:r1, c0:c1], cut)
        assert field.dtype == expect.dtype
        np.testing.assert_array_equal(field, expect)
        kept += matcher._occ.size > 0
        matcher._field, matcher._box, matcher._key = field, box, key
    # fields clipped at 3 sigma = 3 or 6 cells refresh incrementally; a wider one is recomputed
    assert kept == (25 if cut < 6.05 else 0)


def test_incremental_field_off_is_the_whole_recomputation():
    rng = np.random.default_rng(5)
    bitmap = (rng.random((80, 90)) < 0.02).astype(np.uint8)
    settings = replace(FieldMatchSettings(), incremental_field=False)
    matcher = FieldMatcher(settings, rng=np.random.default_rng(0))
    geom = GridGeometry(x0=0.0, y0=0.0, resolution=0.1, shape=bitmap.shape)
    field = matcher._distance_field(MapView(geometry=geom, occupied=bitmap), (5, 70, 3, 88),
                                    (0.0, 0.0, 0.1), 3.0)
    np.testing.assert_array_equal(field, _full(bitmap[5:70, 3:88], 3.0))
    assert math.isclose(float(field.max()), 3.0)
