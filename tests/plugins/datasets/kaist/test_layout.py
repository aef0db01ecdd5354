"""The KAIST stereo image pairs and the whole layout: pairing, image checks, load and write."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pfslam.plugins.datasets.kaist.cache import CACHE_DIR
from pfslam.plugins.datasets.kaist.layout import load_layout, write_layout
from pfslam.plugins.datasets.kaist.stereo import (
    list_stereo,
    read_stereo_image,
    stereo_image_path,
    write_stereo_pair,
)
from pfslam.plugins.datasets.kaist.writer import write_encoder
from pfslam.types import EncoderStream

from .helpers import (
    T0,
    synthetic_calibration,
    assert_calibration_equal,
    make_streams,
    write_small_layout,
    error_of,
    replace_line,
)


def test_list_stereo_pairs_and_counts_unpaired(tmp_path):
    for t in (300, 100, 200):
        write_stereo_pair(tmp_path, T0 + t, np.zeros((32, 64), np.uint8), np.zeros((32, 64), np.uint8))
    stereo_image_path(tmp_path, "right", T0 + 300).unlink()
    (tmp_path / "stereo_images" / "stereo_right" / f"{T0 + 400}.png").write_bytes(b"x")
    (tmp_path / "stereo_images" / "stereo_left" / ".DS_Store").write_bytes(b"x")
    skipped: dict[str, int] = {}
    st = list_stereo(tmp_path, skipped=skipped)
    np.testing.assert_array_equal(st.t, [T0 + 100, T0 + 200])
    assert [p.name for p in st.left] == [f"{T0 + 100}.png", f"{T0 + 200}.png"]
    assert all(p.parent.name == "stereo_right" for p in st.right)
    assert skipped == {"stereo_left:unpaired": 1, "stereo_right:unpaired": 1}


def test_list_stereo_absent_and_bad_names(tmp_path):
    assert list_stereo(tmp_path) is None
    d = tmp_path / "stereo_images" / "stereo_left"
    d.mkdir(parents=True)
    assert list_stereo(tmp_path) is None
    (d / "1544582648.735.png").write_bytes(b"")
    err = error_of(list_stereo, tmp_path)
    assert "1544582648.735.png" in str(err) and "integer nanosecond" in str(err)


def test_read_stereo_image_checks(tmp_path):
    rig = synthetic_calibration().stereo  # 64x32, Bayer BG
    good = np.random.default_rng(0).integers(0, 255, (32, 64), dtype=np.uint8)
    write_stereo_pair(tmp_path, T0, good, good)
    img = read_stereo_image(stereo_image_path(tmp_path, "left", T0), rig)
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
        err = error_of(read_stereo_image, p, rig)
        assert str(p) in str(err) and expect in str(err)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    err = error_of(read_stereo_image, tmp_path / "broken.png", rig)
    assert "broken.png" in str(err) and "not a readable image" in str(err)
    err = error_of(read_stereo_image, tmp_path / "absent.png", rig)
    assert "absent.png" in str(err) and "missing" in str(err)


# --------------------------------------------------------------------------- the layout


def test_load_layout_small(tmp_path):
    root = tmp_path / "urban39"
    calib, enc, fog, lidar = write_small_layout(root, stereo_times=(T0 + 5, T0 + 500_000_000))
    (root / "stereo_images" / "stereo_left" / f"{T0 + 7}.png").write_bytes(b"")  # unpaired
    seq = load_layout(root)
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
    assert load_layout(root, stereo=False).stereo is None
    # the caches were written next to the CSVs
    assert sorted(p.name for p in (root / "sensor_data" / CACHE_DIR).iterdir()) == \
        ["encoder.csv.npz", "fog.csv.npz", "lidar.csv.npz"]


def test_load_layout_errors(tmp_path):
    err = error_of(load_layout, tmp_path / "none")
    assert "none" in str(err)
    root = tmp_path / "r"
    write_small_layout(root)
    # lidar column count must match lidar_param.txt
    replace_line(root / "param" / "lidar_param.txt", "Angular resolution", "Angular resolution: 9.5 (degree)")
    err = error_of(load_layout, root)
    assert "lidar.csv:1:" in str(err) and "expected 22 columns (t_ns + 21 ranges), got 12" in str(err)
    write_small_layout(root)
    (root / "sensor_data" / "fog.csv").unlink()
    err = error_of(load_layout, root)
    assert "fog.csv" in str(err) and "missing file" in str(err)
    # streams of another drive (no time overlap) are refused
    write_small_layout(root)
    enc = make_streams()[0]
    write_encoder(root / "sensor_data" / "encoder.csv", EncoderStream(enc.t + 10**13, enc.ticks))
    err = error_of(load_layout, root)
    assert "encoder.csv" in str(err) and "do not overlap" in str(err)


def test_write_layout_round_trip(tmp_path):
    a = tmp_path / "a"
    write_small_layout(a)
    seq = load_layout(a)
    write_layout(tmp_path / "b", seq)
    seq2 = load_layout(tmp_path / "b")
    for name in ("encoder.csv", "fog.csv", "lidar.csv"):
        assert (a / "sensor_data" / name).read_bytes() == (tmp_path / "b" / "sensor_data" / name).read_bytes()
    np.testing.assert_array_equal(seq2.lidar.ranges, seq.lidar.ranges)
    assert_calibration_equal(seq2.calibration, seq.calibration)
