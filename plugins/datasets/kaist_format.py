"""Reader and writer of the ECE276A / KAIST Complex Urban layout.

::

    ROOT/sensor_data/encoder.csv     t_ns, left ticks, right ticks            (no header)
    ROOT/sensor_data/fog.csv         t_ns, d_roll, d_pitch, d_yaw  (rad increments, ~1 kHz)
    ROOT/sensor_data/lidar.csv       t_ns, 286 ranges (m; 0.0 = no return)
    ROOT/stereo_images/stereo_left/<t_ns>.png, stereo_right/<t_ns>.png   (8-bit Bayer BG)
    ROOT/param/EncoderParameter.txt, Vehicle2FOG.txt, Vehicle2Lidar.txt, Vehicle2Stereo.txt,
               lidar_param.txt, stereo_param.txt, left_camera.yaml, right_camera.yaml

Reading rules (every violation is a ``DataError`` naming the file and the 1-based line):

* Fields are comma separated; spaces around a field and CRLF line ends are accepted; blank lines
  are ignored (they still count in line numbers).
* Time stamps are integer nanoseconds, parsed exactly (never through a float). A fractional time
  stamp, or integer stamps whose median spacing is below 1 microsecond, are rejected as
  "seconds/milliseconds, not nanoseconds".
* Time stamps must not decrease. A row whose stamp equals the previous row's is dropped (the
  earlier row is kept) and counted in ``skipped["<file>:duplicate_timestamps"]``.
* Values must be numeric and finite; lidar ranges must be >= 0 (ranges above the max range are
  kept: the ScanProjector drops them).

The CSVs are parsed by a numba kernel over a memory-mapped file (no Python loop per row, no copy of
the text: the memory used is the result arrays). float64 columns equal Python's ``float()`` of each
field exactly (fields beyond the kernel's exact fast path are re-parsed by ``strtod``); lidar
ranges are stored as float32. A parsed file (with its skip counts) is cached as
``<dir>/.pfslam-cache/<file>.npz``, keyed by the source's size and mtime_ns, so a changed file is
parsed again; when that directory cannot be written the cache is skipped.

The writers produce the same formats (``write_calibration`` reproduces the real param files; the
lidar is written with 3 decimals, the FOG losslessly) atomically, so a simulator's output is read
exactly like a real drive.
"""

from __future__ import annotations

import math
import mmap
import os
import re
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np
from numba import njit

from pfslam.errors import DataError
from pfslam.images import read_stereo_image  # noqa: F401  (part of this module's API)
from pfslam.results import atomic_open, save_npz, save_png, write_text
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
    StereoStream,
    rpy_to_matrix,
)

__all__ = [
    "CACHE_DIR",
    "PARAM_FILES",
    "list_stereo",
    "load_layout",
    "matrix_to_rpy",
    "read_calibration",
    "read_camera_yaml",
    "read_encoder",
    "read_fog",
    "read_lidar",
    "read_stereo_image",
    "stereo_image_path",
    "write_calibration",
    "write_encoder",
    "write_fog",
    "write_layout",
    "write_lidar",
    "write_stereo_pair",
]

CACHE_DIR = ".pfslam-cache"
CACHE_VERSION = 1

ENCODER_FILE = "EncoderParameter.txt"
FOG_FILE = "Vehicle2FOG.txt"
LIDAR_EXT_FILE = "Vehicle2Lidar.txt"
STEREO_EXT_FILE = "Vehicle2Stereo.txt"
LIDAR_PARAM_FILE = "lidar_param.txt"
STEREO_PARAM_FILE = "stereo_param.txt"
LEFT_YAML = "left_camera.yaml"
RIGHT_YAML = "right_camera.yaml"
PARAM_FILES: tuple[str, ...] = (
    ENCODER_FILE, FOG_FILE, LIDAR_EXT_FILE, STEREO_EXT_FILE,
    LIDAR_PARAM_FILE, STEREO_PARAM_FILE, LEFT_YAML, RIGHT_YAML,
)
_STEREO_FILES = (STEREO_EXT_FILE, STEREO_PARAM_FILE, LEFT_YAML, RIGHT_YAML)

ROTATION_TOL = 1e-4  # |R R^T - I| and |det R - 1|
RPY_TOL = 5e-3  # max |rpy_to_matrix(RPY) - R| element (the files round to ~6 digits)
BASELINE_TOL = 0.01  # relative: stereo_param.txt vs -P_right[0,3] / P_right[0,0]
MIN_NS_SPACING = 1000  # median spacing below 1 us: these are not nanoseconds


