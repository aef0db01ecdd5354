"""The KAIST ``param/`` files: the real ones, round trips, every bad calibration input."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from pfslam.plugins.datasets.kaist.calib import (
    PARAM_FILES,
    matrix_to_rpy,
    read_calibration,
    write_calibration,
)
from pfslam.plugins.datasets.kaist.layout import load_layout
from pfslam.plugins.datasets.kaist.stereo import read_stereo_image
from pfslam.plugins.datasets.kaist.writer import write_encoder, write_fog, write_lidar
from pfslam.types import Calibration, CameraModel, StereoRig, rpy_to_matrix

from .helpers import (
    real_param_dir,
    synthetic_calibration,
    assert_calibration_equal,
    make_streams,
    error_of,
    replace_line,
)


def rpy_line(path: Path) -> np.ndarray:
    m = re.search(r"^RPY:\s*(.*)$", path.read_text(), re.MULTILINE)
    return np.array([float(v) for v in m.group(1).split()])


def test_real_calibration_numbers(shared_data):
    d = real_param_dir(shared_data)
    c = read_calibration(d)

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
        np.testing.assert_allclose(np.rad2deg(matrix_to_rpy(R)), rpy, atol=2e-3)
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
    c = read_calibration(d)
    write_calibration(tmp_path, c)
    assert_calibration_equal(read_calibration(tmp_path), c)
    # the writer reproduces the real files' text (the RPY of Vehicle2Lidar.txt is recomputed from
    # R and differs in its last digit)
    for name in PARAM_FILES:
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
    calib = read_calibration(d)
    enc, fog, lidar = make_streams(n_lidar=5, n_beams=286)
    write_calibration(tmp_path / "param", calib)
    write_encoder(tmp_path / "sensor_data" / "encoder.csv", enc)
    write_fog(tmp_path / "sensor_data" / "fog.csv", fog)
    write_lidar(tmp_path / "sensor_data" / "lidar.csv", lidar)
    seq = load_layout(tmp_path)
    assert seq.lidar.ranges.shape == (5, 286)
    np.testing.assert_allclose(seq.lidar.ranges, lidar.ranges, atol=5e-4 + 1e-5)
    assert_calibration_equal(seq.calibration, calib)


def test_real_stereo_sample_reads_as_bayer(shared_data):
    d = real_param_dir(shared_data)
    rig = read_calibration(d).stereo
    img = read_stereo_image(d.parent / "stereo_sample" / "image_left.png", rig, side="left")
    assert img.shape == (560, 1280) and img.dtype == np.uint8


# --------------------------------------------------------------------------- calibration round trip


def test_synthetic_calibration_round_trip(tmp_path):
    c = synthetic_calibration()
    write_calibration(tmp_path, c)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(PARAM_FILES)
    assert (tmp_path / "stereo_param.txt").read_bytes().endswith(b" (mm)\r\n")
    assert (tmp_path / "left_camera.yaml").read_text().startswith("%YAML:1.0\n---\n")
    back = read_calibration(tmp_path)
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
    write_calibration(tmp_path / "a", c2)
    assert read_calibration(tmp_path / "a").stereo.rectified is True
    bad = StereoRig(c.stereo.left, c.stereo.right, c.stereo.baseline, c.stereo.vehicle_from_left,
                    "BG", True)
    with pytest.raises(ValueError, match="rectified"):
        write_calibration(tmp_path / "b", Calibration(c.vehicle_from_lidar, c.lidar, c.encoder,
                                                         c.vehicle_from_fog, bad))


def test_calibration_without_stereo_files(tmp_path):
    c = synthetic_calibration()
    write_calibration(tmp_path, Calibration(c.vehicle_from_lidar, c.lidar, c.encoder,
                                               c.vehicle_from_fog, None))
    assert read_calibration(tmp_path).stereo is None
    (tmp_path / "stereo_param.txt").write_text("Baseline of stereo cameras: 475 (mm)\n")
    err = error_of(read_calibration, tmp_path)
    assert "Vehicle2Stereo.txt" in str(err) and "missing" in str(err)


def test_matrix_to_rpy_inverts_rpy_to_matrix():
    rng = np.random.default_rng(7)
    for _ in range(200):
        rpy = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        R = rpy_to_matrix(*rpy)
        np.testing.assert_allclose(rpy_to_matrix(*matrix_to_rpy(R)), R, atol=1e-12)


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
    write_calibration(tmp_path, synthetic_calibration())
    replace_line(tmp_path / file, prefix, new)
    err = error_of(read_calibration, tmp_path)
    assert str(tmp_path / file) in str(err)
    assert expect in str(err)
    assert err.row == row
    if row is not None:
        assert f"{file}:{row}:" in str(err)


def test_missing_calibration_file_and_dir(tmp_path):
    err = error_of(read_calibration, tmp_path / "nope")
    assert "nope" in str(err)
    write_calibration(tmp_path, synthetic_calibration())
    (tmp_path / "EncoderParameter.txt").unlink()
    err = error_of(read_calibration, tmp_path)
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
    write_calibration(tmp_path, synthetic_calibration())
    p = tmp_path / "right_camera.yaml"
    p.write_text(mutate(p.read_text()))
    err = error_of(read_calibration, tmp_path)
    assert str(p) in str(err) and expect in str(err)
