"""The correlation observation model: numba kernel == numpy reference, pose recovery, determinism."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from pydantic import ValidationError

from pfslam.plugins.observation.correlation import CorrelationObservation, NoObservation
from pfslam.plugins.observation.kernels import candidate_ranks
from pfslam.types import GridGeometry, MapView, Scan

# --------------------------------------------------------------------------- numpy reference


def reference_scores(poses, points, occ, geom, yaw_offsets, search):
    """``(N, n_yaw, 2S+1, 2S+1)`` scores, written plainly: for each offset, numpy over points."""
    n = 2 * search + 1
    rows, cols = occ.shape
    out = np.zeros((len(poses), len(yaw_offsets), n, n), dtype=np.int64)
    px, py = points[:, 0], points[:, 1]
    for p, (x, y, yaw) in enumerate(poses):
        for j, off in enumerate(yaw_offsets):
            c, s = math.cos(yaw + off), math.sin(yaw + off)
            wx = c * px - s * py + x
            wy = s * px + c * py + y
            fc = (wx - geom.x0) / geom.resolution
            fr = (wy - geom.y0) / geom.resolution
            ok = (fc > -1e9) & (fc < 1e9) & (fr > -1e9) & (fr < 1e9)
            r_base = np.floor(fr[ok]).astype(np.int64)
            c_base = np.floor(fc[ok]).astype(np.int64)
            for iy in range(n):
                for ix in range(n):
                    rr = r_base + iy - search
                    cc = c_base + ix - search
                    inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
                    out[p, j, iy, ix] = int(np.sum(occ[rr[inside], cc[inside]] & 1))
    return out


def reference_best(scores, search):
    """The tie rule: max score; among equal scores the nearest yaw step to the middle, then the
    smallest dx^2 + dy^2, then the first in (yaw, dy, dx) order. Rows: (score, yaw index, dy, dx,
    score of the zero offset at the middle yaw)."""
    n_part, n_yaw, n, _ = scores.shape
    mid = (n_yaw - 1) // 2
    best = np.zeros((n_part, 5), dtype=np.int64)
    for p in range(n_part):
        cands = []
        for j in range(n_yaw):
            for iy in range(n):
                for ix in range(n):
                    dy, dx = iy - search, ix - search
                    cands.append((-scores[p, j, iy, ix], abs(j - mid), dy * dy + dx * dx, j, iy, ix))
        neg, _, _, j, iy, ix = min(cands)
        best[p] = (-neg, j, iy - search, ix - search, scores[p, mid, search, search])
    return best


# --------------------------------------------------------------------------- synthetic scenes


def random_case(rng, n_part=12, n_pts=60, rows=70, cols=90, density=0.2, res=0.5, spread=None):
    occ = (rng.random((rows, cols)) < density).astype(np.uint8)
    geom = GridGeometry(x0=-7.3, y0=4.1, resolution=res, shape=(rows, cols))
    xmin, xmax, ymin, ymax = geom.extent()
    spread = spread or (xmax - xmin, ymax - ymin)
    poses = np.stack([
        rng.uniform(xmin - 5, xmin + spread[0] + 5, n_part),
        rng.uniform(ymin - 5, ymin + spread[1] + 5, n_part),
        rng.uniform(-np.pi, np.pi, n_part),
    ], axis=1)
    r = rng.uniform(0.0, 30.0, n_pts)
    a = rng.uniform(-np.pi, np.pi, n_pts)
    points = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return poses, points, occ, geom


def make_obs(**kw) -> CorrelationObservation:
    return CorrelationObservation(CorrelationObservation.Params(**kw), rng=np.random.default_rng(0))


def one_per_chunk(obs: CorrelationObservation) -> CorrelationObservation:
    """One particle per work-buffer row, so that after a call (with one yaw candidate) the
    buffer ``obs._acc[p]`` holds every offset's score of particle ``p``."""
    obs.chunks_per_thread = 10**6
    obs.params.parallel_min_particles = 1
    return obs


def scan_of(points) -> Scan:
    return Scan(t=0, points=np.asarray(points, dtype=np.float64), origin=np.zeros(2),
                free=np.empty((0, 2)))