# =========================================================================== calibration


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``rpy_to_matrix`` (XYZ extrinsic, ``R = Rz(yaw) Ry(pitch) Rx(roll)``), radians."""
    R = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DataError(path, "missing file") from None
    except IsADirectoryError:
        raise DataError(path, "is a directory, expected a file") from None
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None


def _read_text(path: Path) -> str:
    raw = _read_bytes(path)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


class _KeyValues:
    """The ``Key: value`` lines of a KAIST parameter text file (keys case-insensitive)."""

    def __init__(self, path: Path, known: tuple[str, ...]):
        self.path = path
        self.items: dict[str, tuple[int, str]] = {}
        known_l = {k.lower() for k in known}
        for i, line in enumerate(_read_text(path).splitlines(), start=1):
            s = line.strip()
            if not s or s.startswith("*") or ":" not in s:
                continue
            k, v = s.split(":", 1)
            key = k.strip().lower()
            if key not in known_l:
                continue
            if key in self.items:
                raise DataError(path, f"'{k.strip()}:' appears twice (first on line "
                                f"{self.items[key][0]})", i)
            self.items[key] = (i, v.strip())

    def numbers(self, key: str, count: int, what: str) -> tuple[np.ndarray, str, int]:
        """``count`` numbers of ``key`` (parenthesized units removed), the unit, the line."""
        if key.lower() not in self.items:
            raise DataError(self.path, f"missing '{key}:' line ({what})")
        row, value = self.items[key.lower()]
        units = re.findall(r"\(([^)]*)\)", value)
        body = re.sub(r"\([^)]*\)", " ", value)
        parts = body.replace(",", " ").split()
        if len(parts) != count:
            raise DataError(self.path, f"'{key}:' expected {count} number{'s' * (count != 1)} "
                            f"({what}), got {len(parts)}", row)
        try:
            vals = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise DataError(self.path, f"'{key}:' has a non-numeric value ({what}): {value!r}",
                            row) from None
        if not np.all(np.isfinite(vals)):
            raise DataError(self.path, f"'{key}:' has a non-finite value ({what})", row)
        return vals, (units[0].strip().lower() if units else ""), row

    def number(self, key: str, what: str, *, positive: bool = False) -> tuple[float, str, int]:
        vals, unit, row = self.numbers(key, 1, what)
        v = float(vals[0])
        if positive and not v > 0:
            raise DataError(self.path, f"'{key}:' must be > 0 ({what}), got {v:g}", row)
        return v, unit, row


def _check_rotation(path: Path, R: np.ndarray, row: int | None, what: str = "R") -> None:
    err = float(np.max(np.abs(R @ R.T - np.eye(3))))
    det = float(np.linalg.det(R))
    if err > ROTATION_TOL or abs(det - 1.0) > ROTATION_TOL:
        raise DataError(
            path,
            f"{what} is not a rotation: expected orthonormal with det +1 (tolerance {ROTATION_TOL:g}), "
            f"got max|R R^T - I| = {err:.3g}, det = {det:.6g}",
            row,
        )


def _read_extrinsic(path: Path) -> Extrinsic:
    kv = _KeyValues(path, ("RPY", "R", "T"))
    R9, _, r_row = kv.numbers("R", 9, "row-major 3x3 rotation")
    T, _, _ = kv.numbers("T", 3, "translation x y z, m")
    R = R9.reshape(3, 3)
    _check_rotation(path, R, r_row)
    if "rpy" in kv.items:
        rpy, _, rpy_row = kv.numbers("RPY", 3, "roll pitch yaw, degrees, XYZ extrinsic")
        dev = float(np.max(np.abs(rpy_to_matrix(*np.deg2rad(rpy)) - R)))
        if dev > RPY_TOL:
            raise DataError(
                path,
                f"RPY {rpy[0]:g} {rpy[1]:g} {rpy[2]:g} (deg, XYZ extrinsic) disagrees with R "
                f"(max element difference {dev:.3g}, expected <= {RPY_TOL:g})",
                rpy_row,
            )
    return Extrinsic(R=R, T=T)


def _read_encoder_param(path: Path) -> EncoderModel:
    keys = ("Encoder resolution", "Encoder left wheel diameter", "Encoder right wheel diameter",
            "Encoder wheel base")
    kv = _KeyValues(path, keys)
    res, _, _ = kv.number(keys[0], "ticks per wheel revolution", positive=True)
    dl, _, _ = kv.number(keys[1], "m", positive=True)
    dr, _, _ = kv.number(keys[2], "m", positive=True)
    wb, _, _ = kv.number(keys[3], "m", positive=True)
    return EncoderModel(resolution=res, d_left=dl, d_right=dr, wheel_base=wb)


def _read_lidar_param(path: Path) -> LidarModel:
    keys = ("FOV", "Start angle", "End angle", "Angular resolution", "Max range", "Min range")
    kv = _KeyValues(path, keys)
    start, _, _ = kv.number("Start angle", "degrees")
    end, _, end_row = kv.number("End angle", "degrees")
    step, _, _ = kv.number("Angular resolution", "degrees", positive=True)
    max_range, _, _ = kv.number("Max range", "m", positive=True)
    min_range = 0.0
    if "min range" in kv.items:
        min_range, _, mrow = kv.number("Min range", "m")
        if not 0.0 <= min_range < max_range:
            raise DataError(path, f"'Min range:' must be in [0, max range), got {min_range:g}", mrow)
    if end <= start:
        raise DataError(path, f"'End angle:' {end:g} must exceed 'Start angle:' {start:g}", end_row)
    if "fov" in kv.items:
        fov, _, frow = kv.number("FOV", "degrees", positive=True)
        if abs(fov - (end - start)) > 1e-6 * max(1.0, abs(fov)):
            raise DataError(path, f"'FOV:' {fov:g} disagrees with end - start = {end - start:g}", frow)
    n = int(math.floor((end - start) / step + 1e-9)) + 1
    return LidarModel.from_fov(start, step, n, max_range=max_range, min_range=min_range)


def _read_baseline(path: Path) -> float:
    key = "Baseline of stereo cameras"
    kv = _KeyValues(path, (key,))
    b, unit, row = kv.number(key, "distance between the camera centres", positive=True)
    scale = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "meter": 1.0, "metre": 1.0, "": 1e-3}.get(unit)
    if scale is None:
        raise DataError(path, f"unknown baseline unit {unit!r} (expected mm, cm or m)", row)
    return b * scale


def _yaml_matrix(path: Path, fs, key: str, shape: tuple[int, int] | None) -> np.ndarray:
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        raise DataError(path, f"missing '{key}' (an !!opencv-matrix)")
    try:
        m = node.mat()
    except Exception as e:  # cv2.error: e.g. a bad "dt" or a data count that does not fit
        detail, _ = _cv2_parse_error(e)
        raise DataError(path, f"'{key}' is not a valid !!opencv-matrix: {detail}") from None
    if m is None:
        raise DataError(path, f"'{key}' is not an !!opencv-matrix")
    m = np.asarray(m, dtype=np.float64)
    if shape is not None and m.shape != shape:
        raise DataError(path, f"'{key}' expected a {shape[0]}x{shape[1]} matrix, "
                        f"got {m.shape[0]}x{m.shape[1] if m.ndim > 1 else 1}")
    if not np.all(np.isfinite(m)):
        raise DataError(path, f"'{key}' has non-finite values")
    return m


def _cv2_parse_error(e: BaseException) -> tuple[str, int | None]:
    """The parser's own words (and line) from an OpenCV FileStorage exception chain."""
    chain = []
    while e is not None and len(chain) < 5:
        chain.append(str(e))
        e = e.__cause__ or e.__context__
    for text in reversed(chain):
        m = re.search(r"\((\d+)\): ([^'\n]*)", text)
        if m:
            return m.group(2).strip(), int(m.group(1))
    for text in reversed(chain):
        m = re.search(r"error: \(-?\d+:[^)]*\) (.*?)(?: in function .*)?$", text.strip(), re.DOTALL)
        if m:
            return m.group(1).strip()[:200], None
    for text in reversed(chain):
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        if lines:
            return lines[-1][:200], None
    return "cv2.FileStorage failed", None


def read_camera_yaml(path: Path) -> CameraModel:
    """One ``left_camera.yaml`` / ``right_camera.yaml`` (OpenCV FileStorage YAML, ``%YAML:1.0``)."""
    import cv2

    path = Path(path)
    text = _read_text(path)
    first = text.lstrip("\ufeff").split("\n", 1)[0].strip()
    if not first.startswith("%YAML"):
        raise DataError(path, "missing the '%YAML:1.0' header line (expected an OpenCV FileStorage "
                        "YAML file)", 1)
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        opened = fs.isOpened()
    except Exception as e:  # cv2.error, or a SystemError wrapping it, depending on the binding
        detail, row = _cv2_parse_error(e)
        raise DataError(path, f"malformed OpenCV YAML: {detail}", row) from None
    if not opened:
        raise DataError(path, "malformed OpenCV YAML (cv2.FileStorage could not open it)")
    try:
        w_node, h_node = fs.getNode("image_width"), fs.getNode("image_height")
        if w_node.empty() or h_node.empty() or not (w_node.isInt() and h_node.isInt()):
            raise DataError(path, "missing integer 'image_width' / 'image_height'")
        width, height = int(w_node.real()), int(h_node.real())
        if width <= 0 or height <= 0:
            raise DataError(path, f"image size must be positive, got {width}x{height}")
        K = _yaml_matrix(path, fs, "camera_matrix", (3, 3))
        D = _yaml_matrix(path, fs, "distortion_coefficients", None).reshape(-1)
        R = _yaml_matrix(path, fs, "rectification_matrix", (3, 3))
        P = _yaml_matrix(path, fs, "projection_matrix", (3, 4))
        model_node = fs.getNode("distortion_model")
        model = "plumb_bob"
        if not model_node.empty() and not model_node.isNone():
            model = model_node.string() if model_node.isString() else ""
            if not model:
                raise DataError(path, "'distortion_model' must be a name such as plumb_bob")
    finally:
        fs.release()
    if model == "plumb_bob" and D.shape[0] != 5:
        raise DataError(path, f"'distortion_coefficients' expected 5 values for plumb_bob, "
                        f"got {D.shape[0]}")
    _check_rotation(path, R, None, "rectification_matrix")
    return CameraModel(width=width, height=height, K=K, D=D, R=R, P=P, distortion_model=model)


