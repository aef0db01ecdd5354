"""The rbpf mapper's tile-local likelihood fields: each kernel against a numpy (or OpenCV)
reference, the fields' sharing and invalidation under copy-on-write, and the refinement on them
against the dense-field refinement of the likelihood-field model."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pfslam.errors import PluginError
from pfslam.plugins.mapping.rbpf import RbpfMapper
from pfslam.plugins.mapping.rbpf_field import (EMPTY, F_LIVE, F_NFREE, FAR, NONE, disk,
                                               tile_sqdist)
from pfslam.plugins.observation.field_kernels import refine_serial
from pfslam.types import Scan
from tests.plugins.test_mapping import random_scan


def make(n: int, **kw) -> RbpfMapper:
    kw = {"resolution": 0.1, "tile_size": 8, "margin_tiles": 2, **kw}
    m = RbpfMapper(RbpfMapper.Params(**kw), rng=np.random.default_rng(0))
    m._set_particles(n)
    return m


def room_scan(n: int = 240, half: float = 3.0) -> Scan:
    """Endpoints on the walls of a square room (plus a pillar) seen from its centre."""
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    t = half / np.max(np.abs(d), axis=1)
    pts = d * t[:, None]
    pillar = np.array([[1.0, 1.0], [1.1, 1.0], [1.0, 1.1], [1.1, 1.1]])
    return Scan(t=0, points=np.vstack([pts, pillar]), origin=np.zeros(2), free=np.zeros((0, 2)))


def ref_sqdist(occ_tile: np.ndarray, halo: int) -> np.ndarray:
    """Brute force: least squared distance to an occupied cell, FAR beyond the halo."""
    t = occ_tile.shape[0]
    out = np.full((t + 2 * halo, t + 2 * halo), FAR, dtype=np.int64)
    ii, jj = np.mgrid[-halo:t + halo, -halo:t + halo]
    for a, b in zip(*np.nonzero(occ_tile)):
        d2 = (ii - a) ** 2 + (jj - b) ** 2
        out = np.where(d2 <= halo * halo, np.minimum(out, d2), out)
    return out


@pytest.mark.parametrize("halo", [1, 3, 6, 8])
def test_tile_sqdist_equals_brute_force(halo):
    rng = np.random.default_rng(halo)
    off = disk(halo)
    d = np.arange(-halo, halo + 1)
    inside = d[:, None] ** 2 + d[None, :] ** 2 <= halo * halo
    np.testing.assert_array_equal(off, np.abs(np.where(inside, d[None, :], 0)).max(axis=1))
    for density in (0.0, 0.02, 0.2):
        occ = (rng.random((16, 16)) < density).astype(np.uint8)
        out = np.zeros((16 + 2 * halo,) * 2, dtype=np.uint8)
        n = tile_sqdist(occ, off, halo, out)
        assert n == int(occ.sum())
        np.testing.assert_array_equal(out, ref_sqdist(occ, halo))


def dense_occ(m: RbpfMapper, i: int) -> np.ndarray:
    """Particle i's occupancy over the whole table (table-relative cells)."""
    return m.view_of(i).occupied


@pytest.mark.parametrize("cut", [6.0, 3.5, 2.0])
def test_tile_field_equals_the_distance_transform_of_the_whole_map(cut):
    """Sampled at every cell centre, the field assembled from the tiles' own fields equals
    OpenCV's exact distance transform of the particle's whole bitmap, clipped at ``cut``."""
    rng = np.random.default_rng(1)
    m = make(2, resolution=0.1, tile_size=8)
    for _ in range(6):
        pose = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3)])
        m.update_one(0, pose, random_scan(rng, 60))
    occ = dense_occ(m, 0)
    h, w = occ.shape
    ref = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    ref = np.minimum(ref, np.float32(cut))
    tf = m.fields_of(0, (0, h - 1, 0, w - 1), cut)
    r, c = np.mgrid[0:h, 0:w]
    res = m.resolution
    x = (c.ravel() + m.tc0 * m.tile + 0.5) * res
    y = (r.ravel() + m.tr0 * m.tile + 0.5) * res
    got = tf.values(np.stack([x, y], axis=1)).reshape(h, w)
    # the transform does not see past the bitmap's edge, the tiles see no tile there: the same
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    # between centres: bilinear in the four neighbours
    u = rng.uniform(1, w - 2, 200)
    v = rng.uniform(1, h - 2, 200)
    j, i = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - j, v - i
    bil = ((1 - b) * ((1 - a) * ref[i, j] + a * ref[i, j + 1])
           + b * ((1 - a) * ref[i + 1, j] + a * ref[i + 1, j + 1]))
    xy = np.stack([(u + m.tc0 * m.tile + 0.5) * res, (v + m.tr0 * m.tile + 0.5) * res], axis=1)
    np.testing.assert_allclose(tf.values(xy), bil, rtol=0, atol=1e-5)