def city(rng, rows=240, cols=240, res=0.25):
    """Blocks with walls (1-cell outlines) and a few poles: a small city-like occupancy grid."""
    occ = np.zeros((rows, cols), dtype=np.uint8)
    for _ in range(14):
        r0, c0 = rng.integers(0, rows - 30), rng.integers(0, cols - 30)
        h, w = rng.integers(8, 30), rng.integers(8, 30)
        occ[r0, c0:c0 + w] = occ[r0 + h, c0:c0 + w] = 1
        occ[r0:r0 + h + 1, c0] = occ[r0:r0 + h + 1, c0 + w] = 1
    occ[rng.integers(0, rows, 40), rng.integers(0, cols, 40)] = 1
    return occ, GridGeometry(x0=-30.0, y0=-30.0, resolution=res, shape=(rows, cols))


def raycast(occ, geom, pose, n_beams=286, max_range=28.0):
    """Vehicle-frame endpoints of beams cast from ``pose`` through ``occ`` (fine steps)."""
    a = np.deg2rad(-5.0 + 190.0 / n_beams * np.arange(n_beams))
    t = np.arange(0.3, max_range, geom.resolution / 8)
    th = pose[2] + a
    wx = pose[0] + np.cos(th)[:, None] * t
    wy = pose[1] + np.sin(th)[:, None] * t
    rc = geom.cell_of(np.stack([wx, wy], axis=-1))
    inside = (rc[..., 0] >= 0) & (rc[..., 0] < occ.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < occ.shape[1])
    hit = np.zeros_like(inside)
    hit[inside] = occ[rc[..., 0][inside], rc[..., 1][inside]] != 0
    has = hit.any(axis=1)
    first = np.argmax(hit, axis=1)
    r = t[first[has]]
    return np.stack([r * np.cos(a[has]), r * np.sin(a[has])], axis=1)


# --------------------------------------------------------------------------- kernel == reference


@pytest.mark.parametrize("seed", range(6))
def test_scores_and_best_equal_reference_xy(seed):
    rng = np.random.default_rng(seed)
    search = [4, 1, 0, 3, 7, 9][seed]
    poses, points, occ, geom = random_case(rng, density=[0.2, 0.05, 0.5, 0.2, 0.3, 0.1][seed])
    obs = one_per_chunk(make_obs(search_xy=search))
    best = obs.score(poses, scan_of(points), MapView(geom, occ)).copy()
    ref = reference_scores(poses, points, occ, geom, obs.yaw_offsets, search)
    n = 2 * search + 1
    # with one yaw candidate the work buffer holds every offset's score: compare them all
    np.testing.assert_array_equal(obs._acc[: len(poses), :, :n], ref[:, 0])
    np.testing.assert_array_equal(best, reference_best(ref, search))


@pytest.mark.parametrize("seed", range(3))
def test_best_equals_reference_with_yaw(seed):
    rng = np.random.default_rng(100 + seed)
    poses, points, occ, geom = random_case(rng, n_part=8, n_pts=40, density=0.15)
    obs = make_obs(search_xy=3, search_yaw_deg=2.0 + seed, yaw_steps=[3, 5, 7][seed])
    best = obs.score(poses, scan_of(points), MapView(geom, occ)).copy()
    ref = reference_scores(poses, points, occ, geom, obs.yaw_offsets, 3)
    np.testing.assert_array_equal(best, reference_best(ref, 3))


def test_edge_cases_equal_reference():
    rng = np.random.default_rng(7)
    # a bitmap smaller than the window, a wide one narrower than the 8-byte reads, and a normal one
    for rows, cols in [(3, 5), (40, 9), (9, 40), (1, 1)]:
        occ = (rng.random((rows, cols)) < 0.5).astype(np.uint8)
        geom = GridGeometry(0.0, 0.0, 1.0, (rows, cols))
        # points exactly on cell borders, outside the grid, at the pose itself
        points = np.array([[0.0, 0.0], [1.0, 2.0], [-3.0, 0.5], [100.0, -100.0], [2.0, 2.0],
                           [0.5, 0.5], [-1e-12, 3.0], [5.0, 0.0]])
        poses = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 0.0], [-50.0, -50.0, 0.3],
                          [1.5, 1.5, np.pi / 2], [cols - 0.5, rows - 0.5, np.pi]])
        obs = one_per_chunk(make_obs(search_xy=4))
        best = obs.score(poses, scan_of(points), MapView(geom, occ)).copy()
        ref = reference_scores(poses, points, occ, geom, obs.yaw_offsets, 4)
        np.testing.assert_array_equal(obs._acc[: len(poses), :, :9], ref[:, 0])
        np.testing.assert_array_equal(best, reference_best(ref, 4))