def _is_rectified(cam: CameraModel) -> bool:
    """The YAML of an already-rectified view: R = I, no distortion, K = P[:3, :3]."""
    return bool(np.array_equal(cam.R, np.eye(3)) and not np.any(cam.D)
                and np.array_equal(cam.K, cam.P[:, :3]))


def read_calibration(param_dir: Path) -> Calibration:
    """Read the KAIST ``param/`` directory.

    Required: ``Vehicle2Lidar.txt``, ``lidar_param.txt``, ``EncoderParameter.txt``,
    ``Vehicle2FOG.txt``. The stereo files (``Vehicle2Stereo.txt``, ``stereo_param.txt``, both
    YAMLs) are all-or-nothing: with none of them ``calibration.stereo`` is ``None``. The images
    are Bayer "BG"; they count as rectified only when both YAMLs say so exactly (identity
    rectification, zero distortion, ``K == P[:3, :3]``), as the simulator writes for its
    rectified renders; the real KAIST pair is not rectified.
    """
    param_dir = Path(param_dir)
    if not param_dir.is_dir():
        raise DataError(param_dir, "missing calibration directory (expected param/ with "
                        f"{', '.join(PARAM_FILES)})")
    lidar_ext = _read_extrinsic(param_dir / LIDAR_EXT_FILE)
    lidar = _read_lidar_param(param_dir / LIDAR_PARAM_FILE)
    encoder = _read_encoder_param(param_dir / ENCODER_FILE)
    fog = _read_extrinsic(param_dir / FOG_FILE)
    present = [f for f in _STEREO_FILES if (param_dir / f).exists()]
    stereo = None
    if present:
        missing = [f for f in _STEREO_FILES if f not in present]
        if missing:
            raise DataError(param_dir / missing[0], f"missing file (the stereo calibration needs "
                            f"{', '.join(_STEREO_FILES)}; found {', '.join(present)})")
        left = read_camera_yaml(param_dir / LEFT_YAML)
        right = read_camera_yaml(param_dir / RIGHT_YAML)
        baseline = _read_baseline(param_dir / STEREO_PARAM_FILE)
        fx, tx = right.P[0, 0], right.P[0, 3]
        if tx != 0.0 and fx > 0.0:
            b_p = -tx / fx
            if abs(b_p - baseline) > BASELINE_TOL * baseline:
                raise DataError(
                    param_dir / STEREO_PARAM_FILE,
                    f"baseline {baseline:.6g} m disagrees with {RIGHT_YAML}'s projection "
                    f"(-P[0,3]/P[0,0] = {b_p:.6g} m)",
                )
        stereo = StereoRig(left=left, right=right, baseline=baseline,
                           vehicle_from_left=_read_extrinsic(param_dir / STEREO_EXT_FILE),
                           bayer="BG", rectified=_is_rectified(left) and _is_rectified(right))
    return Calibration(vehicle_from_lidar=lidar_ext, lidar=lidar, encoder=encoder,
                       vehicle_from_fog=fog, stereo=stereo)


# --------------------------------------------------------------------------- writing