def check_fields(m: RbpfMapper) -> None:
    """Every field's count equals the live tiles holding it; the free list holds the others;
    every field equals its tile's own transform (:func:`tile_sqdist`, tested by brute force)."""
    high = int(m.fmeta[0])
    live_tiles = np.flatnonzero(m.refcount[:int(m.meta[0])] > 0)
    held = m.field_of[live_tiles]
    counts = np.bincount(held[held >= 0], minlength=high)[:high]
    np.testing.assert_array_equal(m.frc[:high], counts)
    free = m.ffree[:int(m.fmeta[F_NFREE])]
    assert len(set(free.tolist())) == free.size and np.all(counts[free] == 0)
    assert int(m.fmeta[F_LIVE]) == int(np.count_nonzero(counts))
    assert free.size + int(m.fmeta[F_LIVE]) == high
    # a held field is its tile's own (stamped in place, stamped into a copy, or built)
    own = np.zeros(m.fields.shape[1:], dtype=np.uint8)
    for t in live_tiles:
        f = m.field_of[t]
        if f >= 0:
            tile_sqdist(m.occ[t], m._disk, m.halo, own)
            np.testing.assert_array_equal(m.fields[f], own)
        elif f == EMPTY:
            assert not m.occ[t].any()


def whole_field(m: RbpfMapper, i: int, cut: float) -> np.ndarray:
    """Particle i's field sampled at every cell centre of its table (which builds the fields
    that the samples read), and the same from OpenCV's transform of its bitmap."""
    h, w = m.tables.shape[1] * m.tile, m.tables.shape[2] * m.tile
    r, c = np.mgrid[0:h, 0:w]
    xy = np.stack([(c.ravel() + m.tc0 * m.tile + 0.5) * m.resolution,
                   (r.ravel() + m.tr0 * m.tile + 0.5) * m.resolution], axis=1)
    got = m.fields_of(i, (0, h - 1, 0, w - 1), cut).values(xy).reshape(h, w)
    occ = dense_occ(m, i)
    ref = np.minimum(cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2,
                                           cv2.DIST_MASK_PRECISE), np.float32(cut))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    return got


def test_fields_are_shared_after_resampling_and_dropped_on_an_occupancy_change():
    rng = np.random.default_rng(2)
    m = make(3)
    for _ in range(4):
        m.update_one(0, np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0]),
                     random_scan(rng, 40))
    m.resampled(np.array([0, 0, 0]))
    ref0 = whole_field(m, 0, 3.0)
    built = int(m.fmeta[3])
    assert built > 0
    check_fields(m)
    # the copies hold the same tiles: sampling their fields builds nothing more
    for i in (1, 2):
        whole_field(m, i, 3.0)
    assert int(m.fmeta[3]) == built
    held = m.field_of[m.tables[0][m.tables[0] >= 0]]
    assert np.all((held >= 0) | (held == EMPTY))
    # particle 1 writes: its copied tiles share the fields until a cell changes occupancy
    m.update_one(1, np.array([0.3, -0.2, 0.5]), random_scan(rng, 40))
    check_fields(m)
    changed = (m.tables[1] != m.tables[0]) & (m.tables[0] >= 0)
    assert changed.any()
    occ0, occ1 = m.occ[m.tables[0][changed]], m.occ[m.tables[1][changed]]
    same = np.all(occ0 == occ1, axis=(1, 2))
    f0, f1 = m.field_of[m.tables[0][changed]], m.field_of[m.tables[1][changed]]
    assert np.all(f1[same] == f0[same]) and (~same).any()
    # a tile that lost an occupied cell drops its field; one that only gained some stamps them
    # into a copy of the shared field (check_fields: every field equals its tile's transform)
    lost = np.any((occ0 == 1) & (occ1 == 0), axis=(1, 2))
    copied = ~same & ~lost & (f0 >= 0)
    assert np.all(f1[lost] == NONE) and lost.any()
    assert np.all(f1[copied] >= 0) and np.all(f1[copied] != f0[copied]) and copied.any()
    # particle 0's field is untouched; particle 1's rebuilt field is its map's transform
    np.testing.assert_array_equal(whole_field(m, 0, 3.0), ref0)
    whole_field(m, 1, 3.0)
    check_fields(m)
    # particles dying return their tiles' fields to the free list
    m.resampled(np.array([2, 2, 2]))
    check_fields(m)
    m.release()
    check_fields(m)
    assert int(m.fmeta[F_LIVE]) == 0


