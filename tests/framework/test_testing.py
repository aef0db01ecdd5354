"""The plugin-author kit: every built-in component passes its role's contract checks."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam import testing
from pfslam.manager import load_plugins
from pfslam.types import CameraModel, Extrinsic, StereoRig

REG = load_plugins(autoload=False).registry
CLASS_ROLES = ("resampler", "motion", "observation", "mapper", "texture")
CASES = [(role, e.name) for role in CLASS_ROLES for e in REG.entries(role)
         if not (role == "motion" and e.name == "odometry")]


@pytest.mark.parametrize("role, name", CASES)
def test_builtin_passes_contract(role, name):
    testing.check_component(role, REG.get(role, name).cls)


def test_odometry_motion_passes_contract_on_odometry_data():
    from pfslam.types import OdometryStream

    seq = testing.box_sequence(30)
    ref = seq.reference
    seq.odometry = OdometryStream(t=ref.t.copy(), poses=ref.poses.copy())
    testing.check_motion(REG.get("motion", "odometry").cls, sequence=seq)


def test_stereo_contract():
    f, w, h, b = 400.0, 320, 240, 0.5
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    P = np.hstack([K, np.zeros((3, 1))])
    Pr = P.copy()
    Pr[0, 3] = -f * b
    cam = CameraModel(w, h, K, np.zeros(5), np.eye(3), P)
    rig = StereoRig(cam, CameraModel(w, h, K, np.zeros(5), np.eye(3), Pr), b, Extrinsic.identity(),
                    bayer=None, rectified=True)
    obj = REG.build("stereo", {"name": "sgbm", "params": {"num_disparities": 48}})
    res = testing.check_stereo(obj, rig)
    # depth of the plane: f * b / d
    assert np.median(res.points[:, 2]) == pytest.approx(f * b / 20, rel=0.05)


def test_dataset_contract_on_simulator_output(tmp_path):
    sim = REG.build("dataset", {"name": "sim", "params": {"preset": "tiny", "cache_dir": str(tmp_path)}})
    seq = testing.check_dataset(sim)
    assert seq.reference is not None and seq.truth is not None
    kaist = REG.build("dataset", {"name": "kaist", "params": {"path": str(seq.source)}})
    seq2 = testing.check_dataset(kaist)
    assert np.array_equal(seq2.lidar.ranges, seq.lidar.ranges) and seq2.reference is None


def test_checks_catch_a_broken_resampler():
    from pfslam.components import Params as BaseParams
    from pfslam.components import ResamplerBase

    class OffByOne(ResamplerBase):
        name = "off-by-one"

        class Params(BaseParams):
            neff_threshold: float = 1.0

        def indices(self, weights):
            return np.arange(1, weights.shape[0] + 1)

    with pytest.raises(AssertionError, match="index out of range"):
        testing.check_resampler(OffByOne)
