"""Loop closure: the pose-graph solver, and the ``pose-graph`` back end on a drifted trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.se2 import compose_poses as compose
from pfslam.se2 import relative_poses
from pfslam.geometry import ScanProjector
from pfslam.manager import load_plugins
from pfslam.plugins.loopclosure import graph
from pfslam.plugins.loopclosure.posegraph import (constraint_shape, correct, path_distance,
                                                  select_keyframes)
from pfslam.testing import box_sequence
from pfslam.se2 import wrap_angle

REG = load_plugins(autoload=False).registry


def _edges(i, j, z, sig_xy=0.1, sig_yaw=0.01, robust=False):
    i, j, z = np.atleast_1d(i), np.atleast_1d(j), np.atleast_2d(z).astype(float)
    info = np.zeros((len(i), 3, 3))
    info[:, 0, 0] = info[:, 1, 1] = 1 / sig_xy ** 2
    info[:, 2, 2] = 1 / sig_yaw ** 2
    return graph.Edges(i, j, z, info, np.full(len(i), robust))


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.normal(0, 3, (2, 2)), rng.uniform(-3, 3, 2)])
    e = _edges(0, 1, [0.4, -0.7, 0.3])
    a, b = graph._jacobians(poses, e)
    h = 1e-6
    for node, jac in ((0, a[0]), (1, b[0])):
        for c in range(3):
            p1, p2 = poses.copy(), poses.copy()
            p1[node, c] += h
            p2[node, c] -= h
            d = (graph.edge_errors(p1, e)[0] - graph.edge_errors(p2, e)[0]) / (2 * h)
            assert np.allclose(d, jac[:, c], atol=1e-6), (node, c)


def test_a_consistent_graph_is_solved_exactly_and_node_zero_stays():
    rng = np.random.default_rng(2)
    truth = np.column_stack([np.cumsum(rng.normal(1, 0.2, 12)), np.cumsum(rng.normal(0, 0.5, 12)),
                             wrap_angle(np.cumsum(rng.normal(0, 0.4, 12)))])
    truth[0] = [0.5, -1.0, 0.2]
    i = np.arange(11)
    odo = _edges(i, i + 1, relative_poses(truth[:-1], truth[1:]))
    loop = _edges(2, 10, relative_poses(truth[[2]], truth[[10]]))
    start = truth + np.column_stack([rng.normal(0, 0.5, (12, 2)), rng.normal(0, 0.1, 12)])
    start[0] = truth[0]
    sol = graph.optimize(start, graph.Edges.concat([odo, loop]))
    assert np.allclose(sol.poses[0], truth[0])
    assert np.allclose(sol.poses[:, :2], truth[:, :2], atol=1e-6)
    assert np.allclose(wrap_angle(sol.poses[:, 2] - truth[:, 2]), 0, atol=1e-8)
    assert sol.chi2_end < 1e-9 < sol.chi2_start


def test_a_loop_edge_spreads_the_drift_over_the_loop():
    # a square driven with a yaw bias in the odometry; one loop edge says the end is the start
    n = 40
    truth = np.zeros((n + 1, 3))
    for k in range(1, n + 1):
        step = np.array([[1.0, 0.0, (math.pi / 2) if k % 10 == 0 else 0.0]])
        truth[k] = compose(truth[[k - 1]], step)[0]
    rel = relative_poses(truth[:-1], truth[1:])
    rel[:, 2] += math.radians(0.5)  # biased odometry
    drifted = np.zeros_like(truth)
    for k in range(1, n + 1):
        drifted[k] = compose(drifted[[k - 1]], rel[[k - 1]])[0]
    i = np.arange(n)
    odo = _edges(i, i + 1, rel, sig_xy=0.02, sig_yaw=0.01)
    loop = _edges(0, n, relative_poses(truth[[0]], truth[[n]]), sig_xy=0.01, sig_yaw=0.001)
    sol = graph.optimize(drifted, graph.Edges.concat([odo, loop]))
    before = np.hypot(*(drifted[:, :2] - truth[:, :2]).T)
    after = np.hypot(*(sol.poses[:, :2] - truth[:, :2]).T)
    assert before[-1] > 2.0 and after[-1] < 0.05
    assert after.max() < 0.35 * before.max()


def test_a_robust_edge_bounds_the_pull_of_a_wrong_loop():
    truth = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])
    i = np.arange(9)
    odo = _edges(i, i + 1, relative_poses(truth[:-1], truth[1:]), sig_xy=0.01, sig_yaw=0.001)
    wrong = relative_poses(truth[[0]], truth[[9]]) + [0.0, 3.0, 0.0]
    plain = graph.optimize(truth, graph.Edges.concat([odo, _edges(0, 9, wrong, robust=False)]))
    robust = graph.optimize(truth, graph.Edges.concat([odo, _edges(0, 9, wrong, robust=True)]),
                            cauchy=4.0)
    err = lambda p: np.abs(p[:, 1]).max()  # noqa: E731
    assert err(robust.poses) < 0.2 * err(plain.poses)


def test_keyframes_and_the_correction_of_the_poses_between_them():
    poses = np.column_stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)])
    kf = select_keyframes(poses, 2.0, math.radians(20))
    assert kf[0] == 0 and kf[-1] == 100 and np.all(np.diff(poses[kf, 0])[:-1] >= 2.0 - 1e-9)
    dist = path_distance(poses)
    after = poses[kf].copy()
    after[:, 1] += 1.0  # every keyframe moved 1 m sideways: so does every pose
    out = correct(poses, dist, kf, poses[kf], after)
    assert np.allclose(out[:, 1], 1.0) and np.allclose(out[:, 0], poses[:, 0])


def test_constraint_shape_of_a_corridor_and_of_a_room():
    # two walls along x, in beam order: every normal is along y, so x is not held
    x = np.linspace(-10, 10, 101)
    corridor = np.concatenate([np.column_stack([x, np.full_like(x, -2.0)]),
                               np.column_stack([x[::-1], np.full_like(x, 2.0)])])
    a = constraint_shape(corridor, 1.0)
    assert np.trace(a) == pytest.approx(1.0)
    assert a[1, 1] == pytest.approx(1.0, abs=1e-6) and a[0, 0] == pytest.approx(0.0, abs=1e-6)
    # a square room holds both directions alike
    s_ = np.linspace(-5, 5, 51)
    room = np.concatenate([np.column_stack([s_, np.full_like(s_, -5.0)]),
                           np.column_stack([np.full_like(s_, 5.0), s_]),
                           np.column_stack([s_[::-1], np.full_like(s_, 5.0)]),
                           np.column_stack([np.full_like(s_, -5.0), s_[::-1]])])
    assert np.allclose(constraint_shape(room, 1.0), 0.5 * np.eye(2), atol=0.03)
    # too few normals (scattered points): no shape, round
    assert np.array_equal(constraint_shape(np.random.default_rng(0).uniform(-20, 20, (30, 2)), 0.5),
                          0.5 * np.eye(2))


def test_edges_along_a_corridor_are_loose_along_it():
    lc = REG.build("loop_closure", {"name": "pose-graph", "params": {"anisotropy_floor": 0.05}})
    kpose = np.column_stack([np.arange(4.0) * 2, np.zeros(4), np.zeros(4)])
    corridor = np.tile(np.diag([0.0, 1.0]), (4, 1, 1))
    e = lc._odometry_edges(kpose, np.arange(4.0) * 2, corridor)
    info = e.info[0, :2, :2]
    assert info[0, 1] == pytest.approx(0.0) and info[1, 1] / info[0, 0] == pytest.approx(0.975 / 0.025)
    round_ = lc._odometry_edges(kpose, np.arange(4.0) * 2, None).info[0, :2, :2]
    assert np.trace(info) == pytest.approx(np.trace(round_))


# --------------------------------------------------------------------------- the back end


def _drifted_box_run(n_scans=560):
    """Two laps of the box world; the 'filter' trajectory drifts (2 % scale, 0.15 deg/m yaw)."""
    seq = box_sequence(n_scans)
    truth = seq.reference.interpolate(seq.lidar.t)
    rel = relative_poses(truth[:-1], truth[1:])
    step = np.hypot(rel[:, 0], rel[:, 1])
    rel[:, :2] *= 1.02
    rel[:, 2] += np.radians(0.15) * step
    drifted = np.zeros_like(truth)
    drifted[0] = truth[0]
    for k in range(1, len(truth)):
        drifted[k] = compose(drifted[[k - 1]], rel[[k - 1]])[0]
    proj = ScanProjector(seq.calibration, min_range=0.2)
    scans = [proj(int(t), r) for t, r in zip(seq.lidar.t, seq.lidar.ranges)]
    return truth, drifted, scans


LOOP_PARAMS = {"keyframe_distance": 1.0, "submap_distance": 4.0, "submap_max_scans": 20,
               "query_distance": 0.5, "min_loop_path": 20.0, "candidate_radius": 3.0,
               "search_xy": 2.0, "search_yaw_deg": 4.0,
               # the drifted trajectory's yaw error per metre (the default suits a filter whose
               # heading the map holds; with it, this drift's loops fail the outlier test)
               "odom_sigma_yaw_deg": 0.1}


def _mapper_factory():
    return lambda: REG.build("mapper", {"name": "logodds", "params": {"resolution": 0.1}})


def test_pose_graph_takes_out_the_drift_of_a_loop():
    truth, drifted, scans = _drifted_box_run()
    lc = REG.build("loop_closure", {"name": "pose-graph", "params": LOOP_PARAMS})
    calls = []
    out, rep = lc.close(drifted, scans.__getitem__, _mapper_factory(),
                        lambda d, t: calls.append((d, t)))
    err = lambda p: np.sqrt(np.mean(np.sum((p[:, :2] - truth[:, :2]) ** 2, axis=1)))  # noqa: E731
    assert err(drifted) > 1.0
    assert err(out) < 0.25 * err(drifted), (err(drifted), err(out), rep)
    assert rep["loops"] > 10 and rep["candidates"] >= rep["matched"] >= rep["loops"]
    assert rep["max_correction_m"] > 1.0
    assert calls and calls[-1] == (rep["candidates"], rep["candidates"])
    assert out.shape == drifted.shape and np.array_equal(out[0], drifted[0])


def test_pose_graph_leaves_a_trajectory_without_loops_alone():
    truth, drifted, scans = _drifted_box_run()
    lc = REG.build("loop_closure", {"name": "pose-graph", "params": {**LOOP_PARAMS,
                                                                      "min_loop_path": 200.0}})
    out, rep = lc.close(drifted, scans.__getitem__, _mapper_factory())
    assert rep["candidates"] == 0 and rep["loops"] == 0
    assert np.array_equal(out, drifted)


def test_loops_that_the_odometry_edges_cannot_absorb_are_removed_as_outliers():
    truth, drifted, scans = _drifted_box_run()
    lc = REG.build("loop_closure", {"name": "pose-graph", "params": {**LOOP_PARAMS,
                                                                      "odom_sigma_yaw_deg": 0.001,
                                                                      "odom_floor_yaw_deg": 0.001}})
    out, rep = lc.close(drifted, scans.__getitem__, _mapper_factory())
    assert rep["matched"] > 10 and rep["outliers"] == rep["matched"] and rep["loops"] == 0
    assert np.allclose(out, drifted, atol=1e-9)


def test_pose_graph_rejects_submaps_that_overlap_the_query():
    from pfslam.errors import ConfigError

    with pytest.raises(ConfigError, match="min_loop_path"):
        REG.build("loop_closure", {"name": "pose-graph",
                                   "params": {"submap_distance": 10.0, "min_loop_path": 15.0}})


def test_none_returns_the_trajectory_unchanged():
    lc = REG.build("loop_closure", {"name": "none"})
    poses = np.random.default_rng(0).normal(size=(5, 3))
    out, rep = lc.close(poses, lambda k: None, lambda: None)
    assert np.array_equal(out, poses) and out is not poses and rep == {}