def test_ties_go_to_the_zero_offset():
    obs = make_obs(search_xy=4)
    poses = np.array([[1.0, 1.0, 0.2], [3.0, -2.0, 1.0]])
    points = np.random.default_rng(0).uniform(-5, 5, (30, 2))
    geom = GridGeometry(-20.0, -20.0, 0.5, (80, 80))
    for fill in (0, 1):  # all free: every score 0; all occupied: every score K
        occ = np.full((80, 80), fill, dtype=np.uint8)
        best = obs.score(poses, scan_of(points), MapView(geom, occ))
        np.testing.assert_array_equal(best[:, 0], fill * len(points))
        np.testing.assert_array_equal(best[:, 1:4], 0)
        np.testing.assert_array_equal(best[:, 4], fill * len(points))


def test_long_scans_unpack_before_byte_lanes_overflow():
    # 600 points on the same occupied cell: every lane sums more than 255
    occ = np.ones((30, 30), dtype=np.uint8)
    geom = GridGeometry(0.0, 0.0, 1.0, (30, 30))
    points = np.tile([[3.2, 0.4]], (600, 1))
    obs = make_obs(search_xy=4)
    best = obs.score(np.array([[10.0, 10.0, 0.0]]), scan_of(points), MapView(geom, occ))
    assert best[0, 0] == 600
    np.testing.assert_array_equal(obs._acc[0, :, :9], 600)


# --------------------------------------------------------------------------- the model


@pytest.mark.parametrize("min_gain", [1, 3, 10])
def test_update_adds_score_over_temperature_and_moves_pose(min_gain):
    rng = np.random.default_rng(3)
    poses, points, occ, geom = random_case(rng, n_part=40, density=0.2)
    obs = make_obs(search_xy=4, search_yaw_deg=3.0, yaw_steps=5, temperature=2.5,
                   refine_min_gain=min_gain)
    lw = rng.normal(size=40)
    p0, lw0 = poses.copy(), lw.copy()
    ref = reference_best(reference_scores(poses, points, occ, geom, obs.yaw_offsets, 4), 4)
    obs.update(poses, lw, scan_of(points), MapView(geom, occ))
    np.testing.assert_array_equal(lw, lw0 + ref[:, 0] * (1.0 / 2.5))
    moved = ref[:, 0] - ref[:, 4] >= min_gain
    assert moved.any() and (~moved).any() or min_gain == 1
    np.testing.assert_array_equal(poses[:, 0], p0[:, 0] + np.where(moved, ref[:, 3], 0) * geom.resolution)
    np.testing.assert_array_equal(poses[:, 1], p0[:, 1] + np.where(moved, ref[:, 2], 0) * geom.resolution)
    dyaw = np.where(moved, obs.yaw_offsets[ref[:, 1]], 0.0)
    expect = np.where(dyaw == 0.0, p0[:, 2], (p0[:, 2] + dyaw + np.pi) % (2 * np.pi) - np.pi)
    np.testing.assert_allclose(poses[:, 2], expect, rtol=0, atol=1e-12)
    assert np.all(poses[:, 2] >= -np.pi) and np.all(poses[:, 2] < np.pi)


def test_refine_false_only_weights():
    rng = np.random.default_rng(4)
    poses, points, occ, geom = random_case(rng)
    obs = make_obs(refine=False)
    p0, lw = poses.copy(), np.zeros(len(poses))
    obs.update(poses, lw, scan_of(points), MapView(geom, occ))
    np.testing.assert_array_equal(poses, p0)
    assert np.any(lw > 0)


def test_empty_view_and_none_model_change_nothing():
    rng = np.random.default_rng(5)
    poses, points, occ, geom = random_case(rng)
    p0 = poses.copy()
    lw = np.zeros(len(poses))
    make_obs().update(poses, lw, scan_of(points), MapView(geom, occ, empty=True))
    NoObservation(NoObservation.Params(), rng=rng).update(poses, lw, scan_of(points), MapView(geom, occ))
    np.testing.assert_array_equal(poses, p0)
    np.testing.assert_array_equal(lw, 0.0)
    assert NoObservation.weights_particles is False and CorrelationObservation.weights_particles


