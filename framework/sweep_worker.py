"""What a sweep runs on a Dask worker: the data check, one cell, one dead-reckoning run.

These functions take and return plain data (dicts of JSON values), so that they pickle by
reference to this module on any worker with pfslam installed. A cell never raises: its failure is
its row's ``status`` and ``error``.
"""

from __future__ import annotations

import hashlib
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

_PLUGINS = None  # one plugin manager per worker process, loaded on first use


def _plugins():
    global _PLUGINS
    if _PLUGINS is None:
        from pfslam.manager import load_plugins

        _PLUGINS = load_plugins()
    return _PLUGINS


# --------------------------------------------------------------------------- data check


def fingerprint(path: Path) -> str:
    """The content of a data file (sha256), or of a directory (every file's relative path and
    size, and the content of those up to 1 MB): equal on every machine holding the same data,
    unlike modification times."""
    h = hashlib.sha256()
    if path.is_dir():
        for root, dirs, files in os.walk(path):
            dirs.sort()
            for name in sorted(files):
                f = Path(root) / name
                size = f.stat().st_size
                h.update(f"{f.relative_to(path)}\0{size}\0".encode())
                if size <= 1 << 20:
                    h.update(f.read_bytes())
    else:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return "sha256:" + h.hexdigest()[:16]


def check_data(paths: list[str], out_dir: str, numba_threads: int = 1) -> dict[str, Any]:
    """Run on every worker: each path readable (its fingerprint, and the dataset spec a plugin
    detects, as ``pfslam run --data`` does), and ``out_dir`` writable."""
    res: dict[str, Any] = {"paths": {}, "out_error": None}
    _limit_threads(numba_threads)
    import pfslam.runner  # noqa: F401  (the imports and plugins load here, not in the first cell)

    _plugins()
    for p in paths:
        path = Path(p)
        try:
            if not path.exists():
                raise FileNotFoundError(2, "no such file or directory")
            fp = fingerprint(path)
            detected = _plugins().call("pfslam_detect_dataset", path=path)
            res["paths"][p] = {"fingerprint": fp, "detected": detected, "error": None}
        except OSError as e:
            res["paths"][p] = {"fingerprint": None, "detected": None, "error": e.strerror or str(e)}
    try:
        cells = Path(out_dir) / "cells"
        cells.mkdir(parents=True, exist_ok=True)
        probe = cells / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        res["out_error"] = e.strerror or str(e)
    return res


# --------------------------------------------------------------------------- memory


def _rss_bytes() -> int:
    import psutil  # a dependency of distributed

    return int(psutil.Process().memory_info().rss)


class PeakRss:
    """The peak resident memory of this process during a block.

    On Linux the kernel's high-water mark (VmHWM) is reset at the start (``/proc/self/clear_refs``
    ``5``) and read at the end: exact, and the cell's own peak rather than the worker's lifetime
    maximum (``ru_maxrss``). Elsewhere a thread samples the RSS every 10 ms (it can miss a spike
    shorter than that). Either way it is the whole worker process: its baseline (interpreter,
    imports, the Dask worker) is in ``rss_start``.
    """

    def __enter__(self) -> "PeakRss":
        self.rss_start = _rss_bytes()
        self.peak = self.rss_start
        self._stop = None
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self.method = "vmhwm"
        except OSError:
            self.method = "sampled-10ms"
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.wait(0.01):
            self.peak = max(self.peak, _rss_bytes())

    def __exit__(self, *exc) -> bool:
        if self._stop is not None:
            self._stop.set()
            self._thread.join()
            self.peak = max(self.peak, _rss_bytes())
        else:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("VmHWM:"):
                        self.peak = int(line.split()[1]) * 1024
        return False


# --------------------------------------------------------------------------- rows


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def metrics_row(m: dict[str, Any]) -> dict[str, Any]:
    """A run's metrics.json as the sweep's row columns."""
    acc, ma, tm = m.get("accuracy", {}), m.get("map_accuracy") or {}, m.get("timing", {})
    sps = tm.get("scans_per_s")
    return {
        "scans": m.get("scans"),
        "particles": m.get("particles"),
        "ate_rmse": _get(acc, "ate", "rmse"),
        "ate_aligned_rmse": _get(acc, "ate_aligned", "rmse"),
        "rpe_trans_rmse": _get(acc, "rpe_10m", "trans", "rmse"),
        "rpe_rot_deg_rmse": _get(acc, "rpe_10m", "rot_deg", "rmse"),
        "map_precision": ma.get("precision"),
        "map_recall": ma.get("recall"),
        "map_precision_1cell": ma.get("precision_1cell"),
        "map_recall_1cell": ma.get("recall_1cell"),
        "ms_per_scan": 1e3 / sps if sps else None,
        "load_s": tm.get("load_s"),
        "total_s": tm.get("total_s"),
        "metric_errors": "; ".join(f"{k}: {v}" for k, v in acc.get("errors", {}).items()) or None,
    }


def _announce(topic: str, key: str) -> str:
    """Tell the client that ``key`` started (its progress bar's running count); the worker's
    address for the row."""
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):  # called outside a worker (tests, a local call)
        return "local"
    w.log_event(topic, {"key": key})
    return w.address


def _limit_threads(n: int) -> None:
    """numba's thread count, set through its environment before the kernels' modules first
    import numba in this worker process (the first task on every worker is the data check, which
    calls this before it imports pfslam's modules); later calls find it set."""
    if "numba" not in sys.modules:
        os.environ["NUMBA_NUM_THREADS"] = str(max(1, n))


def _run(payload: dict[str, Any]) -> dict[str, Any]:
    t0 = time.perf_counter()
    row: dict[str, Any] = {"status": "ok", "error": None,
                           "worker": _announce(payload["topic"], payload["key"])}
    mem = PeakRss()
    try:
        _limit_threads(payload["numba_threads"])
        from pfslam import config as cfgmod
        from pfslam.runner import run

        cfg = cfgmod.RunConfig.model_validate(payload["config"])
        plugins = _plugins()
        with mem:
            t_run = time.perf_counter()
            try:
                # the sweep owns its cell directories: a cell that failed before is run again
                res = run(cfg, source=payload["source"], plugins=plugins, out_dir=payload["run_dir"],
                          force=True)
            finally:
                row["run_s"] = time.perf_counter() - t_run  # the run with its outputs written
        row.update(metrics_row(res.metrics))
    except Exception as e:
        from pfslam.errors import RunInterrupted

        row["status"] = "interrupted" if isinstance(e, RunInterrupted) else "failed"
        row["error"] = f"{type(e).__name__}: {e}"
    if hasattr(mem, "method"):
        row.update(peak_rss_mb=mem.peak / 2**20, rss_start_mb=mem.rss_start / 2**20,
                   rss_method=mem.method)
    row.update(run_dir=payload["run_dir"], cell_s=time.perf_counter() - t0,
               finished=time.strftime("%Y-%m-%dT%H:%M:%S"))
    return row


def run_cell(payload: dict[str, Any]) -> dict[str, Any]:
    """One cell: ``pfslam.runner.run`` on its resolved config into its run directory."""
    return _run(payload)


def run_dead_reckoning(payload: dict[str, Any]) -> dict[str, Any]:
    """Dead reckoning on one cell input (its config with the noise and the weighting off)."""
    row = _run(payload)
    keep = ("status", "error", "ate_rmse", "ate_aligned_rmse", "map_precision", "map_recall",
            "total_s", "run_dir", "worker")
    return {k: row.get(k) for k in keep}
