"""The likelihood-field observation model: kernel == numpy reference, sub-cell pose recovery,
unknown cells ignored, serial == parallel, and a filter run on the exact box room."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from pfslam import config as cfgmod
from pfslam.manager import load_plugins
from pfslam.plugins.mapping.logodds import LogOddsMapper
from pfslam.plugins.observation.field import LikelihoodFieldObservation
from pfslam.plugins.observation.field_kernels import (common_known, field_score, map_normals,
                                                      scan_normals)
from pfslam.runner import run
from pfslam.types import GridGeometry, MapView, Scan

from ..framework.helpers import BOX_CONFIG, box_plugin

RES = 0.25


def _cells(pose, points, ox, oy, res):
    """Fractional field indices (u, v) of the endpoints under ``pose``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    u = (c * points[:, 0] - s * points[:, 1] + pose[0] - ox) / res
    v = (s * points[:, 0] + c * points[:, 1] + pose[1] - oy) / res
    return u, v


def reference_common_known(poses, points, known, ox, oy, res):
    """1 where the endpoint's cell (nearest centre) is known under every pose, numpy."""
    use = np.ones(len(points), dtype=bool)
    rows, cols = known.shape
    for pose in poses:
        u, v = _cells(pose, points, ox, oy, res)
        i, j = np.floor(v + 0.5).astype(np.int64), np.floor(u + 0.5).astype(np.int64)
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        ok = np.zeros(len(points), dtype=bool)
        ok[inside] = known[i[inside], j[inside]] != 0
        use &= ok
    return use.astype(np.uint8)


def reference_score(pose, points, use, field, ox, oy, res, sigma, cut):
    """``sum exp(-d^2 / 2 sigma^2)`` over the used endpoints nearer than ``cut``, plainly."""
    u, v = _cells(pose, points, ox, oy, res)
    rows, cols = field.shape
    total = 0.0
    for uk, vk, ok in zip(u, v, use):
        if not ok or not (0 <= uk < cols - 1 and 0 <= vk < rows - 1):
            continue  # outside the field: as far as the cut
        j0, i0 = int(uk), int(vk)
        a, b = uk - j0, vk - i0
        d = ((1 - b) * ((1 - a) * field[i0, j0] + a * field[i0, j0 + 1])
             + b * ((1 - a) * field[i0 + 1, j0] + a * field[i0 + 1, j0 + 1]))
        if d < cut:
            total += math.exp(-d * d / (2 * sigma * sigma))
    return total


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernels_equal_numpy_references(seed):
    rng = np.random.default_rng(seed)
    field = rng.uniform(0.0, 3.0, (40, 50)).astype(np.float32)
    known = (rng.uniform(size=field.shape) < 0.9).astype(np.uint8)
    points = rng.uniform(-8.0, 8.0, (300, 2))
    poses = np.c_[rng.uniform(3, 9, 4), rng.uniform(3, 7, 4), rng.uniform(-np.pi, np.pi, 4)]
    use = np.zeros(len(points), dtype=np.uint8)
    n = common_known(poses, points, known, 0.1, -0.2, 1.0 / RES, use)
    want_use = reference_common_known(poses, points, known, 0.1, -0.2, RES)
    np.testing.assert_array_equal(use, want_use)
    assert n == want_use.sum() and 0 < n < len(points)
    for pose in poses:
        got = field_score(pose, points, np.zeros_like(points), use, known, False, field, 0.1, -0.2, 1.0 / RES, 0.5, 3.0)
        want = reference_score(pose, points, use, field, 0.1, -0.2, RES, 1.0, 3.0)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
        # endpoints: own -- the known cells under this pose alone
        got = field_score(pose, points, np.zeros_like(points), use, known, True, field, 0.1, -0.2, 1.0 / RES, 0.5, 3.0)
        own = reference_common_known(pose[None], points, known, 0.1, -0.2, RES)
        want = reference_score(pose, points, own, field, 0.1, -0.2, RES, 1.0, 3.0)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def reference_surface_score(pose, points, normals, use, field, ox, oy, res, sigma, cut):
    """The score with the surface residual ``r = d * (R n . grad d / |grad d|)``, plainly."""
    u, v = _cells(pose, points, ox, oy, res)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rows, cols = field.shape
    total = 0.0
    for k, (uk, vk, ok) in enumerate(zip(u, v, use)):
        if not ok or not (0 <= uk < cols - 1 and 0 <= vk < rows - 1):
            continue
        j0, i0 = int(uk), int(vk)
        a, b = uk - j0, vk - i0
        f00, f01, f10, f11 = field[i0, j0], field[i0, j0 + 1], field[i0 + 1, j0], field[i0 + 1, j0 + 1]
        d = (1 - b) * ((1 - a) * f00 + a * f01) + b * ((1 - a) * f10 + a * f11)
        du = (1 - b) * (f01 - f00) + b * (f11 - f10)
        dv = (1 - a) * (f10 - f00) + a * (f11 - f01)
        r = d
        n = normals[k]
        if (n[0] != 0 or n[1] != 0) and math.hypot(du, dv) > 1e-9:
            wx, wy = c * n[0] - s * n[1], s * n[0] + c * n[1]
            r = d * (wx * du + wy * dv) / math.hypot(du, dv)
        if d < cut:
            total += math.exp(-r * r / (2 * sigma * sigma))
    return total


