"""A whole ``pfslam.runner.run`` of one config (no outputs written), in a process of its own so
that its peak RSS is its own; prints one JSON line.

    python tools/benchlib/endtoend.py CONFIG [--set KEY=VALUE ...]

``bench.py --end-to-end CONFIG`` calls this; :func:`end_to_end` is that call.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pfslam import hookimpl

HERE = Path(__file__).resolve()
REPO = HERE.parents[2]


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB. Linux: ``VmHWM`` (the peak of this program's own
    address space; ``ru_maxrss`` also counts what a forking parent had resident before exec)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024 / 1e6
    except OSError:
        pass
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return ru / 1e6 if sys.platform == "darwin" else ru * 1024 / 1e6  # bytes / KiB


class _ObservationStages:
    """A run observer that keeps the run's filter, to read its observation's sub-stage timers
    (the likelihood-field matcher's ``stage_s``) once the run is over."""

    def __init__(self) -> None:
        self.filter = None

    @hookimpl
    def pfslam_run_start(self, info) -> None:
        self.filter = info.filter

    def per_scan_ms(self, scans: int) -> dict[str, float]:
        obs = getattr(getattr(self.filter, "c", None), "observation", None)
        stages = getattr(getattr(obs, "matcher", None), "stage_s", None) or {}
        return {name: 1e3 * v / max(scans, 1) for name, v in stages.items()}


def measure(config: str, overrides: list[str]) -> dict[str, Any]:
    """Run ``config`` through ``pfslam.runner.run`` and report its timing and memory."""
    from pfslam.config import load_config
    from pfslam.runner import run

    t0, c0 = time.perf_counter(), time.process_time()
    cfg, source = load_config(config, overrides)
    stages = _ObservationStages()
    result = run(cfg, source=source, write=False, observers=(stages,))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    m = result.metrics
    out = {"config": config, "overrides": overrides, "source": source, "dataset": m["dataset"],
           "scans": m["scans"], "particles": m["particles"], "observation": cfg.observation.name,
           "loop_closure": cfg.loop_closure.name, "wall_s": wall, "cpu_s": cpu,
           "load_average": os.getloadavg()[0], "timing": m["timing"],
           "weight_updates": m["weight_updates"], "resamples": m["resamples"],
           "peak_rss_MB": peak_rss_mb(), "observation_ms": stages.per_scan_ms(m["scans"])}
    acc = m.get("accuracy", {}).get("ate", {})
    if "rmse" in acc:
        out["ate_rmse_m"] = acc["rmse"]
    return out


# ``bench.py --all-configs``: one row per shipped config (the long simulator drives capped at
# 2,000 scans so that the set runs in minutes; CARMEN's Intel log also at 30 particles, the
# particle count GMapping is compared at; rbpf, a map per particle, at its 30 and at 100, and on
# the city loop at 30 from default.yaml, whose target is 5 ms per scan). ``rosbag`` is not in
# it: it needs a bag of your own (``pfslam convert`` writes one from any data set).
ALL_CONFIGS: tuple[str, ...] = (
    "default max_scans=2000",
    "sim-degraded max_scans=2000",
    "degraded max_scans=2000",
    "dead-reckoning max_scans=2000",
    "kaist-length max_scans=2000",
    "carmen",
    "carmen particles=30",
    "carmen dataset.params.path=../shared/data/carmen_radish_corrected/aces-corrected.log.gz",
    "carmen dataset.params.path=../shared/data/carmen_radish_corrected/freiburg-079-corrected.log.gz",
    "rbpf",
    "rbpf particles=100",
    "default max_scans=2000 particles=30 mapper.name=rbpf map_pose=best",
    "breezy-mines",
)


def parse_row(text: str) -> tuple[str, list[str]]:
    """``"CONFIG [KEY=VALUE ...]"`` (one ``--end-to-end`` value) -> config and its overrides."""
    parts = text.split()
    if not parts:
        raise SystemExit("--end-to-end: expected 'CONFIG [KEY=VALUE ...]', got an empty value")
    return parts[0], parts[1:]


def end_to_end(config: str, overrides: list[str], threads: int | None = None) -> dict[str, Any]:
    """:func:`measure` in a child process run from the repository root (where the shipped
    configs' relative data paths point from); its numba cache is the caller's."""
    if Path(config).is_file():
        config = str(Path(config).resolve())
    env = dict(os.environ)
    if threads:
        env["NUMBA_NUM_THREADS"] = str(threads)
    cmd = [sys.executable, str(HERE), config]
    for o in overrides:
        cmd += ["--set", o]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO)
    if r.returncode != 0:
        lines = (r.stderr or r.stdout or "failed").strip().splitlines()
        return {"config": config, "overrides": overrides, "error": lines[-1] if lines else "failed"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    os.environ.setdefault("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", "1")
    print(json.dumps(measure(a.config, a.overrides), default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