def test_newly_occupied_cells_are_stamped_into_a_field_held_alone():
    """A tile that alone holds its field keeps it through cells becoming occupied (they are
    stamped in), and the field still equals the transform of the map."""
    rng = np.random.default_rng(4)
    m = make(1)
    m.update_one(0, np.zeros(3), random_scan(rng, 60))
    whole_field(m, 0, 3.0)
    for _ in range(3):
        slots = np.unique(m.tables[0][m.tables[0] >= 0])
        kept, before = m.field_of[slots].copy(), m.occ[slots].copy()
        built = int(m.fmeta[3])
        m.update_one(0, np.array([rng.uniform(-.5, .5), rng.uniform(-.5, .5), 0.0]),
                     random_scan(rng, 60))
        check_fields(m)
        gained = np.any((m.occ[slots] == 1) & (before == 0), axis=(1, 2))
        lost = np.any((m.occ[slots] == 0) & (before == 1), axis=(1, 2))
        stamped = gained & ~lost & (kept >= 0)
        assert stamped.any() and np.all(m.field_of[slots][stamped] == kept[stamped])
        assert np.all(m.field_of[slots][lost] == NONE)
        whole_field(m, 0, 3.0)
        assert int(m.fmeta[3]) - built <= np.count_nonzero(m.field_of[slots] >= 0)


def test_a_field_wider_than_the_halo_allows_is_a_clear_error():
    m = make(1, tile_size=8)
    m.update_one(0, np.zeros(3), room_scan())
    with pytest.raises(PluginError, match="halo"):
        m.fields_of(0, (0, 1, 0, 1), 9.5)


def dense_logodds(m: RbpfMapper, i: int) -> np.ndarray:
    """Particle i's log-odds over the whole table (0 where a tile is missing)."""
    rows, cols = m.tables.shape[1:]
    t = m.tile
    out = np.zeros((rows * t, cols * t), dtype=np.float32)
    for a in range(rows):
        for b in range(cols):
            if m.tables[i, a, b] >= 0:
                out[a * t:(a + 1) * t, b * t:(b + 1) * t] = m.tiles[m.tables[i, a, b]]
    return out


