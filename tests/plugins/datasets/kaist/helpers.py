"""Shared builders of the KAIST-layout tests: synthetic calibrations, streams and layouts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pfslam.errors import DataError
from pfslam.plugins.datasets.kaist.calib import write_calibration
from pfslam.plugins.datasets.kaist.stereo import write_stereo_pair
from pfslam.plugins.datasets.kaist.writer import write_encoder, write_fog, write_lidar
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


T0 = 1544582648735466220  # a real KAIST time stamp (ns)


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
    write_calibration(root / "param", calib)
    write_encoder(root / "sensor_data" / "encoder.csv", enc)
    write_fog(root / "sensor_data" / "fog.csv", fog)
    write_lidar(root / "sensor_data" / "lidar.csv", lidar)
    for t in stereo_times:
        img = np.full((32, 64), t % 251, dtype=np.uint8)
        write_stereo_pair(root, t, img, img)
    return calib, enc, fog, lidar


def error_of(fn, *args, **kw) -> DataError:
    with pytest.raises(DataError) as ei:
        fn(*args, **kw)
    return ei.value


def replace_line(path: Path, prefix: str, new: str) -> None:
    lines = path.read_text().splitlines()
    lines = [new if ln.startswith(prefix) else ln for ln in lines]
    path.write_text("\n".join(lines) + "\n")
