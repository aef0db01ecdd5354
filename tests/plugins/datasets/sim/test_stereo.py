"""The simulated stereo camera: Bayer encoding, geometry of the rectified and raw renders."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pfslam.plugins.datasets.kaist.calib import read_calibration
from pfslam.plugins.datasets.kaist.stereo import read_stereo_image
from pfslam.plugins.datasets.sim import calib as sim_calib
from pfslam.plugins.datasets.sim import paint as sim_paint
from pfslam.plugins.datasets.sim.dataset import load_sim
from pfslam.plugins.datasets.sim.generate import GenParams, generate
from pfslam.plugins.datasets.sim.render import Scene, StereoRenderer
from pfslam.plugins.datasets.sim.world import WorldSpec, build_world
from pfslam.types import Extrinsic, StereoRig


@pytest.fixture(scope="module")
def scene():
    return Scene(build_world(WorldSpec(2, 2, outer=30.0), 0))


def test_bayer_mosaic_is_what_bayer_bg2bgr_demosaics():
    colors = np.array([[0.9, 0.5, 0.1], [0.1, 0.3, 0.8], [0.6, 0.9, 0.2], [0.2, 0.2, 0.6],
                       [0.75, 0.1, 0.4], [0.05, 0.6, 0.95]])  # red != blue in every one
    rgb = np.repeat(colors, 16, axis=0).reshape(6, 16, 3)
    rgb = np.ascontiguousarray(np.repeat(rgb, 16, axis=0).astype(np.float32))  # 96 x 16 blocks
    bayer = sim_paint.bayer_bg(rgb, np.int64(0), 0.0)
    assert bayer.dtype == np.uint8 and bayer.shape == rgb.shape[:2]
    bgr = cv2.cvtColor(bayer, cv2.COLOR_BAYER_BG2BGR)
    for i, c in enumerate(colors):  # the interior of each uniform block comes back exactly
        block = bgr[i * 16 + 4:i * 16 + 12, 4:12].reshape(-1, 3).astype(float)
        np.testing.assert_allclose(block.mean(axis=0)[::-1], np.round(c * 255), atol=1.0)
    # the RG pattern would swap red and blue
    wrong = cv2.cvtColor(bayer, cv2.COLOR_BAYER_RG2BGR)
    for i, c in enumerate(colors):
        block = wrong[i * 16 + 4:i * 16 + 12, 4:12].reshape(-1, 3).astype(float)
        assert np.abs(block.mean(axis=0)[::-1] - c * 255).max() > 40


def _sgbm_depth(left_bgr: np.ndarray, right_bgr: np.ndarray, f: float, b: float) -> np.ndarray:
    gl = cv2.cvtColor(left_bgr, cv2.COLOR_BGR2GRAY)
    gr = cv2.cvtColor(right_bgr, cv2.COLOR_BGR2GRAY)
    bs = 5
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=bs, P1=8 * bs * bs,
                                 P2=32 * bs * bs, uniquenessRatio=10, speckleWindowSize=100,
                                 speckleRange=2, disp12MaxDiff=1, mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0
    depth = np.full(disp.shape, np.nan, dtype=np.float32)
    ok = disp > 1.0
    depth[ok] = f * b / disp[ok]
    return depth


def test_written_pair_disparity_matches_the_true_depth(tmp_path):
    root = tmp_path / "st"
    generate(root, GenParams(preset="tiny", duration_s=3.0), progress=False)
    seq = load_sim(root)
    rig = seq.calibration.stereo
    assert rig.rectified
    scene = Scene(build_world(WorldSpec(2, 2, outer=30.0), 0))
    renderer = StereoRenderer(scene, rig)
    f = rig.left.P[0, 0]
    b = -rig.right.P[0, 3] / rig.right.P[0, 0]
    k = 0
    pose = seq.reference.interpolate(seq.stereo.t[k:k + 1])[0]
    left = cv2.cvtColor(read_stereo_image(seq.stereo.left[k], rig), cv2.COLOR_BAYER_BG2BGR)
    right = cv2.cvtColor(read_stereo_image(seq.stereo.right[k], rig), cv2.COLOR_BAYER_BG2BGR)
    est = _sgbm_depth(left, right, f, b)
    true = renderer.depth(pose)
    assert true.shape == (560, 1280)
    valid = np.isfinite(est) & np.isfinite(true) & (true < 60.0)
    valid[:, :128] = False  # SGBM's blind band at the left border
    assert valid.mean() > 0.3
    rel = np.abs(est[valid] - true[valid]) / true[valid]
    print(f"SGBM: {valid.mean():.3f} valid, median relative depth error {np.median(rel):.4f}")
    assert np.median(rel) < 0.05
    # the view is that of the left camera: the road 5-30 m ahead at the bottom, sky at the top
    assert np.isinf(true[0]).mean() > 0.2 and np.isfinite(true[-1]).all()
    # left and right differ by the baseline: the right view is not the left one
    assert np.abs(left.astype(int) - right.astype(int)).mean() > 5


def _rectified_equivalent_of_raw(raw: StereoRig) -> StereoRig:
    """The rectified rig of the raw YAMLs: the rectified left camera is R1 from the raw one."""
    left, right = sim_calib.rectified_cameras()
    v = raw.vehicle_from_left
    return StereoRig(left=left, right=right, baseline=raw.baseline, bayer="BG", rectified=True,
                     vehicle_from_left=Extrinsic(v.R @ raw.left.R.T, v.T))


def test_raw_views_rectify_to_the_rectified_render(scene):
    """Raw renders (distortion + unrectified rotations of the real YAMLs) rectified with OpenCV's
    maps from the same YAMLs equal the render of the rectified cameras."""
    raw_rig = sim_calib.kaist_calibration(rectified=False).stereo
    raw = StereoRenderer(scene, raw_rig)
    rect = StereoRenderer(scene, _rectified_equivalent_of_raw(raw_rig))
    pose = np.array([-8.0, 0.0, 0.05])
    raw_l, raw_r = raw.render_rgb(pose)
    ref_l, ref_r = rect.render_rgb(pose)
    size = (raw_rig.left.width, raw_rig.left.height)
    for img, ref, cam in ((raw_l, ref_l, raw_rig.left), (raw_r, ref_r, raw_rig.right)):
        mx, my = cv2.initUndistortRectifyMap(cam.K, cam.D, cam.R, cam.P, size, cv2.CV_32FC1)
        inside = (mx >= 1) & (mx <= size[0] - 2) & (my >= 1) & (my <= size[1] - 2)
        out = cv2.remap(img, mx, my, cv2.INTER_LINEAR)
        g_out = cv2.GaussianBlur(cv2.cvtColor(out, cv2.COLOR_RGB2GRAY), (5, 5), 1.5)
        g_ref = cv2.GaussianBlur(cv2.cvtColor(ref, cv2.COLOR_RGB2GRAY), (5, 5), 1.5)
        inside = cv2.erode(inside.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        d = np.abs(g_out - g_ref)[inside] * 255
        print(f"raw->rectified: median {np.median(d):.2f}, mean {np.mean(d):.2f} grey levels")
        assert inside.mean() > 0.8
        assert np.median(d) < 0.5 and np.mean(d) < 1.5
        # a shift of 3 px (the size of the rectification) would be clearly worse
        shifted = np.abs(np.roll(g_out, 3, axis=0) - g_ref)[inside] * 255
        print(f"shifted 3 px: mean {np.mean(shifted):.2f}")
        assert np.mean(shifted) > 3 * np.mean(d)
    # the raw pair itself is not rectified: its rows do not correspond
    assert not np.allclose(raw.rays_l[:, 1], raw.rays_r[:, 1], atol=1e-3)


def test_raw_stereo_generation_writes_the_real_yamls(tmp_path):
    root = tmp_path / "raw"
    generate(root, GenParams(preset="tiny", duration_s=1.0, raw_stereo=True, stereo_rate_hz=1.0),
             progress=False)
    cal = read_calibration(root / "param")
    real = sim_calib.kaist_calibration(rectified=False).stereo
    assert not cal.stereo.rectified
    for a, b in ((cal.stereo.left, real.left), (cal.stereo.right, real.right)):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.D, b.D)
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.P, b.P)
    seq = load_sim(root)
    assert seq.stereo is not None and len(seq.stereo.t) == 1
    img = read_stereo_image(seq.stereo.left[0], cal.stereo)
    assert img.shape == (560, 1280)


def test_raw_pixel_rays_reproject_onto_their_pixels():
    from pfslam.plugins.datasets.sim.render import pixel_rays

    for cam in sim_calib.real_cameras():
        rays = pixel_rays(cam)
        proj, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
        u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
        err = np.hypot(proj[:, 0, 0] - u.ravel(), proj[:, 0, 1] - v.ravel())
        assert err.max() < 1e-6
        # the lens distorts: the rays are not those of the pinhole K (by ~4 px in the corners)
        pin = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(cam.K).T
        assert np.abs(pin[:, :2] - rays[:, :2]).max() * cam.K[0, 0] > 3.0
