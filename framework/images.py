"""Reading stored stereo images (8-bit Bayer or BGR PNGs), checked against the rig's calibration.

The framework's texture pass reads every frame with :func:`read_stereo_image`; dataset plugins
(the KAIST layout, the simulator) store their frames so that it reads them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.types import StereoRig


def _decode(path: Path) -> np.ndarray:
    """The image as stored (``cv2.IMREAD_UNCHANGED``), or a ``DataError`` saying why not."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)  # no extra copy of the file's bytes
    if img is not None:
        return img
    # cv2.imread does not say why (and cannot open some non-ASCII paths): read the bytes ourselves
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise DataError(path, "missing image") from None
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise DataError(path, "not a readable image (corrupt or not a PNG)")
    return img


def read_stereo_image(path: str | Path, rig: StereoRig, side: str | None = None) -> np.ndarray:
    """One stored image, as stored (``cv2.IMREAD_UNCHANGED``): ``(H, W)`` uint8 Bayer.

    ``side`` ("left"/"right") picks the camera whose size is checked; by default it is taken
    from the directory name (``stereo_right`` -> right, otherwise left). For a rig without a
    Bayer pattern a 3-channel (OpenCV BGR) image is expected.
    """
    path = Path(path)
    if side is None:
        side = "right" if path.parent.name == "stereo_right" else "left"
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    cam = rig.right if side == "right" else rig.left
    img = _decode(path)
    if img.dtype != np.uint8:
        raise DataError(path, f"expected an 8-bit image, got {img.dtype}")
    if rig.bayer:
        if img.ndim != 2:
            raise DataError(path, f"expected a single-channel Bayer {rig.bayer} image, got "
                            f"{img.shape[2]} channels")
    elif img.ndim != 3 or img.shape[2] != 3:
        raise DataError(path, "expected a 3-channel colour image")
    h, w = img.shape[:2]
    if (w, h) != (cam.width, cam.height):
        raise DataError(path, f"image is {w}x{h}, the {side} camera's calibration says "
                        f"{cam.width}x{cam.height}")
    return img
