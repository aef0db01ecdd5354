"""The likelihood-field matcher's degeneracy test (``degenerate_ratio``): the weak direction
equals numpy's eigen-decomposition, the Gauss-Newton kernel equals a numpy reference, a pose in a
straight corridor keeps its predicted position along the corridor while the walls correct it
across, a room is matched as without the test, and the result does not depend on the threads."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from pydantic import ValidationError

from pfslam.plugins.observation.field import LikelihoodFieldObservation
from pfslam.plugins.observation.field_kernels import refine, refine_serial, weak_direction
from pfslam.types import GridGeometry, MapView, Scan

RES = 0.05


def reference_weak(a, ratio, min_info=0.0):
    """Unit eigenvector of the small eigenvalue of the translation's Schur complement, numpy;
    ``None`` when that eigenvalue is neither below ``ratio`` times the large one nor below
    ``min_info``."""
    s = a[:2, :2] - np.outer(a[:2, 2], a[:2, 2]) / a[2, 2]
    w, v = np.linalg.eigh(s)
    return v[:, 0] if (w[0] < ratio * w[1] or w[0] < min_info) else None


@pytest.mark.parametrize("seed", range(5))
def test_weak_direction_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        j = rng.normal(size=(30, 3)) * rng.uniform(0.01, 3.0, 3)
        if rng.uniform() < 0.5:  # a corridor: the rows hardly see one direction
            d = rng.normal(size=2)
            d /= np.linalg.norm(d)
            j[:, :2] -= np.outer(j[:, :2] @ d, d) * rng.uniform(0.9, 1.0)
        a = j.T @ j
        ratio = rng.uniform(0.01, 0.5)
        min_info = 0.0 if rng.uniform() < 0.5 else rng.uniform(0.0, 2.0) * np.trace(a[:2, :2])
        vx, vy = weak_direction(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2], ratio, min_info)
        want = reference_weak(a, ratio, min_info)
        if want is None:
            assert (vx, vy) == (0.0, 0.0)
        else:
            assert abs(abs(vx * want[0] + vy * want[1]) - 1.0) < 1e-9


def _sample(field, u, v, far):
    rows, cols = field.shape
    if not (0 <= u < cols - 1 and 0 <= v < rows - 1):
        return far, 0.0, 0.0
    j, i = int(u), int(v)
    a, b = u - j, v - i
    f00, f01, f10, f11 = (float(field[i, j]), float(field[i, j + 1]), float(field[i + 1, j]),
                          float(field[i + 1, j + 1]))
    return ((1 - b) * ((1 - a) * f00 + a * f01) + b * ((1 - a) * f10 + a * f11),
            (1 - b) * (f01 - f00) + b * (f11 - f10), (1 - a) * (f10 - f00) + a * (f11 - f01))


def reference_refine(pose, anchor, points, field, ox, oy, res, sigma, cut, lam, iterations,
                     max_xy, max_yaw, ratio):
    """Gauss-Newton with the degeneracy test on one pose (point residual, every endpoint),
    plainly in numpy: the kernels' maths, not their code."""
    pose = np.array(pose, dtype=np.float64)
    start = pose.copy()
    for _ in range(iterations):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        h = np.diag(lam).astype(np.float64)
        g = -lam * (pose - start)
        for px, py in points:
            rx, ry = c * px - s * py, s * px + c * py
            d, du, dv = _sample(field, (rx + pose[0] - ox) / res, (ry + pose[1] - oy) / res, cut)
            if d >= cut:
                continue
            jac = np.array([du / res, dv / res, du / res * -ry + dv / res * rx])
            w = math.exp(-d * d / (2 * sigma * sigma))
            g -= jac * w * d
            h += w * np.outer(jac, jac)
        e = np.linalg.solve(h, g)
        n = math.hypot(e[0], e[1])
        if n > max_xy:
            e[:2] *= max_xy / n
        e[2] = min(max(e[2], -max_yaw), max_yaw)
        pose += e
        if n < 1e-4 and abs(e[2]) < 1e-6:
            break
    if ratio > 0 and iterations > 0:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        a = np.zeros((3, 3))
        for px, py in points:
            rx, ry = c * px - s * py, s * px + c * py
            d, du, dv = _sample(field, (rx + pose[0] - ox) / res, (ry + pose[1] - oy) / res, cut)
            if d < cut:
                jac = np.array([du / res, dv / res, du / res * -ry + dv / res * rx])
                a += math.exp(-d * d / (2 * sigma * sigma)) * np.outer(jac, jac)
        weak = reference_weak(a, ratio) if a[2, 2] > 0 else None
        if weak is not None:
            pose[:2] -= ((pose[:2] - anchor[:2]) @ weak) * weak
    pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi
    return pose


