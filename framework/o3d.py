"""Import Open3D on machines without the system libusb (it ships in the ``libusb-package`` wheel)."""

from __future__ import annotations

import ctypes
import functools


@functools.lru_cache(maxsize=1)
def open3d():
    """Return the ``open3d`` module, preloading libusb-1.0 from ``libusb-package`` if needed."""
    try:
        import open3d as o3d  # noqa: F401

        return o3d
    except ImportError as first:
        if "libusb" not in str(first):
            raise
        try:
            import libusb_package

            path = libusb_package.get_library_path()
        except Exception:  # pragma: no cover - no wheel either
            raise ImportError(
                "open3d needs libusb-1.0: install the Debian package libusb-1.0-0 "
                "or the PyPI package libusb-package"
            ) from first
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        import open3d as o3d

        return o3d
