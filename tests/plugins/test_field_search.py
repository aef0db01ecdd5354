"""The field matcher's whole-cell search gives the correlation model's moves bit for bit, from the
bitmap or from packed columns, on one thread or several."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from pfslam.types import GridGeometry, MapView, Scan

from pfslam.plugins.observation.field_cache import FieldCache
from pfslam.plugins.observation.field_cache_kernels import disc_offsets, refresh_cells, root_table
from pfslam.plugins.observation.field_search import (coarse_search, coarse_search_parallel,
                                                     pack_columns)
from pfslam.plugins.observation.kernels import (apply_best, buffer_width, candidate_ranks,
                                                correlate_serial)
from pfslam.plugins.observation.scanmatch import FieldMatcher, FieldMatchSettings, PathChooser

RES = 0.05


def _offsets(half_deg: float, steps: int) -> np.ndarray:
    offs = np.linspace(-math.radians(half_deg), math.radians(half_deg), steps)
    offs[(steps - 1) // 2] = 0.0
    return offs


def _reference(poses, points, occ, x0, y0, yaw_offsets, search, min_gain):
    """The correlation model's kernels: score every candidate, then move by the best."""
    n = 2 * search + 1
    rank = candidate_ranks(len(yaw_offsets), search)
    acc = np.zeros((1, n, buffer_width(search)), dtype=np.int32)
    base = np.zeros((1, points.shape[0]), dtype=np.int64)
    best = np.zeros((poses.shape[0], 5), dtype=np.int32)
    correlate_serial(poses, points, occ, x0, y0, RES, yaw_offsets, search, rank, acc, base, best)
    out = poses.copy()
    apply_best(out, np.zeros(poses.shape[0]), best, yaw_offsets, RES, 1.0, True, min_gain)
    return out


def _world(seed, shape=(160, 150), n_poses=40, n_points=120):
    rng = np.random.default_rng(seed)
    occ = (rng.random(shape) < 0.03).astype(np.uint8)
    occ[40:42, 10:140] = 1
    occ[20:150, 70:72] = 1
    x0, y0 = -1.0, 0.5
    # poses spread over the whole bitmap, some near (and past) its edges
    poses = np.column_stack([x0 + rng.uniform(-0.3, shape[1] * RES + 0.3, n_poses),
                             y0 + rng.uniform(-0.3, shape[0] * RES + 0.3, n_poses),
                             rng.uniform(-math.pi, math.pi, n_poses)])
    ang = rng.uniform(-math.pi, math.pi, n_points)
    rad = rng.uniform(0.2, 4.0, n_points)
    points = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    return occ, x0, y0, poses, points


@pytest.mark.parametrize("search,half_deg,steps", [(4, 6.0, 13), (2, 0.0, 1), (3, 2.0, 5), (6, 3.0, 3)])
@pytest.mark.parametrize("seed", range(3))
def test_coarse_search_equals_the_correlation_kernels(seed, search, half_deg, steps):
    occ, x0, y0, poses, points = _world(seed)
    yaw = _offsets(half_deg, steps) if half_deg > 0 else np.zeros(1)
    rank = candidate_ranks(len(yaw), search)
    want = _reference(poses, points, occ, x0, y0, yaw, search, 2)
    empty = np.zeros((0, 0), dtype=np.uint64)
    got = poses.copy()
    coarse_search(got, points, occ, empty, 0, 0, x0, y0, RES, yaw, search, rank, 2)
    np.testing.assert_array_equal(got, want)
    assert (got != poses).any()
    n = 2 * search + 1
    if n <= 9:
        # packed columns of a block inside the bitmap: windows outside it read the bitmap
        s0, s1, t0, t1 = 17, 140, 9, 131
        packed = np.zeros((s1 - s0, t1 - t0), dtype=np.uint64)
        pack_columns(np.ascontiguousarray(occ[s0:s1, t0:t1]), n, packed)
        got = poses.copy()
        coarse_search(got, points, occ, packed, s0, t0, x0, y0, RES, yaw, search, rank, 2)
        np.testing.assert_array_equal(got, want)
        got = poses.copy()
        coarse_search_parallel(got, points, occ, packed, s0, t0, x0, y0, RES, yaw, search, rank, 2)
        np.testing.assert_array_equal(got, want)


