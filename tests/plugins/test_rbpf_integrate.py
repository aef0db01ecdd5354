"""The rbpf mapper's integration: the ray walk that skips saturated tiles, the motion gate
(``integrate_min_shift``) and the proposal's crop boxes, each against a numpy reference."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.plugins.mapping.rbpf import RbpfMapper
from pfslam.plugins.mapping.rbpf_kernels import HIGH, shifted
from pfslam.plugins.observation.tilematch import particle_boxes
from pfslam.types import Scan
from tests.plugins.test_mapping import ReferenceMap, random_scan
from tests.plugins.test_rbpf import check_counts, dense, ref_dense

BOX = (-160, -160, 320, 320)  # global cells covering every scan below (|x|, |y| < 15 m)


def make(n: int, **kw) -> RbpfMapper:
    kw = {"resolution": 0.1, "tile_size": 8, "margin_tiles": 2, **kw}
    m = RbpfMapper(RbpfMapper.Params(**kw), rng=np.random.default_rng(0))
    m._set_particles(n)
    return m


def copied(ref: ReferenceMap) -> ReferenceMap:
    out = ReferenceMap(ref.p)
    out.cells = dict(ref.cells)
    return out


def saturated_counts(m: RbpfMapper) -> np.ndarray:
    high = int(m.meta[HIGH])
    return np.count_nonzero(m.tiles[:high] == np.float32(m.params.clip_min), axis=(1, 2))


def ring_scan(rng, beams=720, r0=4.5, r1=5.0) -> Scan:
    a = np.sort(rng.uniform(-np.pi, np.pi, beams))
    r = rng.uniform(r0, r1, beams)
    return Scan(t=0, points=np.stack([r * np.cos(a), r * np.sin(a)], 1), origin=np.zeros(2),
                free=np.zeros((0, 2)))


@pytest.mark.parametrize("seed", range(4))
def test_rays_through_saturated_tiles_equal_the_reference(seed):
    """Dense scans from about the same place drive the free space around it to clip_min; then
    long rays cross those tiles (skipped whole) and end beyond them. Every particle's map equals
    a cell-by-cell reference that was copied at each resampling, and each tile's count of
    saturated cells is its own."""
    rng = np.random.default_rng(seed)
    n = 3
    m = make(n)
    refs = [ReferenceMap(m.params) for _ in range(n)]
    for _ in range(12):
        pose = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-3, 3)])
        sc = ring_scan(rng)
        m.update_one(0, pose, sc)
        refs[0].update(pose, sc)
    live = m.refcount[:int(m.meta[HIGH])] > 0
    assert np.count_nonzero(saturated_counts(m)[live] == 64) >= 4  # whole tiles to skip
    m.resampled(np.zeros(n, dtype=np.int64))
    refs = [copied(refs[0]) for _ in range(n)]
    for k in range(30):
        i = int(rng.integers(0, n))
        pose = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)])
        sc = random_scan(rng, k=60, f=20, rmax=14.0)
        m.update_one(i, pose, sc)
        refs[i].update(pose, sc)
        if k % 9 == 8:
            idx = rng.integers(0, n, n)
            m.resampled(idx)
            refs = [copied(refs[j]) for j in idx]
    for j in range(n):
        np.testing.assert_array_equal(dense(m.grid_of(j), BOX), ref_dense(refs[j], BOX))
    live = m.refcount[:int(m.meta[HIGH])] > 0
    np.testing.assert_array_equal(m.nsat[:int(m.meta[HIGH])][live], saturated_counts(m)[live])
    check_counts(m)


def shifted_reference(poses, last, points, origin, min_shift):
    """The motion gate in numpy: the mean distance between the scan's points placed by the
    pose and by the last integrated pose."""
    pts = points if len(points) else origin.reshape(1, 2)
    out = np.zeros(len(poses), dtype=np.uint8)
    for i, (p, q) in enumerate(zip(poses, last)):
        if np.isnan(q[0]):
            out[i] = 1
            continue
        def place(x):
            c, s = np.cos(x[2]), np.sin(x[2])
            return np.stack([c * pts[:, 0] - s * pts[:, 1] + x[0],
                             s * pts[:, 0] + c * pts[:, 1] + x[1]], axis=1)
        d = np.linalg.norm(place(p) - place(q), axis=1).mean()
        out[i] = 0 if d < min_shift else 1
    return out


@pytest.mark.parametrize("seed", range(6))
def test_motion_gate_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    n = 40
    last = rng.uniform(-5, 5, (n, 3))
    last[::7] = np.nan
    poses = last + rng.normal(0, [0.05, 0.05, 0.01], (n, 3))
    poses[::7] = rng.uniform(-5, 5, (len(poses[::7]), 3))
    points = rng.uniform(-8, 8, (int(rng.integers(0, 50)), 2))
    origin = rng.uniform(-0.5, 0.5, 2)
    out = np.zeros(n, dtype=np.uint8)
    shifted(poses, last, points, origin, 0.05, out)
    expect = shifted_reference(poses, last, points, origin, 0.05)
    np.testing.assert_array_equal(out, expect)
    assert 0 < out.sum() < n  # both sides of the threshold occur
    poses[3] = np.nan  # a pose that is not finite integrates (and is refused there)
    shifted(poses, last, points, origin, 0.05, out)
    assert out[3] == 1


def test_a_particle_integrates_only_after_moving_the_shift():
    """integrate_min_shift = 2 cells (0.2 m): a particle that moved 0.1 m since its last
    integrated scan keeps its map; one that moved 0.3 m integrates; the last integrated pose
    follows resampling and the checkpoint; 0 integrates every scan."""
    pts = np.array([[3.0, 0.0], [0.0, 2.5], [-2.0, -1.0]])
    sc = Scan(t=0, points=pts, origin=np.zeros(2), free=np.zeros((0, 2)))
    m = make(2, integrate_min_shift=2.0)
    m.update_particles(np.zeros((2, 3)), sc, 0)
    before = [m.grid_of(j).log_odds.copy() for j in range(2)]
    m.update_particles(np.array([[0.1, 0.0, 0.0], [0.3, 0.0, 0.0]]), sc, 0)
    np.testing.assert_array_equal(m.grid_of(0).log_odds, before[0])
    assert not np.array_equal(m.grid_of(1).log_odds, before[1])
    np.testing.assert_array_equal(m._last, [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]])
    m.resampled(np.array([1, 1]))
    np.testing.assert_array_equal(m._last, [[0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    m2 = make(1, integrate_min_shift=2.0)
    m2.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(m2._last, m._last)
    every = make(1, integrate_min_shift=0.0)
    every.update_particles(np.zeros((1, 3)), sc, 0)
    once = every.grid_of(0).log_odds.copy()
    every.update_particles(np.zeros((1, 3)), sc, 0)
    assert not np.array_equal(every.grid_of(0).log_odds, once)
    assert every.n_updates == 2 and m.n_updates == 3


def boxes_reference(poses, pts, yaw_offsets, margin, res, org_r, org_c, s):
    """The crop boxes in numpy, as the loop over ``view_of`` computes them."""
    yaw = poses[:, 2:3] + yaw_offsets[None, :]
    c, sn = np.cos(yaw)[:, :, None], np.sin(yaw)[:, :, None]
    wx = c * pts[:, 0] - sn * pts[:, 1]
    wy = sn * pts[:, 0] + c * pts[:, 1]
    boxes = np.stack([wx.min(axis=(1, 2)) - margin, wy.min(axis=(1, 2)) - margin,
                      wx.max(axis=(1, 2)) + margin, wy.max(axis=(1, 2)) + margin], axis=1)
    boxes += np.concatenate([poses[:, :2], poses[:, :2]], axis=1)
    c0 = np.floor(boxes[:, 0] / res).astype(np.int64) - org_c
    r0 = np.floor(boxes[:, 1] / res).astype(np.int64) - org_r
    w = np.maximum(1, np.floor(boxes[:, 2] / res).astype(np.int64) - org_c - c0 + 1)
    h = np.maximum(1, np.floor(boxes[:, 3] / res).astype(np.int64) - org_r - r0 + 1)
    cells = np.stack([r0, c0, h, w], axis=1)
    rects = np.stack([(r0 >> s) - 1, ((r0 + h - 1) >> s) + 1, (c0 >> s) - 1,
                      ((c0 + w - 1) >> s) + 1], axis=1)
    return cells, rects, int((h * w).max())


@pytest.mark.parametrize("seed", range(8))
def test_particle_boxes_equal_numpy(seed):
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(1, 40)), int(rng.integers(1, 300))
    poses = np.c_[rng.uniform(-500, 500, (n, 2)), rng.uniform(-7, 7, n)]
    pts = rng.uniform(-80, 80, (k, 2))
    yaw = np.linspace(-0.1, 0.1, 13) if seed % 2 else np.zeros(1)
    res = 0.05 if seed < 4 else 0.1
    margin = 14 * res
    cells = np.zeros((n, 4), np.int64)
    rects = np.zeros((n, 4), np.int64)
    size = particle_boxes(poses, pts, yaw, margin, res, -3200, -4100, 5, cells, rects)
    e_cells, e_rects, e_size = boxes_reference(poses, pts, yaw, margin, res, -3200, -4100, 5)
    np.testing.assert_array_equal(cells, e_cells)
    np.testing.assert_array_equal(rects, e_rects)
    assert size == e_size


def test_floor_div_equals_integer_division():
    from pfslam.plugins.mapping.rbpf_kernels import _floor_div

    rng = np.random.default_rng(0)
    for _ in range(3000):
        den = int(rng.integers(1, 20000))
        num = int(rng.integers(0, 2 * den * 4000))
        assert _floor_div(num, den, 1.0 / den) == num // den
        k = num // den
        for edge in (k * den, k * den - 1 if k else 0, (k + 1) * den - 1):
            assert _floor_div(edge, den, 1.0 / den) == edge // den
