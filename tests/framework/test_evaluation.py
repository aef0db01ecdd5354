"""ATE / RPE / association / alignment: agreement with evo on TUM files, and exact cases."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam import evaluation as ev
from pfslam.errors import DataError
from pfslam.results import read_tum, write_tum
from pfslam.types import Trajectory

evo_metrics = pytest.importorskip("evo.core.metrics")
evo_sync = pytest.importorskip("evo.core.sync")
evo_files = pytest.importorskip("evo.tools.file_interface")

T0 = 1_544_590_000_000_000_000  # epoch-scale ns, like KAIST


def random_drive(rng: np.random.Generator, n: int, dt_s: float = 0.1) -> Trajectory:
    t = T0 + np.round(np.arange(n) * dt_s * 1e9).astype(np.int64)
    yaw = np.cumsum(rng.normal(0.0, 0.06, n))
    step = 0.4 + 0.4 * rng.random(n)
    x = np.cumsum(step * np.cos(yaw))
    y = np.cumsum(step * np.sin(yaw))
    return Trajectory(t=t, poses=np.stack([x, y, yaw], axis=1))


def drifted(rng: np.random.Generator, ref: Trajectory, yaw0: float, t0: tuple[float, float],
            every: int = 1, jitter_ns: int = 0) -> Trajectory:
    """A noisy, drifting copy of ``ref``, moved rigidly, on a sparser, jittered time base."""
    p = ref.poses.copy()
    n = len(ref)
    p[:, 2] += np.cumsum(rng.normal(0.0, 0.01, n))
    p[:, :2] += np.cumsum(rng.normal(0.0, 0.05, (n, 2)), axis=0)
    c, s = np.cos(yaw0), np.sin(yaw0)
    p[:, :2] = p[:, :2] @ np.array([[c, -s], [s, c]]).T + np.asarray(t0)
    p[:, 2] += yaw0
    t = ref.t[::every].copy()
    if jitter_ns:
        t = t + rng.integers(-jitter_ns, jitter_ns + 1, t.shape[0])
    return Trajectory(t=t, poses=p[::every])


@pytest.fixture
def tum_pair(tmp_path):
    rng = np.random.default_rng(7)
    ref = random_drive(rng, 600)
    est = drifted(rng, ref, 0.4, (6.0, -2.0), every=2, jitter_ns=8_000_000)
    # the estimate also starts later and ends earlier than the reference
    est = Trajectory(t=est.t[10:-15], poses=est.poses[10:-15])
    write_tum(tmp_path / "ref.tum", ref)
    write_tum(tmp_path / "est.tum", est)
    return tmp_path / "ref.tum", tmp_path / "est.tum"


def evo_synced(ref_path, est_path, max_diff=0.01):
    ref = evo_files.read_tum_trajectory_file(str(ref_path))
    est = evo_files.read_tum_trajectory_file(str(est_path))
    return evo_sync.associate_trajectories(ref, est, max_diff=max_diff)


def assert_stats_equal(ours: dict, evo_stats: dict, n: int, tol: float = 1e-6) -> None:
    assert ours["n"] == n
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert ours[key] == pytest.approx(float(evo_stats[key]), abs=tol), key


# --------------------------------------------------------------------------- association


def test_associate_matches_evo_indices():
    rng = np.random.default_rng(1)
    a = np.sort(rng.integers(0, 5_000_000_000, 300))
    a = np.unique(a)
    b = np.unique(np.sort(rng.integers(-200_000_000, 5_300_000_000, 900)))
    # ties: some stamps exactly halfway between two others
    b = np.unique(np.concatenate([b, [a[5] - 3_000_000, a[5] + 3_000_000]]))
    max_dt = 4_000_000
    ta = Trajectory(t=a.astype(np.int64), poses=np.zeros((a.shape[0], 3)))
    tb = Trajectory(t=b.astype(np.int64), poses=np.zeros((b.shape[0], 3)))
    for est, ref in ((ta, tb), (tb, ta)):
        ie, ir = ev.associate(est, ref, max_dt)
        short, long_ = (est, ref) if len(est) <= len(ref) else (ref, est)
        s_idx, l_idx = evo_sync.matching_time_indices(
            short.t.astype(np.float64) / 1e9, long_.t.astype(np.float64) / 1e9,
            max_diff=max_dt / 1e9)
        mine_s, mine_l = (ie, ir) if len(est) <= len(ref) else (ir, ie)
        assert len(s_idx) > 50
        np.testing.assert_array_equal(mine_s, s_idx)
        np.testing.assert_array_equal(mine_l, l_idx)
        assert np.all(np.abs(est.t[ie] - ref.t[ir]) <= max_dt)


def test_associate_tie_goes_to_earlier_and_respects_max_dt():
    est = Trajectory(t=np.array([100, 205, 1000], dtype=np.int64), poses=np.zeros((3, 3)))
    ref = Trajectory(t=np.array([0, 190, 220, 400, 500], dtype=np.int64), poses=np.zeros((5, 3)))
    ie, ir = ev.associate(est, ref, max_dt_ns=20)
    # 100: nearest ref is 90 ns away -> unmatched; 205: tie 190/220 -> earlier; 1000: too far
    np.testing.assert_array_equal(ie, [1])
    np.testing.assert_array_equal(ir, [1])


# --------------------------------------------------------------------------- ATE


@pytest.mark.parametrize("align", [False, True])
def test_ate_matches_evo(tum_pair, align):
    ref_path, est_path = tum_pair
    evo_ref, evo_est = evo_synced(ref_path, est_path)
    if align:
        evo_est.align(evo_ref, correct_scale=False)
    m = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    m.process_data((evo_ref, evo_est))
    ours = ev.ate(read_tum(est_path), read_tum(ref_path), align=align)
    assert ours["aligned"] is align
    assert_stats_equal(ours, m.get_all_statistics(), evo_ref.num_poses)
    if align:
        assert ours["rmse"] < 2.0  # the rigid offset (6 m, 23 deg) is gone, drift remains
    else:
        assert ours["rmse"] > 5.0


def test_alignment_recovers_known_rigid_transform_exactly():
    rng = np.random.default_rng(2)
    ref = random_drive(rng, 200)
    yaw0, t0 = -2.1, np.array([-40.0, 17.5])
    c, s = np.cos(yaw0), np.sin(yaw0)
    r_true = np.array([[c, -s], [s, c]])
    moved = ev.transform(ref, r_true, t0)  # est = T(ref), so aligning est onto ref inverts T
    r, t = ev.align_se2(moved.poses[:, :2], ref.poses[:, :2])
    np.testing.assert_allclose(r, r_true.T, atol=1e-12)
    np.testing.assert_allclose(t, -r_true.T @ t0, atol=1e-9)
    res = ev.ate(moved, ref, align=True)
    assert res["max"] < 1e-9
    assert res["align_yaw_deg"] == pytest.approx(np.degrees(-yaw0), abs=1e-9)
    assert ev.ate(moved, ref, align=False)["min"] > 1.0


def test_align_refuses_a_single_point():
    with pytest.raises(DataError, match="align"):
        ev.align_se2(np.ones((5, 2)), np.zeros((5, 2)))


def test_ate_no_overlap_is_an_error():
    a = Trajectory(t=np.arange(5, dtype=np.int64), poses=np.zeros((5, 3)))
    b = Trajectory(t=np.arange(5, dtype=np.int64) + 10**10, poses=np.zeros((5, 3)))
    with pytest.raises(DataError, match="do not overlap"):
        ev.ate(a, b)


# --------------------------------------------------------------------------- RPE


@pytest.mark.parametrize("delta,unit,evo_unit", [
    (1, "frames", "frames"), (5, "frames", "frames"), (4.0, "m", "meters"), (25.0, "m", "meters"),
])
def test_rpe_matches_evo(tum_pair, delta, unit, evo_unit):
    ref_path, est_path = tum_pair
    ours = ev.rpe(read_tum(est_path), read_tum(ref_path), delta=delta, unit=unit)
    for relation, key in ((evo_metrics.PoseRelation.translation_part, "trans"),
                          (evo_metrics.PoseRelation.rotation_angle_deg, "rot_deg")):
        evo_ref, evo_est = evo_synced(ref_path, est_path)
        m = evo_metrics.RPE(relation, delta, getattr(evo_metrics.Unit, evo_unit),
                            all_pairs=False)
        m.process_data((evo_ref, evo_est))
        assert ours["n"] == len(m.error)
        assert_stats_equal(ours[key], m.get_all_statistics(), len(m.error))
    assert ours["unit"] == unit


def test_rpe_known_values_and_seconds_unit():
    # reference: straight line at 1 m/s, 10 Hz; estimate: 10% too fast, constant yaw error rate
    n = 101
    t = T0 + np.arange(n, dtype=np.int64) * 100_000_000
    ref = Trajectory(t=t, poses=np.stack([0.1 * np.arange(n), np.zeros(n), np.zeros(n)], 1))
    est = Trajectory(t=t, poses=np.stack([0.11 * np.arange(n), np.zeros(n),
                                          np.deg2rad(0.1) * np.arange(n)], 1))
    # est yaw rotates but it still moves along +x: in est's frame the step is rotated
    r = ev.rpe(est, ref, delta=1.0, unit="s")
    assert r["n"] == 10
    assert r["rot_deg"]["mean"] == pytest.approx(1.0, abs=1e-9)  # 10 frames * 0.1 deg
    pairs = ev.rpe_pairs(est.poses, est.t, 1.0, "s")
    np.testing.assert_array_equal(pairs[:3], [[0, 10], [10, 20], [20, 30]])
    # frames: one step of 0.11 m seen from a frame rotated by yaw_i vs 0.1 m along x
    r1 = ev.rpe(est, ref, delta=1, unit="frames")
    yaw_i = np.deg2rad(0.1) * np.arange(n - 1)
    expect = np.hypot(0.11 * np.cos(yaw_i) - 0.1, -0.11 * np.sin(yaw_i))
    assert r1["trans"]["max"] == pytest.approx(expect.max(), rel=1e-9)
    assert r1["trans"]["mean"] == pytest.approx(expect.mean(), rel=1e-9)
    # metres on the estimate's path: a pair closes once 2 m were driven (0.11 m steps -> 19)
    pm = ev.rpe_pairs(est.poses, est.t, 2.0, "m")
    assert pm[0].tolist() == [0, 19]


def test_rpe_too_short_reports_no_pairs():
    rng = np.random.default_rng(3)
    ref = random_drive(rng, 20)
    r = ev.rpe(ref, ref, delta=1e6, unit="m")
    assert r["n"] == 0 and r["trans"]["rmse"] is None
    with pytest.raises(ValueError, match="unit"):
        ev.rpe(ref, ref, delta=1.0, unit="parsecs")
    with pytest.raises(ValueError, match="integer"):
        ev.rpe(ref, ref, delta=1.5, unit="frames")


def test_rpe_invariant_to_rigid_motion_of_estimate():
    rng = np.random.default_rng(4)
    ref = random_drive(rng, 300)
    est = drifted(rng, ref, 0.0, (0.0, 0.0))
    moved = ev.transform(est, np.array([[0.0, -1.0], [1.0, 0.0]]), np.array([3.0, 4.0]))
    a = ev.rpe(est, ref, delta=10.0, unit="m")
    b = ev.rpe(moved, ref, delta=10.0, unit="m")
    assert a["n"] == b["n"] > 5
    assert a["trans"]["rmse"] == pytest.approx(b["trans"]["rmse"], abs=1e-9)
    assert a["rot_deg"]["rmse"] == pytest.approx(b["rot_deg"]["rmse"], abs=1e-9)


# --------------------------------------------------------------------------- evaluate & plot


def test_evaluate_result_is_json_ready(tum_pair):
    ref_path, est_path = tum_pair
    est, ref = read_tum(est_path), read_tum(ref_path)
    res = ev.evaluate(est, ref, align=True, delta=10.0, delta_unit="m")
    d = res.to_dict()
    json.dumps(d)  # no numpy scalars left
    assert d["aligned"] is True and d["ate"]["aligned"] is True
    assert d["ate"]["rmse"] == pytest.approx(ev.ate(est, ref, align=True)["rmse"])
    r = ev.rpe(est, ref, delta=10.0, unit="m")
    assert d["rpe_unit"] == "m" and d["rpe_delta"] == 10.0
    assert d["rpe_trans"] == r["trans"] and d["rpe_rot_deg"] == r["rot_deg"] and r["n"] > 0
    assert d["n_est"] == len(est) and d["n_ref"] == len(ref)
    assert 0 < d["n_matched"] <= len(est)
    assert d["ref_path_length"] > 100.0


def test_plot_trajectories_png(tmp_path):
    import cv2

    from pfslam import figures

    rng = np.random.default_rng(5)
    ref = random_drive(rng, 300)
    est = drifted(rng, ref, 0.1, (2.0, 1.0))
    out = tmp_path / "plot" / "traj.png"
    img = ev.plot_trajectories(out, est, ref, title="test run")
    assert out.is_file()
    disk = cv2.imread(str(out), cv2.IMREAD_COLOR)[:, :, ::-1]  # BGR -> RGB
    np.testing.assert_array_equal(disk, img)
    assert max(img.shape[:2]) >= 800
    red = np.all(img == figures.EST_RGB, axis=2).sum()
    blue = np.all(img == figures.REF_RGB, axis=2).sum()
    assert red > 500 and blue > 500
    # without a reference: no blue; north up: a drive to the north-east goes up and right
    n = 50
    t = T0 + np.arange(n, dtype=np.int64) * 10**8
    ne = Trajectory(t=t, poses=np.stack([np.arange(n), np.arange(n), np.full(n, np.pi / 4)], 1))
    only_est = ev.plot_trajectories(tmp_path / "est.png", ne, None)
    assert np.all(only_est == figures.REF_RGB, axis=2).sum() == 0
    rows, cols = np.nonzero(np.all(only_est == figures.EST_RGB, axis=2))
    mid = np.median(cols)  # medians: robust to the legend's short sample line
    assert np.median(rows[cols < mid]) > np.median(rows[cols > mid]) + 200