def test_pack_columns_and_their_refresh():
    rng = np.random.default_rng(7)
    snap = (rng.random((30, 40)) < 0.2).astype(np.uint8)
    packed = np.zeros(snap.shape, dtype=np.uint64)
    pack_columns(snap, 9, packed)
    for i, j in [(0, 0), (5, 31), (29, 39), (12, 35), (25, 3)]:
        want = sum(int(snap[i + b, j]) << (7 * b) for b in range(9) if i + b < 30)
        assert int(packed[i, j]) == want
    # refresh_cells keeps the packed columns in step with the bitmap
    occ = snap.copy()
    occ[rng.integers(0, 30, 25), rng.integers(0, 40, 25)] ^= 1
    field = np.zeros(snap.shape, dtype=np.float32)
    mark = np.zeros(snap.shape, dtype=np.uint8)
    todo = np.zeros((1 << 14, 2), dtype=np.int64)
    n = refresh_cells(occ, 0, 0, snap, field, packed, 9, *disc_offsets(), root_table(),
                      np.float32(6.0), mark, todo)
    assert n > 0 and not mark.any()
    expect = np.zeros_like(packed)
    pack_columns(occ, 9, expect)
    np.testing.assert_array_equal(packed, expect)


def _matcher(**kw):
    settings = FieldMatchSettings(sigma=0.1, iterations=10, prior_xy=0.1, prior_yaw_deg=1.0,
                                  endpoints="own", refresh_every=1, coarse_search_xy=4,
                                  coarse_search_yaw_deg=6.0, coarse_yaw_steps=13,
                                  coarse_min_gain=3, **kw)
    return FieldMatcher(settings, rng=np.random.default_rng(0))


def _scenes(seed, steps=6):
    occ, x0, y0, poses, points = _world(seed, shape=(300, 280), n_poses=60, n_points=150)
    geom = GridGeometry(x0=x0, y0=y0, resolution=RES, shape=occ.shape)
    rng = np.random.default_rng(seed + 100)
    poses = np.column_stack([rng.normal(x0 + 7.0, 0.2, 60), rng.normal(y0 + 7.5, 0.2, 60),
                             rng.normal(0.3, 0.05, 60)])
    for _ in range(steps):
        occ[rng.integers(0, 300, 40), rng.integers(0, 280, 40)] ^= 1
        yield MapView(geometry=geom, occupied=occ, known=np.ones_like(occ)), poses.copy(), \
            Scan(t=0, points=points, origin=np.zeros(2), free=np.zeros((0, 2)))


@pytest.mark.parametrize("seed", range(2))
def test_matcher_same_with_and_without_packed_rows(seed):
    """The packed columns (refreshed with the field at every match) against the whole-bitmap
    search (incremental field off: no cache at all)."""
    fast, plain = _matcher(), _matcher(incremental_field=False)
    for view, poses, scan in _scenes(seed):
        a, b = poses.copy(), poses.copy()
        sa, sb = fast.match(a, scan, view), plain.match(b, scan, view)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)
    assert isinstance(fast._cache, FieldCache) and fast._cache.packed.size > 0


def test_matcher_same_on_one_and_two_threads():
    before = numba.get_num_threads()
    results = []
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            m = _matcher(parallel_min_particles=1, parallel_auto=False)
            out = []
            for view, poses, scan in _scenes(5):
                out.append((poses, m.match(poses, scan, view)))
            results.append(out)
    finally:
        numba.set_num_threads(before)
    for (pa, sa), (pb, sb) in zip(*results):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(sa, sb)


def test_path_chooser_times_both_paths_then_keeps_the_faster():
    ch = PathChooser(keep=3, probe_every=10, margin=0.9)
    seen = []
    for _ in range(6):  # warm-up: each path's first call is not counted, then alternate
        par = ch.pick()
        seen.append(par)
        ch.record(par, 0.001 if par else 0.004, 10)
    assert seen.count(True) == 3 and seen.count(False) == 3
    picks = []
    for _ in range(20):
        par = ch.pick()
        picks.append(par)
        ch.record(par, 0.001 if par else 0.004, 10)
    # the faster path, and the slower one again every probe_every calls
    assert picks.count(False) == 2 and picks.count(True) == 18
    for _ in range(10):  # the parallel path turns slow (a busy machine): one thread wins
        ch.record(True, 0.009, 10)
    assert ch.pick() is False
    for _ in range(10):  # nearly as fast is not enough: one thread leaves a core free
        ch.record(True, 0.0037, 10)
    assert ch.pick() is False


def test_matcher_auto_paths_give_the_one_thread_results():
    """With parallel_auto the matcher switches between the paths as it times them; every match
    equals the one-thread matcher's."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs 2 numba threads")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        auto = _matcher(parallel_min_particles=1, parallel_auto=True)
        serial = _matcher(parallel_min_particles=10_000)
        for seed in (5, 6):
            for view, poses, scan in _scenes(seed, steps=10):
                a, b = poses.copy(), poses.copy()
                got, want = auto.match(a, scan, view), serial.match(b, scan, view)
                np.testing.assert_array_equal(got, want)
                np.testing.assert_array_equal(a, b)
        assert auto.paths["search"].calls[True] >= 2 and auto.paths["search"].calls[False] >= 2
        assert auto.paths["refine"].calls[True] >= 2 and auto.paths["refine"].calls[False] >= 2
    finally:
        numba.set_num_threads(before)