def test_work_buffers_are_reused_and_grow():
    rng = np.random.default_rng(6)
    poses, points, occ, geom = random_case(rng, n_part=10, n_pts=50)
    obs = make_obs()
    view = MapView(geom, occ)
    obs.score(poses, scan_of(points), view)
    acc, base = obs._acc, obs._base
    obs.score(poses[:5], scan_of(points[:20]), view)
    assert obs._acc is acc and obs._base is base  # no per-scan allocation
    poses2, points2, _, _ = random_case(rng, n_part=30, n_pts=200)
    best = obs.score(poses2, scan_of(points2), view).copy()
    assert obs._base.shape[1] >= 200
    ref = reference_best(reference_scores(poses2, points2, occ, geom, obs.yaw_offsets, 4), 4)
    np.testing.assert_array_equal(best, ref)


def test_bool_and_int_bitmaps_are_accepted():
    rng = np.random.default_rng(8)
    poses, points, occ, geom = random_case(rng)
    obs = make_obs()
    ref = obs.score(poses, scan_of(points), MapView(geom, occ)).copy()
    for bm in (occ.astype(bool), occ.astype(np.int32) * 7):
        np.testing.assert_array_equal(obs.score(poses, scan_of(points), MapView(geom, bm)), ref)


def test_params_validation():
    with pytest.raises(ValidationError):
        CorrelationObservation.Params(search_yaw_deg=2.0, yaw_steps=4)
    with pytest.raises(ValidationError):
        CorrelationObservation.Params(search_yaw_deg=2.0, yaw_steps=1)
    with pytest.raises(ValidationError):
        CorrelationObservation.Params(temperature=0.0)
    with pytest.raises(ValidationError):
        CorrelationObservation.Params(serch_xy=3)
    r = candidate_ranks(3, 1)
    assert r[1, 1, 1] == 0 and sorted(r.ravel().tolist()) == list(range(27))


def test_registered(plugins):
    reg = plugins.registry
    assert {"correlation", "none"} <= set(reg.names("observation"))
    obs = reg.build("observation", {"name": "correlation", "params": {"search_xy": 2}})
    assert isinstance(obs, CorrelationObservation) and obs.search == 2


# --------------------------------------------------------------------------- behaviour


@pytest.mark.parametrize("offset_cells", [(2, -1), (-3, 3), (0, 4), (-4, -2)])
def test_recovers_a_known_pose_offset(offset_cells):
    rng = np.random.default_rng(11)
    occ, geom = city(rng)
    res = geom.resolution
    true = np.array([0.3, -0.7, 0.4])
    points = raycast(occ, geom, true)
    assert len(points) > 150
    n = 20
    poses = np.tile(true, (n, 1))
    poses[:, 0] += offset_cells[1] * res + rng.uniform(-0.3, 0.3, n) * res
    poses[:, 1] += offset_cells[0] * res + rng.uniform(-0.3, 0.3, n) * res
    obs = make_obs(search_xy=4)
    lw = np.zeros(n)
    obs.update(poses, lw, scan_of(points), MapView(geom, occ))
    err = np.abs(poses[:, :2] - true[:2]) / res
    assert np.all(err <= 1.0), err.max()


def test_recovers_a_yaw_offset():
    rng = np.random.default_rng(12)
    occ, geom = city(rng)
    true = np.array([1.1, 0.2, -0.8])
    points = raycast(occ, geom, true)
    poses = np.tile(true, (6, 1))
    poses[:, 2] += np.deg2rad(np.array([2.0, -2.0, 1.0, -1.0, 3.0, -3.0]))
    poses[:, 0] += 0.25
    obs = make_obs(search_xy=3, search_yaw_deg=3.0, yaw_steps=7)
    obs.update(poses, np.zeros(6), scan_of(points), MapView(geom, occ))
    assert np.all(np.abs(np.rad2deg(poses[:, 2] - true[2])) <= 0.5 + 1e-9)
    assert np.all(np.abs(poses[:, :2] - true[:2]) <= geom.resolution)