def _num(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` ("4096", "0.623479", "-0.335")."""
    x = float(x) + 0.0  # no "-0"
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _num_scaled(x: float, scale: float) -> str:
    """Shortest text ``s`` of ``x * scale`` with ``float(s) / scale == x`` (e.g. metres -> mm)."""
    y = float(x) * scale
    for p in range(1, 18):
        s = f"{y:.{p}g}"
        if float(s) / scale == float(x):
            return _num(float(s)) if "e" not in s else s
    return repr(y)


def _deg(x: float) -> str:
    return _num(float(f"{float(x):.10g}"))


def _extrinsic_text(title: str, units: str, ext: Extrinsic, trailer: str) -> str:
    R = np.asarray(ext.R, dtype=np.float64)
    T = np.asarray(ext.T, dtype=np.float64).reshape(3)
    rpy = np.rad2deg(matrix_to_rpy(R))
    lines = [
        title,
        f"RPY(roll/pitch/yaw = XYZ extrinsic, degree), R(rotation matrix), T(translation matrix{units})",
        "RPY: " + " ".join(_num(float(f"{v:.6g}")) for v in rpy),
        "R: " + " ".join(_num(v) for v in R.reshape(-1)) + " ",
        "T: " + " ".join(_num(v) for v in T),
    ]
    return "\n".join(lines) + "\n" + trailer


def _lidar_param_text(lidar: LidarModel) -> str:
    a = np.rad2deg(np.asarray(lidar.angles, dtype=np.float64))
    n = a.shape[0]
    if n < 2:
        raise ValueError("lidar_param.txt needs at least 2 beams")
    step = (a[-1] - a[0]) / (n - 1)
    if np.max(np.abs(a - (a[0] + step * np.arange(n)))) > 1e-7:
        raise ValueError("lidar_param.txt can only describe evenly spaced beams")
    start_s, step_s = _deg(a[0]), _deg(step)
    start, step_r = float(start_s), float(step_s)
    last = start + step_r * (n - 1)
    # The nicest end angle that still gives n beams (the real file says 185 for a last beam at 184.81).
    end = float(math.ceil(last - 1e-9))
    if not (int(math.floor((end - start) / step_r + 1e-9)) + 1 == n):
        end = float(f"{last:.10g}")
    lines = [
        f"FOV: {_deg(end - start)} (degree)",
        f"Start angle: {start_s} (degree)",
        f"End angle: {_deg(end)} (degree)",
        f"Angular resolution: {step_s} (degree)",
        f"Max range: {_num(lidar.max_range)} (meter)",
    ]
    if lidar.min_range > 0.0:
        lines.append(f"Min range: {_num(lidar.min_range)} (meter)")
    if lidar.no_return != 0.0:
        raise ValueError("the KAIST layout marks a lidar no-return with 0.0")
    return "\n".join(lines) + "\n\n* LiDAR rays with value 0.0 represent infinite range observations.\n"


def _yaml_value(v: float) -> str:
    v = float(v) + 0.0
    if v.is_integer() and abs(v) < 1e15:
        return f"{int(v)}."
    return f"{v:.16e}"


def _yaml_matrix_text(key: str, m: np.ndarray) -> str:
    m = np.atleast_2d(np.asarray(m, dtype=np.float64))
    vals = [_yaml_value(v) for v in m.reshape(-1)]
    out, line = [], "   data: ["
    for i, v in enumerate(vals):
        tok = v + ("," if i < len(vals) - 1 else "")
        if len(line) + 1 + len(tok) > 70 and i > 0:  # OpenCV's wrapping
            out.append(line)
            line = "      "
        line += " " + tok
    out.append(line + " ]")
    return (f"{key}: !!opencv-matrix\n   rows: {m.shape[0]}\n   cols: {m.shape[1]}\n   dt: d\n"
            + "\n".join(out) + "\n")


def _camera_yaml_text(cam: CameraModel, name: str) -> str:
    return (
        "%YAML:1.0\n---\n"
        f"image_width: {int(cam.width)}\nimage_height: {int(cam.height)}\ncamera_name: {name}\n"
        + _yaml_matrix_text("camera_matrix", cam.K)
        + f"distortion_model: {cam.distortion_model}\n"
        + _yaml_matrix_text("distortion_coefficients", np.asarray(cam.D).reshape(1, -1))
        + _yaml_matrix_text("rectification_matrix", cam.R)
        + _yaml_matrix_text("projection_matrix", cam.P)
    )


def write_calibration(param_dir: Path, calib: Calibration) -> None:
    """Write ``calib`` as the KAIST ``param/`` files (atomic writes, the real files' formats).

    ``read_calibration`` gives back the same numbers. Files of absent parts (no encoder, FOG or
    stereo in ``calib``) are not written. The format stores Bayer "BG" images, and a rig counts as
    rectified when its YAMLs say so (see ``read_calibration``; an unrectified rig whose YAMLs are
    those of rectified views reads back as rectified, which rectifies identically). A rig the files
    cannot describe is a ``ValueError``, not a silently different calibration.
    """
    s = calib.stereo
    if s is not None:
        if s.bayer != "BG":
            raise ValueError(f"the KAIST layout stores Bayer BG images, not bayer={s.bayer!r}")
        if s.rectified and not (_is_rectified(s.left) and _is_rectified(s.right)):
            raise ValueError(
                "stereo rig rectified=True but its cameras are not those of rectified views "
                "(R = I, D = 0, K = P[:3, :3]); the KAIST files cannot store that flag otherwise")
    param_dir = Path(param_dir)
    param_dir.mkdir(parents=True, exist_ok=True)
    write_text(param_dir / LIDAR_EXT_FILE, _extrinsic_text(
        "Lidar sensor (LMS511) extrinsic calibration parameter from vehicle", "",
        calib.vehicle_from_lidar, ""))
    write_text(param_dir / LIDAR_PARAM_FILE, _lidar_param_text(calib.lidar))
    if calib.encoder is not None:
        e = calib.encoder
        write_text(param_dir / ENCODER_FILE, (
            "Encoder calibrated parameter\n"
            f"Encoder resolution: {_num(e.resolution)}\n"
            f"Encoder left wheel diameter: {_num(e.d_left)}\n"
            f"Encoder right wheel diameter: {_num(e.d_right)}\n"
            f"Encoder wheel base: {_num(e.wheel_base)}\n"
            "\n* The encoder data is stored as [timestamp, left count, right count].\n"))
    if calib.vehicle_from_fog is not None:
        write_text(param_dir / FOG_FILE, _extrinsic_text(
            "FOG (Fiber Optic Gyro) extrinsic calibration parameter from vehicle", ", meter",
            calib.vehicle_from_fog,
            "\n* The sensor measurements are stored as [timestamp, delta roll, delta pitch, "
            "delta yaw] in radians.\n"))
    if calib.stereo is not None:
        s = calib.stereo
        write_text(param_dir / STEREO_EXT_FILE, _extrinsic_text(
            "Stereo camera (based on left camera) extrinsic calibration parameter from vehicle", "",
            s.vehicle_from_left, "\n"))
        with atomic_open(param_dir / STEREO_PARAM_FILE, "wb") as f:
            f.write(f"Baseline of stereo cameras: {_num_scaled(s.baseline, 1000.0)} (mm)\r\n"
                    .encode())
        write_text(param_dir / LEFT_YAML, _camera_yaml_text(s.left, "/stereo/left"))
        write_text(param_dir / RIGHT_YAML, _camera_yaml_text(s.right, "/stereo/right"))


# =========================================================================== CSV parsing

_OK, _E_COLS, _E_EMPTY, _E_NOT_INT, _E_NON_NUMERIC, _E_NONFINITE, _E_INT_RANGE, _NEED_ROOM = range(8)
_POW10 = np.array([10.0 ** i for i in range(23)])
_INT64_MAX = 9223372036854775807


@njit(cache=True, inline="always")
def _is_space(c):
    return c == 32 or c == 9 or c == 13


@njit(cache=True)
def _count_rows(buf):
    """Number of non-blank lines and the field count of the first one."""
    n = 0
    first_cols = 0
    content = False
    commas = 0
    for i in range(buf.shape[0]):
        c = buf[i]
        if c == 10:
            if content:
                if n == 0:
                    first_cols = commas + 1
                n += 1
            content = False
            commas = 0
        else:
            if c == 44:
                commas += 1
            if not _is_space(c):
                content = True
    if content:
        if n == 0:
            first_cols = commas + 1
        n += 1
    return n, first_cols


@njit(cache=True)
def _is_word(buf, s, e, word):
    if e - s != len(word):
        return False
    for k in range(e - s):
        c = buf[s + k]
        if c >= 65 and c <= 90:
            c += 32
        if c != ord(word[k]):
            return False
    return True


@njit(cache=True)
def _field_end(buf, s, n):
    """End of the field starting at ``s`` (next comma or line end), trailing blanks trimmed."""
    e = s
    while e < n and buf[e] != 44 and buf[e] != 10:
        e += 1
    while e > s and _is_space(buf[e - 1]):
        e -= 1
    return e


@njit(cache=True)
def _bad_field(buf, s, e):
    """Why the field ``buf[s:e]`` is not a number."""
    if s == e:
        return _E_EMPTY
    j = s + 1 if (buf[s] == 43 or buf[s] == 45) else s
    if _is_word(buf, j, e, "nan") or _is_word(buf, j, e, "inf") or _is_word(buf, j, e, "infinity"):
        return _E_NONFINITE
    return _E_NON_NUMERIC


@njit(cache=True)
def _scan_int(buf, i, n):
    """Integer at ``i``: (code, value, index after it); code -1 when there is no digit."""
    neg = False
    if i < n and (buf[i] == 43 or buf[i] == 45):  # + -
        neg = buf[i] == 45
        i += 1
    start = i
    v = 0
    while i < n:
        c = buf[i]
        if c < 48 or c > 57:
            break
        d = c - 48
        if v > (_INT64_MAX - d) // 10:
            return _E_INT_RANGE, 0, i
        v = v * 10 + d
        i += 1
    if i == start:
        return -1, 0, i
    if i < n and (buf[i] == 46 or buf[i] == 101 or buf[i] == 69):  # . e E: not an integer
        return _E_NOT_INT, 0, i
    return _OK, -v if neg else v, i


@njit(cache=True)
def _scan_float(buf, i, n):
    """Decimal number at ``i``: (code, value, exact, index after it); code -1 without digits.

    ``exact`` when the value is correctly rounded (Clinger's fast path: at most 2**53 as an
    integer mantissa and a power of ten within 1e+-22); otherwise within a few ulp.
    """
    neg = False
    if i < n and (buf[i] == 43 or buf[i] == 45):
        neg = buf[i] == 45
        i += 1
    mant = 0
    exp10 = 0
    digits = 0
    inexact = False
    while i < n:
        c = buf[i]
        if c < 48 or c > 57:
            break
        if mant < 100000000000000000:
            mant = mant * 10 + (c - 48)
        else:
            exp10 += 1
            if c != 48:
                inexact = True
        digits += 1
        i += 1
    if i < n and buf[i] == 46:
        i += 1
        while i < n:
            c = buf[i]
            if c < 48 or c > 57:
                break
            if mant < 100000000000000000:
                mant = mant * 10 + (c - 48)
                exp10 -= 1
            elif c != 48:
                inexact = True
            digits += 1
            i += 1
    if digits == 0:
        return -1, 0.0, True, i
    if i < n and (buf[i] == 101 or buf[i] == 69):
        j = i + 1
        eneg = False
        if j < n and (buf[j] == 43 or buf[j] == 45):
            eneg = buf[j] == 45
            j += 1
        if j >= n or buf[j] < 48 or buf[j] > 57:
            return _E_NON_NUMERIC, 0.0, True, j
        ex = 0
        while j < n and buf[j] >= 48 and buf[j] <= 57:
            if ex < 100000:
                ex = ex * 10 + (buf[j] - 48)
            j += 1
        exp10 += -ex if eneg else ex
        i = j
    if mant == 0:
        v = 0.0
    elif (not inexact) and mant <= 9007199254740992 and exp10 >= -22 and exp10 <= 22:
        v = float(mant)
        if exp10 >= 0:
            v = v * _POW10[exp10]
        else:
            v = v / _POW10[-exp10]
    else:  # the caller re-parses these exactly where it matters
        inexact = True
        v = float(mant)
        x = exp10
        while x > 22 and v < 1e308:
            v *= 1e22
            x -= 22
        while x < -22 and v > 0.0:
            v /= 1e22
            x += 22
        if x >= 0:
            v = v * _POW10[x] if x <= 22 else np.inf
        else:
            v = v / _POW10[-x] if x >= -22 else 0.0
        if v > 1.7976931348623157e308:
            nd = 0
            m = mant
            while m > 0:
                m //= 10
                nd += 1
            if nd + exp10 > 309:  # >= 1e309: certainly beyond float64
                return _E_NONFINITE, 0.0, True, i
            v = 1.7976931348623157e308  # near the limit: the exact re-parse decides
    return _OK, -v if neg else v, not inexact, i


@njit(cache=True)
def _parse_kernel(buf, n_int, ints, floats, lines, record, fb_rc, fb_span, i, line, r, nfb):
    """Fill ``ints`` (N, n_int) and ``floats`` (N, F) from comma-separated text ``buf``, one pass.

    Starts at byte ``i`` (line ``line``, row ``r``, ``nfb`` inexact fields recorded so far).
    Returns (code, rows, line, col, tok_start, tok_end, n_fallback, resume_at); on error
    ``line`` is the 1-based line, ``col`` the 0-based column (or the number of fields for a
    column-count error). With ``record``, inexact float fields are recorded in ``fb_rc`` (row,
    col) / ``fb_span`` (start, end); when those are full the kernel returns ``_NEED_ROOM`` and
    where to resume (the start of the current row) so that the caller can grow them.
    """
    n = buf.shape[0]
    ncols = n_int + floats.shape[1]
    cap = fb_rc.shape[0]
    while i < n:
        while i < n and _is_space(buf[i]):
            i += 1
        if i >= n:
            break
        if buf[i] == 10:  # blank line
            line += 1
            i += 1
            continue
        ls = i
        nfb_row = nfb
        col = 0
        while True:
            while i < n and (buf[i] == 32 or buf[i] == 9):
                i += 1
            fs = i
            if col >= ncols:
                total = col + 1
                while i < n and buf[i] != 10:
                    if buf[i] == 44:
                        total += 1
                    i += 1
                return _E_COLS, r, line, total, ls, i, nfb, 0
            if col < n_int:
                code, iv, i = _scan_int(buf, i, n)
                if code == _OK:
                    ints[r, col] = iv
            else:
                code, fv, exact, i = _scan_float(buf, i, n)
                if code == _OK:
                    floats[r, col - n_int] = fv
                    if record and not exact:
                        if nfb == cap:
                            return _NEED_ROOM, r, line, 0, 0, 0, nfb_row, ls
                        fb_rc[nfb, 0] = r
                        fb_rc[nfb, 1] = col - n_int
                        fb_span[nfb, 0] = fs
                        fb_span[nfb, 1] = i
                        nfb += 1
            if code != _OK:
                fe = _field_end(buf, fs, n)
                if code == -1:
                    code = _bad_field(buf, fs, fe)
                return code, r, line, col, fs, fe, nfb, 0
            while i < n and _is_space(buf[i]):
                i += 1
            if i < n and buf[i] == 44:
                i += 1
                col += 1
                continue
            if i >= n or buf[i] == 10:
                col += 1
                break
            fe = _field_end(buf, fs, n)  # junk after a number: "12abc", "1.2.3"
            return _bad_field(buf, fs, fe), r, line, col, fs, fe, nfb, 0
        if col != ncols:
            return _E_COLS, r, line, col, ls, i, nfb, 0
        if r < lines.shape[0]:
            lines[r] = line
        r += 1
        i += 1
        line += 1
    return _OK, r, line, 0, 0, 0, nfb, 0


@njit(cache=True)
def _gather_tokens(buf, spans, width):
    out = np.zeros((spans.shape[0], width), dtype=np.uint8)
    for k in range(spans.shape[0]):
        s = spans[k, 0]
        m = min(spans[k, 1] - s, width)
        for j in range(m):
            out[k, j] = buf[s + j]
    return out


class _Mapped:
    """A read-only uint8 view of a file (memory-mapped; an empty array for an empty file)."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self._f = open(path, "rb")
        except FileNotFoundError:
            raise DataError(path, "missing file") from None
        except IsADirectoryError:
            raise DataError(path, "is a directory, expected a CSV file") from None
        except OSError as e:
            raise DataError(path, f"cannot read: {e.strerror or e}") from None
        self._mm = None
        size = os.fstat(self._f.fileno()).st_size
        if size == 0:
            self.buf = np.zeros(0, dtype=np.uint8)
        else:
            if hasattr(mmap, "MAP_POPULATE"):  # Linux: fault the pages in at once
                self._mm = mmap.mmap(self._f.fileno(), 0, flags=mmap.MAP_SHARED | mmap.MAP_POPULATE,
                                     prot=mmap.PROT_READ)
            else:
                self._mm = mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ)
            self.buf = np.frombuffer(self._mm, dtype=np.uint8)

    def close(self) -> None:
        self.buf = None  # release the exported buffer before closing the map
        if self._mm is not None:
            try:
                self._mm.close()
            except BufferError:
                pass  # a view is still alive (e.g. in a traceback): closed when collected
            self._mm = None
        self._f.close()

    def __enter__(self) -> "_Mapped":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _token(buf: np.ndarray, s: int, e: int) -> str:
    t = bytes(buf[s:min(e, s + 40)]).decode("utf-8", "replace")
    return t + ("..." if e - s > 40 else "")


def _parse_csv(path: Path, n_int: int, n_float: int | None, float_dtype, columns: str):
    """Parse a headerless CSV: ``n_int`` leading integer columns then ``n_float`` float columns.

    ``n_float=None`` takes the count from the first row. ``columns`` describes the layout for
    error messages. Returns (ints (N, n_int) int64, floats (N, F), lines (N,) 1-based).
    """
    with _Mapped(path) as m:
        buf = m.buf
        n_rows, first_cols = _count_rows(buf)
        if n_rows == 0:
            raise DataError(path, f"no data rows (expected {columns})")
        if n_float is None:
            n_float = max(first_cols - n_int, 0)
            if n_float == 0:
                raise DataError(path, f"expected {columns}, got {first_cols} column(s)", 1)
        ncols = n_int + n_float
        ints = np.empty((n_rows, n_int), dtype=np.int64)
        floats = np.empty((n_rows, n_float), dtype=float_dtype)
        lines = np.empty(n_rows, dtype=np.int64)
        record = floats.dtype == np.float64  # float32 needs no exact re-parse
        fb_rc = np.empty((4096 if record else 0, 2), dtype=np.int64)
        fb_span = np.empty_like(fb_rc)
        i, line, r, nfb = 0, 1, 0, 0
        while True:
            code, r, line, col, ts, te, nfb, i = _parse_kernel(
                buf, n_int, ints, floats, lines, record, fb_rc, fb_span, i, line, r, nfb)
            if code != _NEED_ROOM:
                break
            grow = max(4096, fb_rc.shape[0])  # more inexact fields: double the room, resume
            fb_rc = np.concatenate([fb_rc, np.empty((grow, 2), dtype=np.int64)])
            fb_span = np.concatenate([fb_span, np.empty((grow, 2), dtype=np.int64)])
        if code != _OK:
            tok = _token(buf, ts, te)
            if code == _E_COLS:
                msg = f"expected {ncols} columns ({columns}), got {col}"
            elif code == _E_EMPTY:
                msg = f"column {col + 1} is empty"
            elif code == _E_NOT_INT and col == 0:
                msg = (f"time stamp {tok!r} is not an integer: KAIST time stamps are integer "
                       "nanoseconds (this looks like seconds)")
            elif code == _E_NOT_INT:
                msg = f"column {col + 1}: expected an integer, got {tok!r}"
            elif code == _E_NONFINITE:
                msg = (f"column {col + 1}: non-finite value {tok!r} (NaN, inf and values beyond "
                       "float64 are not allowed)")
            elif code == _E_INT_RANGE:
                msg = f"column {col + 1}: integer {tok!r} out of the int64 range"
            else:
                msg = f"column {col + 1}: non-numeric value {tok!r}"
            raise DataError(path, msg, line)
        if nfb and floats.dtype == np.float64:
            # fields outside the fast path: re-parse them exactly (vectorized strtod)
            width = int(np.max(fb_span[:nfb, 1] - fb_span[:nfb, 0]))
            raw = _gather_tokens(buf, fb_span[:nfb], width)
            exact = raw.view(f"S{width}").reshape(-1).astype(np.float64)
            floats[fb_rc[:nfb, 0], fb_rc[:nfb, 1]] = exact
            bad = ~np.isfinite(exact)
            if bad.any():
                k = int(np.argmax(bad))
                r, c = int(fb_rc[k, 0]), int(fb_rc[k, 1])
                s_, e_ = int(fb_span[k, 0]), int(fb_span[k, 1])
                raise DataError(path, f"column {n_int + c + 1}: non-finite value "
                                f"{_token(buf, s_, e_)!r} (beyond the float64 range)", int(lines[r]))
        del buf
    if floats.dtype != np.float64:
        bad = ~np.isfinite(floats)  # a float64 value beyond the float32 range
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise DataError(path, f"column {n_int + c + 1}: value out of the float32 range",
                            int(lines[r]))
    return ints, floats, lines


def _validate_times(path: Path, t: np.ndarray, lines: np.ndarray,
                    skipped: dict[str, int] | None) -> np.ndarray | None:
    """Check ns time stamps; returns the rows to keep (None = all) after dropping duplicates."""
    d = np.diff(t)
    back = d < 0
    if back.any():
        i = int(np.argmax(back)) + 1
        raise DataError(path, f"time stamp {int(t[i])} is earlier than the previous row's "
                        f"{int(t[i - 1])} (time stamps must not decrease)", int(lines[i]))
    if t.shape[0] and t[0] < 0:
        raise DataError(path, f"negative time stamp {int(t[0])} (expected nanoseconds)", int(lines[0]))
    if t.shape[0] < 2:
        return None
    pos = d[d > 0]
    if pos.size and np.median(pos) < MIN_NS_SPACING:
        i = int(np.argmax((d > 0) & (d < MIN_NS_SPACING))) + 1
        raise DataError(
            path,
            f"time stamps do not look like nanoseconds: median spacing {float(np.median(pos)):g} "
            f"(a 1 kHz sensor is 1e6 ns apart); seconds or milliseconds?",
            int(lines[i]),
        )
    dup = d == 0
    n_dup = int(dup.sum())
    if n_dup == 0:
        return None
    if skipped is not None:
        key = f"{path.name}:duplicate_timestamps"
        skipped[key] = skipped.get(key, 0) + n_dup
    return np.concatenate([[True], ~dup])


# --------------------------------------------------------------------------- cache


def _cache_file(path: Path) -> Path:
    return path.parent / CACHE_DIR / f"{path.name}.npz"


def _stat_key(path: Path, extra: int) -> np.ndarray | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return np.array([CACHE_VERSION, st.st_size, st.st_mtime_ns, extra], dtype=np.int64)


def _cache_load(path: Path, key: np.ndarray | None, names: tuple[str, ...]) -> dict | None:
    if key is None:
        return None
    cf = _cache_file(path)
    try:
        with np.load(cf, allow_pickle=False) as z:
            if not np.array_equal(z["key"], key):
                return None
            return {n: z[n] for n in (*names, "skipped")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def _cache_save(path: Path, key: np.ndarray | None, arrays: dict) -> None:
    if key is None or not np.array_equal(_stat_key(path, int(key[3])), key):
        return  # the file changed while we read it: do not cache what may be a mix
    try:
        _cache_file(path).parent.mkdir(exist_ok=True)
        save_npz(_cache_file(path), key=key, **arrays)
    except OSError:
        pass  # read-only data directory (or full disk): the cache is an optimization only


def _load_table(path: Path, *, cache: bool, extra: int, names: tuple[str, ...],
                skipped: dict[str, int] | None,
                parse: Callable[[], tuple[dict, int]]) -> dict:
    """Cached parse: ``parse()`` returns (arrays, duplicates dropped)."""
    path = Path(path)
    key = _stat_key(path, extra) if cache else None
    got = _cache_load(path, key, names)
    if got is None:
        arrays, n_skip = parse()
        if cache:
            _cache_save(path, key, {**arrays, "skipped": np.int64(n_skip)})
    else:
        n_skip = int(got.pop("skipped"))
        arrays = got
    if n_skip and skipped is not None:
        k = f"{path.name}:duplicate_timestamps"
        skipped[k] = skipped.get(k, 0) + n_skip
    return arrays


def _timed_rows(path: Path, n_int: int, n_float: int | None, dtype, columns: str):
    ints, floats, lines = _parse_csv(path, n_int, n_float, dtype, columns)
    counts: dict[str, int] = {}
    keep = _validate_times(path, ints[:, 0], lines, counts)
    if keep is not None:
        ints, floats, lines = ints[keep], floats[keep], lines[keep]
    return ints, floats, lines, sum(counts.values())


# --------------------------------------------------------------------------- CSV readers


def read_encoder(path: Path, *, skipped: dict[str, int] | None = None,
                 cache: bool = True) -> EncoderStream:
    """``encoder.csv``: ``t_ns, left ticks, right ticks`` (cumulative integer counts)."""
    path = Path(path)

    def parse():
        ints, _, _, n = _timed_rows(path, 3, 0, np.float64, "t_ns, left ticks, right ticks")
        return {"t": ints[:, 0].copy(), "ticks": ints[:, 1:].copy()}, n

    a = _load_table(path, cache=cache, extra=0, names=("t", "ticks"), skipped=skipped, parse=parse)
    return EncoderStream(t=a["t"], ticks=a["ticks"])


def read_fog(path: Path, *, skipped: dict[str, int] | None = None, cache: bool = True) -> FogStream:
    """``fog.csv``: ``t_ns, d_roll, d_pitch, d_yaw`` (rad increments per sample)."""
    path = Path(path)

    def parse():
        ints, floats, _, n = _timed_rows(path, 1, 3, np.float64, "t_ns, d_roll, d_pitch, d_yaw")
        return {"t": ints[:, 0].copy(), "delta": floats}, n

    a = _load_table(path, cache=cache, extra=0, names=("t", "delta"), skipped=skipped, parse=parse)
    return FogStream(t=a["t"], delta=a["delta"])


def read_lidar(path: Path, n_beams: int | None = None, *, skipped: dict[str, int] | None = None,
               cache: bool = True) -> LidarStream:
    """``lidar.csv``: ``t_ns`` + one range per beam (m, float32; 0.0 = no return).

    ``n_beams`` (from ``lidar_param.txt``) fixes the column count; ``None`` takes it from the
    first row. Negative ranges are errors; ranges above the max range are kept.
    """
    path = Path(path)
    columns = f"t_ns + {n_beams} ranges" if n_beams else "t_ns + one range per beam"

    def parse():
        ints, ranges, lines, n = _timed_rows(path, 1, n_beams, np.float32, columns)
        neg = ranges < 0
        if neg.any():
            r, c = np.argwhere(neg)[0]
            raise DataError(path, f"column {c + 2}: negative range {float(ranges[r, c]):g} m "
                            "(0.0 marks a no-return)", int(lines[r]))
        return {"t": ints[:, 0].copy(), "ranges": ranges}, n

    a = _load_table(path, cache=cache, extra=int(n_beams or -1), names=("t", "ranges"),
                    skipped=skipped, parse=parse)
    return LidarStream(t=a["t"], ranges=a["ranges"])


# --------------------------------------------------------------------------- CSV writers

_CHUNK = 8192


def _check_times_arg(t: np.ndarray, n: int, what: str) -> np.ndarray:
    t = np.asarray(t)
    if t.ndim != 1 or t.shape[0] != n or not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"{what}: t must be a 1-D integer (ns) array of length {n}")
    return t.astype(np.int64, copy=False)


def _write_rows(path: Path, t: np.ndarray, cols: np.ndarray, row_fmt: str) -> None:
    with atomic_open(path, "w") as f:
        for i in range(0, t.shape[0], _CHUNK):
            tt = t[i:i + _CHUNK].tolist()
            cc = cols[i:i + _CHUNK].tolist()
            f.write("".join(row_fmt % (a, *b) for a, b in zip(tt, cc)))


def write_encoder(path: Path, stream: EncoderStream) -> None:
    """Write ``encoder.csv`` (integers, atomically)."""
    ticks = np.asarray(stream.ticks)
    if ticks.ndim != 2 or ticks.shape[1] != 2 or not np.issubdtype(ticks.dtype, np.integer):
        raise ValueError("encoder: ticks must be an (N, 2) integer array")
    t = _check_times_arg(stream.t, ticks.shape[0], "encoder")
    _write_rows(Path(path), t, ticks.astype(np.int64, copy=False), "%d,%d,%d\n")


def write_fog(path: Path, stream: FogStream) -> None:
    """Write ``fog.csv`` with the shortest exact text of each increment (lossless, atomically)."""
    delta = np.asarray(stream.delta, dtype=np.float64)
    if delta.ndim != 2 or delta.shape[1] != 3:
        raise ValueError("fog: delta must be an (N, 3) array")
    if not np.all(np.isfinite(delta)):
        raise ValueError("fog: delta has non-finite values")
    t = _check_times_arg(stream.t, delta.shape[0], "fog")
    _write_rows(Path(path), t, delta, "%d,%r,%r,%r\n")


@njit(cache=True)
def _put_int(out, p, v):
    if v < 0:
        out[p] = 45
        p += 1
        v = -v
    k = 1
    x = v
    while x >= 10:
        x //= 10
        k += 1
    for j in range(k - 1, -1, -1):
        out[p + j] = 48 + v % 10
        v //= 10
    return p + k


@njit(cache=True)
def _format_fixed(t, vals, decimals, out):
    """Rows ``t,v0,v1,...`` with ``decimals`` fixed digits (round half even) into ``out``."""
    scale = 10.0 ** decimals
    unit = 1
    for _ in range(decimals):
        unit *= 10
    p = 0
    for r in range(t.shape[0]):
        p = _put_int(out, p, t[r])
        for c in range(vals.shape[1]):
            out[p] = 44
            p += 1
            q = np.int64(np.rint(np.float64(vals[r, c]) * scale))
            if q < 0:
                out[p] = 45
                p += 1
                q = -q
            p = _put_int(out, p, q // unit)
            if decimals > 0:
                out[p] = 46
                p += 1
                f = q % unit
                for j in range(decimals - 1, -1, -1):
                    out[p + j] = 48 + f % 10
                    f //= 10
                p += decimals
        out[p] = 10
        p += 1
    return p


def write_lidar(path: Path, stream: LidarStream, *, decimals: int = 3) -> None:
    """Write ``lidar.csv`` with ``decimals`` fixed digits per range (0.0 = no return, atomically)."""
    ranges = np.asarray(stream.ranges)
    if ranges.ndim != 2 or ranges.shape[1] < 1:
        raise ValueError("lidar: ranges must be an (M, B) array")
    if not np.all(np.isfinite(ranges)) or np.any(ranges < 0):
        raise ValueError("lidar: ranges must be finite and >= 0 (write 0.0 for a no-return)")
    decimals = int(decimals)
    if not 0 <= decimals <= 9:
        raise ValueError("lidar: decimals must be in 0..9")
    vmax = float(np.max(ranges)) if ranges.size else 0.0
    if vmax * 10.0 ** decimals >= 2.0 ** 62:
        raise ValueError("lidar: ranges too large for fixed-point text")
    t = _check_times_arg(stream.t, ranges.shape[0], "lidar")
    width = len(str(int(vmax))) + decimals + 3  # sign, point, comma
    with atomic_open(Path(path), "wb") as f:
        for i in range(0, t.shape[0], _CHUNK):
            tt = t[i:i + _CHUNK]
            rr = ranges[i:i + _CHUNK]
            out = np.empty(tt.shape[0] * (21 + rr.shape[1] * width), dtype=np.uint8)
            n = _format_fixed(tt, rr, decimals, out)
            f.write(out[:n].tobytes())


# =========================================================================== stereo images

_IMAGE_NAME = re.compile(r"^(\d+)\.png$", re.IGNORECASE)
_SIDES = ("stereo_left", "stereo_right")


def stereo_image_path(root: Path, side: str, t: int) -> Path:
    """``root/stereo_images/stereo_<side>/<t>.png`` for side ``left`` or ``right``."""
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return Path(root) / "stereo_images" / f"stereo_{side}" / f"{int(t)}.png"


def write_stereo_pair(root: Path, t: int, left: np.ndarray, right: np.ndarray) -> None:
    """Write one stored (raw Bayer, single-channel uint8) pair at time ``t`` ns, atomically."""
    for side, img in (("left", left), ("right", right)):
        img = np.asarray(img)
        if img.dtype != np.uint8 or img.ndim != 2:
            raise ValueError(f"stereo {side}: expected a single-channel uint8 (Bayer) image")
        save_png(stereo_image_path(root, side, t), img)


def _scan_images(d: Path) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if not d.is_dir():
        return out
    try:
        entries = sorted(os.scandir(d), key=lambda e: e.name)
    except OSError as e:
        raise DataError(d, f"cannot list: {e.strerror or e}") from None
    for entry in entries:
        if entry.name.startswith("."):
            continue
        m = _IMAGE_NAME.match(entry.name)
        if m is None or not entry.is_file():
            raise DataError(Path(entry.path), "unexpected entry: stereo images are named "
                            "<t_ns>.png with an integer nanosecond time stamp")
        t = int(m.group(1))
        if t in out:
            raise DataError(Path(entry.path), f"time stamp {t} already used by {out[t].name}")
        out[t] = Path(entry.path)
    return out


def list_stereo(root: Path, *, skipped: dict[str, int] | None = None) -> StereoStream | None:
    """Pair ``stereo_left/<t>.png`` with ``stereo_right/<t>.png`` by time stamp.

    An image without its partner is a counted skip (``skipped["stereo_left:unpaired"]`` /
    ``["stereo_right:unpaired"]``). Returns ``None`` when there is no pair (or no
    ``stereo_images/``).
    """
    sdir = Path(root) / "stereo_images"
    if not sdir.is_dir():
        return None
    left = _scan_images(sdir / _SIDES[0])
    right = _scan_images(sdir / _SIDES[1])
    common = sorted(set(left) & set(right))
    if skipped is not None:
        for side, imgs in zip(_SIDES, (left, right)):
            n = len(imgs) - len(common)
            if n:
                skipped[f"{side}:unpaired"] = skipped.get(f"{side}:unpaired", 0) + n
    if not common:
        return None
    return StereoStream(t=np.array(common, dtype=np.int64),
                        left=[left[t] for t in common], right=[right[t] for t in common])


# =========================================================================== the layout


def load_layout(root: Path, *, stereo: bool = True, cache: bool = True) -> Sequence:
    """Calibration + encoder, FOG, lidar (+ stereo pairs) of a KAIST layout; no ground truth."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "not a directory (expected a KAIST layout with sensor_data/ and param/)")
    for sub in ("sensor_data", "param"):
        if not (root / sub).is_dir():
            raise DataError(root / sub, "missing directory (a KAIST layout has sensor_data/ and param/)")
    calib = read_calibration(root / "param")
    sd = root / "sensor_data"
    skipped: dict[str, int] = {}
    encoder = read_encoder(sd / "encoder.csv", skipped=skipped, cache=cache)
    fog = read_fog(sd / "fog.csv", skipped=skipped, cache=cache)
    lidar = read_lidar(sd / "lidar.csv", n_beams=calib.lidar.n_beams, skipped=skipped, cache=cache)
    lo, hi = int(lidar.t[0]), int(lidar.t[-1])
    for name, s in (("encoder.csv", encoder), ("fog.csv", fog)):
        if int(s.t[-1]) < lo or int(s.t[0]) > hi:
            raise DataError(sd / name, f"time stamps [{int(s.t[0])}, {int(s.t[-1])}] do not overlap "
                            f"lidar.csv's [{lo}, {hi}]")
    pairs = list_stereo(root, skipped=skipped) if stereo else None
    if pairs is not None and calib.stereo is None:
        raise DataError(root / "param", f"stereo_images/ has image pairs but the stereo calibration "
                        f"({', '.join(_STEREO_FILES)}) is missing")
    return Sequence(name=root.resolve().name, calibration=calib, lidar=lidar, encoder=encoder,
                    fog=fog, stereo=pairs, source=root, skipped=skipped)


def write_layout(root: Path, sequence: Sequence) -> None:
    """Write ``param/`` and ``sensor_data/*.csv`` of ``sequence`` (stereo images: write_stereo_pair)."""
    root = Path(root)
    write_calibration(root / "param", sequence.calibration)
    sd = root / "sensor_data"
    if sequence.encoder is not None:
        write_encoder(sd / "encoder.csv", sequence.encoder)
    if sequence.fog is not None:
        write_fog(sd / "fog.csv", sequence.fog)
    write_lidar(sd / "lidar.csv", sequence.lidar)
