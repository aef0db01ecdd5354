"""The `sgbm` stereo component: Middlebury accuracy, the real KAIST pair, reprojection, contract."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pfslam.errors import ConfigError, DataError
from pfslam.plugins.texture import sgbm as sgbm_mod
from pfslam.plugins.texture.sgbm import SgbmStereo, q_matrix, rectified_intrinsics
from pfslam.testing import check_stereo
from pfslam.types import CameraModel, Extrinsic, StereoRig


#: the surface masks off (no texture test, height cap or range cap from the disparity precision):
#: these tests measure the matcher and its reprojection, as OpenCV's reference numbers do; the
#: masks are tested in test_surface.py
RAW = {"min_texture": 0.0, "max_height": None, "max_depth_error": None}


def make(**params) -> SgbmStereo:
    return SgbmStereo(SgbmStereo.Params(**{**RAW, **params}), rng=np.random.default_rng(0))


def rectified_rig(w: int, h: int, f: float = 500.0, baseline: float = 0.2, cx_right: float | None = None,
                  fy: float | None = None) -> StereoRig:
    fy = f if fy is None else fy
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    cxr = cx if cx_right is None else cx_right
    K = np.array([[f, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    P1 = np.array([[f, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0.0]])
    P2 = np.array([[f, 0, cxr, -f * baseline], [0, fy, cy, 0], [0, 0, 1, 0.0]])
    cam = dict(width=w, height=h, K=K, D=np.zeros(5), R=np.eye(3))
    return StereoRig(left=CameraModel(P=P1, **cam), right=CameraModel(P=P2, **cam), baseline=baseline,
                     vehicle_from_left=Extrinsic.identity(), bayer=None, rectified=True)


# --------------------------------------------------------------------------- contract & params


def test_registered_and_contract(plugins):
    entry = plugins.registry.get("stereo", "sgbm")
    assert entry.cls is SgbmStereo
    obj = plugins.registry.build("stereo", {"name": "sgbm", "params": {"num_disparities": 32}})
    res = check_stereo(obj, rectified_rig(160, 120))
    assert res.camera_from_rectified.shape == (3, 3)
    # a fronto-parallel textured plane at disparity 20 px (x_right = x_left - 20), colour input
    rng = np.random.default_rng(0)
    tex = (rng.random((120, 160 + 64)) * 255).astype(np.uint8)
    left, right = np.dstack([tex[:, :160]] * 3), np.dstack([tex[:, 20:180]] * 3)
    res = obj.compute(left, right, rectified_rig(160, 120, f=500.0, baseline=0.2))
    d = res.disparity[np.isfinite(res.disparity)]
    assert d.size > 0.6 * res.disparity.size
    assert abs(float(np.median(d)) - 20.0) < 0.25
    assert np.median(res.points[:, 2]) == pytest.approx(500.0 * 0.2 / 20.0, rel=0.02)


@pytest.mark.parametrize("values, key", [
    ({"num_disparities": 40}, "num_disparities"),
    ({"block_size": 4}, "block_size"),
    ({"mode": "fast"}, "mode"),
    ({"min_depth": 10.0, "max_depth": 5.0}, "stereo.params"),
    ({"p1": 100, "p2": 50}, "stereo.params"),
    ({"numDisparities": 64}, "numDisparities"),
])
def test_bad_params_are_config_errors(plugins, values, key):
    with pytest.raises(ConfigError, match=key):
        plugins.registry.params("stereo", "sgbm", values)


def test_default_penalties_follow_channels_and_block():
    assert (make().p1, make().p2) == (8 * 25, 32 * 25)
    assert (make(color=True, block_size=3).p1, make(color=True, block_size=3).p2) == (8 * 3 * 9, 32 * 3 * 9)
    assert (make(p1=10, p2=99).p1, make(p1=10, p2=99).p2) == (10, 99)


def test_input_errors_name_the_problem():
    rig = rectified_rig(64, 48)
    s = make(num_disparities=16)
    with pytest.raises(DataError, match="right image is 64x40"):
        s.compute(np.zeros((48, 64), np.uint8), np.zeros((40, 64), np.uint8), rig)
    with pytest.raises(DataError, match="calibration is for 64x48"):
        s.compute(np.zeros((50, 64), np.uint8), np.zeros((50, 64), np.uint8), rig)
    with pytest.raises(DataError, match="8-bit"):
        s.compute(np.zeros((48, 64), np.uint16), np.zeros((48, 64), np.uint16), rig)


# --------------------------------------------------------------------------- reprojection


def test_reprojection_matches_opencv_q_matrix():
    """Our per-pixel formula equals cv2.reprojectImageTo3D with q_matrix (doffs != 0, fy != fx)."""
    rng = np.random.default_rng(1)
    h, w = 60, 90
    rig = rectified_rig(w, h, f=400.0, baseline=0.3, cx_right=(w - 1) / 2.0 + 3.0, fy=410.0)
    tex = (rng.random((h, w + 40)) * 255).astype(np.uint8)
    left, right = tex[:, :w].copy(), tex[:, 12:12 + w].copy()  # x_right = x_left - 12
    s = make(num_disparities=32, block_size=3, min_depth=0.0, max_depth=1e9)
    res = s.compute(left, right, rig)
    fx, fy, cx, cy, doffs, b = rectified_intrinsics(rig, True)
    assert (doffs, b) == pytest.approx((3.0, 0.3))
    Q = q_matrix(fx, cx, cy, doffs, b, fy=fy)
    disp = np.nan_to_num(res.disparity, nan=-1.0).astype(np.float32)
    ref = cv2.reprojectImageTo3D(disp, Q)
    valid = np.isfinite(res.disparity)
    assert res.points.shape[0] == int(valid.sum()) > 0.5 * valid.size
    np.testing.assert_allclose(res.points, ref[valid].astype(np.float64), rtol=1e-5, atol=1e-6)
    z = fx * b / (12.0 + doffs)
    assert np.median(res.points[:, 2]) == pytest.approx(z, rel=0.02)
    assert res.valid_fraction == pytest.approx(valid.mean())


def test_depth_range_and_stride_filter_points():
    rng = np.random.default_rng(2)
    h, w = 48, 96
    rig = rectified_rig(w, h, f=300.0, baseline=0.5)
    tex = (rng.random((h, w + 40)) * 255).astype(np.uint8)
    left, right = tex[:, :w].copy(), tex[:, 10:10 + w].copy()  # Z = 300 * 0.5 / 10 = 15 m
    full = make(num_disparities=32, block_size=3).compute(left, right, rig)
    assert full.points.shape[0] > 0
    assert make(num_disparities=32, block_size=3, max_depth=10.0).compute(left, right, rig).points.shape[0] == 0
    assert make(num_disparities=32, block_size=3, min_depth=20.0).compute(left, right, rig).points.shape[0] == 0
    s2 = make(num_disparities=32, block_size=3, stride=2).compute(left, right, rig)
    valid = np.isfinite(full.disparity)
    assert s2.points.shape[0] == int(valid[::2, ::2].sum())
    # colours of a gray input are the gray value, as RGB
    assert np.all(full.colors[:, 0] == full.colors[:, 1]) and np.all(full.colors[:, 1] == full.colors[:, 2])


def test_invalid_disparities_are_masked_before_reprojection():
    h, w = 40, 80
    rig = rectified_rig(w, h)
    flat = np.full((h, w), 128, np.uint8)  # no texture: SGBM cannot match anything
    res = make(num_disparities=16).compute(flat, flat, rig)
    assert np.all(np.isfinite(res.points))
    assert res.valid_fraction < 0.05
    assert np.isnan(res.disparity).mean() > 0.95


# --------------------------------------------------------------------------- Middlebury


def _bad_pixels(disp: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """(bad > 1 px over pixels valid in both, bad > 2 px, invalid fraction among GT-valid)."""
    gv = gt > 0
    sv = np.isfinite(disp)
    both = gv & sv
    err = np.abs(disp[both] - gt[both])
    return float((err > 1).mean()), float((err > 2).mean()), 1.0 - both.sum() / gv.sum()


REFERENCE = {  # PROVENANCE.md: OpenCV 5.1 SGBM, gray, blockSize 5, P1 8*25, P2 32*25, ...
    "tsukuba": dict(n=16, bad1=0.057, invalid=0.018),
    "teddy": dict(n=64, bad1=0.093, invalid=0.188),
}


def _middlebury(shared_data: Path, name: str):
    d = shared_data / "middlebury_stereo" / name
    if name == "tsukuba":
        left, right = d / "left.png", d / "right.png"
        gt = cv2.imread(str(d / "groundtruth.png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 16.0
    else:
        left, right = d / "im2.png", d / "im6.png"
        gt = cv2.imread(str(d / "disp2.pgm"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 4.0
    lg = cv2.imread(str(left), cv2.IMREAD_GRAYSCALE)
    rg = cv2.imread(str(right), cv2.IMREAD_GRAYSCALE)
    return lg, rg, gt


def reference_sgbm(n: int, mode: str = "sgbm", **extra) -> SgbmStereo:
    return make(mode=mode, num_disparities=n, block_size=5, p1=8 * 25, p2=32 * 25, disp12_max_diff=1,
                uniqueness_ratio=10, speckle_window_size=100, speckle_range=2, **extra)


@pytest.mark.data
@pytest.mark.parametrize("mode", ["sgbm", "3way"])
@pytest.mark.parametrize("name", ["tsukuba", "teddy"])
def test_middlebury_bad_pixels_no_worse_than_reference(shared_data, name, mode):
    lg, rg, gt = _middlebury(shared_data, name)
    ref = REFERENCE[name]
    h, w = lg.shape
    res = reference_sgbm(ref["n"], mode).compute(lg, rg, rectified_rig(w, h))
    bad1, bad2, invalid = _bad_pixels(res.disparity, gt)
    print(f"{name} ({mode}): bad>1px {100 * bad1:.2f}% (ref {100 * ref['bad1']:.1f}%), bad>2px {100 * bad2:.2f}%, "
          f"invalid among GT-valid {100 * invalid:.2f}% (ref {100 * ref['invalid']:.1f}%)")
    assert bad1 <= ref["bad1"] + 0.005
    assert bad2 < bad1
    assert invalid <= ref["invalid"] + 0.01


@pytest.mark.data
def test_teddy_right_view_and_lr_check(shared_data):
    """The flipped-pair right matcher reproduces Teddy's right-view ground truth; the LR check
    removes inconsistent pixels (fewer valid, no more bad ones)."""
    lg, rg, gt = _middlebury(shared_data, "teddy")
    gt_right = cv2.imread(str(shared_data / "middlebury_stereo" / "teddy" / "disp6.pgm"),
                          cv2.IMREAD_UNCHANGED).astype(np.float32) / 4.0
    h, w = lg.shape
    rig = rectified_rig(w, h)
    s = reference_sgbm(64, lr_check=True, lr_max_diff=1.0)
    left, right, _ = s.prepare(lg, rg, rig)
    d16, r16 = s.match(left, right)
    rd = r16.astype(np.float32) / 16.0
    rd[rd <= 0] = np.nan
    bad1_r, _, inv_r = _bad_pixels(rd, gt_right)
    print(f"teddy right view: bad>1px {100 * bad1_r:.2f}%, invalid {100 * inv_r:.2f}%")
    assert bad1_r < 0.12 and inv_r < 0.35

    plain = reference_sgbm(64).compute(lg, rg, rig)
    checked = s.compute(lg, rg, rig)
    b_plain, _, i_plain = _bad_pixels(plain.disparity, gt)
    b_lr, _, i_lr = _bad_pixels(checked.disparity, gt)
    print(f"teddy LR check: bad>1px {100 * b_plain:.2f}% -> {100 * b_lr:.2f}%, "
          f"invalid {100 * i_plain:.2f}% -> {100 * i_lr:.2f}%")
    assert checked.valid_fraction < plain.valid_fraction
    assert b_lr <= b_plain
    # checked pixels are a subset of the plain ones
    assert not np.any(np.isfinite(checked.disparity) & ~np.isfinite(plain.disparity))


# --------------------------------------------------------------------------- the real KAIST pair


def _parse_extrinsic(path: Path) -> Extrinsic:
    vals = {}
    for line in path.read_text().splitlines():
        if ":" in line:
            k, _, v = line.partition(":")
            vals[k.strip()] = v
    R = np.array([float(x) for x in vals["R"].split()]).reshape(3, 3)
    T = np.array([float(x) for x in vals["T"].split()])
    return Extrinsic(R, T)


def kaist_rig(param: Path) -> StereoRig:
    try:
        from pfslam.plugins.datasets.kaist.calib import read_calibration
    except ImportError:  # the KAIST reader is a sibling module; parse here without it
        read_calibration = None
    if read_calibration is not None:
        return read_calibration(param).stereo

    def cam(name: str) -> CameraModel:
        fs = cv2.FileStorage(str(param / name), cv2.FILE_STORAGE_READ)
        m = {k: fs.getNode(k).mat() for k in ("camera_matrix", "distortion_coefficients",
                                               "rectification_matrix", "projection_matrix")}
        return CameraModel(int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()),
                           m["camera_matrix"], m["distortion_coefficients"].ravel(),
                           m["rectification_matrix"], m["projection_matrix"])

    baseline = float((param / "stereo_param.txt").read_text().split(":")[1].split()[0]) / 1000.0
    return StereoRig(cam("left_camera.yaml"), cam("right_camera.yaml"), baseline,
                     _parse_extrinsic(param / "Vehicle2Stereo.txt"), bayer="BG", rectified=False)


@pytest.fixture(scope="module")
def kaist(shared_data):
    root = shared_data / "ece276a_pr2_kaist"
    rig = kaist_rig(root / "param")
    left = cv2.imread(str(root / "stereo_sample" / "image_left.png"), cv2.IMREAD_UNCHANGED)
    right = cv2.imread(str(root / "stereo_sample" / "image_right.png"), cv2.IMREAD_UNCHANGED)
    assert left.shape == (560, 1280) and left.dtype == np.uint8  # raw Bayer
    return rig, left, right


def _median_dy(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Median |dy| of cross-checked ORB matches with a plausible stereo displacement."""
    orb = cv2.ORB_create(3000)
    ga = a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    gb = b if b.ndim == 2 else cv2.cvtColor(b, cv2.COLOR_BGR2GRAY)
    ka, da = orb.detectAndCompute(ga, None)
    kb, db = orb.detectAndCompute(gb, None)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(da, db)
    pa = np.array([ka[m.queryIdx].pt for m in matches])
    pb = np.array([kb[m.trainIdx].pt for m in matches])
    d = pa - pb
    ok = (np.abs(d[:, 1]) < 40) & (d[:, 0] > -5) & (d[:, 0] < 150)
    return float(np.median(np.abs(d[ok, 1]))), int(ok.sum())