@pytest.mark.parametrize("known_only", [False, True])
def test_refine_on_tiles_equals_the_dense_field_refinement(known_only):
    """The Gauss-Newton refinement on a particle's tile fields gives the pose and score of the
    likelihood-field kernel on the dense clipped distance transform of the same map."""
    m = make(1, resolution=0.05, tile_size=16)
    scan = room_scan()
    for _ in range(3):
        m.update_one(0, np.zeros(3), scan)
    occ = dense_occ(m, 0)
    h, w = occ.shape
    sigma, cut = 2.0, 6.0  # cells
    field = np.minimum(cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2,
                                             cv2.DIST_MASK_PRECISE), np.float32(cut))
    res = m.resolution
    ox, oy = (m.tc0 * m.tile + 0.5) * res, (m.tr0 * m.tile + 0.5) * res
    pts = np.ascontiguousarray(scan.points)
    tf = m.fields_of(0, (0, h - 1, 0, w - 1), cut)
    rng = np.random.default_rng(3)
    starts = np.column_stack([rng.uniform(-0.12, 0.12, 12), rng.uniform(-0.12, 0.12, 12),
                              rng.uniform(-0.05, 0.05, 12)])
    dense = starts.copy()
    scores = np.zeros(len(starts))
    known = ((dense_logodds(m, 0) != 0) if known_only else np.ones(field.shape)).astype(np.uint8)
    if known_only:  # the room's walls, but not the pillar's far side, were observed
        assert 0 < known.mean() < 1
    # (the degeneracy test off: its anchors are not read)
    refine_serial(dense, starts.copy(), pts, np.zeros_like(pts), np.ones(len(pts), np.uint8), known,
                  True, field, ox, oy, 1 / res, 0.5 / sigma ** 2, cut, 1 / 0.1 ** 2,
                  1 / math.radians(1) ** 2, 10, 0.5 * res, math.radians(0.5), 0.0, 0.0, scores)
    for k, start in enumerate(starts):
        pose = start.copy()
        score = tf.refine(pose, pts, sigma_cells=sigma, iterations=10, prior_xy=0.1,
                          prior_yaw=math.radians(1), max_step_xy=0.5 * res,
                          max_step_yaw=math.radians(0.5), known_only=known_only)
        np.testing.assert_allclose(pose, dense[k], rtol=0, atol=1e-9)
        assert score == pytest.approx(scores[k], abs=1e-8)
    # and it aligns: every start ends near the true pose (the origin)
    assert np.max(np.abs(dense[:, :2])) < 0.03


@pytest.mark.parametrize("subcell", [True, False])
def test_one_kernel_call_equals_the_loop_over_view_of(subcell):
    """The correlation model's tiled path (all particles in one kernel) gives, bit for bit,
    the poses and weights of its loop over ``view_of`` one particle at a time."""
    import copy
    import dataclasses

    from pfslam.plugins.observation.correlation import CorrelationObservation

    rng = np.random.default_rng(7)
    m = make(6, resolution=0.05, tile_size=16)
    scan = room_scan()
    for _ in range(3):
        m.update_particles(np.tile([0.0, 0.0, 0.0], (6, 1)) + rng.normal(0, 0.02, (6, 3)), scan, 0)
    m.resampled(np.array([0, 0, 1, 2, 2, 5]))
    obs = CorrelationObservation(CorrelationObservation.Params(
        search_xy=4, search_yaw_deg=3.0, yaw_steps=7, refine_min_gain=1, temperature=10.0,
        subcell=subcell), rng=np.random.default_rng(0))
    poses = np.column_stack([rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.1, 0.1, 6),
                             rng.uniform(-0.03, 0.03, 6)])
    probe = room_scan(180)
    a_poses, a_w = poses.copy(), np.zeros(6)
    ma = copy.deepcopy(m)
    obs.update_per_particle(a_poses, a_w, probe, ma.view_of)
    b_poses, b_w = poses.copy(), np.zeros(6)
    mb = copy.deepcopy(m)
    obs.update_per_particle(b_poses, b_w, probe,
                            lambda i, box: dataclasses.replace(mb.view_of(i, box), maps=None))
    np.testing.assert_array_equal(a_poses, b_poses)
    np.testing.assert_array_equal(a_w, b_w)
    assert np.any(a_poses != poses) and np.all(a_w > 0)


def test_fields_needed_equals_numpy_count():
    from pfslam.plugins.mapping.rbpf_field import fields_needed, fields_needed_all

    rng = np.random.default_rng(8)
    tables = rng.integers(-1, 20, (3, 5, 6)).astype(np.int32)
    field_of = rng.choice([NONE, EMPTY, 0, 1, 2], 20).astype(np.int32)
    rects = np.array([[-1, 2, 1, 9], [0, 4, 0, 5], [3, 3, -2, 0]], dtype=np.int64)
    total = 0
    for k, (a0, a1, b0, b1) in enumerate(rects):
        sub = tables[k, max(a0, 0):min(a1, 4) + 1, max(b0, 0):min(b1, 5) + 1]
        expect = int(np.count_nonzero((sub >= 0) & (field_of[np.maximum(sub, 0)] == NONE)))
        assert fields_needed(tables[k], field_of, a0, a1, b0, b1) == expect
        total += expect
    assert fields_needed_all(tables, np.arange(3), rects, field_of) == total