def test_the_true_pose_scores_best():
    rng = np.random.default_rng(13)
    occ, geom = city(rng)
    true = np.array([-0.5, 0.9, 2.0])
    points = raycast(occ, geom, true)
    poses = np.tile(true, (40, 1))
    poses[1:, :2] += rng.normal(0, 1.5, (39, 2))  # beyond the ±1 m window for most
    lw = np.zeros(40)
    make_obs(search_xy=4, refine=False).update(poses, lw, scan_of(points), MapView(geom, occ))
    assert lw[0] == lw.max()


def test_identical_with_one_and_two_threads_and_any_chunking():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    rng = np.random.default_rng(14)
    poses, points, occ, geom = random_case(rng, n_part=200, n_pts=286, rows=200, cols=200,
                                           spread=(20.0, 20.0))
    obs = make_obs(search_xy=4, search_yaw_deg=1.0, yaw_steps=3)
    old = numba.get_num_threads()
    out = []
    try:
        # one thread, the parallel kernel with any chunking, and the serial kernel on 2 threads
        for nt, per_thread, min_parallel in ((1, 4, 1), (2, 4, 1), (1, 1, 1), (2, 1000, 1),
                                             (2, 3, 1), (2, 4, 10**6)):
            numba.set_num_threads(nt)
            obs.chunks_per_thread = per_thread  # chunking of the particles must not matter either
            obs.params.parallel_min_particles = min_parallel
            p, lw = poses.copy(), np.zeros(len(poses))
            obs.update(p, lw, scan_of(points), MapView(geom, occ))
            out.append((p, lw))
    finally:
        numba.set_num_threads(old)
    for p, lw in out[1:]:
        np.testing.assert_array_equal(p, out[0][0])
        np.testing.assert_array_equal(lw, out[0][1])


# --------------------------------------------------------------------------- sub-cell refinement


def _room_segments():
    """Walls of a 8 m x 6 m room with an off-centre box in it: every direction is constrained."""
    box = [(0.0, 0.0), (8.0, 0.0), (8.0, 6.0), (0.0, 6.0)]
    inner = [(5.0, 1.0), (6.2, 1.0), (6.2, 1.8), (5.0, 1.8)]
    segs = []
    for poly in (box, inner):
        for k in range(len(poly)):
            segs.append((poly[k], poly[(k + 1) % len(poly)]))
    return segs


def _room_scene(res=0.05):
    """The room's bitmap (the cells the walls pass through; the grid is laid so that the walls
    run through cell centres, where the field puts them) and its walls."""
    segs = _room_segments()
    geom = GridGeometry(x0=-1.0 - 0.5 * res, y0=-1.0 - 0.5 * res, resolution=res,
                        shape=(int(8.0 / res), int(10.0 / res)))
    occ = np.zeros(geom.shape, dtype=np.uint8)
    for (ax, ay), (bx, by) in segs:
        t = np.linspace(0.0, 1.0, 2000)
        c = np.floor((ax + t * (bx - ax) - geom.x0) / res).astype(int)
        r = np.floor((ay + t * (by - ay) - geom.y0) / res).astype(int)
        occ[r, c] = 1
    return geom, occ, segs


def _ray_cast(pose, segs, n_beams=181):
    """Vehicle-frame endpoints of a 360-degree scan from ``pose`` against the walls."""
    x, y, yaw = pose
    pts = []
    for a in np.linspace(-np.pi, np.pi, n_beams, endpoint=False):
        ux, uy = math.cos(yaw + a), math.sin(yaw + a)
        best = np.inf
        for (ax, ay), (bx, by) in segs:
            ex, ey = bx - ax, by - ay
            den = ux * (-ey) - uy * (-ex)
            if abs(den) < 1e-12:
                continue
            wx, wy = ax - x, ay - y
            t = (wx * (-ey) - wy * (-ex)) / den
            s = (ux * wy - uy * wx) / den
            if t > 0.0 and 0.0 <= s <= 1.0:
                best = min(best, t)
        if np.isfinite(best):
            pts.append((best * math.cos(a), best * math.sin(a)))
    return np.asarray(pts)


def _crop(view, box):
    g = view.geometry
    rows, cols = view.occupied.shape
    c0 = max(0, math.floor((box[0] - g.x0) / g.resolution))
    r0 = max(0, math.floor((box[1] - g.y0) / g.resolution))
    c1 = min(cols, math.floor((box[2] - g.x0) / g.resolution) + 1)
    r1 = min(rows, math.floor((box[3] - g.y0) / g.resolution) + 1)
    occ = np.ascontiguousarray(view.occupied[r0:r1, c0:c1])
    return MapView(GridGeometry(g.x0 + c0 * g.resolution, g.y0 + r0 * g.resolution, g.resolution,
                                occ.shape), occ)


