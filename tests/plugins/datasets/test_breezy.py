"""BreezySLAM .dat loader: inline rows (format, errors, geometry) and the real Mines log."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.errors import DataError
from pfslam.plugins.datasets.breezy import BreezyDataset
from pfslam.testing import check_dataset

MINES = "breezyslam_mines/exp1.dat"


def row(t_us: int, left: int, right: int, ranges_mm) -> str:
    tel = ["7"] + [str(left), str(right)] + ["0"] * 20
    return " ".join([str(t_us)] + tel + [str(int(r)) for r in ranges_mm] + ["0"])


def write(tmp_path, rows, name="x.dat"):
    p = tmp_path / name
    p.write_text("\n".join(rows) + "\n")
    return p


def load(path, **params):
    ds = BreezyDataset(BreezyDataset.Params(path=str(path), **params), rng=np.random.default_rng(0))
    return ds, ds.load()


def simple_rows(n=4):
    r = np.full(682, 2500)
    r[100], r[101], r[102] = 0, 7, 19  # no return, two URG error codes
    return [row(1_000_000 + 100_000 * k, 1000 + 10 * k, 2000 + 20 * k, r) for k in range(n)]


def test_parse_units_margin_and_error_codes(tmp_path):
    ds, seq = load(write(tmp_path, simple_rows()))
    check_dataset(ds)
    assert seq.lidar.t.tolist() == [1_000_000_000 + 100_000_000 * k for k in range(4)]
    np.testing.assert_array_equal(seq.encoder.t, seq.lidar.t)
    assert seq.encoder.ticks.dtype == np.int64
    assert seq.encoder.ticks[:, 0].tolist() == [1000, 1010, 1020, 1030]  # token 2: left
    assert seq.encoder.ticks[:, 1].tolist() == [2000, 2020, 2040, 2060]  # token 3: right
    r = seq.lidar.ranges
    assert r.shape == (4, 682 - 2 * 70) and r.dtype == np.float32
    # beam 100 of the row is column 30 after the 70-beam margin
    assert r[0, 30] == 0.0 and np.isnan(r[0, 31]) and np.isnan(r[0, 32])
    assert r[0, 33] == pytest.approx(2.5)
    assert seq.reference is None and seq.fog is None and seq.odometry is None


def test_beam_angles_are_ccw_and_centred(tmp_path):
    p = write(tmp_path, simple_rows())
    _, seq = load(p)
    a = np.degrees(seq.calibration.lidar.angles)
    step = 360.0 / 1024.0
    assert np.allclose(np.diff(a), step)  # counter-clockwise: increasing
    assert a[0] == pytest.approx((70 - 340.5) * step) and a[-1] == pytest.approx(-a[0])
    _, full = load(p, detection_margin=0)
    af = np.degrees(full.calibration.lidar.angles)
    assert full.lidar.ranges.shape[1] == 682
    assert af[0] == pytest.approx(-340.5 * step) and af[-1] == pytest.approx(340.5 * step)  # ~239.4 deg
    lid = seq.calibration
    assert lid.lidar.max_range == 5.6 and lid.lidar.no_return == 0.0
    np.testing.assert_allclose(lid.vehicle_from_lidar.T, [0.145, 0.0, 0.0])


def test_encoder_geometry_drives_the_motion_model(tmp_path):
    """One revolution of both wheels = 2 pi r forward; right wheel faster = left (CCW) turn."""
    from pfslam.plugins.motion.diffdrive import DiffDriveFog

    r = np.full(682, 2500)
    rows = [row(0, 0, 0, r), row(1_000_000, 2000, 2000, r), row(2_000_000, 2000, 2000 + 1000, r)]
    _, seq = load(write(tmp_path, rows))
    enc = seq.calibration.encoder
    assert (enc.resolution, enc.d_left, enc.d_right, enc.wheel_base) == (2000.0, 0.154, 0.154, 0.33)
    m = DiffDriveFog(DiffDriveFog.Params(sigma_v=0.0, sigma_w=0.0), rng=np.random.default_rng(0))
    m.bind(seq, seq.lidar.t)
    pose = np.zeros((1, 3))
    m.predict(pose, 1)
    np.testing.assert_allclose(pose[0], [2 * np.pi * 0.077, 0.0, 0.0], atol=1e-9)
    m.predict(pose, 2)
    # right wheel half a revolution more: turns by (pi * 0.154 / 2) / 0.33 rad, to the left
    assert pose[0, 2] == pytest.approx(np.pi * 0.154 / 2 / 0.33)
    assert pose[0, 1] > 0.0


def test_malformed_rows_name_file_and_line(tmp_path):
    rows = simple_rows(6)
    rows[2] = rows[2][:2000]
    p = write(tmp_path, rows)
    with pytest.raises(DataError, match=rf"^{p}:3: \d+ tokens, expected 707"):
        load(p, max_bad_lines=0)
    _, seq = load(p)  # a lone bad row is a counted skip
    assert seq.skipped["malformed line"] == 1 and seq.lidar.t.shape == (5,)
    rows = simple_rows(6)
    rows[3] = rows[3].replace(" 2500 ", " 2.5e3 ", 1)
    p = write(tmp_path, rows)
    with pytest.raises(DataError, match=rf"^{p}:4: non-integer time stamp, encoder count or range"):
        load(p, max_bad_lines=0)
    rows = simple_rows(6)
    rows[4], rows[5] = rows[5], rows[4]
    p = write(tmp_path, rows)
    with pytest.raises(DataError, match=rf"^{p}:6: time stamp 1400000 us does not increase"):
        load(p)
    with pytest.raises(DataError, match=r"no such file"):
        load(tmp_path / "nope.dat")


def test_registered_and_detected(plugins, tmp_path):
    assert plugins.registry.get("dataset", "breezy").cls is BreezyDataset
    p = write(tmp_path, simple_rows())
    assert plugins.hook.pfslam_detect_dataset(path=p) == {"name": "breezy", "params": {"path": str(p)},
                                                          "config": "breezy-mines"}
    q = write(tmp_path, ["1 2 3"], "y.dat")
    assert plugins.hook.pfslam_detect_dataset(path=q) is None


# --------------------------------------------------------------------------- the real log


def odometry_poses(seq, ticks_per_rev=2000.0):
    """Exact-arc dead reckoning of the encoder stream (independent of the motion plugin)."""
    enc = seq.calibration.encoder
    k = np.pi * enc.d_left / ticks_per_rev
    d = np.diff(seq.encoder.ticks, axis=0) * k
    ds, dth = d.mean(axis=1), (d[:, 1] - d[:, 0]) / enc.wheel_base
    yaw = np.concatenate([[0.0], np.cumsum(dth)])
    mid = yaw[:-1] + dth / 2
    x = np.concatenate([[0.0], np.cumsum(ds * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(ds * np.sin(mid))])
    return np.column_stack([x, y, yaw])


@pytest.fixture(scope="module")
def mines(request):
    return load(request.getfixturevalue("shared_data") / MINES)


@pytest.mark.data
def test_real_log_shape(mines):
    ds, seq = mines
    check_dataset(ds)
    assert seq.lidar.ranges.shape == (756, 542)
    assert seq.duration_s == pytest.approx(74.6, abs=0.1)
    assert np.nanmax(seq.lidar.ranges) <= 5.6
    p = odometry_poses(seq)
    path = np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T))
    assert path == pytest.approx(46.0, abs=0.5)
    assert np.degrees(p[-1, 2]) == pytest.approx(106.9, abs=0.5)


@pytest.mark.data
def test_real_geometry_gives_the_most_consistent_map(mines):
    """Scans placed with the encoder poses agree best with 2000 ticks/rev and CCW beams: the median
    distance from scan k+3's endpoints to scan k's is smallest. (The lidar offset is too small to
    show at this scale; the BreezySLAM value is kept.)"""
    from scipy.spatial import cKDTree

    from pfslam.geometry import ScanProjector
    from pfslam.types import Calibration, Extrinsic

    _, seq = mines

    def gap(ticks_per_rev=2000.0, flip=False, offset=0.145):
        cal = Calibration(Extrinsic(np.eye(3), np.array([offset, 0.0, 0.0])), seq.calibration.lidar)
        proj = ScanProjector(cal, min_range=0.1)
        poses = odometry_poses(seq, ticks_per_rev)

        def world(k):
            r = seq.lidar.ranges[k][::-1] if flip else seq.lidar.ranges[k]
            pts = proj(0, r).points
            x, y, yaw = poses[k]
            c, s = np.cos(yaw), np.sin(yaw)
            return np.column_stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]])

        return float(np.median([np.median(cKDTree(world(k)).query(world(k + 3))[0])
                                for k in range(0, 750, 4)]))

    best = gap()
    assert best < 0.05
    assert gap(ticks_per_rev=4000.0) > 1.3 * best
    assert gap(flip=True) > 1.3 * best
