"""The stereo images of the KAIST layout: ``stereo_images/stereo_left|stereo_right/<t_ns>.png``.

The images are stored raw (8-bit Bayer BG). ``read_stereo_image`` is :mod:`pfslam.images`'s
reader, which the texture pass uses too.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.images import read_stereo_image  # noqa: F401  (part of this module's API)
from pfslam.results import save_png
from pfslam.types import StereoStream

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
