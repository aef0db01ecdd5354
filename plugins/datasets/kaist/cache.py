"""The binary cache of parsed CSVs: ``<dir>/.pfslam-cache/<file>.npz``.

An entry is keyed by the source file's size and ``mtime_ns`` (plus the cache format version and
one caller-chosen integer, e.g. the expected beam count), so a changed file is parsed again. When
the directory cannot be written the cache is skipped: it is an optimization only.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from pfslam.results import save_npz

CACHE_DIR = ".pfslam-cache"
CACHE_VERSION = 1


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


def load_table(path: Path, *, cache: bool, extra: int, names: tuple[str, ...],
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
