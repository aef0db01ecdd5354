"""The texture pass's threaded executor (pfslam.plugins.texture.executor): the pipelined pass equals
the sequential one, whatever the frames matched at once, OpenCV's threads or the stereo stages."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pfslam.components import Component
from pfslam.plugins.texture import GroundPainter, SgbmStereo
from pfslam.texturing import texture_pass

from ..street import TRUTH_GEO, street  # noqa: F401

def test_pipeline_and_sequential_give_the_same_result(street, tmp_path):
    seq, traj, out, _, _ = street
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0, resolution=None), rng=np.random.default_rng(0))
    seq_out = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2, pipeline=False)
    np.testing.assert_array_equal(seq_out.texture, out.texture)
    np.testing.assert_array_equal(seq_out.count, out.count)
    np.testing.assert_array_equal(seq_out.cloud_points, out.cloud_points)
    np.testing.assert_array_equal(seq_out.cloud_colors, out.cloud_colors)
    assert out.metrics["pipeline"] and not seq_out.metrics["pipeline"]
    # sgbm matches two frames at once by default (its own StereoSGBM per thread); one or three
    # at once give the same result
    for m in (1, 3):
        o = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2, match_threads=m)
        np.testing.assert_array_equal(o.texture, out.texture)
        np.testing.assert_array_equal(o.cloud_points, out.cloud_points)
    with pytest.raises(ValueError, match="match_threads"):
        texture_pass(seq, traj, TRUTH_GEO, stereo, painter, match_threads=0)
    # OpenCV runs single-threaded while two frames are matched at once, and is given back its
    # thread count afterwards; an explicit count is used as given, with the same result
    from pfslam.plugins.texture.executor import cores

    before = cv2.getNumThreads()
    assert out.metrics["match_threads"] == 2
    assert out.metrics["opencv_threads"] == (1 if cores() <= 2 else before)
    assert seq_out.metrics["opencv_threads"] is None and cv2.getNumThreads() == before
    o = texture_pass(seq, traj, TRUTH_GEO, stereo, painter, voxel_size=0.2, opencv_threads=2)
    assert o.metrics["opencv_threads"] == 2 and cv2.getNumThreads() == before
    np.testing.assert_array_equal(o.texture, out.texture)
    with pytest.raises(ValueError, match="opencv_threads"):
        texture_pass(seq, traj, TRUTH_GEO, stereo, painter, opencv_threads=0)
    for o in (out, seq_out):  # frame wall times add up to the loop; stage times are positive
        tm = o.timings
        assert 0 < tm["wall_s"] <= tm["total_s"] and tm["cpu_s"] > 0
        assert all(f.wall_s > 0 and f.read_s > 0 and f.cloud_s > 0 for f in o.frames)


class _ComputeOnly(Component):
    """A stereo component seen through compute() alone: the pass cannot split it in stages."""

    name = "compute-only"

    def __init__(self, stereo):
        super().__init__(stereo.params, rng=np.random.default_rng(0))
        self._stereo = stereo

    def compute(self, left, right, rig):
        return self._stereo.compute(left, right, rig)


def test_staged_and_compute_only_stereo_give_the_same_result(street):
    from pfslam.components import StagedStereoMatcher

    seq, traj, out, _, _ = street
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64, max_depth_error=None), rng=np.random.default_rng(0))
    assert isinstance(stereo, StagedStereoMatcher) and not isinstance(_ComputeOnly(stereo), StagedStereoMatcher)
    # the stages chained equal compute(), with fresh images (compute() reuses its own)
    rig = seq.calibration.stereo
    left = cv2.imread(str(seq.stereo.left[2]), cv2.IMREAD_UNCHANGED)
    right = cv2.imread(str(seq.stereo.right[2]), cv2.IMREAD_UNCHANGED)
    a = stereo.compute(left, right, rig)
    frame = stereo.stage_prepare(left, right, rig)
    b = stereo.stage_finish(stereo.stage_match(frame))
    assert frame.match_s > 0 and frame.left is not stereo._work_images["left-rect"]
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.colors, b.colors)
    np.testing.assert_array_equal(a.disparity, b.disparity)
    # given the camera's world pose, the points come out in the world frame (what the pass asks
    # of sgbm), equal to the camera-frame points transformed
    from pfslam.plugins.texture.cloud import world_from_rectified

    pose = np.array([3.0, -1.0, 0.4])
    R, t = world_from_rectified(pose, rig, None)
    w = stereo.stage_finish(stereo.stage_match(stereo.stage_prepare(left, right, rig)), world_from_camera=(R, t))
    assert w.in_world and not b.in_world
    np.testing.assert_allclose(w.points, b.points @ (R @ b.camera_from_rectified).T + t, atol=1e-9)
    np.testing.assert_array_equal(w.colors, b.colors)
    painter = GroundPainter(GroundPainter.Params(max_distance=20.0, resolution=None), rng=np.random.default_rng(0))
    plain = texture_pass(seq, traj, TRUTH_GEO, _ComputeOnly(stereo), painter, voxel_size=0.2)
    np.testing.assert_array_equal(plain.texture, out.texture)
    np.testing.assert_array_equal(plain.cloud_points, out.cloud_points)
    np.testing.assert_array_equal(plain.cloud_colors, out.cloud_colors)


