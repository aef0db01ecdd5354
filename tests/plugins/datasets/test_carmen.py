"""CARMEN loader (inline logs and the real Radish/Freiburg corrected logs) and the odometry
corruption protocol."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from pfslam.errors import ConfigError, DataError
from pfslam.plugins.datasets.carmen.dataset import CarmenDataset
from pfslam.plugins.datasets.carmen.parse import parse_carmen
from pfslam.plugins.datasets.odometry_noise import (
    OdometryNoise,
    corrupt,
    integrate_steps,
    relative_steps,
)
from pfslam.evaluation import ate as ate_of
from pfslam.testing import check_dataset
from pfslam.types import Trajectory

CARMEN_DIR = "carmen_radish_corrected"


def load(path, **params) -> tuple[CarmenDataset, object]:
    ds = CarmenDataset(CarmenDataset.Params(path=str(path), **params), rng=np.random.default_rng(0))
    return ds, ds.load()


def compose(a, d):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2]])


def between(a, b):
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(b[2] - a[2], 2 * math.pi)])


def fmt(v) -> str:
    return " ".join(f"{x:.6f}" for x in v)


def flaser(ranges, pose, ts, odom=None) -> str:
    odom = pose if odom is None else odom
    return f"FLASER {len(ranges)} {fmt(ranges)} {fmt(pose)} {fmt(odom)} {ts:.6f} host {ts:.6f}"


def odom(pose, ts) -> str:
    return f"ODOM {fmt(pose)} 0 0 0 {ts:.6f} host {ts:.6f}"


def write(tmp_path: Path, lines: list[str], name: str = "t.log") -> Path:
    p = tmp_path / name
    text = "\n".join(lines) + "\n"
    if name.endswith(".gz"):
        with gzip.open(p, "wt") as f:
            f.write(text)
    else:
        p.write_text(text)
    return p


def corrected_log(n_scans: int = 6, per_scan: int = 4, beams: int = 180):
    """A GMapping-style corrected log built from a known raw odometry track.

    Returns (lines, raw_track, corrected_poses): ODOM lines between scans are the previous
    corrected pose composed with the raw increment since that scan; each FLASER is followed by an
    echo ODOM (timestamp 0) and a NEFF line.
    """
    steps = np.tile([0.05, 0.0, 0.02], (n_scans * per_scan + 2, 1))
    raw = integrate_steps(np.zeros(3), steps)
    lines = ["# message formats defined: PARAM SYNC ODOM FLASER", "PARAM robot_front_laser_max 50 nohost 0"]
    rng = np.random.default_rng(1)
    ranges = np.full(beams, 3.0)
    ranges[::7] = 50.0  # max-range readings
    corrected, anchor, base, j, ts = [], None, None, 0, 1.0
    for k in range(n_scans):
        for _ in range(per_scan):
            logged = raw[j] if anchor is None else compose(anchor, between(base, raw[j]))
            lines.append(odom(logged, ts))
            j += 1
            ts += 0.1
        pre = raw[j - 1]
        logged_pre = pre if anchor is None else compose(anchor, between(base, pre))
        corr = compose(logged_pre, [0.01 * rng.standard_normal(), 0.01 * rng.standard_normal(), 0.005])
        corrected.append(corr)
        lines.append(flaser(ranges + 0.1 * k, corr, ts - 0.1))
        lines.append(f"ODOM {fmt(corr)} 0 0 0 0 pippo 0")
        lines.append("NEFF 30")
        anchor, base = corr, pre
    return lines, raw[:j], np.array(corrected)


# --------------------------------------------------------------------------- inline logs


def test_corrected_log_streams_and_echo_skipping(tmp_path):
    lines, raw, corrected = corrected_log()
    ds, seq = load(write(tmp_path, lines))
    check_dataset(ds)
    assert seq.lidar.ranges.shape == (6, 180)
    assert seq.odometry.poses.shape == (24, 3)  # the 6 echo lines are not odometry
    assert seq.skipped["ODOM echo of the corrected pose"] == 6
    assert seq.skipped["NEFF"] == 6 and seq.skipped["comment"] == 1
    assert ds.log.params["robot_front_laser_max"] == "50"
    # association by line order: the last raw ODOM before each scan
    assert seq.lidar.odometry_index.tolist() == [3, 7, 11, 15, 19, 23]
    # the corrected FLASER poses are the reference
    assert seq.reference_kind == "reference"
    np.testing.assert_allclose(seq.reference.poses, corrected, atol=2e-6)
    np.testing.assert_array_equal(seq.reference.t, seq.lidar.t)
    # the log clock is clean: each scan's odometry reading has the scan's own time stamp
    assert ds.time_source == "log"
    np.testing.assert_array_equal(seq.odometry.t[seq.lidar.odometry_index], seq.lidar.t)


def test_a_log_without_raw_odometry_says_so(tmp_path, caplog):
    """Like the Örebro log: every ODOM line echoes a corrected pose."""
    lines, _, _ = corrected_log(n_scans=6, per_scan=0)
    with caplog.at_level("WARNING", logger="pfslam"):
        _, seq = load(write(tmp_path, lines))
    assert seq.odometry is None and seq.lidar.ranges.shape[0] == 6
    assert "only 0 odometry readings for 6 scans (6 ODOM lines echo a corrected pose)" in caplog.text
    caplog.clear()
    lines, _, _ = corrected_log()
    with caplog.at_level("WARNING", logger="pfslam"):
        load(write(tmp_path, lines, "ok.log"))
    assert "odometry readings" not in caplog.text


def test_raw_odometry_undoes_the_reanchoring(tmp_path):
    lines, raw, corrected = corrected_log()
    _, seq = load(write(tmp_path, lines))
    np.testing.assert_allclose(seq.odometry.poses, raw, atol=1e-5)
    # as logged, the track follows the corrected poses instead
    _, logged = load(write(tmp_path, lines), odometry="logged")
    at_scans = logged.odometry.poses[logged.lidar.odometry_index]
    for k in range(1, 6):
        np.testing.assert_allclose(between(corrected[k - 1], at_scans[k]),
                                   between(raw[4 * k - 1], raw[4 * k + 3]), atol=1e-5)
    assert not np.allclose(logged.odometry.poses, raw, atol=1e-3)


def test_max_range_readings_become_no_returns(tmp_path):
    lines, _, _ = corrected_log()
    _, seq = load(write(tmp_path, lines))
    lid = seq.calibration.lidar
    assert lid.no_return == 0.0
    assert lid.max_range == pytest.approx(0.99 * 50.5)  # largest reading 50 + 0.1 * 5
    assert np.all(seq.lidar.ranges[:, ::7] == 0.0)
    assert np.all(seq.lidar.ranges[:, 1] > 2.9)
    _, seq = load(write(tmp_path, lines), max_range=3.25)
    # rows 0..2 have 3.0..3.2 (kept), rows 3..5 3.3..3.5 (>= 3.25: no return)
    assert np.all(seq.lidar.ranges[:3, 1] > 0) and np.all(seq.lidar.ranges[3:, 1] == 0.0)


def test_plain_and_gzip_give_the_same_sequence(tmp_path):
    lines, _, _ = corrected_log()
    _, a = load(write(tmp_path, lines, "x.log"))
    _, b = load(write(tmp_path, lines, "x.log.gz"))
    np.testing.assert_array_equal(a.lidar.ranges, b.lidar.ranges)
    np.testing.assert_array_equal(a.odometry.poses, b.odometry.poses)
    np.testing.assert_array_equal(a.lidar.t, b.lidar.t)
    # and the name is the file's, not the suffix
    assert a.name == b.name == "x"


@pytest.mark.parametrize("n, first, last, step", [
    (180, -90.0, 89.0, 1.0), (181, -90.0, 90.0, 1.0), (360, -90.0, 89.5, 0.5),
    (361, -90.0, 90.0, 0.5), (4, -90.0, 90.0, 60.0),
])
def test_flaser_beam_angles_follow_carmen(tmp_path, n, first, last, step):
    p = write(tmp_path, [odom([0, 0, 0], 1.0), flaser(np.full(n, 2.0), [0, 0, 0], 1.0)])
    _, seq = load(p)
    a = np.degrees(seq.calibration.lidar.angles)
    assert a.shape == (n,)
    assert a[0] == pytest.approx(first) and a[-1] == pytest.approx(last)
    assert np.allclose(np.diff(a), step)
    _, seq = load(p, start_deg=-45.0, angle_step_deg=0.25)
    assert np.degrees(seq.calibration.lidar.angles[1]) == pytest.approx(-44.75)


def test_rlaser_faces_backwards_and_flaser_is_preferred(tmp_path):
    r = np.linspace(1.0, 3.0, 180)
    lines = [odom([0, 0, 0], 1.0), flaser(r, [0, 0, 0], 1.0),
             "R" + flaser(r + 10.0, [0, 0, 0], 1.05)[1:]]
    p = write(tmp_path, lines)
    _, seq = load(p)
    np.testing.assert_allclose(seq.lidar.ranges[0, :170], r[:170], rtol=1e-6)  # < 0.99 max
    assert seq.skipped["RLASER (not the selected laser)"] == 1
    _, seq = load(p, laser="RLASER")
    np.testing.assert_allclose(seq.lidar.ranges[0, :150], r[:150] + 10.0, rtol=1e-6)
    np.testing.assert_allclose(seq.calibration.vehicle_from_lidar.R[:2, :2], [[-1, 0], [0, -1]], atol=1e-12)
    with pytest.raises(DataError, match="no ROBOTLASER1 laser lines .*FLASER x1, RLASER x1"):
        load(p, laser="ROBOTLASER1")


def test_robotlaser1_angles_offset_and_max_range_come_from_the_line(tmp_path):
    n = 181
    ranges = np.full(n, 4.0)
    ranges[5] = 30.0
    lines = []
    for k in range(3):
        robot = np.array([0.1 * k, 0.0, 0.2])
        laser = compose(robot, [0.25, 0.0, 0.0])
        lines.append(odom(robot, 1.0 + k))
        lines.append(
            f"ROBOTLASER1 0 -1.570796 3.141593 0.017453 30.000000 0.010000 0 {n} {fmt(ranges)} 0 "
            f"{fmt(laser)} {fmt(robot)} 0 0 0.2 0.1 0.3 {1.0 + k:.6f} host {1.0 + k:.6f}")
    _, seq = load(write(tmp_path, lines))
    a = seq.calibration.lidar.angles
    assert a[0] == pytest.approx(-1.570796) and a[1] - a[0] == pytest.approx(0.017453)
    assert seq.calibration.vehicle_from_lidar.T[0] == pytest.approx(0.25, abs=1e-5)
    assert seq.calibration.lidar.max_range == 30.0
    assert np.all(seq.lidar.ranges[:, 5] == 0.0) and np.all(seq.lidar.ranges[:, 6] == 4.0)
    assert seq.reference is None  # a raw log: laser poses are odometry, not a reference
    assert seq.lidar.odometry_index.tolist() == [0, 1, 2]


# --------------------------------------------------------------------------- malformed input


def good_lines() -> list[str]:
    lines = []
    for k in range(6):
        lines.append(odom([0.1 * k, 0, 0], 1.0 + k))
        lines.append(flaser(np.full(180, 2.0), [0.1 * k, 0, 0], 1.0 + k))
    return lines


@pytest.mark.parametrize("bad, message", [
    (flaser(np.full(179, 2.0), [0, 0, 0], 1.5).replace("FLASER 179", "FLASER 180"),
     r"FLASER: 190 tokens, expected 188 or 191 for 180 beams"),
    (flaser(np.full(180, 2.0), [0, 0, 0], 1.5).replace("2.000000", "2.0x", 1),
     r"FLASER ranges: non-numeric value '2.0x'"),
    (flaser(np.full(180, 2.0), [0, 0, 0], 1.5).replace("2.000000", "nan", 1), r"FLASER ranges: non-finite value$"),
    (flaser(np.full(181, 2.0), [0, 0, 0], 1.5), r"FLASER has 181 beams, the first FLASER \(line 2\) has 180"),
    ("ODOM 0.1 0.2", r"ODOM: 3 tokens, expected 10"),
    ("FLASER many 1 2 3", r"FLASER beam count: expected an integer, got 'many'"),
    ("0.25 0.5 1.0", r"not a CARMEN message: first token '0.25'"),
])
def test_malformed_line_names_file_and_line(tmp_path, bad, message):
    lines = good_lines()
    lines.insert(4, bad)
    p = write(tmp_path, lines)
    with pytest.raises(DataError, match=rf"^{p}:5: {message}"):
        load(p, max_bad_lines=0)
    # a lone bad line is a counted skip under the default rule
    _, seq = load(p)
    assert seq.skipped["malformed line"] == 1
    assert seq.lidar.ranges.shape == (6, 180)


def test_truncated_last_line_is_a_lone_skip_but_adjacent_bad_lines_are_an_error(tmp_path):
    lines = good_lines()
    lines.append(flaser(np.full(180, 2.0), [0, 0, 0], 9.0)[:300])
    p = write(tmp_path, lines)
    _, seq = load(p)
    assert seq.skipped["malformed line"] == 1 and seq.lidar.t.shape == (6,)
    with pytest.raises(DataError, match=rf"^{p}:13: FLASER: .* tokens"):
        load(p, max_bad_lines=0)
    lines = good_lines()
    lines[4:4] = ["ODOM x y z 0 0 0 1 h 1", "FLASER 180 1 2"]
    p = write(tmp_path, lines)
    with pytest.raises(DataError, match=rf"^{p}:5: ODOM values: non-numeric .*and the next line is malformed too"):
        load(p)


def test_too_many_lone_bad_lines_are_an_error(tmp_path):
    lines = good_lines()
    for i in (10, 6, 2):
        lines.insert(i, "ODOM 1 2 3")
    p = write(tmp_path, lines)
    with pytest.raises(DataError, match=rf"^{p}:3: ODOM: 4 tokens.*3 malformed lines in the file, more than max_bad_lines=2"):
        load(p, max_bad_lines=2)
    _, seq = load(p, max_bad_lines=3)
    assert seq.skipped["malformed line"] == 3
    # the ODOM line right after a skipped line is dropped too (it may be a lost scan's echo)
    assert seq.skipped["ODOM after a malformed line"] == 3


def test_missing_file_and_no_laser(tmp_path):
    with pytest.raises(DataError, match=r"nope.log: no such file"):
        load(tmp_path / "nope.log")
    p = write(tmp_path, [odom([0, 0, 0], 1.0), "NEFF 3", "SYNC x"])
    with pytest.raises(DataError, match=r"no FLASER laser lines \(laser messages found: none\)"):
        load(p)
    assert parse_carmen(p).skipped["SYNC (unknown message)"] == 1


def test_unknown_param_is_a_config_error(plugins):
    # (how the registry quotes the key path is the registry's business: match the tail only)
    with pytest.raises(ConfigError, match=r"\.odometry_nois: unknown key$"):
        plugins.registry.params("dataset", "carmen", {"path": "x", "odometry_nois": {}})
    with pytest.raises(ConfigError, match=r"\.odometry_noise\.scael: unknown key$"):
        plugins.registry.params("dataset", "carmen", {"path": "x", "odometry_noise": {"scael": 1}})
    with pytest.raises(ConfigError, match=r"\.odometry: Input should be 'raw' or 'logged'"):
        plugins.registry.params("dataset", "carmen", {"path": "x", "odometry": "corrected"})


# --------------------------------------------------------------------------- time stamps


def test_broken_clock_gives_synthetic_time_from_line_order(tmp_path):
    lines = good_lines()
    lines[7] = flaser(np.full(180, 2.0), [0.3, 0, 0], 0.5)  # scan 3 goes back in time
    p = write(tmp_path, lines)
    with pytest.raises(DataError, match=rf"^{p}:8: FLASER timestamp 0.5 does not increase \(line 6 has 3.0\); use timestamps: synthetic"):
        load(p, timestamps="log")
    ds, seq = load(p)
    assert ds.time_source == "synthetic"
    np.testing.assert_array_equal(seq.lidar.t, np.arange(1, 7) * 100_000_000)
    np.testing.assert_array_equal(seq.odometry.t[seq.lidar.odometry_index], seq.lidar.t)
    ds, seq = load(p, timestamps="synthetic", scan_period=0.5)
    np.testing.assert_array_equal(seq.lidar.t, np.arange(1, 7) * 500_000_000)


def test_synthetic_times_spread_odometry_between_scans(tmp_path):
    lines = [odom([0, 0, 0], 0), odom([0, 0, 0], 0), flaser(np.full(180, 2.0), [0, 0, 0], 0)]
    lines += [odom([0.1 * i, 0, 0], 0) for i in range(1, 5)]
    lines += [flaser(np.full(180, 2.0), [0.4, 0, 0], 0), flaser(np.full(180, 2.0), [0.4, 0, 0], 0),
              odom([0.5, 0, 0], 0)]
    ds, seq = load(write(tmp_path, lines))
    assert ds.time_source == "synthetic"
    ms = 1_000_000
    assert seq.lidar.t.tolist() == [100 * ms, 200 * ms, 300 * ms]
    assert seq.lidar.odometry_index.tolist() == [1, 5, 5]  # no odometry between scans 1 and 2
    assert seq.odometry.t.tolist() == [50 * ms, 100 * ms, 125 * ms, 150 * ms, 175 * ms, 200 * ms, 400 * ms]


# --------------------------------------------------------------------------- detection & registration


def test_registered_and_detected(plugins, tmp_path):
    assert plugins.registry.get("dataset", "carmen").cls is CarmenDataset
    lines, _, _ = corrected_log()
    for name in ("a.log", "a.log.gz", "a.clf"):
        p = write(tmp_path, lines, name)
        assert plugins.hook.pfslam_detect_dataset(path=p) == {"name": "carmen", "params": {"path": str(p)},
                                                              "config": "carmen"}
    assert plugins.hook.pfslam_detect_dataset(path=write(tmp_path, ["hello world"], "b.log")) is None
    assert plugins.hook.pfslam_detect_dataset(path=tmp_path) is None


# --------------------------------------------------------------------------- corruption protocol


def straight(n: int, step: float = 0.1) -> np.ndarray:
    return integrate_steps(np.array([1.0, 2.0, 0.3]), np.tile([step, 0.0, 0.0], (n, 1)))


def test_steps_round_trip():
    rng = np.random.default_rng(3)
    steps = np.column_stack([rng.uniform(-0.2, 0.5, 200), rng.uniform(-0.1, 0.1, 200),
                             rng.uniform(-0.5, 0.5, 200)])
    poses = integrate_steps(np.array([3.0, -1.0, 2.5]), steps)
    np.testing.assert_allclose(relative_steps(poses), steps, atol=1e-12)


def test_corruption_scale_drift_and_translation_noise():
    n, d = 40_000, 0.1
    poses = straight(n, d)
    out = corrupt(poses, OdometryNoise())
    np.testing.assert_array_equal(out[0], poses[0])
    s = relative_steps(out)
    # mean forward step: scale 1.02; noise sigma = 2 % of the step, per axis
    assert np.mean(s[:, 0]) / d == pytest.approx(1.02, abs=3 * 0.02 / np.sqrt(n) + 1e-4)
    assert np.std(s[:, 0]) / d == pytest.approx(0.02, rel=0.03)
    assert np.std(s[:, 1]) / d == pytest.approx(0.02, rel=0.03)
    assert abs(np.mean(s[:, 1])) < 4 * 0.02 * d / np.sqrt(n)
    # yaw: +0.2 deg per metre on average, noise 0.1 deg per step (no turning)
    assert np.degrees(np.mean(s[:, 2])) / d == pytest.approx(0.2, abs=4 * 0.1 / np.sqrt(n) / d)
    assert np.degrees(np.std(s[:, 2])) == pytest.approx(0.1, rel=0.03)


def test_corruption_rotation_noise_and_still_steps():
    n = 20_000
    steps = np.zeros((2 * n, 3))
    steps[::2, 2] = 0.5  # turn on the spot, then stand still
    poses = integrate_steps(np.zeros(3), steps)
    s = relative_steps(corrupt(poses, OdometryNoise(seed=5)))
    turn, still = s[::2], s[1::2]
    assert np.all(turn[:, :2] == 0.0)  # no translation, so no translation noise or drift
    assert np.mean(turn[:, 2]) == pytest.approx(0.5, abs=4 * np.deg2rad(0.6) / np.sqrt(n))
    assert np.degrees(np.std(turn[:, 2])) == pytest.approx(1.0 * 0.5 + 0.1, rel=0.03)
    assert np.all(still == 0.0)


def test_corruption_is_seeded_and_accumulates_drift():
    poses = straight(1000, 0.1)  # 100 m
    a, b = corrupt(poses, OdometryNoise(seed=1)), corrupt(poses, OdometryNoise(seed=1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, corrupt(poses, OdometryNoise(seed=2)))
    # 100 m at 0.2 deg/m: ~20 deg of systematic yaw (random part: 0.1 deg * sqrt(1000) ~ 3 deg)
    dyaw = np.degrees(math.remainder(a[-1, 2] - poses[-1, 2], 2 * math.pi))
    assert 10.0 < dyaw < 30.0
    # no noise, no drift, unit scale: the identity
    ident = OdometryNoise(scale=1.0, yaw_drift_deg_per_m=0.0, sigma_trans_frac=0.0,
                          sigma_rot_deg_per_rad=0.0, sigma_rot_deg=0.0)
    np.testing.assert_allclose(corrupt(poses, ident), poses, atol=1e-9)


def test_dataset_option_corrupts_the_odometry(tmp_path):
    lines, _, _ = corrected_log()
    p = write(tmp_path, lines)
    _, clean = load(p)
    _, noisy = load(p, odometry_noise={"seed": 3})
    _, again = load(p, odometry_noise={"seed": 3})
    np.testing.assert_array_equal(noisy.odometry.poses, again.odometry.poses)
    assert not np.allclose(noisy.odometry.poses, clean.odometry.poses)
    np.testing.assert_array_equal(noisy.odometry.poses[0], clean.odometry.poses[0])
    np.testing.assert_array_equal(noisy.lidar.ranges, clean.lidar.ranges)
    np.testing.assert_array_equal(noisy.reference.poses, clean.reference.poses)


# --------------------------------------------------------------------------- the real logs

# file stem: (scans, beams, raw ODOM lines, first/last beam angle, time source)
REAL = {
    "intel": (910, 180, 13631, (-90.0, 89.0), "synthetic"),
    "aces": (440, 180, 7374, (-90.0, 89.0), "log"),
    "csail": (406, 361, 1988, (-90.0, 90.0), "synthetic"),
    "freiburg-079": (4791, 360, 4934, (-90.0, 89.5), "log"),
    "freiburg-campus": (2008, 360, 15683, (-90.0, 89.5), "synthetic"),
    "infinite-corridor": (1941, 180, 16250, (-90.0, 89.0), "synthetic"),
    "orebro": (237, 181, 18, (-90.0, 90.0), "synthetic"),
    "belgioioso": (395, 361, 4047, (-90.0, 90.0), "synthetic"),
}


@pytest.fixture(scope="module")
def real_logs(request):
    d = request.getfixturevalue("shared_data") / CARMEN_DIR
    out = {}
    for stem in REAL:
        out[stem] = load(d / f"{stem}-corrected.log.gz")
    return out


@pytest.mark.data
@pytest.mark.parametrize("stem", sorted(REAL))
def test_real_log_shapes_and_time(real_logs, stem):
    scans, beams, n_odo, (a0, a1), clock = REAL[stem]
    ds, seq = real_logs[stem]
    assert seq.lidar.ranges.shape == (scans, beams)
    assert seq.odometry.poses.shape == (n_odo, 3)
    # every FLASER line is followed by its echo, and every one was recognized
    assert seq.skipped["ODOM echo of the corrected pose"] == scans == seq.skipped["NEFF"]
    a = np.degrees(seq.calibration.lidar.angles)
    assert a[0] == pytest.approx(a0) and a[-1] == pytest.approx(a1)
    assert ds.time_source == clock
    assert np.all(np.diff(seq.lidar.t) > 0) and np.all(np.diff(seq.odometry.t) > 0)
    idx = seq.lidar.odometry_index
    assert idx[0] >= 0 and np.all(np.diff(idx) >= 0)
    # the odometry reading associated by line order has the scan's own time stamp (where there is
    # one: orebro has no odometry between most scans)
    new = np.concatenate([[True], np.diff(idx) > 0])
    assert np.mean(new) > (0.05 if stem == "orebro" else 0.99)
    np.testing.assert_array_equal(seq.odometry.t[idx[new]], seq.lidar.t[new])
    assert seq.reference is not None and len(seq.reference) == scans
    assert np.all(seq.lidar.ranges < seq.calibration.lidar.max_range)


@pytest.mark.data
def test_real_log_values(real_logs, shared_data):
    _, aces = real_logs["aces"]
    # FLASER 180 6.66 6.86 ... at line 144, pose 0.89706 -0.180771 -0.454003, time 21.0199
    assert aces.lidar.ranges[0, :3].tolist() == pytest.approx([6.66, 6.86, 7.16])
    np.testing.assert_allclose(aces.reference.poses[0], [0.89706, -0.180771, -0.454003])
    assert aces.lidar.t[0] == 21_019_900_000
    # ACES's max-range reading is 50 m: 620 of them, all no-returns now
    assert aces.calibration.lidar.max_range == pytest.approx(49.5)
    raw = np.stack([m.ranges for m in real_logs["aces"][0].log.lasers["FLASER"]])
    assert np.count_nonzero(raw == 50.0) == 620
    assert np.all(aces.lidar.ranges[raw == 50.0] == 0.0)
    assert 620 < np.count_nonzero(aces.lidar.ranges == 0.0) < 640  # + readings within 1 % of 50
    # csail's clock has 6 significant digits: (1.13486e+09 everywhere) -> synthetic, 0.1 s apart
    _, csail = real_logs["csail"]
    assert csail.lidar.t[:3].tolist() == [100_000_000, 200_000_000, 300_000_000]


@pytest.mark.data
@pytest.mark.parametrize("stem", ["intel", "aces", "freiburg-079"])
def test_real_raw_odometry_is_the_deanchored_track(shared_data, real_logs, stem):
    """Per scan, the raw increment is the logged pre-scan ODOM relative to the previous corrected
    pose (its anchor); integrated, it drifts far from the reference, unlike the logged lines."""
    _, seq = real_logs[stem]
    _, logged = load(shared_data / CARMEN_DIR / f"{stem}-corrected.log.gz", odometry="logged")
    idx = seq.lidar.odometry_index
    raw_steps = relative_steps(seq.odometry.poses[idx])
    ref = seq.reference.poses
    pre = logged.odometry.poses[idx]
    expect = np.array([between(ref[k - 1], pre[k]) for k in range(1, len(idx))])
    np.testing.assert_allclose(raw_steps, expect, atol=2e-4)

    def ate(steps):
        est = Trajectory(seq.reference.t, integrate_steps(ref[0], steps))
        return ate_of(est, seq.reference, align=True)["rmse"]

    assert ate(raw_steps) > 1.0  # real odometry drifts by metres
    assert ate(relative_steps(pre)) < 0.15  # the logged lines carry the corrections


@pytest.mark.data
def test_real_reference_poses_map_consistently(real_logs):
    """Endpoints of nearby scans, placed with the corrected poses, land on the same walls; with
    the beams mirrored (clockwise) they do not."""
    from scipy.spatial import cKDTree

    from pfslam.geometry import ScanProjector

    _, seq = real_logs["intel"]
    proj = ScanProjector(seq.calibration, min_range=0.1, max_range=20.0)

    def world(k, flip=False):
        r = seq.lidar.ranges[k][::-1] if flip else seq.lidar.ranges[k]
        pts = proj(0, r).points
        x, y, yaw = seq.reference.poses[k]
        c, s = np.cos(yaw), np.sin(yaw)
        return np.column_stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]])

    def gap(flip):
        d = [np.median(cKDTree(world(k, flip)).query(world(k + 1, flip))[0]) for k in range(0, 900, 10)]
        return float(np.median(d))

    good, mirrored = gap(False), gap(True)
    assert good < 0.05
    assert mirrored > 3 * good