def _corridor(length=40.0, width=2.0, doors=()):
    """A straight corridor along x (walls at y = 0 and y = width, cell centres) and its field
    (cells), with optional door posts (x positions of short walls across, on the lower wall)."""
    import cv2

    rows, cols = int(round((width + 4.0) / RES)), int(round((length + 4.0) / RES))
    occ = np.zeros((rows, cols), np.uint8)
    y_lo, y_hi = int(round(2.0 / RES)), int(round((2.0 + width) / RES))
    occ[y_lo, :] = 1
    occ[y_hi, :] = 1
    for x in doors:
        occ[y_lo: y_lo + int(0.5 / RES), int(round((2.0 + x) / RES))] = 1  # into the corridor
    field = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return occ, np.minimum(field, 6.0).astype(np.float32)


def _wall_scan(pose, occ, max_range=15.0, beams=361):
    """Endpoints (vehicle frame) of beams from ``pose`` to the first occupied cell."""
    pts = []
    for th in np.linspace(-math.pi / 2, math.pi / 2, beams):
        for r in np.arange(0.05, max_range, RES / 4):
            x = pose[0] + r * math.cos(pose[2] + th)
            y = pose[1] + r * math.sin(pose[2] + th)
            i, j = int(y / RES), int(x / RES)
            if not (0 <= i < occ.shape[0] and 0 <= j < occ.shape[1]):
                break
            if occ[i, j]:
                pts.append((r * math.cos(th), r * math.sin(th)))
                break
    return np.array(pts)


@pytest.mark.parametrize("ratio", [0.0, 0.1])
def test_refine_kernel_equals_numpy_reference(ratio):
    occ, field = _corridor(doors=(21.0,))
    true = np.array([20.0, 3.1, 0.02])
    points = _wall_scan(true, occ)
    rng = np.random.default_rng(3)
    poses = true + np.c_[rng.uniform(-0.15, 0.15, 6), rng.uniform(-0.06, 0.06, 6),
                         rng.uniform(-0.02, 0.02, 6)]
    anchors = poses + np.c_[rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.1, 0.1, 6), np.zeros(6)]
    work = poses.copy()
    scores = np.zeros(6)
    n = len(points)
    sigma, cut, lam = 2.0, 6.0, np.array([100.0, 100.0, 3283.0])
    refine_serial(work, anchors, points, np.zeros((n, 2)), np.ones(n, np.uint8),
                  np.ones(field.shape, np.uint8), False, field, 0.5 * RES, 0.5 * RES, 1.0 / RES,
                  0.5 / sigma ** 2, cut, lam[0], lam[2], 10, 0.5 * RES, math.radians(0.5), ratio,
                  0.0, scores)
    for p in range(6):
        want = reference_refine(poses[p], anchors[p], points, field, 0.5 * RES, 0.5 * RES, RES,
                                sigma, cut, lam, 10, 0.5 * RES, math.radians(0.5), ratio)
        np.testing.assert_allclose(work[p], want, atol=1e-9)


def _model(**kw):
    base = dict(sigma=0.1, iterations=10, prior_xy=0.1, prior_yaw_deg=1.0, endpoints="own",
                refresh_every=1)
    base.update(kw)
    return LikelihoodFieldObservation(LikelihoodFieldObservation.Params(**base),
                                      rng=np.random.default_rng(0))


def _corridor_view(doors=()):
    occ, _ = _corridor(doors=doors)
    return MapView(GridGeometry(0.0, 0.0, RES, occ.shape), occ), occ


@pytest.mark.parametrize("test", [{"degenerate_ratio": 0.05}, {"degenerate_min_endpoints": 2.0}])
def test_corridor_keeps_the_predicted_position_along_and_corrects_across(test):
    view, occ = _corridor_view()
    true = np.array([20.0, 3.0, 0.0])
    scan = Scan(t=0, points=_wall_scan(true, occ), origin=np.zeros(2), free=np.zeros((0, 2)))
    start = true + np.array([[0.3, 0.09, 0.005], [-0.2, -0.08, -0.005], [0.0, 0.07, 0.0]])
    free = start.copy()
    _model().update(free, np.zeros(3), scan, view)
    kept = start.copy()
    _model(**test).update(kept, np.zeros(3), scan, view)
    # along the corridor (x) the prediction stays; across (y) and in yaw the walls correct it
    np.testing.assert_allclose(kept[:, 0], start[:, 0], atol=1e-9)
    np.testing.assert_allclose(kept[:, 1:], free[:, 1:], atol=1e-3)
    # (the scan's endpoints are where the beams enter a wall cell: half a cell off its centre)
    assert np.abs(free[:, 1] - true[1]).max() < RES
    assert (np.abs(start[:, 1] - true[1]) > RES).all()


