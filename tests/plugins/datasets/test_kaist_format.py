"""The KAIST layout reader/writer: real param files, round trips, every bad input, the cache."""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from pfslam.errors import DataError
from pfslam.types import (
    Calibration,
    CameraModel,
    EncoderModel,
    EncoderStream,
    Extrinsic,
    FogStream,
    LidarModel,
    LidarStream,
    StereoRig,
    rpy_to_matrix,
)
from pfslam.plugins.datasets import kaist_format as kf

T0 = 1544582648735466220  # a real KAIST time stamp (ns)


# --------------------------------------------------------------------------- helpers


def real_param_dir(shared_data: Path) -> Path:
    d = shared_data / "ece276a_pr2_kaist" / "param"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    return d


def camera(w: int = 64, h: int = 32, tx: float = 0.0, seed: int = 0) -> CameraModel:
    rng = np.random.default_rng(seed)
    K = np.array([[50.0 + rng.random(), 0.25, w / 2 + rng.random()],
                  [0.0, 49.5 + rng.random(), h / 2 + rng.random()], [0.0, 0.0, 1.0]])
    R = rpy_to_matrix(*(rng.normal(0, 0.01, 3)))
    P = np.array([[48.0, 0.0, w / 2, tx], [0.0, 48.0, h / 2, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return CameraModel(w, h, K, rng.normal(0, 0.05, 5), R, P)


def synthetic_calibration(n_beams: int = 11, seed: int = 3) -> Calibration:
    rng = np.random.default_rng(seed)
    baseline = 0.4751436000507751
    rig = StereoRig(left=camera(seed=1), right=camera(tx=-48.0 * baseline, seed=2),
                    baseline=baseline,
                    vehicle_from_left=Extrinsic(rpy_to_matrix(-1.58, 0.0002, -1.577),
                                                np.array([1.64239, 0.247401, 1.58411])),
                    bayer="BG", rectified=False)
    return Calibration(
        vehicle_from_lidar=Extrinsic(rpy_to_matrix(*rng.uniform(-3, 3, 3)),
                                     rng.normal(0, 1, 3)),
        lidar=LidarModel.from_fov(-5.0, 19.0, n_beams, max_range=80.0, min_range=0.25),
        encoder=EncoderModel(resolution=4096, d_left=0.623479, d_right=0.622806,
                             wheel_base=1.52439),
        vehicle_from_fog=Extrinsic(np.eye(3), np.array([-0.335, -0.035, 0.78])),
        stereo=rig,
    )


def assert_calibration_equal(a: Calibration, b: Calibration) -> None:
    for ea, eb in ((a.vehicle_from_lidar, b.vehicle_from_lidar), (a.vehicle_from_fog, b.vehicle_from_fog),
                   (a.stereo.vehicle_from_left, b.stereo.vehicle_from_left)):
        np.testing.assert_array_equal(ea.R, eb.R)
        np.testing.assert_array_equal(ea.T, eb.T)
    np.testing.assert_allclose(a.lidar.angles, b.lidar.angles, rtol=0, atol=1e-12)
    assert (a.lidar.max_range, a.lidar.min_range, a.lidar.no_return) == \
        (b.lidar.max_range, b.lidar.min_range, b.lidar.no_return)
    assert a.encoder == b.encoder
    assert a.stereo.baseline == b.stereo.baseline
    assert (a.stereo.bayer, a.stereo.rectified) == (b.stereo.bayer, b.stereo.rectified)
    for ca, cb in ((a.stereo.left, b.stereo.left), (a.stereo.right, b.stereo.right)):
        assert (ca.width, ca.height, ca.distortion_model) == (cb.width, cb.height, cb.distortion_model)
        for m in ("K", "D", "R", "P"):
            np.testing.assert_array_equal(getattr(ca, m), getattr(cb, m))


def make_streams(n_lidar: int = 20, n_beams: int = 11, seed: int = 0):
    rng = np.random.default_rng(seed)
    lt = T0 + np.arange(n_lidar, dtype=np.int64) * 100_000_000 + rng.integers(0, 999, n_lidar)
    ranges = rng.uniform(0.0, 90.0, (n_lidar, n_beams)).astype(np.float32)
    ranges[rng.random(ranges.shape) < 0.2] = 0.0
    ne = n_lidar * 10
    et = T0 - 50_000_000 + np.arange(ne, dtype=np.int64) * 10_000_000
    ticks = np.cumsum(rng.integers(-3, 40, (ne, 2)), axis=0).astype(np.int64)
    nf = n_lidar * 100
    ft = T0 - 50_000_000 + np.arange(nf, dtype=np.int64) * 1_000_000 + rng.integers(0, 99, nf)
    delta = rng.normal(0, 1e-4, (nf, 3))
    return EncoderStream(et, ticks), FogStream(ft, delta), LidarStream(lt, ranges)


def write_small_layout(root: Path, *, n_beams: int = 11, stereo_times=(), seed: int = 0):
    calib = synthetic_calibration(n_beams=n_beams)
    enc, fog, lidar = make_streams(n_beams=n_beams, seed=seed)
    kf.write_calibration(root / "param", calib)
    kf.write_encoder(root / "sensor_data" / "encoder.csv", enc)
    kf.write_fog(root / "sensor_data" / "fog.csv", fog)
    kf.write_lidar(root / "sensor_data" / "lidar.csv", lidar)
    for t in stereo_times:
        img = np.full((32, 64), t % 251, dtype=np.uint8)
        kf.write_stereo_pair(root, t, img, img)
    return calib, enc, fog, lidar


def error_of(fn, *args, **kw) -> DataError:
    with pytest.raises(DataError) as ei:
        fn(*args, **kw)
    return ei.value


# --------------------------------------------------------------------------- real param files


def rpy_line(path: Path) -> np.ndarray:
    m = re.search(r"^RPY:\s*(.*)$", path.read_text(), re.MULTILINE)
    return np.array([float(v) for v in m.group(1).split()])


def test_real_calibration_numbers(shared_data):
    d = real_param_dir(shared_data)
    c = kf.read_calibration(d)

    e = c.encoder
    assert (e.resolution, e.d_left, e.d_right, e.wheel_base) == (4096, 0.623479, 0.622806, 1.52439)
    np.testing.assert_allclose(e.metres_per_tick()[0], np.pi * 0.623479 / 4096)

    for ext, fname in ((c.vehicle_from_lidar, "Vehicle2Lidar.txt"),
                       (c.stereo.vehicle_from_left, "Vehicle2Stereo.txt"),
                       (c.vehicle_from_fog, "Vehicle2FOG.txt")):
        R = ext.R
        assert np.max(np.abs(R @ R.T - np.eye(3))) < 1e-4
        assert abs(np.linalg.det(R) - 1.0) < 1e-4
        rpy = rpy_line(d / fname)
        assert np.max(np.abs(rpy_to_matrix(*np.deg2rad(rpy)) - R)) < 1e-3, fname
        # and the reader's own inverse gives the file's RPY back
        np.testing.assert_allclose(np.rad2deg(kf.matrix_to_rpy(R)), rpy, atol=2e-3)
    np.testing.assert_array_equal(c.vehicle_from_lidar.T, [0.8349, -0.0126869, 1.76416])
    assert c.vehicle_from_lidar.R[0, 1] == 0.796097
    np.testing.assert_array_equal(c.vehicle_from_fog.R, np.eye(3))
    np.testing.assert_array_equal(c.vehicle_from_fog.T, [-0.335, -0.035, 0.78])
    np.testing.assert_array_equal(c.stereo.vehicle_from_left.T, [1.64239, 0.247401, 1.58411])

    lid = c.lidar
    assert lid.n_beams == 286
    assert np.rad2deg(lid.angles[0]) == pytest.approx(-5.0, abs=1e-12)
    assert np.rad2deg(lid.angles[1] - lid.angles[0]) == pytest.approx(0.666, abs=1e-12)
    assert np.rad2deg(lid.angles[-1]) == pytest.approx(-5.0 + 285 * 0.666, abs=1e-9)
    assert np.rad2deg(lid.angles[-1]) <= 185.0
    assert (lid.max_range, lid.min_range, lid.no_return) == (80.0, 0.0, 0.0)

    s = c.stereo
    assert s.baseline == pytest.approx(0.475143600050775, rel=1e-15)
    assert -s.right.P[0, 3] / s.right.P[0, 0] == pytest.approx(s.baseline, rel=1e-3)
    assert (s.bayer, s.rectified) == ("BG", False)
    for cam in (s.left, s.right):
        assert (cam.width, cam.height, cam.distortion_model) == (1280, 560, "plumb_bob")
        assert cam.D.shape == (5,)
        assert np.max(np.abs(cam.R @ cam.R.T - np.eye(3))) < 1e-6
    assert s.left.K[0, 0] == 816.90378992770002
    assert s.left.K[1, 1] == 811.56803828490001
    assert s.left.K[0, 1] == 0.50510166700000003
    assert (s.left.P[0, 0], s.left.P[0, 2], s.left.P[1, 2]) == \
        (775.37235550066748, 619.47309112548828, 257.18049049377441)
    assert s.right.P[0, 3] == -368.41758740842312


def test_real_calibration_write_read_round_trip(shared_data, tmp_path):
    d = real_param_dir(shared_data)
    c = kf.read_calibration(d)
    kf.write_calibration(tmp_path, c)
    assert_calibration_equal(kf.read_calibration(tmp_path), c)
    # the writer reproduces the real files' text (the RPY of Vehicle2Lidar.txt is recomputed from
    # R and differs in its last digit)
    for name in kf.PARAM_FILES:
        if name == "Vehicle2Lidar.txt":
            real = (d / name).read_bytes().splitlines()
            ours = (tmp_path / name).read_bytes().splitlines()
            assert [ln for ln in ours if not ln.startswith(b"RPY")] == \
                [ln for ln in real if not ln.startswith(b"RPY")]
            np.testing.assert_allclose(rpy_line(tmp_path / name), rpy_line(d / name), atol=1e-6)
        else:
            assert (tmp_path / name).read_bytes() == (d / name).read_bytes(), name


def test_real_layout_loads_with_synthetic_streams(shared_data, tmp_path):
    """The real param/ plus CSVs of the real shape (286 beams) load, and round-trip."""
    d = real_param_dir(shared_data)
    calib = kf.read_calibration(d)
    enc, fog, lidar = make_streams(n_lidar=5, n_beams=286)
    kf.write_calibration(tmp_path / "param", calib)
    kf.write_encoder(tmp_path / "sensor_data" / "encoder.csv", enc)
    kf.write_fog(tmp_path / "sensor_data" / "fog.csv", fog)
    kf.write_lidar(tmp_path / "sensor_data" / "lidar.csv", lidar)
    seq = kf.load_layout(tmp_path)
    assert seq.lidar.ranges.shape == (5, 286)
    np.testing.assert_allclose(seq.lidar.ranges, lidar.ranges, atol=5e-4 + 1e-5)
    assert_calibration_equal(seq.calibration, calib)


def test_real_stereo_sample_reads_as_bayer(shared_data):
    d = real_param_dir(shared_data)
    rig = kf.read_calibration(d).stereo
    img = kf.read_stereo_image(d.parent / "stereo_sample" / "image_left.png", rig, side="left")
    assert img.shape == (560, 1280) and img.dtype == np.uint8


# --------------------------------------------------------------------------- calibration round trip


def test_synthetic_calibration_round_trip(tmp_path):
    c = synthetic_calibration()
    kf.write_calibration(tmp_path, c)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kf.PARAM_FILES)
    assert (tmp_path / "stereo_param.txt").read_bytes().endswith(b" (mm)\r\n")
    assert (tmp_path / "left_camera.yaml").read_text().startswith("%YAML:1.0\n---\n")
    back = kf.read_calibration(tmp_path)
    assert_calibration_equal(back, c)
    assert back.lidar.n_beams == 11


def test_rectified_rig_round_trips_and_inconsistent_rig_is_refused(tmp_path):
    c = synthetic_calibration()
    rect = []
    for cam in (c.stereo.left, c.stereo.right):
        rect.append(CameraModel(cam.width, cam.height, cam.P[:, :3].copy(), np.zeros(5), np.eye(3),
                                cam.P.copy()))
    rig = StereoRig(rect[0], rect[1], c.stereo.baseline, c.stereo.vehicle_from_left, "BG", True)
    c2 = Calibration(c.vehicle_from_lidar, c.lidar, c.encoder, c.vehicle_from_fog, rig)
    kf.write_calibration(tmp_path / "a", c2)
    assert kf.read_calibration(tmp_path / "a").stereo.rectified is True
    bad = StereoRig(c.stereo.left, c.stereo.right, c.stereo.baseline, c.stereo.vehicle_from_left,
                    "BG", True)
    with pytest.raises(ValueError, match="rectified"):
        kf.write_calibration(tmp_path / "b", Calibration(c.vehicle_from_lidar, c.lidar, c.encoder,
                                                         c.vehicle_from_fog, bad))


def test_calibration_without_stereo_files(tmp_path):
    c = synthetic_calibration()
    kf.write_calibration(tmp_path, Calibration(c.vehicle_from_lidar, c.lidar, c.encoder,
                                               c.vehicle_from_fog, None))
    assert kf.read_calibration(tmp_path).stereo is None
    (tmp_path / "stereo_param.txt").write_text("Baseline of stereo cameras: 475 (mm)\n")
    err = error_of(kf.read_calibration, tmp_path)
    assert "Vehicle2Stereo.txt" in str(err) and "missing" in str(err)


def test_matrix_to_rpy_inverts_rpy_to_matrix():
    rng = np.random.default_rng(7)
    for _ in range(200):
        rpy = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        R = rpy_to_matrix(*rpy)
        np.testing.assert_allclose(rpy_to_matrix(*kf.matrix_to_rpy(R)), R, atol=1e-12)


def replace_line(path: Path, prefix: str, new: str) -> None:
    lines = path.read_text().splitlines()
    lines = [new if ln.startswith(prefix) else ln for ln in lines]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("file,prefix,new,expect,row", [
    ("Vehicle2Lidar.txt", "R:", "R: 1 0 0 0 1 0 0 0 1.1", "orthonormal with det +1", 4),
    ("Vehicle2Lidar.txt", "R:", "R: 1 0 0 0 1 0 0 0 -1", "det", 4),
    ("Vehicle2Lidar.txt", "R:", "R: 1 0 0 0 1 0 0 0", "expected 9 numbers", 4),
    ("Vehicle2Lidar.txt", "T:", "T: 1 2 x", "non-numeric", 5),
    ("Vehicle2Lidar.txt", "T:", "T: 1 2 nan", "non-finite", 5),
    ("Vehicle2Stereo.txt", "RPY:", "RPY: 10 20 30", "disagrees with R", 3),
    ("Vehicle2FOG.txt", "T:", "", "missing 'T:'", None),
    ("EncoderParameter.txt", "Encoder resolution:", "Encoder resolution: -4096", "must be > 0", 2),
    ("EncoderParameter.txt", "Encoder wheel base:", "Encoder wheel base:", "expected 1 number", 5),
    ("lidar_param.txt", "End angle:", "End angle: -10 (degree)", "must exceed", 3),
    ("lidar_param.txt", "FOV:", "FOV: 180 (degree)", "disagrees with end - start", 1),
    ("lidar_param.txt", "Max range:", "", "missing 'Max range:'", None),
    ("stereo_param.txt", "Baseline", "Baseline of stereo cameras: 475 (furlong)", "unit", 1),
    ("stereo_param.txt", "Baseline", "Baseline of stereo cameras: 400 (mm)", "disagrees", None),
])
def test_bad_calibration_files(tmp_path, file, prefix, new, expect, row):
    kf.write_calibration(tmp_path, synthetic_calibration())
    replace_line(tmp_path / file, prefix, new)
    err = error_of(kf.read_calibration, tmp_path)
    assert str(tmp_path / file) in str(err)
    assert expect in str(err)
    assert err.row == row
    if row is not None:
        assert f"{file}:{row}:" in str(err)


def test_missing_calibration_file_and_dir(tmp_path):
    err = error_of(kf.read_calibration, tmp_path / "nope")
    assert "nope" in str(err)
    kf.write_calibration(tmp_path, synthetic_calibration())
    (tmp_path / "EncoderParameter.txt").unlink()
    err = error_of(kf.read_calibration, tmp_path)
    assert "EncoderParameter.txt" in str(err) and "missing file" in str(err)


@pytest.mark.parametrize("mutate,expect", [
    (lambda t: t.replace("%YAML:1.0\n", "", 1), "'%YAML:1.0' header"),
    (lambda t: t.replace("   rows: 3\n   cols: 3\n", "  rows: 3\n cols: [\n", 1), "malformed"),
    (lambda t: t.replace("image_width: 64\n", ""), "image_width"),
    (lambda t: t.replace("projection_matrix", "projection_matrixx"), "'projection_matrix'"),
    (lambda t: t.replace("   rows: 3\n   cols: 4", "   rows: 4\n   cols: 3"), "3x4"),
    (lambda t: "", "header"),
    (lambda t: t.replace("dt: d", "dt: q", 1), "'camera_matrix' is not a valid !!opencv-matrix"),
    (lambda t: t.replace("rows: 3", "rows: 5", 1), "'camera_matrix' is not a valid !!opencv-matrix"),
    (lambda t: t.replace("distortion_model: plumb_bob", "distortion_model: [1]"), "distortion_model"),
    (lambda t: t.replace("9.", "x9.", 1), "is not a valid !!opencv-matrix"),
])
def test_bad_camera_yaml(tmp_path, mutate, expect):
    kf.write_calibration(tmp_path, synthetic_calibration())
    p = tmp_path / "right_camera.yaml"
    p.write_text(mutate(p.read_text()))
    err = error_of(kf.read_calibration, tmp_path)
    assert str(p) in str(err) and expect in str(err)


# --------------------------------------------------------------------------- CSV round trips


def test_csv_round_trips(tmp_path):
    enc, fog, lidar = make_streams(n_lidar=50, n_beams=286)
    kf.write_encoder(tmp_path / "encoder.csv", enc)
    kf.write_fog(tmp_path / "fog.csv", fog)
    kf.write_lidar(tmp_path / "lidar.csv", lidar)
    e2 = kf.read_encoder(tmp_path / "encoder.csv", cache=False)
    f2 = kf.read_fog(tmp_path / "fog.csv", cache=False)
    l2 = kf.read_lidar(tmp_path / "lidar.csv", 286, cache=False)
    np.testing.assert_array_equal(e2.t, enc.t)
    np.testing.assert_array_equal(e2.ticks, enc.ticks)
    assert e2.t.dtype == np.int64 and e2.ticks.dtype == np.int64
    np.testing.assert_array_equal(f2.t, fog.t)
    np.testing.assert_array_equal(f2.delta, fog.delta)  # lossless (~7k inexact fields: resumed parse)
    np.testing.assert_array_equal(l2.t, lidar.t)  # the ns stamps survive exactly
    assert l2.ranges.dtype == np.float32
    np.testing.assert_allclose(l2.ranges, lidar.ranges, rtol=0, atol=5e-4 + 1e-5)
    assert np.array_equal(l2.ranges == 0, lidar.ranges == 0)
    # the lidar text is what printf("%.3f") writes
    first = (tmp_path / "lidar.csv").read_text().splitlines()[0].split(",")
    assert first[0] == str(int(lidar.t[0]))
    assert first[1:] == ["%.3f" % v for v in lidar.ranges[0].tolist()]
    # inferred beam count
    assert kf.read_lidar(tmp_path / "lidar.csv", cache=False).ranges.shape == (50, 286)


def test_fixed_point_writer_matches_printf_including_ties(tmp_path):
    rng = np.random.default_rng(1)
    vals = np.concatenate([rng.uniform(0, 200, 5000), [0.0625, 0.0005, 1.0005, 2.5, 79.9995, 0.0]])
    r = vals.astype(np.float32).reshape(1, -1)
    kf.write_lidar(tmp_path / "l.csv", LidarStream(np.array([T0]), r))
    got = (tmp_path / "l.csv").read_text().strip().split(",")[1:]
    assert got == ["%.3f" % v for v in r[0].tolist()]
    kf.write_lidar(tmp_path / "l0.csv", LidarStream(np.array([T0]), r[:, :5]), decimals=0)
    assert (tmp_path / "l0.csv").read_text().strip().split(",")[1:] == \
        ["%.0f" % v for v in r[0, :5].tolist()]


def test_float_parsing_is_exact(tmp_path):
    """Every float64 field equals Python's float() of its text, fast path or not."""
    rng = np.random.default_rng(2)
    v = np.concatenate([rng.normal(0, 1e-4, 300), rng.normal(0, 1e6, 100),
                        10.0 ** rng.uniform(-300, 300, 100) * rng.choice([-1, 1], 100)])
    fmts = ["%r", "%.17g", "%.6e", "%.3f", "%.25f", "%.20e", "%E", "%g"]
    texts = [fmts[i % len(fmts)] % x for i, x in enumerate(v.tolist())]
    texts += ["1", "-0", "+2.5", ".5", "5.", "1e5", "1E-5", "123456789012345678901234567890",
              "0.000000000000000000000000000001234567890123456789", "4.9e-324", "1.7976931348623157e308",
              "-1.7976931348623157e+308", str(int(np.finfo(np.float64).max))]
    texts += ["0"] * ((-len(texts)) % 3)
    rows = np.array(texts).reshape(-1, 3)
    lines = [f"{T0 + i * 1_000_000},{a},{b},{c}" for i, (a, b, c) in enumerate(rows)]
    (tmp_path / "fog.csv").write_text("\n".join(lines) + "\n")
    f = kf.read_fog(tmp_path / "fog.csv", cache=False)
    expect = np.array([[float(x) for x in r] for r in rows])
    np.testing.assert_array_equal(f.delta, expect)


def test_tolerated_text_variants(tmp_path):
    p = tmp_path / "encoder.csv"
    p.write_bytes(b"\n  1544582648735466220 , 1,-2\r\n\r\n1544582648745466220,3, +4 \r\n"
                  b"1544582648755466220,5,6")  # blank lines, spaces, CRLF, no final newline
    e = kf.read_encoder(p, cache=False)
    np.testing.assert_array_equal(e.t, [1544582648735466220, 1544582648745466220, 1544582648755466220])
    np.testing.assert_array_equal(e.ticks, [[1, -2], [3, 4], [5, 6]])


# --------------------------------------------------------------------------- bad CSV input

ENC = "encoder"
FOG = "fog"
LID = "lidar"


def _good_rows(kind: str, n: int = 5) -> list[str]:
    t = [T0 + i * 10_000_000 for i in range(n)]
    if kind == ENC:
        return [f"{ti},{10 * i},{11 * i}" for i, ti in enumerate(t)]
    if kind == FOG:
        return [f"{ti},1e-5,-2e-5,3.5e-4" for ti in t]
    return [f"{ti}," + ",".join(["1.5"] * 4) for ti in t]


def _read(kind: str, path: Path):
    if kind == ENC:
        return kf.read_encoder(path, cache=False)
    if kind == FOG:
        return kf.read_fog(path, cache=False)
    return kf.read_lidar(path, 4, cache=False)


BAD_CASES = [
    # kind, row (1-based) to replace, replacement, expected message fragment
    (ENC, 3, f"{T0 + 20_000_000},1", "expected 3 columns (t_ns, left ticks, right ticks), got 2"),
    (ENC, 2, f"{T0 + 10_000_000},1,2,3", "expected 3 columns (t_ns, left ticks, right ticks), got 4"),
    (ENC, 4, f"{T0 + 30_000_000},1,", "column 3 is empty"),
    (ENC, 2, f"{T0 + 10_000_000},abc,2", "column 2: non-numeric value 'abc'"),
    (ENC, 2, f"{T0 + 10_000_000},1.5,2", "column 2: expected an integer, got '1.5'"),
    (ENC, 2, f"{T0 + 10_000_000},99999999999999999999,2", "out of the int64 range"),
    (ENC, 5, "1544582648.775466,1,2", "looks like seconds"),
    (ENC, 3, f"{T0 - 1},1,2", "earlier than the previous row's"),
    (ENC, 1, "-5,1,2", "negative time stamp"),
    (ENC, 3, f"{T0 + 20_000_000}x,1,2", "non-numeric"),
    (FOG, 2, f"{T0 + 10_000_000},nan,0,0", "column 2: non-finite value 'nan'"),
    (FOG, 3, f"{T0 + 20_000_000},0,-inf,0", "column 3: non-finite value '-inf'"),
    (FOG, 3, f"{T0 + 20_000_000},0,0,1e999", "non-finite"),
    (FOG, 2, f"{T0 + 10_000_000},1.8e308,0,0", "column 2: non-finite value '1.8e308' (beyond the float64"),
    (FOG, 4, f"{T0 + 30_000_000},0,1.2.3,0", "non-numeric value '1.2.3'"),
    (FOG, 4, f"{T0 + 30_000_000},0,1e,0", "non-numeric value '1e'"),
    (FOG, 5, f"{T0 + 40_000_000},0,0", "expected 4 columns (t_ns, d_roll, d_pitch, d_yaw), got 3"),
    (LID, 2, f"{T0 + 10_000_000},1,2,-0.5,3", "column 4: negative range -0.5"),
    (LID, 3, f"{T0 + 20_000_000},1,2,3", "expected 5 columns (t_ns + 4 ranges), got 4"),
    (LID, 3, f"{T0 + 20_000_000},1,2,3,4,5", "got 6"),
    (LID, 4, f"{T0 + 30_000_000},1,2,1e39,4", "float32 range"),
]


@pytest.mark.parametrize("kind,row,text,expect", BAD_CASES)
def test_bad_csv_rows_name_file_and_row(tmp_path, kind, row, text, expect):
    rows = _good_rows(kind)
    rows[row - 1] = text
    p = tmp_path / f"{kind}.csv"
    p.write_text("\n".join(rows) + "\n")
    err = error_of(_read, kind, p)
    assert err.row == row
    assert str(err).startswith(f"{p}:{row}: ")
    assert expect in str(err)


def test_blank_lines_count_in_row_numbers(tmp_path):
    p = tmp_path / "encoder.csv"
    rows = _good_rows(ENC)
    rows[3] = "x,1,2"
    p.write_text("\n\n".join(rows) + "\n")  # a blank line between rows: row 4 is line 7
    assert error_of(kf.read_encoder, p, cache=False).row == 7


@pytest.mark.parametrize("kind", [ENC, FOG, LID])
def test_missing_and_empty_files(tmp_path, kind):
    p = tmp_path / f"{kind}.csv"
    err = error_of(_read, kind, p)
    assert str(p) in str(err) and "missing file" in str(err)
    p.write_text("\n \n")
    err = error_of(_read, kind, p)
    assert str(p) in str(err) and "no data rows" in str(err)


def test_integer_seconds_or_milliseconds_are_rejected(tmp_path):
    p = tmp_path / "fog.csv"
    t_ms = 1544582648735 + np.arange(10)  # 1 kHz in milliseconds
    p.write_text("".join(f"{t},0,0,0\n" for t in t_ms))
    err = error_of(kf.read_fog, p, cache=False)
    assert "do not look like nanoseconds" in str(err) and err.row == 2
    p.write_text("".join(f"{t},0,0,0\n" for t in [1544582648, 1544582648, 1544582649, 1544582650]))
    assert "do not look like nanoseconds" in str(error_of(kf.read_fog, p, cache=False))


def test_relative_nanosecond_times_are_fine(tmp_path):
    # a simulator may start its clock at 0: small ns values are valid
    p = tmp_path / "encoder.csv"
    p.write_text("".join(f"{i * 10_000_000},{i},{i}\n" for i in range(5)))
    np.testing.assert_array_equal(kf.read_encoder(p, cache=False).t, np.arange(5) * 10_000_000)


def test_duplicate_timestamps_are_a_counted_skip(tmp_path):
    p = tmp_path / "lidar.csv"
    t = [T0, T0 + 100_000, T0 + 100_000, T0 + 100_000, T0 + 200_000]
    p.write_text("".join(f"{ti},{i},1,2,3\n" for i, ti in enumerate(t)))
    skipped: dict[str, int] = {}
    lid = kf.read_lidar(p, 4, skipped=skipped, cache=False)
    assert skipped == {"lidar.csv:duplicate_timestamps": 2}
    np.testing.assert_array_equal(lid.t, [T0, T0 + 100_000, T0 + 200_000])
    np.testing.assert_array_equal(lid.ranges[:, 0], [0, 1, 4])  # the earlier duplicate is kept


def test_writers_refuse_what_the_reader_would_reject(tmp_path):
    with pytest.raises(ValueError):
        kf.write_lidar(tmp_path / "l.csv", LidarStream(np.array([T0]), np.array([[np.inf]], np.float32)))
    with pytest.raises(ValueError):
        kf.write_lidar(tmp_path / "l.csv", LidarStream(np.array([T0]), np.array([[-1.0]], np.float32)))
    with pytest.raises(ValueError):
        kf.write_fog(tmp_path / "f.csv", FogStream(np.array([T0]), np.array([[0, np.nan, 0]])))
    with pytest.raises(ValueError):
        kf.write_encoder(tmp_path / "e.csv", EncoderStream(np.array([0.5]), np.array([[1, 2]])))
    assert not any(tmp_path.iterdir())  # nothing half-written


# --------------------------------------------------------------------------- cache


def test_cache_is_used_and_invalidated(tmp_path, monkeypatch):
    enc, fog, lidar = make_streams(n_lidar=10, n_beams=4)
    p = tmp_path / "lidar.csv"
    kf.write_lidar(p, lidar)
    a = kf.read_lidar(p, 4)
    cache = tmp_path / kf.CACHE_DIR / "lidar.csv.npz"
    assert cache.is_file()

    calls = []
    real_parse = kf._parse_csv
    monkeypatch.setattr(kf, "_parse_csv", lambda *a, **k: calls.append(1) or real_parse(*a, **k))
    b = kf.read_lidar(p, 4)
    assert calls == []  # served from the cache
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.t, b.t)

    # a different expected beam count is not served from a cache made for 4 beams
    with pytest.raises(DataError, match="expected 6 columns"):
        kf.read_lidar(p, 5)
    assert len(calls) == 1

    # the file changes (same size, new content and mtime): parsed again
    lines = p.read_text().splitlines()
    lines[0] = lines[0][:-1] + ("1" if lines[0][-1] != "1" else "2")
    p.write_text("\n".join(lines) + "\n")
    st = p.stat()
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    c = kf.read_lidar(p, 4)
    assert len(calls) == 2
    assert not np.array_equal(c.ranges, a.ranges)
    np.testing.assert_array_equal(c.ranges[1:], a.ranges[1:])
    d = kf.read_lidar(p, 4)
    assert len(calls) == 2  # and the new cache is used
    np.testing.assert_array_equal(c.ranges, d.ranges)

    # cache=False never touches it
    kf.read_lidar(p, 4, cache=False)
    assert len(calls) == 3


def test_cache_keeps_skip_counts_and_survives_corruption(tmp_path):
    p = tmp_path / "encoder.csv"
    p.write_text(f"{T0},1,1\n{T0},2,2\n{T0 + 10_000_000},3,3\n")
    for _ in range(2):  # parsed, then cached
        skipped: dict[str, int] = {}
        e = kf.read_encoder(p, skipped=skipped)
        assert skipped == {"encoder.csv:duplicate_timestamps": 1}
        np.testing.assert_array_equal(e.ticks, [[1, 1], [3, 3]])
    cache = tmp_path / kf.CACHE_DIR / "encoder.csv.npz"
    cache.write_bytes(b"not a zip file")
    np.testing.assert_array_equal(kf.read_encoder(p).ticks, [[1, 1], [3, 3]])
    assert np.load(cache)["ticks"].shape == (2, 2)  # rewritten


def test_unwritable_cache_is_skipped_silently(tmp_path, monkeypatch):
    p = tmp_path / "fog.csv"
    fog = make_streams(n_lidar=2)[1]
    kf.write_fog(p, fog)

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(kf, "save_npz", refuse)
    f = kf.read_fog(p)
    np.testing.assert_array_equal(f.delta, fog.delta)
    assert not (tmp_path / kf.CACHE_DIR / "fog.csv.npz").exists()
    if os.geteuid() != 0:  # a really read-only directory (root ignores permissions)
        monkeypatch.undo()
        ro = tmp_path / "ro"
        ro.mkdir()
        kf.write_fog(ro / "fog.csv", fog)
        ro.chmod(0o555)
        try:
            np.testing.assert_array_equal(kf.read_fog(ro / "fog.csv").delta, fog.delta)
            assert not (ro / kf.CACHE_DIR).exists()
        finally:
            ro.chmod(0o755)


# --------------------------------------------------------------------------- stereo


def test_list_stereo_pairs_and_counts_unpaired(tmp_path):
    for t in (300, 100, 200):
        kf.write_stereo_pair(tmp_path, T0 + t, np.zeros((32, 64), np.uint8), np.zeros((32, 64), np.uint8))
    kf.stereo_image_path(tmp_path, "right", T0 + 300).unlink()
    (tmp_path / "stereo_images" / "stereo_right" / f"{T0 + 400}.png").write_bytes(b"x")
    (tmp_path / "stereo_images" / "stereo_left" / ".DS_Store").write_bytes(b"x")
    skipped: dict[str, int] = {}
    st = kf.list_stereo(tmp_path, skipped=skipped)
    np.testing.assert_array_equal(st.t, [T0 + 100, T0 + 200])
    assert [p.name for p in st.left] == [f"{T0 + 100}.png", f"{T0 + 200}.png"]
    assert all(p.parent.name == "stereo_right" for p in st.right)
    assert skipped == {"stereo_left:unpaired": 1, "stereo_right:unpaired": 1}


def test_list_stereo_absent_and_bad_names(tmp_path):
    assert kf.list_stereo(tmp_path) is None
    d = tmp_path / "stereo_images" / "stereo_left"
    d.mkdir(parents=True)
    assert kf.list_stereo(tmp_path) is None
    (d / "1544582648.735.png").write_bytes(b"")
    err = error_of(kf.list_stereo, tmp_path)
    assert "1544582648.735.png" in str(err) and "integer nanosecond" in str(err)


def test_read_stereo_image_checks(tmp_path):
    rig = synthetic_calibration().stereo  # 64x32, Bayer BG
    good = np.random.default_rng(0).integers(0, 255, (32, 64), dtype=np.uint8)
    kf.write_stereo_pair(tmp_path, T0, good, good)
    img = kf.read_stereo_image(kf.stereo_image_path(tmp_path, "left", T0), rig)
    np.testing.assert_array_equal(img, good)
    cases = {
        "small.png": (np.zeros((31, 64), np.uint8),
                      "image is 64x31, the left camera's calibration says 64x32"),
        "color.png": (np.zeros((32, 64, 3), np.uint8), "single-channel Bayer BG"),
        "deep.png": (np.zeros((32, 64), np.uint16), "8-bit"),
    }
    for name, (arr, expect) in cases.items():
        p = tmp_path / name
        cv2.imwrite(str(p), arr)
        err = error_of(kf.read_stereo_image, p, rig)
        assert str(p) in str(err) and expect in str(err)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    err = error_of(kf.read_stereo_image, tmp_path / "broken.png", rig)
    assert "broken.png" in str(err) and "not a readable image" in str(err)
    err = error_of(kf.read_stereo_image, tmp_path / "absent.png", rig)
    assert "absent.png" in str(err) and "missing" in str(err)


# --------------------------------------------------------------------------- the layout


def test_load_layout_small(tmp_path):
    root = tmp_path / "urban39"
    calib, enc, fog, lidar = write_small_layout(root, stereo_times=(T0 + 5, T0 + 500_000_000))
    (root / "stereo_images" / "stereo_left" / f"{T0 + 7}.png").write_bytes(b"")  # unpaired
    seq = kf.load_layout(root)
    assert seq.name == "urban39" and seq.source == root
    assert seq.reference is None and seq.truth is None and seq.odometry is None
    np.testing.assert_array_equal(seq.encoder.ticks, enc.ticks)
    np.testing.assert_array_equal(seq.fog.delta, fog.delta)
    np.testing.assert_array_equal(seq.lidar.t, lidar.t)
    assert seq.lidar.ranges.shape == (20, 11)
    np.testing.assert_array_equal(seq.stereo.t, [T0 + 5, T0 + 500_000_000])
    assert seq.skipped == {"stereo_left:unpaired": 1}
    assert_calibration_equal(seq.calibration, calib)
    assert seq.duration_s == pytest.approx((lidar.t[-1] - lidar.t[0]) / 1e9)
    assert kf.load_layout(root, stereo=False).stereo is None
    # the caches were written next to the CSVs
    assert sorted(p.name for p in (root / "sensor_data" / kf.CACHE_DIR).iterdir()) == \
        ["encoder.csv.npz", "fog.csv.npz", "lidar.csv.npz"]


def test_load_layout_errors(tmp_path):
    err = error_of(kf.load_layout, tmp_path / "none")
    assert "none" in str(err)
    root = tmp_path / "r"
    write_small_layout(root)
    # lidar column count must match lidar_param.txt
    replace_line(root / "param" / "lidar_param.txt", "Angular resolution", "Angular resolution: 9.5 (degree)")
    err = error_of(kf.load_layout, root)
    assert "lidar.csv:1:" in str(err) and "expected 22 columns (t_ns + 21 ranges), got 12" in str(err)
    write_small_layout(root)
    (root / "sensor_data" / "fog.csv").unlink()
    err = error_of(kf.load_layout, root)
    assert "fog.csv" in str(err) and "missing file" in str(err)
    # streams of another drive (no time overlap) are refused
    write_small_layout(root)
    enc = make_streams()[0]
    kf.write_encoder(root / "sensor_data" / "encoder.csv", EncoderStream(enc.t + 10**13, enc.ticks))
    err = error_of(kf.load_layout, root)
    assert "encoder.csv" in str(err) and "do not overlap" in str(err)


def test_write_layout_round_trip(tmp_path):
    a = tmp_path / "a"
    write_small_layout(a)
    seq = kf.load_layout(a)
    kf.write_layout(tmp_path / "b", seq)
    seq2 = kf.load_layout(tmp_path / "b")
    for name in ("encoder.csv", "fog.csv", "lidar.csv"):
        assert (a / "sensor_data" / name).read_bytes() == (tmp_path / "b" / "sensor_data" / name).read_bytes()
    np.testing.assert_array_equal(seq2.lidar.ranges, seq.lidar.ranges)
    assert_calibration_equal(seq2.calibration, seq.calibration)
