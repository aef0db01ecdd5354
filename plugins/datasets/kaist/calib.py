"""The KAIST ``param/`` directory: reading and writing the calibration files.

::

    EncoderParameter.txt   resolution (ticks per revolution), wheel diameters, wheel base
    Vehicle2FOG.txt        FOG extrinsic (RPY, R, T)
    Vehicle2Lidar.txt      lidar extrinsic (RPY, R, T)
    Vehicle2Stereo.txt     left camera extrinsic (RPY, R, T)
    lidar_param.txt        FOV, start / end angle, angular resolution, max (and min) range
    stereo_param.txt       baseline of the stereo cameras (mm)
    left_camera.yaml, right_camera.yaml   OpenCV FileStorage camera models (K, D, R, P)

Every violation is a ``DataError`` naming the file (and the 1-based line where there is one).
The writer reproduces the real files' formats, atomically, and the reader gives back the same
numbers.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.guards import open_regular
from pfslam.results import atomic_open, write_text
from pfslam.types import (
    Calibration,
    CameraModel,
    EncoderModel,
    Extrinsic,
    LidarModel,
    StereoRig,
    rpy_to_matrix,
)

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
STEREO_FILES = (STEREO_EXT_FILE, STEREO_PARAM_FILE, LEFT_YAML, RIGHT_YAML)

ROTATION_TOL = 1e-4  # |R R^T - I| and |det R - 1|
RPY_TOL = 5e-3  # max |rpy_to_matrix(RPY) - R| element (the files round to ~6 digits)
BASELINE_TOL = 0.01  # relative: stereo_param.txt vs -P_right[0,3] / P_right[0,0]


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
    if not os.path.lexists(path):
        raise DataError(path, "missing file")
    try:
        with open_regular(path, "rb") as f:  # a FIFO or device: refused, never opened
            return f.read()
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


def is_rectified(cam: CameraModel) -> bool:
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
    present = [f for f in STEREO_FILES if (param_dir / f).exists()]
    stereo = None
    if present:
        missing = [f for f in STEREO_FILES if f not in present]
        if missing:
            raise DataError(param_dir / missing[0], f"missing file (the stereo calibration needs "
                            f"{', '.join(STEREO_FILES)}; found {', '.join(present)})")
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
                           bayer="BG", rectified=is_rectified(left) and is_rectified(right))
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
        if s.rectified and not (is_rectified(s.left) and is_rectified(s.right)):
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
