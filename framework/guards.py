"""Guards against input that would hang or exhaust the machine: the memory limit of one grid or
table, and files that must be regular files (a FIFO or a device would block a reader forever).

The memory limit describes the machine, not the run, so it is not a config key (a config's hash
identifies its results, and the same run may be resumed on another machine). It is read from the
environment variable ``PFSLAM_MAX_MEMORY`` (``pfslam run --max-memory`` sets it, and worker
processes inherit it); by default it is 75 % of the machine's RAM (``MemTotal``).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path
from typing import IO

from pfslam.errors import ConfigError, DataError, PfslamError

MAX_MEMORY_ENV = "PFSLAM_MAX_MEMORY"
DEFAULT_RAM_SHARE = 0.75
_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1000, "kib": 1 << 10, "m": 1 << 20, "mb": 1000 ** 2,
          "mib": 1 << 20, "g": 1 << 30, "gb": 1000 ** 3, "gib": 1 << 30, "t": 1 << 40,
          "tb": 1000 ** 4, "tib": 1 << 40}


class ResourceError(PfslamError):
    """An allocation would exceed the memory limit; the message names what made it large."""


def parse_size(text: str, what: str = "--max-memory") -> int:
    """``"8GiB"``, ``"512M"``, ``"75%"`` (of RAM) or a number of bytes -> bytes."""
    s = str(text).strip().lower().replace(" ", "").replace("_", "")
    m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)(%|[kmgt]?i?b?)", s)
    if m is None or (m.group(2) not in _UNITS and m.group(2) != "%"):
        raise ConfigError(f"{what} {text!r}: expected a size such as 8GiB, 512MB, 75% (of RAM) "
                          "or a number of bytes")
    value = float(m.group(1))
    if m.group(2) == "%":
        if not 0 < value <= 100:
            raise ConfigError(f"{what} {text!r}: a share of RAM must be in (0, 100] %")
        return int(total_ram() * value / 100)
    n = int(value * _UNITS[m.group(2)])
    if n <= 0:
        raise ConfigError(f"{what} {text!r}: must be positive")
    return n


def total_ram() -> int:
    """The machine's RAM in bytes (``MemTotal``; sysconf where /proc is absent)."""
    try:
        with open("/proc/meminfo", "rb") as f:
            for line in f:
                if line.startswith(b"MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def max_memory() -> int:
    """The limit in bytes for one grid or table (``PFSLAM_MAX_MEMORY`` or 75 % of RAM)."""
    env = os.environ.get(MAX_MEMORY_ENV, "").strip()
    if env:
        return parse_size(env, MAX_MEMORY_ENV)
    return int(total_ram() * DEFAULT_RAM_SHARE)


def human(n: float) -> str:
    """``1536`` -> ``1.5 KiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} EiB"


def check_allocation(nbytes: float, what: str, cause: str) -> None:
    """Refuse to allocate ``nbytes`` for ``what`` past the limit; ``cause`` names the key or the
    data row that made it large."""
    limit = max_memory()
    if nbytes > limit:
        raise ResourceError(f"{cause}: {what} would take {human(nbytes)}, more than the memory "
                            f"limit of {human(limit)} (--max-memory or ${MAX_MEMORY_ENV})")


# --------------------------------------------------------------------------- regular files


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a regular file"


def check_regular(path: Path | str, expected: str = "a file", *, error=DataError) -> None:
    """Raise unless ``path`` is a regular file (following symlinks), without opening it.

    ``error`` is ``DataError`` (data files: ``DataError(path, message)``) or ``ConfigError``.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        _raise(error, p, f"no such file or directory (expected {expected})")
    except OSError as e:
        _raise(error, p, f"cannot read: {e.strerror or e}")
    if not stat.S_ISREG(st.st_mode):
        _raise(error, p, f"is {_kind(st.st_mode)}, expected {expected}")


def _raise(error, path: Path, message: str):
    if error is DataError:
        raise DataError(path, message)
    raise error(f"{path}: {message}")


def open_regular(path: Path | str, mode: str = "rb", expected: str = "a file", *,
                 error=DataError, **kwargs) -> IO:
    """Open a regular file for reading; a FIFO, device or socket is refused without blocking
    (the file is opened non-blocking and checked by its descriptor, so nothing is raced)."""
    p = Path(path)
    check_regular(p, expected, error=error)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        _raise(error, p, f"cannot read: {e.strerror or e}")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            _raise(error, p, f"is {_kind(st.st_mode)}, expected {expected}")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return open(fd, mode, closefd=True, **kwargs)
    except BaseException:
        os.close(fd)
        raise


class memory_limit:
    """``with memory_limit("8GiB"):`` sets ``PFSLAM_MAX_MEMORY`` (in bytes) for the block and the
    processes it starts, and restores it afterwards; ``None`` leaves it as it is."""

    def __init__(self, size: str | None):
        self.value = None if size is None else str(parse_size(size))

    def __enter__(self) -> "memory_limit":
        self.old = os.environ.get(MAX_MEMORY_ENV)
        if self.value is not None:
            os.environ[MAX_MEMORY_ENV] = self.value
        return self

    def __exit__(self, *exc) -> bool:
        if self.value is not None:
            if self.old is None:
                os.environ.pop(MAX_MEMORY_ENV, None)
            else:
                os.environ[MAX_MEMORY_ENV] = self.old
        return False