@pytest.mark.parametrize("seed", [0, 1])
def test_surface_score_equals_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    field = rng.uniform(0.0, 3.0, (40, 50)).astype(np.float32)
    known = np.ones(field.shape, np.uint8)
    points = rng.uniform(-8.0, 8.0, (300, 2))
    ang = rng.uniform(-np.pi, np.pi, 300)
    normals = np.c_[np.cos(ang), np.sin(ang)]
    normals[::3] = 0.0  # a third without a normal: the point residual
    use = np.ones(300, np.uint8)
    for pose in np.c_[rng.uniform(3, 9, 3), rng.uniform(3, 7, 3), rng.uniform(-np.pi, np.pi, 3)]:
        got = field_score(pose, points, normals, use, known, False, field, 0.1, -0.2, 1.0 / RES, 0.5, 3.0)
        want = reference_surface_score(pose, points, normals, use, field, 0.1, -0.2, RES, 1.0, 3.0)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
        # differs from the point residual wherever a normal is given
        assert got != pytest.approx(field_score(pose, points, np.zeros_like(points), use, known, False,
                                                field, 0.1, -0.2, 1.0 / RES, 0.5, 3.0), rel=1e-3)


WALLS = [((10.125, 0.0), (10.125, 100.0)), ((60.125, 0.0), (60.125, 100.0)),
         ((0.0, 15.125), (100.0, 15.125)), ((0.0, 70.125), (100.0, 70.125)),
         ((20.0, 20.0), (50.0, 60.0))]


def _room():
    """Occupied cells on five walls whose straight parts run along cell centres, a scan of them
    from ``true`` (vehicle frame), and the view."""
    occ = np.zeros((400, 400), np.uint8)
    for a, b in WALLS:
        t = np.linspace(0.0, 1.0, 4000, endpoint=False)[:, None]
        p = np.asarray(a) + t * (np.asarray(b) - np.asarray(a))
        occ[(p[:, 1] / RES).astype(int), (p[:, 0] / RES).astype(int)] = 1
    true = np.array([35.0, 40.0, 0.3])
    pts = []
    for th in np.linspace(-np.pi, np.pi, 720, endpoint=False):
        d = np.array([math.cos(th + true[2]), math.sin(th + true[2])])
        best = np.inf
        for a, b in WALLS:
            a, b = np.asarray(a), np.asarray(b)
            m = np.array([d, a - b]).T
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            t, s = np.linalg.solve(m, a - true[:2])
            if t > 0 and 0 <= s <= 1:
                best = min(best, t)
        if best < 80:
            pts.append(best * np.array([math.cos(th), math.sin(th)]))
    sc = Scan(t=0, points=np.array(pts), origin=np.zeros(2), free=np.zeros((0, 2)))
    return MapView(GridGeometry(0.0, 0.0, RES, occ.shape), occ), true, sc


