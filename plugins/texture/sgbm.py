"""Stereo role ``sgbm``: demosaic -> rectify -> OpenCV semi-global matching -> coloured 3D points.

Pipeline of :meth:`SgbmStereo.compute` for one stored image pair:

1. **Demosaic** single-channel Bayer images (``rig.bayer``, e.g. ``"BG"`` ->
   ``cv2.COLOR_BAYER_BG2BGR``); three-channel inputs are taken as BGR colour images (what
   ``cv2.imread`` returns) and two-dimensional inputs without a Bayer pattern as gray images. The
   right view, when it is rectified here for gray matching, only feeds the matcher: it is
   demosaiced straight to gray (``cv2.COLOR_BAYER_BG2GRAY``; bilinear demosaicing).
2. **Rectify** (``rectify: auto`` = when ``rig.rectified`` is false) with
   ``cv2.initUndistortRectifyMap(K, D, R, P)`` per camera; the maps are computed once per rig and
   cached.
3. **Match** with ``cv2.StereoSGBM`` (all of its parameters are exposed) on gray or colour images;
   an optional left-right consistency check runs a second matcher on the horizontally flipped pair
   (opencv-contrib's ``ximgproc`` is not a dependency).
4. **Reproject** the valid disparities (fixed point / 16; ``d <= min_disparity`` or ``d <= 0``, no
   finite depth, is invalid and masked *before* reprojection) with the rectified projection matrices:
   ``Z = f_x B / (d + c_x' - c_x)``, ``X = (u - c_x) Z / f_x``, ``Y = (v - c_y) Z / f_y`` -- the
   same as ``cv2.reprojectImageTo3D`` with :func:`q_matrix`, but only for the kept pixels --, keep
   depths in ``[min_depth, max_depth]``, optionally every ``stride``-th pixel.
5. **Mask** what would not be a surface (NaN in the disparity map, no point): pixels without
   enough image texture to be matched (``min_texture``: the sky and blank walls, where SGBM's
   winner is noise), points higher than ``max_height`` above the vehicle's ground plane, and
   depths beyond the range where a ``disparity_precision`` px error moves the depth by more than
   ``max_depth_error`` (``Z_max = sqrt(max_depth_error f B / disparity_precision)``; 17 m on the
   KAIST rig). SGBM's own confidence tests -- the uniqueness ratio, its left-right check
   ``disp12_max_diff`` and the speckle filter -- run inside the matcher.

:meth:`SgbmStereo.compute` keeps its intermediate images (demosaiced, rectified, gray) between
calls and writes into them, so a frame allocates only what it returns. The same work split in
``stage_prepare`` (1-2), ``stage_match`` (3) and ``stage_finish`` (4), which allocate fresh images,
lets the texture pass overlap the stages of consecutive frames
(:class:`pfslam.components.StagedStereoMatcher`).

Defaults suit a driving scene: mode ``3way`` (on two cores about twice as fast as the 5-path
``sgbm`` mode, and no less accurate on Middlebury), 96 disparities, 5 px blocks, uniqueness 5 %.
``valid_fraction`` is the share of all pixels of the (rectified) image with a valid disparity.

Points are returned in the rectified left camera frame (OpenCV: x right, y down, z forward) with
``camera_from_rectified = R_left^T`` (rectified-left -> raw-left camera), so that
``vehicle = rig.vehicle_from_left.apply(points @ camera_from_rectified.T)``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import ClassVar, Literal, Union

import cv2
import numpy as np
from numba import njit
from pydantic import Field, field_validator, model_validator

from pfslam.components import Params as BaseParams, StereoBase
from pfslam.errors import ConfigError, DataError
from pfslam.types import CameraModel, StereoResult, StereoRig

BAYER_CODES = {
    "BG": cv2.COLOR_BAYER_BG2BGR,
    "GB": cv2.COLOR_BAYER_GB2BGR,
    "RG": cv2.COLOR_BAYER_RG2BGR,
    "GR": cv2.COLOR_BAYER_GR2BGR,
}
_DEMOSAIC_SUFFIX = {"bilinear": "", "vng": "_VNG", "ea": "_EA"}

SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


def bayer_conversion(pattern: str, demosaic: str = "bilinear") -> int:
    """The ``cv2.cvtColor`` code turning a ``pattern`` Bayer image into BGR."""
    name = f"COLOR_BAYER_{pattern}2BGR{_DEMOSAIC_SUFFIX[demosaic]}"
    code = getattr(cv2, name, None)
    if code is None:  # pragma: no cover - every OpenCV >= 4 has them
        raise ConfigError(f"stereo.params.demosaic: OpenCV has no {name}")
    return int(code)


# --------------------------------------------------------------------------- geometry


def _is_zero(a: np.ndarray | None) -> bool:
    return a is None or not np.any(np.asarray(a))


def rectified_intrinsics(rig: StereoRig, rectified: bool) -> tuple[float, float, float, float, float, float]:
    """``(fx, fy, cx, cy, doffs, baseline)`` of the images the matcher sees.

    Rectified images use the left/right projection matrices ``P`` (``doffs = cx_right - cx_left``,
    the baseline from ``P_right[0, 3] = -f B`` when set, else ``rig.baseline``); unrectified ones the
    left ``K`` (an approximation: the pair is then not row-aligned).
    """
    if rectified and not _is_zero(rig.left.P):
        P1 = np.asarray(rig.left.P, dtype=np.float64).reshape(3, 4)
        P2 = np.asarray(rig.right.P, dtype=np.float64).reshape(3, 4) if not _is_zero(rig.right.P) else P1
        fx, fy, cx, cy = P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2]
        doffs = P2[0, 2] - cx
        tx = P2[0, 3] / P2[0, 0] - P1[0, 3] / P1[0, 0]
        baseline = -tx if tx != 0.0 else float(rig.baseline)
    else:
        K = np.asarray(rig.left.K, dtype=np.float64)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        doffs, baseline = 0.0, float(rig.baseline)
    return float(fx), float(fy), float(cx), float(cy), float(doffs), float(baseline)


def q_matrix(fx: float, cx: float, cy: float, doffs: float, baseline: float, fy: float | None = None) -> np.ndarray:
    """The 4x4 disparity-to-depth matrix of ``cv2.reprojectImageTo3D`` (``Tx = -baseline``).

    ``[X Y Z W]^T = Q [u v d 1]^T``. With ``fy != fx`` the Y row is scaled by ``fx / fy``.
    """
    fy = fx if fy is None else fy
    tx = -baseline
    return np.array([
        [1.0, 0.0, 0.0, -cx],
        [0.0, fx / fy, 0.0, -cy * fx / fy],
        [0.0, 0.0, 0.0, fx],
        [0.0, 0.0, -1.0 / tx, -doffs / tx],
    ])


@njit(cache=True, nogil=True)
def _reproject(disp16, right16, lr_max_diff, image, min_disp, fx, fy, cx, cy, doffs, baseline,
               min_depth, max_depth, stride, disparity_out, M, t, textured, up, max_height, range_cap):
    """Fixed-point disparities -> float disparity map (NaN invalid), points and RGB colours.

    ``right16`` is the right view's disparity for a left-right check, or a (0, 0) array for none.
    ``M`` (3x3) and ``t`` (3,) map the rectified-camera points, ``p = M q + t``; an empty ``M``
    keeps them in the rectified camera frame. ``textured`` (uint8 (H, W), or (0, 0) for none)
    marks the pixels with enough image texture to be matched; ``up`` (4,) gives a rectified-camera
    point's height above the vehicle's ground plane, ``up[:3] . q + up[3]``, kept up to
    ``max_height``. A pixel that fails one of these tests or lies beyond ``range_cap`` is invalid:
    NaN in ``disparity_out`` and not counted; one outside ``[min_depth, max_depth]`` keeps its
    disparity but gives no point.
    One pass over the image; the points and colours are the first rows of arrays sized for every
    strided pixel (``np.empty``: the pages of the unused rows are never touched).
    """
    h, w = disp16.shape
    lr = right16.shape[0] == h and right16.shape[1] == w
    fb = fx * baseline
    gray = image.shape[2] == 1
    move = M.shape[0] == 3
    tex = textured.shape[0] == h and textured.shape[1] == w
    n_max = ((h + stride - 1) // stride) * ((w + stride - 1) // stride)
    pts = np.empty((n_max, 3), dtype=np.float64)
    cols = np.empty((n_max, 3), dtype=np.uint8)
    n_valid = 0
    k = 0
    for v in range(h):
        row_kept = v % stride == 0
        su = 0  # u % stride, without a division per pixel
        for u in range(w):
            raw = disp16[v, u]
            d = raw * np.float32(1.0 / 16.0)
            ok = d > min_disp and d > 0.0
            if ok and tex and textured[v, u] == 0:
                ok = False
            if ok and lr:
                ur = int(np.floor(u - d + 0.5))
                if ur < 0:
                    ok = False
                else:
                    rr = right16[v, ur]
                    dr = rr * np.float32(1.0 / 16.0)
                    if dr <= min_disp or dr <= 0.0 or abs(d - dr) > lr_max_diff:
                        ok = False
            z = x = y = 0.0
            point = False
            if ok:
                dd = d + doffs
                if dd > 0.0:
                    z = fb / dd
                    x = (u - cx) * z / fx
                    y = (v - cy) * z / fy
                    ok = z <= range_cap and up[0] * x + up[1] * y + up[2] * z + up[3] <= max_height
                    point = ok and z >= min_depth and z <= max_depth
            if ok:
                disparity_out[v, u] = d
                n_valid += 1
                if point and row_kept and su == 0:
                    if move:
                        pts[k, 0] = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + t[0]
                        pts[k, 1] = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + t[1]
                        pts[k, 2] = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + t[2]
                    else:
                        pts[k, 0] = x
                        pts[k, 1] = y
                        pts[k, 2] = z
                    if gray:
                        g = image[v, u, 0]
                        cols[k, 0] = g
                        cols[k, 1] = g
                        cols[k, 2] = g
                    else:  # BGR -> RGB
                        cols[k, 0] = image[v, u, 2]
                        cols[k, 1] = image[v, u, 1]
                        cols[k, 2] = image[v, u, 0]
                    k += 1
            else:
                disparity_out[v, u] = np.nan
            su += 1
            if su == stride:
                su = 0
    return pts[:k], cols[:k], n_valid


# --------------------------------------------------------------------------- the component


class SgbmStereo(StereoBase):
    """Semi-global block matching (OpenCV StereoSGBM) on the demosaiced, rectified stereo pair."""

    name: ClassVar[str] = "sgbm"
    summary: ClassVar[str] = "OpenCV semi-global matching on the demosaiced, rectified pair -> coloured 3D points"

    class Params(BaseParams):
        mode: Literal["sgbm", "3way", "hh", "hh4"] = Field(
            "3way", description="StereoSGBM mode: sgbm (5 paths), 3way (fast, parallel), hh (8 paths), hh4")
        num_disparities: int = Field(96, gt=0, description="disparity search range (px), a multiple of 16")
        min_disparity: int = Field(0, description="smallest disparity searched (px)")
        block_size: int = Field(5, ge=1, le=31, description="matched block size (odd, px)")
        p1: int | None = Field(None, ge=0, description="smoothness penalty for +-1 px changes; "
                               "default 8 * channels * block_size^2")
        p2: int | None = Field(None, ge=0, description="penalty for larger changes (> p1); "
                               "default 32 * channels * block_size^2")
        uniqueness_ratio: int = Field(5, ge=0, le=100, description="best cost must beat the second "
                                      "best by this margin (%)")
        speckle_window_size: int = Field(100, ge=0, description="max size of a disparity speckle to "
                                         "remove (px); 0 disables")
        speckle_range: int = Field(2, ge=0, description="max disparity variation within a "
                                   "connected component (px)")
        disp12_max_diff: int = Field(1, description="max difference in SGBM's internal left-right "
                                     "check (px); negative disables")
        pre_filter_cap: int = Field(0, ge=0, le=63, description="clip of the x-derivative prefilter "
                                    "(0 = OpenCV default)")
        color: bool = Field(False, description="match on the BGR images (True) or on gray (False)")
        lr_check: bool = Field(False, description="explicit left-right consistency check with a second "
                               "matcher on the flipped pair (doubles matching time)")
        lr_max_diff: float = Field(1.0, ge=0.0, description="max |d_left - d_right| of the LR check (px)")
        bayer_code: Literal["rig", "BG", "GB", "RG", "GR", "none"] = Field(
            "rig", description="Bayer pattern of single-channel images: rig = the rig's, none = gray")
        demosaic: Literal["bilinear", "vng", "ea"] = Field("bilinear", description="demosaicing method")
        rectify: Union[Literal["auto"], bool] = Field(
            "auto", description="undistort + rectify with the calibration: auto = unless rig.rectified")
        interpolation: Literal["nearest", "linear", "cubic"] = Field(
            "linear", description="interpolation of the rectification remap")
        min_depth: float = Field(0.5, ge=0.0, description="points nearer than this are dropped (m)")
        max_depth: float = Field(60.0, gt=0.0, description="points farther than this are dropped (m)")
        stride: int = Field(1, ge=1, description="keep the points of every k-th pixel row and column")
        min_texture: float = Field(1.0, ge=0.0, description="pixels whose gray-level standard deviation "
                                   "over texture_window x texture_window (after a 3x3 blur) is below "
                                   "this (DN) are invalid: sky and blank walls match at random; 0 disables")
        texture_window: int = Field(11, ge=3, le=63, description="window of the texture test (odd, px)")
        max_height: float | None = Field(12.0, description="points higher than this above the vehicle's "
                                         "ground plane are dropped (m); null disables")
        disparity_precision: float = Field(0.25, gt=0.0, description="disparity error assumed for the "
                                           "range cap (px)")
        max_depth_error: float | None = Field(0.2, gt=0.0, description="depth error allowed at "
                                              "disparity_precision: caps the range at "
                                              "sqrt(max_depth_error * f * B / disparity_precision) "
                                              "(m); null disables")

        @field_validator("num_disparities")
        @classmethod
        def _multiple_of_16(cls, v: int) -> int:
            if v % 16:
                raise ValueError("must be a positive multiple of 16")
            return v

        @field_validator("block_size", "texture_window")
        @classmethod
        def _odd(cls, v: int) -> int:
            if v % 2 == 0:
                raise ValueError("must be odd")
            return v

        @model_validator(mode="after")
        def _depths(self):
            if self.max_depth <= self.min_depth:
                raise ValueError("max_depth must exceed min_depth")
            if self.p1 is not None and self.p2 is not None and self.p2 <= self.p1:
                raise ValueError("p2 must exceed p1")
            return self

    #: stage_match may be called for different frames on several threads at once
    concurrent_match: ClassVar[bool] = True
    #: stage_finish(frame, world_from_camera=(R, t)) reprojects straight into the world frame
    finishes_in_world: ClassVar[bool] = True

    def __init__(self, params: "SgbmStereo.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        p = self.params
        cn = 3 if p.color else 1
        bs = p.block_size
        self.p1 = p.p1 if p.p1 is not None else 8 * cn * bs * bs
        self.p2 = p.p2 if p.p2 is not None else 32 * cn * bs * bs
        if self.p2 <= self.p1:
            raise ConfigError(f"stereo.params.p2: must exceed p1 ({self.p1}), got {self.p2}")
        self.matcher = self._new_matcher()
        # stage_match may run on several threads at once (concurrent_match): a StereoSGBM keeps
        # its work buffers in the object, so every thread matches with its own (this one with
        # self.matcher)
        self._thread = threading.local()
        self._thread.matcher = self.matcher
        self._interp = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR,
                        "cubic": cv2.INTER_CUBIC}[p.interpolation]
        self._maps: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self._empty = np.zeros((0, 0), dtype=np.int16)
        self._empty_mask = np.zeros((0, 0), dtype=np.uint8)
        self._no_move = np.zeros((0, 0), dtype=np.float64)  # _reproject: keep the camera frame
        self._no_shift = np.zeros(3, dtype=np.float64)
        # compute()'s intermediate images by name, reused between calls (prepare() and match()
        # called directly return new images: self._work is None then)
        self._work_images: dict[str, np.ndarray] = {}
        self._work: dict[str, np.ndarray] | None = None
        #: wall-clock seconds of the last compute(): prepare (demosaic+rectify), match, reproject
        self.last_timings: dict[str, float] = {}

    # ------------------------------------------------------------------ stages

    def _new_matcher(self) -> cv2.StereoSGBM:
        p = self.params
        return cv2.StereoSGBM_create(
            minDisparity=p.min_disparity, numDisparities=p.num_disparities, blockSize=p.block_size,
            P1=self.p1, P2=self.p2, disp12MaxDiff=p.disp12_max_diff, preFilterCap=p.pre_filter_cap,
            uniquenessRatio=p.uniqueness_ratio, speckleWindowSize=p.speckle_window_size,
            speckleRange=p.speckle_range, mode=SGBM_MODES[p.mode],
        )

    def _thread_matcher(self) -> cv2.StereoSGBM:
        m = getattr(self._thread, "matcher", None)
        if m is None:
            m = self._thread.matcher = self._new_matcher()
        return m

    def _bayer(self, rig: StereoRig) -> str | None:
        code = self.params.bayer_code
        if code == "rig":
            return rig.bayer
        return None if code == "none" else code

    def _rectifies(self, rig: StereoRig) -> bool:
        r = self.params.rectify
        return (not rig.rectified) if r == "auto" else bool(r)

    def _rect_maps(self, cam: CameraModel, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Undistort-rectify maps of one camera, cached by its calibration and the image size."""
        K = np.asarray(cam.K, dtype=np.float64).reshape(3, 3)
        D = np.asarray(cam.D, dtype=np.float64).ravel()
        R = np.asarray(cam.R, dtype=np.float64).reshape(3, 3)
        P = np.asarray(cam.P, dtype=np.float64).reshape(3, 4)
        key = b"".join(a.tobytes() for a in (K, D, R, P)) + np.asarray(size, np.int64).tobytes()
        maps = self._maps.get(key)
        if maps is None:
            if _is_zero(P):
                raise DataError(None, "cannot rectify: the camera calibration has no projection matrix P")
            maps = cv2.initUndistortRectifyMap(K, D, R, P, size, cv2.CV_16SC2)
            self._maps[key] = maps
        return maps

    def _cv(self, key: str, fn, *args):
        """``fn(*args)`` (an OpenCV call) writing into the work image kept under ``key`` while
        :meth:`compute` runs (``self._work`` is then a dict), else into a new image."""
        if self._work is None:
            return fn(*args)
        out = fn(*args, dst=self._work.get(key))  # OpenCV reallocates it when the size changes
        self._work[key] = out
        return out

    def _to_color(self, img: np.ndarray, bayer: str | None, which: str, gray: bool = False) -> np.ndarray:
        """The BGR (or gray) image of a stored one; ``gray``: a Bayer image is demosaiced straight
        to gray (bilinear: ``cv2.COLOR_BAYER_xx2GRAY``), for a view that only feeds the matcher."""
        img = np.asarray(img)
        if img.dtype != np.uint8:
            raise DataError(None, f"{which} image: expected 8-bit pixels, got {img.dtype}")
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.ndim == 2:
            if bayer is None:
                return img  # gray
            if bayer not in BAYER_CODES:
                raise DataError(None, f"unknown Bayer pattern {bayer!r}; expected one of {sorted(BAYER_CODES)}")
            if gray and self.params.demosaic == "bilinear":
                return self._cv(f"{which}-gray", cv2.cvtColor, img, getattr(cv2, f"COLOR_BAYER_{bayer}2GRAY"))
            return self._cv(f"{which}-bgr", cv2.cvtColor, img, bayer_conversion(bayer, self.params.demosaic))
        if img.ndim == 3 and img.shape[2] == 3:
            return img  # already BGR
        if img.ndim == 3 and img.shape[2] == 4:
            return self._cv(f"{which}-bgr", cv2.cvtColor, img, cv2.COLOR_BGRA2BGR)
        raise DataError(None, f"{which} image: unsupported shape {img.shape}")

    def prepare(self, left_raw: np.ndarray, right_raw: np.ndarray,
                rig: StereoRig) -> tuple[np.ndarray, np.ndarray, bool]:
        """Demosaic and (if configured) rectify the stored pair: ``(left, right, rectified)``.

        The images are BGR (or gray when the inputs are gray; the right one also when it is rectified
        here for gray matching, demosaiced straight to gray); ``rectified`` says whether they are
        row-aligned rectified images (rectified here or already stored so).
        """
        left_raw = np.asarray(left_raw)
        right_raw = np.asarray(right_raw)
        if left_raw.shape[:2] != right_raw.shape[:2]:
            raise DataError(None, f"left image is {left_raw.shape[1]}x{left_raw.shape[0]} but right "
                                  f"image is {right_raw.shape[1]}x{right_raw.shape[0]}")
        h, w = left_raw.shape[:2]
        cw, ch = int(rig.left.width), int(rig.left.height)
        if cw > 0 and ch > 0 and (cw, ch) != (w, h):
            raise DataError(None, f"image is {w}x{h} but the calibration is for {cw}x{ch}")
        bayer = self._bayer(rig)
        rectify = self._rectifies(rig)
        left = self._to_color(left_raw, bayer, "left")
        # the rectified right view only feeds the matcher: gray unless it matches colours
        right = self._to_color(right_raw, bayer, "right", gray=rectify and not self.params.color)

        def is_bayer(a: np.ndarray) -> bool:
            return bayer is not None and (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 1))

        if left.ndim != right.ndim and not (is_bayer(left_raw) and is_bayer(right_raw)):
            raise DataError(None, "left and right images differ in channels")
        if rectify:
            lm = self._rect_maps(rig.left, (w, h))
            rm = self._rect_maps(rig.right, (w, h))
            left = self._cv("left-rect", cv2.remap, left, lm[0], lm[1], self._interp)
            if not self.params.color and right.ndim == 3:  # the right view only feeds the matcher
                right = self._cv("right-gray", cv2.cvtColor, right, cv2.COLOR_BGR2GRAY)
            right = self._cv("right-rect", cv2.remap, right, rm[0], rm[1], self._interp)
            return left, right, True
        return left, right, bool(rig.rectified)

    def match(self, left: np.ndarray, right: np.ndarray,
              matcher: cv2.StereoSGBM | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Fixed-point (x16) int16 disparities of the left view, and of the right view if lr_check
        (with ``matcher``, default :attr:`matcher`)."""
        p = self.params
        matcher = self.matcher if matcher is None else matcher
        if p.color:
            a = left if left.ndim == 3 else self._cv("left-match", cv2.cvtColor, left, cv2.COLOR_GRAY2BGR)
            b = right if right.ndim == 3 else self._cv("right-match", cv2.cvtColor, right, cv2.COLOR_GRAY2BGR)
        else:
            a = left if left.ndim == 2 else self._cv("left-match", cv2.cvtColor, left, cv2.COLOR_BGR2GRAY)
            b = right if right.ndim == 2 else self._cv("right-match", cv2.cvtColor, right, cv2.COLOR_BGR2GRAY)
        disp = matcher.compute(a, b)
        right_disp = None
        if p.lr_check:
            # The right view's disparities: mirror both images and swap them; x_r = x_l - d becomes
            # x'_l = x'_r - d, so the same matcher (same range) applies, then mirror the result back.
            rd = matcher.compute(np.ascontiguousarray(b[:, ::-1]), np.ascontiguousarray(a[:, ::-1]))
            right_disp = np.ascontiguousarray(rd[:, ::-1])
        return disp, right_disp

    # ------------------------------------------------------------------ contract

    def compute(self, left_raw: np.ndarray, right_raw: np.ndarray, rig: StereoRig) -> StereoResult:
        t0 = time.perf_counter()
        self._work = self._work_images  # intermediate images are reused from frame to frame
        try:
            frame = self.stage_prepare(left_raw, right_raw, rig)
            t1 = time.perf_counter()
            frame = self.stage_match(frame)
            t2 = time.perf_counter()
        finally:
            self._work = None
        res = self.stage_finish(frame)
        t3 = time.perf_counter()
        self.last_timings = {"prepare": t1 - t0, "match": t2 - t1, "reproject": t3 - t2, "total": t3 - t0}
        return res

    # ------------------------------------------------------------------ staged contract
    # compute() in three stages, which the texture pass runs on three threads (frame k+1 is
    # prepared and frame k-1 reprojected while frame k is matched). Called this way, every stage
    # returns new images (self._work is None), so frames in flight share no buffer.

    def stage_prepare(self, left_raw: np.ndarray, right_raw: np.ndarray, rig: StereoRig) -> "_Frame":
        """Demosaic and rectify (:meth:`prepare`)."""
        left, right, rectified = self.prepare(left_raw, right_raw, rig)
        return _Frame(rig=rig, left=left, right=right, rectified=rectified)

    def stage_match(self, frame: "_Frame") -> "_Frame":
        """The matcher (:meth:`match`, with the calling thread's own StereoSGBM, so that frames
        can be matched on several threads at once); its wall time is ``frame.match_s``."""
        t0 = time.perf_counter()
        frame.disp16, frame.right16 = self.match(frame.left, frame.right, self._thread_matcher())
        frame.match_s = time.perf_counter() - t0
        return frame

    def stage_finish(self, frame: "_Frame",
                     world_from_camera: tuple[np.ndarray, np.ndarray] | None = None) -> StereoResult:
        """Reprojection of the valid disparities to coloured points: in the rectified left camera
        frame, or with ``world_from_camera = (R, t)`` (the raw left camera in the world) in the
        world frame, transformed as they are computed."""
        p = self.params
        rig, left, rectified = frame.rig, frame.left, frame.rectified
        fx, fy, cx, cy, doffs, baseline = rectified_intrinsics(rig, rectified)
        if not baseline > 0:
            raise DataError(None, f"stereo baseline must be positive, got {baseline}")
        img = left if left.ndim == 3 else left[:, :, None]
        disp16 = frame.disp16
        disparity = np.empty(disp16.shape, dtype=np.float32)
        if rectified and not _is_zero(rig.left.R):
            cam_from_rect = np.asarray(rig.left.R, dtype=np.float64).reshape(3, 3).T.copy()
        else:
            cam_from_rect = np.eye(3)
        if world_from_camera is None:
            M, t = self._no_move, self._no_shift
        else:
            R, t = world_from_camera
            M = np.ascontiguousarray(np.asarray(R, dtype=np.float64).reshape(3, 3) @ cam_from_rect)
            t = np.ascontiguousarray(np.asarray(t, dtype=np.float64).reshape(3))
        up = self._up_row(rig, cam_from_rect)
        pts, cols, n_valid = _reproject(
            disp16, self._empty if frame.right16 is None else frame.right16, float(p.lr_max_diff),
            np.ascontiguousarray(img), float(p.min_disparity), fx, fy, cx, cy, doffs, baseline,
            float(p.min_depth), float(p.max_depth), int(p.stride), disparity, M, t,
            self.textured(left), up, np.inf if p.max_height is None else float(p.max_height),
            self.range_cap(fx, baseline))
        return StereoResult(points=pts, colors=cols, disparity=disparity,
                            valid_fraction=float(n_valid) / float(disparity.size),
                            camera_from_rectified=cam_from_rect, in_world=world_from_camera is not None)


    # ------------------------------------------------------------------ invalid masks

    def range_cap(self, fx: float, baseline: float) -> float:
        """The farthest valid depth: where a disparity error of ``disparity_precision`` px moves
        the depth by ``max_depth_error`` (``dZ = Z^2 dd / (f B)``); ``inf`` without
        ``max_depth_error``."""
        p = self.params
        if p.max_depth_error is None:
            return float(np.inf)
        return float(np.sqrt(p.max_depth_error * fx * baseline / p.disparity_precision))

    def textured(self, left: np.ndarray) -> np.ndarray:
        """uint8 mask (1 = enough texture to match) of the rectified left image, or a (0, 0)
        array when ``min_texture`` is 0. The 3x3 blur first keeps sensor noise from counting as
        texture."""
        p = self.params
        if p.min_texture <= 0.0:
            return self._empty_mask
        gray = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
        g = cv2.blur(gray.astype(np.float32), (3, 3))
        win = (p.texture_window, p.texture_window)
        mean = cv2.blur(g, win)
        sq = cv2.blur(g * g, win)
        return (sq - mean * mean >= np.float32(p.min_texture) ** 2).astype(np.uint8)

    @staticmethod
    def _up_row(rig: StereoRig, cam_from_rect: np.ndarray) -> np.ndarray:
        """``(a, b)`` as (4,): a rectified-camera point's height above the vehicle's ground plane
        (vehicle frame z, the vehicle standing on z = 0) is ``a . q + b``."""
        R_vc = np.asarray(rig.vehicle_from_left.R, dtype=np.float64).reshape(3, 3)
        T_vc = np.asarray(rig.vehicle_from_left.T, dtype=np.float64).reshape(3)
        row = (R_vc @ cam_from_rect)[2]
        return np.array([row[0], row[1], row[2], T_vc[2]], dtype=np.float64)


@dataclass
class _Frame:
    """One pair between the stages of :class:`SgbmStereo`."""

    rig: StereoRig
    left: np.ndarray
    right: np.ndarray
    rectified: bool
    disp16: np.ndarray | None = None
    right16: np.ndarray | None = None
    match_s: float = 0.0