@pytest.mark.data
def test_kaist_rectification_aligns_rows(kaist):
    rig, left, right = kaist
    raw_l, raw_r, rect = make(rectify=False).prepare(left, right, rig)
    assert not rect and raw_l.shape == (560, 1280, 3)  # demosaiced BGR
    dy_before, n_before = _median_dy(raw_l, raw_r)
    s = make()
    rl, rr, rect = s.prepare(left, right, rig)
    assert rect
    dy_after, n_after = _median_dy(rl, rr)
    print(f"KAIST sample: median |dy| of ORB matches {dy_before:.2f} px ({n_before}) -> "
          f"{dy_after:.2f} px ({n_after}) after rectification")
    assert n_before > 200 and n_after > 200
    assert dy_before > 5.0
    assert dy_after < 1.0


@pytest.mark.data
def test_kaist_sample_disparity_depth_and_vehicle_frame(kaist, monkeypatch):
    rig, left, right = kaist
    calls = []
    real = cv2.initUndistortRectifyMap
    monkeypatch.setattr(sgbm_mod.cv2, "initUndistortRectifyMap",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    s = make()
    res = s.compute(left, right, rig)
    res2 = s.compute(left, right, rig)
    assert len(calls) == 2, "rectification maps must be computed once per camera and cached"
    np.testing.assert_array_equal(res.points, res2.points)  # deterministic

    unrect = make(rectify=False).compute(left, right, rig)
    print(f"KAIST sample: valid disparity {100 * unrect.valid_fraction:.1f}% unrectified -> "
          f"{100 * res.valid_fraction:.1f}% rectified")
    assert res.disparity.shape == (560, 1280) and res.disparity.dtype == np.float32
    assert res.valid_fraction >= 0.60
    assert res.valid_fraction >= 1.4 * unrect.valid_fraction

    fx, fy, cx, cy, doffs, b = rectified_intrinsics(rig, True)
    assert b == pytest.approx(rig.baseline, rel=1e-3)
    d = res.disparity[np.isfinite(res.disparity)]
    z_all = fx * b / (d + doffs)
    z = res.points[:, 2]
    p_all = np.percentile(z_all, [5, 50, 95])
    p = np.percentile(z, [5, 50, 95])
    print("KAIST sample depth percentiles 5/50/95: all valid %.1f / %.1f / %.1f m, kept (0.5-60 m) "
          "%.1f / %.1f / %.1f m" % (*p_all, *p))
    assert 2.0 < p[0] < 8.0 and 6.0 < p[1] < 30.0 and 20.0 < p[2] <= 60.0
    assert 6.0 < p_all[1] < 30.0  # the median match, before the depth filter, is street-scale too

    np.testing.assert_allclose(res.camera_from_rectified, np.asarray(rig.left.R).T)
    cam = res.points @ res.camera_from_rectified.T
    veh = rig.vehicle_from_left.apply(cam)
    assert np.mean(veh[:, 0] > 0.0) > 0.999, "stereo points must lie ahead of the vehicle"
    # road pixels (bottom centre of the rectified image) land on the ground plane z = 0
    u = res.points[:, 0] * fx / z + cx
    v = res.points[:, 1] * fy / z + cy
    road = (v > 450) & (u > 400) & (u < 900)
    zr = veh[road, 2]
    print(f"KAIST road pixels: {road.sum()} points, vehicle z median {np.median(zr):+.3f} m, "
          f"{100 * np.mean(np.abs(zr) < 0.3):.1f}% within 0.3 m")
    assert road.sum() > 10000
    assert abs(float(np.median(zr))) < 0.15
    assert np.mean(np.abs(zr) < 0.3) > 0.75
    # RGB colours: the demosaiced road is gray-ish, not one saturated channel
    rgb = res.colors[road].astype(np.float64).mean(axis=0)
    assert np.ptp(rgb) < 40