def make(**kw):
    return LikelihoodFieldObservation(LikelihoodFieldObservation.Params(**kw),
                                      rng=np.random.default_rng(0))


def test_refines_to_a_fraction_of_a_cell():
    view, true, sc = _room()
    rng = np.random.default_rng(1)
    start = true + np.c_[rng.normal(0, 0.15, (20, 2)), rng.normal(0, math.radians(0.5), 20)]
    poses, lw = start.copy(), np.zeros(20)
    obs = make(prior_xy=0.05, prior_yaw_deg=0.5, iterations=8)
    obs.update(poses, lw, sc, view)
    err = np.abs(poses - true)
    # a fifth of a cell at worst (the diagonal wall is a staircase of cells), 1.5 cm on average
    assert err[:, :2].max() < 0.2 * RES and err[:, :2].mean() < 0.015
    assert np.degrees(err[:, 2]).max() < 0.02
    assert np.abs(start - true)[:, :2].mean() > 0.08  # it had something to do
    # the weight is the smooth count of endpoints on walls: nearly all of them
    assert lw.min() * obs.params.temperature > 0.95 * len(sc.points)


def test_strong_damping_holds_the_predicted_pose():
    view, true, sc = _room()
    start = true + np.array([0.1, -0.1, 0.003])
    loose, tight = start[None].copy(), start[None].copy()
    make(prior_xy=0.05).update(loose, np.zeros(1), sc, view)
    make(prior_xy=1e-4, prior_yaw_deg=1e-4).update(tight, np.zeros(1), sc, view)
    assert np.abs(loose - true)[0, :2].max() < 0.03
    np.testing.assert_allclose(tight, start[None], atol=1e-3)


def test_unknown_cells_take_no_part():
    view, true, sc = _room()
    start = true + np.array([0.1, -0.1, 0.003])
    poses, lw = start[None].copy(), np.zeros(1)
    unknown = MapView(view.geometry, view.occupied, known=np.zeros_like(view.occupied))
    make().update(poses, lw, sc, unknown)
    np.testing.assert_allclose(poses, start[None], rtol=0, atol=1e-12)  # (yaw is re-wrapped)
    assert lw[0] == 0.0


def test_no_refine_only_weights_and_serial_equals_parallel():
    view, true, sc = _room()
    rng = np.random.default_rng(2)
    start = true + np.c_[rng.normal(0, 0.1, (300, 2)), rng.normal(0, 0.005, 300)]
    a, b, c = start.copy(), start.copy(), start.copy()
    wa, wb, wc = np.zeros(300), np.zeros(300), np.zeros(300)
    make(parallel_min_particles=1, parallel_auto=False).update(a, wa, sc, view)
    make(parallel_min_particles=10_000).update(b, wb, sc, view)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(wa, wb)
    make(refine=False).update(c, wc, sc, view)
    np.testing.assert_array_equal(c, start)
    # closer particles score higher, before refinement
    d = np.hypot(*(start[:, :2] - true[:2]).T)
    assert np.corrcoef(d, wc)[0, 1] < -0.5


def test_coarse_search_brings_far_poses_into_the_capture_range():
    view, true, sc = _room()
    start = np.array([true + [0.6, -0.5, math.radians(1.5)], true + [-0.7, 0.4, -math.radians(2.0)]])
    fine, both = start.copy(), start.copy()
    make(prior_xy=0.05).update(fine, np.zeros(2), sc, view)
    make(prior_xy=0.05, coarse_search_xy=4, coarse_search_yaw_deg=3.0, coarse_yaw_steps=7,
         iterations=8).update(both, np.zeros(2), sc, view)
    assert np.abs(fine - true)[:, :2].max() > 0.2 * RES  # five steps of the field alone fall short
    assert np.abs(both - true)[:, :2].max() < 0.2 * RES
    assert np.degrees(np.abs(both - true)[:, 2]).max() < 0.05
    # a search that must gain more hits than the scan has never moves: the field alone
    never = start.copy()
    make(prior_xy=0.05, coarse_search_xy=4, coarse_min_gain=10_000).update(never, np.zeros(2), sc, view)
    np.testing.assert_array_equal(never, fine)


