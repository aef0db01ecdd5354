"""pfslam.images: the stored-image reader the texture pass and the dataset plugins share."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pfslam import images
from pfslam.errors import DataError
from pfslam.plugins.datasets.kaist import stereo as kaist_stereo
from pfslam.types import CameraModel, Extrinsic, StereoRig


def rig(w: int = 16, h: int = 8, bayer: str | None = "BG") -> StereoRig:
    cam = CameraModel(w, h, np.eye(3), np.zeros(5), np.eye(3), np.zeros((3, 4)))
    return StereoRig(left=cam, right=cam, baseline=0.5, vehicle_from_left=Extrinsic(np.eye(3), np.zeros(3)),
                     bayer=bayer)


def test_the_kaist_reader_is_this_one():
    assert kaist_stereo.read_stereo_image is images.read_stereo_image  # one implementation


def test_bayer_and_colour_images(tmp_path):
    raw = np.arange(128, dtype=np.uint8).reshape(8, 16)
    cv2.imwrite(str(tmp_path / "raw.png"), raw)
    np.testing.assert_array_equal(images.read_stereo_image(tmp_path / "raw.png", rig()), raw)
    bgr = np.dstack([raw, raw // 2, raw // 3])
    cv2.imwrite(str(tmp_path / "bgr.png"), bgr)
    np.testing.assert_array_equal(images.read_stereo_image(str(tmp_path / "bgr.png"), rig(bayer=None)), bgr)
    with pytest.raises(DataError, match="3-channel"):
        images.read_stereo_image(tmp_path / "raw.png", rig(bayer=None))


def test_errors_name_the_file_and_the_reason(tmp_path):
    with pytest.raises(DataError, match="missing image") as ei:
        images.read_stereo_image(tmp_path / "absent.png", rig())
    assert "absent.png" in str(ei.value)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DataError, match="not a readable image"):
        images.read_stereo_image(tmp_path / "empty.png", rig())
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(DataError, match="cannot read"):
        images.read_stereo_image(tmp_path / "dir.png", rig())
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((8, 15), np.uint8))
    with pytest.raises(DataError, match="15x8, the right camera's calibration says 16x8"):
        images.read_stereo_image(tmp_path / "small.png", rig(), side="right")
    with pytest.raises(ValueError, match="side"):
        images.read_stereo_image(tmp_path / "small.png", rig(), side="middle")