def _pose_error(pose, truth):
    dyaw = (pose[2] - truth[2] + math.pi) % (2 * math.pi) - math.pi
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1]), abs(dyaw)


def test_subcell_refinement_beats_the_whole_cell_search():
    """On a synthetic room, each particle's whole-cell match (0.05 m, 1 deg steps) is refined by
    the field to a pose nearer the truth, in position and in yaw, and weighted by the field score
    at the refined pose."""
    geom, occ, segs = _room_scene()
    full = MapView(geom, occ)
    truth = np.array([2.613, 3.327, math.radians(20.37)])
    scan = scan_of(_ray_cast(truth, segs))
    starts = truth + np.array([[0.11, -0.08, math.radians(2.6)],
                               [-0.07, 0.06, math.radians(-3.4)],
                               [0.013, 0.018, math.radians(0.45)]])
    kw = dict(search_xy=4, search_yaw_deg=6.0, yaw_steps=13, refine_min_gain=1, temperature=10.0)
    cell = starts.copy()
    lw_cell = np.zeros(len(starts))
    make_obs(**kw).update_per_particle(cell, lw_cell, scan, lambda i, box: _crop(full, box))
    fine = starts.copy()
    lw_fine = np.zeros(len(starts))
    make_obs(subcell=True, **kw).update_per_particle(fine, lw_fine, scan,
                                                     lambda i, box: _crop(full, box))
    for i in range(len(starts)):
        cell_xy, cell_yaw = _pose_error(cell[i], truth)
        fine_xy, fine_yaw = _pose_error(fine[i], truth)
        assert fine_xy < 0.5 * cell_xy and fine_xy < 0.01, (i, cell_xy, fine_xy)
        assert fine_yaw < 0.5 * cell_yaw and fine_yaw < math.radians(0.2), (i, cell_yaw, fine_yaw)
    # the weights are the field scores over the temperature: at most one per endpoint
    assert np.all(lw_fine > 0.0) and np.all(lw_fine <= scan.points.shape[0] / 10.0)
    # the single-map update refines the same way against the whole map
    one = starts.copy()
    make_obs(subcell=True, **kw).update(one, np.zeros(len(starts)), scan, full)
    np.testing.assert_allclose(one, fine, atol=1e-9)


def test_subcell_needs_refine():
    with pytest.raises(ValidationError, match="subcell needs refine"):
        CorrelationObservation.Params(subcell=True, refine=False)


def test_subcell_max_range_refines_on_the_near_endpoints_only():
    """With ``subcell_max_range``, the field score counts only the endpoints within that range
    (so the weight is at most their number over the temperature), and the pose is still refined
    below the whole-cell search's error."""
    geom, occ, segs = _room_scene()
    full = MapView(geom, occ)
    truth = np.array([2.613, 3.327, math.radians(20.37)])
    scan = scan_of(_ray_cast(truth, segs))
    near = int(np.sum(np.hypot(scan.points[:, 0], scan.points[:, 1]) <= 3.0))
    assert 0 < near < scan.points.shape[0]
    kw = dict(search_xy=4, search_yaw_deg=6.0, yaw_steps=13, refine_min_gain=1, temperature=10.0)
    start = truth + np.array([[0.11, -0.08, math.radians(2.6)]])
    cell = start.copy()
    make_obs(**kw).update_per_particle(cell, np.zeros(1), scan, lambda i, box: _crop(full, box))
    pose, lw = start.copy(), np.zeros(1)
    make_obs(subcell=True, subcell_max_range=3.0, **kw).update_per_particle(
        pose, lw, scan, lambda i, box: _crop(full, box))
    assert 0.0 < lw[0] <= near / 10.0 + 1e-9
    cell_xy, cell_yaw = _pose_error(cell[0], truth)
    fine_xy, fine_yaw = _pose_error(pose[0], truth)
    assert fine_xy < 0.5 * cell_xy and fine_yaw < 0.5 * cell_yaw, (cell_xy, fine_xy, cell_yaw, fine_yaw)