def test_the_frontier_of_the_map_does_not_weigh_along_a_wall():
    """A wall mapped up to x = 20 m, a scan that sees it up to 25 m: particles spread along the
    wall must score alike (the wall says nothing about where along it they are), although the
    ones further ahead put more endpoints beyond the mapped end."""
    occ = np.zeros((80, 160), np.uint8)
    known = np.zeros_like(occ)
    row = int(5.125 / RES)
    occ[row, : int(20 / RES)] = 1
    known[: row + 1, : int(20 / RES)] = 1  # the wall and the free space in front of it
    view = MapView(GridGeometry(0.0, 0.0, RES, occ.shape), occ, known=known)
    xs = np.arange(0.5, 25.0, 0.1)
    pts = np.stack([xs - 10.0, np.full_like(xs, 5.125)], 1)  # from the pose (10, 0, 0)
    sc = Scan(t=0, points=pts, origin=np.zeros(2), free=np.zeros((0, 2)))
    poses = np.array([[10.0 + dx, 0.0, 0.0] for dx in (-0.2, -0.1, 0.0, 0.1, 0.2)])
    lw = np.zeros(len(poses))
    t = make().params.temperature
    make(refine=False).update(poses.copy(), lw, sc, view)
    # alike to a quarter of an endpoint (the last half cell of the wall blends with the unknown
    # cell beyond it in the bilinear interpolation)
    assert np.ptp(lw) * t < 0.25 and lw[0] * t > 190
    # per pose (alone, or with endpoints: own), the foremost particle loses 4 endpoints to the
    # unknown cells
    alone = [np.zeros(1) for _ in poses]
    for p, w in zip(poses, alone):
        make(refine=False).update(p[None].copy(), w, sc, view)
    assert (alone[0][0] - alone[-1][0]) * t > 3.0
    own = np.zeros(len(poses))
    make(refine=False, endpoints="own").update(poses.copy(), own, sc, view)
    np.testing.assert_allclose(own, [w[0] for w in alone], rtol=1e-12)


def test_empty_map_and_empty_scan_change_nothing():
    view, true, sc = _room()
    poses, lw = true[None].copy(), np.zeros(1)
    empty = MapView(GridGeometry(0.0, 0.0, RES, (0, 0)), np.zeros((0, 0), np.uint8), empty=True)
    make().update(poses, lw, sc, empty)
    make().update(poses, lw, Scan(t=0, points=np.zeros((0, 2)), origin=np.zeros(2),
                                  free=np.zeros((0, 2))), view)
    np.testing.assert_array_equal(poses, true[None])
    assert lw[0] == 0.0


def test_params_validation():
    with pytest.raises(ValidationError):
        make(prior_xy=0.0)
    with pytest.raises(ValidationError):
        make(iterations=-1)
    with pytest.raises(ValidationError):
        make(sigma=-0.1)
    with pytest.raises(ValidationError, match="coarse_yaw_steps"):
        make(coarse_search_yaw_deg=2.0, coarse_yaw_steps=4)


def test_with_the_mapper_known_cells():
    """The mapper's known bitmap: every traced cell, occupied or free; nothing else."""
    m = LogOddsMapper(LogOddsMapper.Params(resolution=RES), rng=np.random.default_rng(0))
    m.update(np.zeros(3), Scan(t=0, points=np.array([[5.0, 0.1]]), origin=np.zeros(2),
                               free=np.zeros((0, 2))))
    v = m.view()
    assert v.known is not None and v.known.shape == v.occupied.shape
    assert np.all(v.known[v.occupied == 1] == 1)
    assert v.known.sum() == 21  # 20 free cells along the ray + the endpoint
    g = v.geometry
    r, c = g.cell_of(np.array([[2.5, 0.1]]))[0]
    assert v.known[r, c] == 1 and v.occupied[r, c] == 0
    r, c = g.cell_of(np.array([[2.5, 3.0]]))[0]
    assert v.known[r, c] == 0
    m2 = LogOddsMapper(LogOddsMapper.Params(resolution=RES), rng=np.random.default_rng(0))
    m2.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(m2.view().known, v.known)


