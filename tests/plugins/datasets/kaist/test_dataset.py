"""The ``kaist`` dataset component and its hooks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pfslam.errors import ConfigError, DataError
from pfslam.manager import load_plugins
from pfslam.plugins.datasets import kaist
from pfslam.plugins.datasets.kaist.dataset import KaistDataset
from pfslam.plugins.datasets.kaist.layout import write_layout
from pfslam.plugins.datasets.kaist.stereo import write_stereo_pair
from pfslam.types import (
    Calibration,
    CameraModel,
    EncoderModel,
    EncoderStream,
    Extrinsic,
    FogStream,
    LidarModel,
    LidarStream,
    Sequence,
    StereoRig,
    rpy_to_matrix,
)

T0 = 1544582648735466220


def make_layout(root: Path, *, n_scans: int = 30, stereo_every: int = 5) -> LidarStream:
    """A small KAIST layout: 10 Hz lidar (9 beams), 100 Hz encoder, 1 kHz FOG, stereo pairs."""
    rng = np.random.default_rng(0)
    cam = CameraModel(32, 16, np.array([[20.0, 0, 16], [0, 20.0, 8], [0, 0, 1]]), np.zeros(5),
                      np.eye(3), np.array([[20.0, 0, 16, 0], [0, 20.0, 8, 0], [0, 0, 1, 0]]))
    cam_r = CameraModel(32, 16, cam.K, cam.D, cam.R,
                        np.array([[20.0, 0, 16, -20.0 * 0.5], [0, 20.0, 8, 0], [0, 0, 1, 0]]))
    calib = Calibration(
        vehicle_from_lidar=Extrinsic(rpy_to_matrix(2.49, 0.001, 1.569), np.array([0.8, 0.0, 1.7])),
        lidar=LidarModel.from_fov(-5.0, 23.75, 9, max_range=80.0),
        encoder=EncoderModel(4096, 0.623479, 0.622806, 1.52439),
        vehicle_from_fog=Extrinsic.identity(),
        stereo=StereoRig(cam, cam_r, 0.5, Extrinsic(rpy_to_matrix(-1.58, 0, -1.58), np.ones(3)),
                         "BG", False),
    )
    lidar = LidarStream(T0 + np.arange(n_scans, dtype=np.int64) * 100_000_000,
                        rng.uniform(0, 60, (n_scans, 9)).astype(np.float32))
    ne, nf = n_scans * 10, n_scans * 100
    enc = EncoderStream(T0 + np.arange(ne, dtype=np.int64) * 10_000_000,
                        np.cumsum(rng.integers(0, 30, (ne, 2)), axis=0))
    fog = FogStream(T0 + np.arange(nf, dtype=np.int64) * 1_000_000, rng.normal(0, 1e-4, (nf, 3)))
    write_layout(root, Sequence(name="x", calibration=calib, lidar=lidar, encoder=enc, fog=fog))
    img = np.zeros((16, 32), np.uint8)
    for t in lidar.t[::stereo_every]:
        write_stereo_pair(root, int(t), img, img)
    return lidar


@pytest.fixture
def kaist_plugins():
    return load_plugins(builtins=("pfslam.plugins.datasets.kaist",), autoload=False)


def test_registered_with_documented_params(kaist_plugins):
    entry = kaist_plugins.registry.get("dataset", "kaist")
    assert entry.cls is KaistDataset
    assert entry.summary.startswith("ECE276A / KAIST")
    fields = KaistDataset.Params.model_fields
    assert fields["path"].is_required()
    assert all(f.description for f in fields.values())


def test_build_and_load(kaist_plugins, tmp_path):
    root = tmp_path / "urban"
    lidar = make_layout(root)
    ds = kaist_plugins.registry.build("dataset", {"name": "kaist", "params": {"path": str(root)}})
    seq = ds.load()
    assert isinstance(seq, Sequence)
    assert seq.name == "urban" and seq.source == root and seq.reference is None
    np.testing.assert_array_equal(seq.lidar.t, lidar.t)
    np.testing.assert_allclose(seq.lidar.ranges, lidar.ranges, atol=6e-4)
    assert seq.encoder.t.shape == (300,) and seq.fog.delta.shape == (3000, 3)
    assert seq.stereo.t.shape == (6,)
    assert seq.calibration.lidar.n_beams == 9
    no_stereo = kaist_plugins.registry.build(
        "dataset", {"name": "kaist", "params": {"path": str(root), "stereo": False}}).load()
    assert no_stereo.stereo is None


def test_params_are_validated(kaist_plugins):
    reg = kaist_plugins.registry
    with pytest.raises(ConfigError, match="dataset.params.path"):
        reg.build("dataset", {"name": "kaist", "params": {}})
    with pytest.raises(ConfigError, match="unknown key"):
        reg.build("dataset", {"name": "kaist", "params": {"path": "x", "pth": "y"}})
    with pytest.raises(ConfigError, match="duration_s"):
        reg.build("dataset", {"name": "kaist", "params": {"path": "x", "duration_s": -1}})


def test_time_window(kaist_plugins, tmp_path):
    lidar = make_layout(tmp_path)
    ds = kaist_plugins.registry.build("dataset", {"name": "kaist", "params": {
        "path": str(tmp_path), "start_s": 0.5, "duration_s": 1.0}})
    seq = ds.load()
    np.testing.assert_array_equal(seq.lidar.t, lidar.t[5:16])  # 0.5 s .. 1.5 s inclusive
    assert seq.lidar.ranges.shape == (11, 9)
    np.testing.assert_array_equal(seq.stereo.t, lidar.t[[5, 10, 15]])
    assert len(seq.stereo.left) == len(seq.stereo.right) == 3
    assert seq.encoder.t.shape == (300,)  # the motion streams stay whole
    late = kaist_plugins.registry.build("dataset", {"name": "kaist", "params": {
        "path": str(tmp_path), "start_s": 100.0}})
    with pytest.raises(DataError, match="selects no scans"):
        late.load()


def test_load_errors_name_the_file(kaist_plugins, tmp_path):
    make_layout(tmp_path)
    lines = (tmp_path / "sensor_data" / "lidar.csv").read_text().splitlines()
    lines[6] = lines[6].replace(",", ",-", 1)  # a negative range on line 7
    (tmp_path / "sensor_data" / "lidar.csv").write_text("\n".join(lines) + "\n")
    ds = kaist_plugins.registry.build("dataset", {"name": "kaist", "params": {"path": str(tmp_path)}})
    with pytest.raises(DataError, match=r"lidar\.csv:7: column 2: negative range"):
        ds.load()
    missing = kaist_plugins.registry.build("dataset", {"name": "kaist",
                                                       "params": {"path": str(tmp_path / "no")}})
    with pytest.raises(DataError, match="not a directory"):
        missing.load()


def test_detect_dataset(kaist_plugins, tmp_path):
    make_layout(tmp_path / "drive")
    spec = kaist_plugins.hook.pfslam_detect_dataset(path=tmp_path / "drive")
    assert spec == {"name": "kaist", "params": {"path": str(tmp_path / "drive")}}
    assert kaist_plugins.hook.pfslam_detect_dataset(path=tmp_path) is None
    (tmp_path / "half" / "sensor_data").mkdir(parents=True)
    with pytest.raises(DataError, match=r"half: a KAIST layout without param/"):  # says what lacks
        kaist.pfslam_detect_dataset(tmp_path / "half")
    # the detected spec builds a dataset that loads the layout
    seq = kaist_plugins.registry.build("dataset", spec).load()
    assert seq.name == "drive"


def test_real_param_dir_is_not_a_layout(shared_data):
    d = shared_data / "ece276a_pr2_kaist"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    # param/ only (no sensor_data/): half a layout, and the error names the missing files
    with pytest.raises(DataError, match=r"without sensor_data/encoder.csv, sensor_data/fog.csv, "
                                        r"sensor_data/lidar.csv"):
        kaist.pfslam_detect_dataset(d)