def test_coarse_search_move_along_the_corridor_is_undone():
    view, occ = _corridor_view()
    true = np.array([20.0, 3.0, 0.0])
    scan = Scan(t=0, points=_wall_scan(true, occ), origin=np.zeros(2), free=np.zeros((0, 2)))
    start = true + np.array([[0.12, 0.15, 0.0], [-0.1, -0.15, 0.0]])
    kw = dict(coarse_search_xy=4, coarse_search_yaw_deg=0.0, coarse_yaw_steps=1)
    kept = start.copy()
    _model(degenerate_ratio=0.05, **kw).update(kept, np.zeros(2), scan, view)
    np.testing.assert_allclose(kept[:, 0], start[:, 0], atol=1e-12)
    assert np.abs(kept[:, 1] - true[1]).max() < RES


def test_well_constrained_scan_matches_as_without_the_test():
    # door posts every metre: the corridor's scan sees x as well as y
    view, occ = _corridor_view(doors=tuple(np.arange(14.0, 27.0, 1.0)))
    true = np.array([20.0, 3.0, 0.0])
    scan = Scan(t=0, points=_wall_scan(true, occ), origin=np.zeros(2), free=np.zeros((0, 2)))
    start = true + np.array([[0.03, 0.04, 0.003], [-0.04, -0.02, -0.002]])
    free, kept = start.copy(), start.copy()
    w_free, w_kept = np.zeros(2), np.zeros(2)
    _model().update(free, w_free, scan, view)
    _model(degenerate_ratio=0.02, degenerate_min_endpoints=2.0).update(kept, w_kept, scan, view)
    np.testing.assert_array_equal(kept, free)
    np.testing.assert_array_equal(w_kept, w_free)
    assert np.abs(kept[:, :2] - true[:2]).max() < RES
    assert (np.abs(kept[:, 0] - true[0]) < np.abs(start[:, 0] - true[0])).all()  # moved along


def test_parallel_equals_serial_and_threads():
    view, occ = _corridor_view(doors=(22.0,))
    true = np.array([20.0, 3.0, 0.0])
    scan = Scan(t=0, points=_wall_scan(true, occ), origin=np.zeros(2), free=np.zeros((0, 2)))
    rng = np.random.default_rng(1)
    start = true + np.c_[rng.uniform(-0.3, 0.3, 64), rng.uniform(-0.1, 0.1, 64),
                         rng.uniform(-0.01, 0.01, 64)]
    got = []
    before = numba.get_num_threads()
    try:
        for threads, min_particles in ((1, 10_000), (1, 1), (min(2, numba.config.NUMBA_NUM_THREADS), 1)):
            numba.set_num_threads(threads)
            poses, w = start.copy(), np.zeros(64)
            _model(degenerate_ratio=0.05, parallel_min_particles=min_particles, parallel_auto=False,
                   coarse_search_xy=2).update(poses, w, scan, view)
            got.append((poses, w))
    finally:
        numba.set_num_threads(before)
    for poses, w in got[1:]:
        np.testing.assert_array_equal(poses, got[0][0])
        np.testing.assert_array_equal(w, got[0][1])


def test_ratio_is_checked():
    with pytest.raises(ValidationError):
        LikelihoodFieldObservation.Params(degenerate_ratio=1.0)
    with pytest.raises(ValidationError):
        LikelihoodFieldObservation.Params(degenerate_ratio=-0.1)
    with pytest.raises(ValidationError):
        LikelihoodFieldObservation.Params(degenerate_min_endpoints=-1.0)


def test_kernels_agree_parallel_serial_directly():
    occ, field = _corridor()
    points = _wall_scan(np.array([20.0, 3.0, 0.0]), occ)
    rng = np.random.default_rng(5)
    poses = np.c_[20 + rng.uniform(-0.3, 0.3, 40), 3 + rng.uniform(-0.1, 0.1, 40),
                  rng.uniform(-0.01, 0.01, 40)]
    n = len(points)
    out = []
    for kernel in (refine, refine_serial):
        work, scores = poses.copy(), np.zeros(40)
        kernel(work, poses, points, np.zeros((n, 2)), np.ones(n, np.uint8),
               np.ones(field.shape, np.uint8), False, field, 0.5 * RES, 0.5 * RES, 1.0 / RES,
               0.125, 6.0, 100.0, 3283.0, 10, 0.5 * RES, math.radians(0.5), 0.05, 0.0, scores)
        out.append((work, scores))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    np.testing.assert_allclose(out[0][0][:, 0], poses[:, 0], atol=1e-9)