def test_filter_run_on_the_box_room(tmp_path):
    """The filter with this model tracks the exact box room as well as dead reckoning does."""
    p = tmp_path / "box.yaml"
    p.write_text(BOX_CONFIG.replace("observation: {name: correlation, params: {}}",
                                    "observation: {name: likelihood-field, params: {}}"))
    cfg, src = cfgmod.load_config(p, [])
    res = run(cfg, source=src, plugins=load_plugins(autoload=False, extra=[box_plugin()]),
              write=False)
    assert res.metrics["accuracy"]["ate"]["rmse"] < 0.1


def test_the_field_is_recomputed_every_refresh_every_updates_at_the_map_edge(monkeypatch):
    """The scans reach beyond the map (as they do at a growing map's edge): the cached field,
    clipped to the map, still serves ``refresh_every`` updates."""
    from pfslam.plugins.observation import scanmatch as field_mod

    view, true, sc = _room()
    assert np.hypot(*sc.points.T).max() > true[0]  # the scan reaches past the map's left edge
    calls = []
    real = field_mod.cv2.distanceTransform
    monkeypatch.setattr(field_mod.cv2, "distanceTransform", lambda *a: calls.append(1) or real(*a))
    obs = make(refresh_every=10, incremental_field=False)  # one whole transform per refresh
    for _ in range(25):
        obs.update(true[None].copy(), np.zeros(1), sc, view)
    assert len(calls) == 3
    # refreshed incrementally, an unchanged map needs no transform after the first
    calls.clear()
    obs = make(refresh_every=10)
    for _ in range(25):
        obs.update(true[None].copy(), np.zeros(1), sc, view)
    assert len(calls) == 1


def _wall_beyond_its_mapped_end():
    """A wall along y = 5.125 m mapped up to x = 20 m, the cells of its continuation known (free:
    a tilted lidar's beams passed over them), and a scan from (10, 0, 0) that sees it to 25 m."""
    occ = np.zeros((80, 160), np.uint8)
    row = int(5.125 / RES)
    occ[row, : int(20 / RES)] = 1
    known = np.zeros_like(occ)
    known[: row + 2, : int(25 / RES)] = 1
    view = MapView(GridGeometry(0.0, 0.0, RES, occ.shape), occ, known=known)
    xs = np.arange(0.5, 25.0, 0.1)
    pts = np.stack([xs - 10.0, np.full_like(xs, 5.125)], 1)
    return view, Scan(t=0, points=pts, origin=np.zeros(2), free=np.zeros((0, 2)))


def test_surface_residual_does_not_pull_back_along_a_wall():
    view, sc = _wall_beyond_its_mapped_end()
    start = np.array([[10.0, 0.0, 0.0]])
    point, surface = start.copy(), start.copy()
    make(prior_xy=0.05, iterations=10).update(point, np.zeros(1), sc, view)
    make(prior_xy=0.05, iterations=10, residual="surface").update(surface, np.zeros(1), sc, view)
    # the endpoints just beyond the mapped end pull the point-to-cell fit back along the wall
    assert point[0, 0] < 10.0 - 0.05 * RES  # 2.3 cm in one update
    # along the wall's normal they are where the wall is: no pull along it (what is left across it
    # comes from the one-sided gradient of the bilinear field on a row of cell centres)
    assert abs(surface[0, 0] - 10.0) < 1e-4
    assert abs(surface[0, 1]) < 0.01 and abs(math.degrees(surface[0, 2])) < 0.1
    # a lateral offset is still corrected to a fraction of a cell
    off = start + [0.0, 0.1, 0.0]
    make(prior_xy=0.05, iterations=10, residual="surface").update(off, np.zeros(1), sc, view)
    assert abs(off[0, 1]) < 0.02 and abs(off[0, 0] - 10.0) < 1e-3


def test_surface_residual_recovers_the_room_pose():
    """Where the scan's surfaces face every direction (the room), the surface residual finds the
    pose as the point residual does; the corners (no normal) fall back to the point residual."""
    view, true, sc = _room()
    rng = np.random.default_rng(1)
    start = true + np.c_[rng.normal(0, 0.15, (20, 2)), rng.normal(0, math.radians(0.5), 20)]
    poses, lw = start.copy(), np.zeros(20)
    make(prior_xy=0.05, prior_yaw_deg=0.5, iterations=8, residual="surface").update(poses, lw, sc, view)
    err = np.abs(poses - true)
    assert err[:, :2].max() < 0.2 * RES and err[:, :2].mean() < 0.015
    assert np.degrees(err[:, 2]).max() < 0.02


def test_scan_normals():
    rng = np.random.default_rng(3)
    # a wall at 30 deg, a gap, then a 2 x 2 cm post (too few points), then a right-angle corner
    t = np.arange(0.0, 4.0, 0.05)
    d = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    wall = np.array([5.0, 0.0]) + t[:, None] * d + rng.normal(0, 0.005, (len(t), 2))
    post = np.array([[2.0, 9.0], [2.01, 9.0]])
    leg = np.arange(0.0, 1.0, 0.05)
    corner = np.r_[np.c_[np.full_like(leg, -3.0), 5.0 + leg[::-1]], np.c_[-3.0 - leg[1:], np.full(len(leg) - 1, 5.0)]]
    pts = np.ascontiguousarray(np.r_[wall, post, corner])
    normals = np.full((len(pts), 2), 7.0)
    n = scan_normals(pts, 0.5, 5, 0.3, normals)
    nw = normals[: len(wall)]
    assert np.all(np.abs(np.hypot(*nw.T) - 1.0) < 1e-9)
    assert np.degrees(np.arccos(np.abs(nw @ np.array([-d[1], d[0]])))).max() < 3.0
    assert np.all(normals[len(wall): len(wall) + 2] == 0.0)  # the post: no normal
    k = len(wall) + 2 + len(leg) - 1  # the corner point itself: its neighbours are not flat
    assert np.all(normals[k] == 0.0)
    far = normals[len(wall) + 2]  # the far end of the first leg: normal along x
    assert abs(abs(far[0]) - 1.0) < 1e-6
    assert n == int(np.count_nonzero(np.hypot(*normals.T)))


def test_map_normals_fill_in_what_the_scan_left_open():
    occ = np.zeros((60, 120), np.uint8)
    occ[20, :80] = 1  # a wall along x, mapped up to col 79
    occ[45, 100] = 1  # a pole
    occ[50, 10:30] = 1  # an L-shaped corner at (col 10, row 50)
    occ[30:50, 10] = 1
    ox = oy = 0.5 * RES  # cell (i, j) has its centre at ((j + 0.5) * RES, (i + 0.5) * RES)
    yaw = 0.4
    pose = np.array([1.0, -2.0, yaw])

    def vehicle(world):  # world points -> vehicle frame under pose
        c, s = math.cos(yaw), math.sin(yaw)
        d = np.asarray(world, float) - pose[:2]
        return np.c_[c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]

    world = np.array([
        [(80.3 + 0.5) * RES, 20.5 * RES],  # beyond the wall's mapped end, on its line
        [(40 + 0.5) * RES, 21.2 * RES],  # beside the wall
        [100.5 * RES, 45.9 * RES],  # next to the pole
        [10.7 * RES, 50.2 * RES],  # at the corner
        [60.5 * RES, 5.5 * RES],  # far from everything
        [40.5 * RES, 20.5 * RES],  # has a normal from the scan already
    ])
    pts = np.ascontiguousarray(vehicle(world))
    normals = np.zeros_like(pts)
    normals[5] = [0.6, 0.8]
    field = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    n = map_normals(pts, pose, field, ox, oy, 1.0 / RES, 3.0, 4.0, 3, 0.3, normals)
    assert n == 2
    c, s = math.cos(yaw), math.sin(yaw)
    for k in (0, 1):  # back in the world frame: across the wall (along y)
        wn = np.array([c * normals[k, 0] - s * normals[k, 1], s * normals[k, 0] + c * normals[k, 1]])
        assert abs(abs(wn[1]) - 1.0) < 1e-9
    assert np.all(normals[2:5] == 0.0)
    np.testing.assert_array_equal(normals[5], [0.6, 0.8])  # kept
