"""Evaluate pfslam on real laser logs: the CARMEN corrected logs and the BreezySLAM Mines log.

    python tools/eval_carmen.py [--data ../shared/data] [--out runs/eval_carmen] [--workers N]
                                [--logs intel,aces,freiburg-079] [--seeds 0,1,2] [--particles 30,100]
                                [--conditions raw,raw+noise,logged+noise] [--no-breezy]
    python tools/eval_carmen.py --logs csail,belgioioso,infinite-corridor,freiburg-campus \
                                --conditions raw+noise --no-breezy    # logs no config was tuned on

For each CARMEN log (config ``configs/carmen-<key>.yaml``):

(a) **Reference map**: the ``logodds`` mapper (built from the registry) fed with the corrected
    (reference) poses -> ``<log>-reference.png`` and its crispness.
(b) **Odometry conditions** -- what the filter is given:

    * ``raw``: the genuine wheel odometry (the carmen dataset's ``odometry: raw``, which undoes the
      re-anchoring of the logged ODOM lines at each corrected pose);
    * ``raw+noise``: the same, corrupted by the protocol of
      ``pfslam.plugins.datasets.odometry_noise`` (defaults, corruption seed 0: the data set is fixed,
      the filter seed varies);
    * ``logged+noise``: the ODOM lines as logged (they carry GMapping's corrections: dead reckoning
      on them stays within ~0.07 m of the reference) plus the protocol.

    The matrix (log x condition x particle count x filter seed, and the Mines log) is a
    ``pfslam sweep`` spec written to ``--out``/spec.yaml and run on Dask (``--workers``,
    ``--scheduler``; resumable: the same command skips finished cells). The sweep adds dead
    reckoning on each input (the same runner, 1 particle, no motion noise, no weighting). ATE:
    RMSE of the SE(2)-aligned translation error against the reference (the rows'
    ``ate_aligned_rmse``). This script adds what the sweep does not compute: reference maps,
    crispness and the PNGs, from the cells' run directories.

For the Mines log (``configs/breezy-mines.yaml``, no reference): the map from wheel odometry alone
vs pfslam's, PNGs of both and their crispness.

**Crispness** is computed from our own ray counts, independent of the mapper's clamped log-odds:
each beam with a valid return is traced (Bresenham, 5 cm cells) from the lidar to its end point;
per cell, ``H`` = end points in it, ``M`` = beams passing through it.

* ``hits_in_free`` = sum of ``H`` over cells with ``M > H``, divided by the sum of ``H``: the share of
  end points that land where more beams passed through than ended -- i.e. on what the rest of the
  map sees as free space. Lower is crisper; a blurred or doubled map has walls in free space.
* ``conflict`` = cells with ``H > 0`` and ``M > 0`` / cells with ``H > 0`` or ``M > 0``: the share of
  touched cells that are both hit and passed through.

Both are lower for better poses (compare rows of one log; absolute values depend on the log: even
the reference poses leave grazing rays, people and glass). Results: a table on stdout and
``eval_carmen.json`` in ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

import yaml

from pfslam import config as cfgmod
from pfslam.geometry import ScanProjector
from pfslam.manager import load_plugins
from pfslam.render import map_image
from pfslam.results import read_tum, save_png, write_json, write_text
from pfslam.results import load_run
from pfslam.sweep import run_sweep
from pfslam.types import Sequence, Trajectory

REPO = Path(__file__).resolve().parents[1]
LOGS = {  # key -> (config, data file); the training logs
    "intel": ("carmen.yaml", "carmen_radish_corrected/intel-corrected.log.gz"),
    "aces": ("carmen.yaml", "carmen_radish_corrected/aces-corrected.log.gz"),
    "freiburg-079": ("carmen.yaml", "carmen_radish_corrected/freiburg-079-corrected.log.gz"),
}
#: logs no config was tuned on, run with carmen.yaml too (what ``pfslam run --data`` starts a
#: CARMEN log from); their timestamps are broken, so odometry is associated by line order
OTHER_LOGS = {key: ("carmen.yaml", f"carmen_radish_corrected/{key}-corrected.log.gz")
              for key in ("csail", "belgioioso", "infinite-corridor", "freiburg-campus", "orebro")}
BREEZY = ("breezy-mines.yaml", "breezyslam_mines/exp1.dat")
CONDITIONS = {  # condition -> (the carmen dataset's odometry, corruption: None = the sweep's, False = off)
    "raw": ("raw", False),
    "raw+noise": ("raw", None),
    "logged+noise": ("logged", None),
}
CRISP_RES = 0.05


# --------------------------------------------------------------------------- crispness


@njit(cache=True)
def _count_rays(poses, px, py, starts, origin, x0, y0, res, hits, passes):
    rows, cols = hits.shape
    for k in range(poses.shape[0]):
        c = np.cos(poses[k, 2])
        s = np.sin(poses[k, 2])
        ox = poses[k, 0] + c * origin[0] - s * origin[1]
        oy = poses[k, 1] + s * origin[0] + c * origin[1]
        r0 = int(np.floor((oy - y0) / res))
        c0 = int(np.floor((ox - x0) / res))
        for j in range(starts[k], starts[k + 1]):
            wx = poses[k, 0] + c * px[j] - s * py[j]
            wy = poses[k, 1] + s * px[j] + c * py[j]
            r1 = int(np.floor((wy - y0) / res))
            c1 = int(np.floor((wx - x0) / res))
            dr = abs(r1 - r0)
            dc = abs(c1 - c0)
            sr = 1 if r1 > r0 else -1
            sc = 1 if c1 > c0 else -1
            err = dc - dr
            r = r0
            cc = c0
            while r != r1 or cc != c1:
                if 0 <= r < rows and 0 <= cc < cols:
                    passes[r, cc] += 1
                e2 = 2 * err
                if e2 > -dr:
                    err -= dr
                    cc += sc
                if e2 < dc:
                    err += dc
                    r += sr
            if 0 <= r1 < rows and 0 <= c1 < cols:
                hits[r1, c1] += 1


def crispness(poses: np.ndarray, points: list[np.ndarray], origin: np.ndarray,
              res: float = CRISP_RES) -> dict[str, float]:
    """Ray-count crispness of the scans ``points`` (vehicle frame) placed at ``poses``."""
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    allp = np.concatenate(points) if points else np.zeros((0, 2))
    starts = np.zeros(len(points) + 1, dtype=np.int64)
    starts[1:] = np.cumsum([p.shape[0] for p in points])
    reach = max(float(np.max(np.hypot(allp[:, 0], allp[:, 1]))) if allp.size else 0.0, 1.0) + 1.0
    lo = poses[:, :2].min(axis=0) - reach
    hi = poses[:, :2].max(axis=0) + reach
    shape = (int(np.ceil((hi[1] - lo[1]) / res)), int(np.ceil((hi[0] - lo[0]) / res)))
    hits = np.zeros(shape, dtype=np.int32)
    passes = np.zeros(shape, dtype=np.int32)
    _count_rays(poses, np.ascontiguousarray(allp[:, 0]), np.ascontiguousarray(allp[:, 1]), starts,
                np.asarray(origin, dtype=np.float64), float(lo[0]), float(lo[1]), res, hits, passes)
    hit = hits > 0
    touched = hit | (passes > 0)
    return {
        "hits_in_free": float(hits[passes > hits].sum() / max(int(hits.sum()), 1)),
        "conflict": float(np.count_nonzero(hit & (passes > 0)) / max(int(np.count_nonzero(touched)), 1)),
        "hit_cells": int(np.count_nonzero(hit)),
    }


# --------------------------------------------------------------------------- helpers


def scan_points(cfg: cfgmod.RunConfig, seq: Sequence) -> tuple[list[np.ndarray], np.ndarray]:
    s = cfg.scan
    proj = ScanProjector(seq.calibration, min_range=s.min_range, max_range=s.max_range,
                         z_min=s.z_min, z_max=s.z_max, free_range=0.0, beam_stride=s.beam_stride)
    return [proj(int(t), r).points for t, r in zip(seq.lidar.t, seq.lidar.ranges)], proj


def reference_map(plugins, cfg: cfgmod.RunConfig, seq: Sequence):
    """The configured mapper fed with the reference poses."""
    mapper = plugins.registry.build("mapper", cfg.mapper, np.random.default_rng(0))
    s = cfg.scan
    proj = ScanProjector(seq.calibration, min_range=s.min_range, max_range=s.max_range,
                         z_min=s.z_min, z_max=s.z_max, free_range=s.free_range, beam_stride=s.beam_stride)
    for t, r, pose in zip(seq.lidar.t, seq.lidar.ranges, seq.reference.poses):
        mapper.update(pose, proj(int(t), r))
    return mapper.grid()


def summary(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(a)), "mean": float(np.mean(a)), "min": float(np.min(a)),
            "max": float(np.max(a))}


# --------------------------------------------------------------------------- the matrix


def sweep_spec(logs: list[str], data: Path, seeds: list[int], particles: list[int],
               conditions: list[str], breezy: bool) -> dict[str, Any]:
    """The evaluation matrix as a ``pfslam sweep`` spec: one data set per log and condition."""
    datasets = []
    for key in logs:
        cfg_name, rel = {**LOGS, **OTHER_LOGS}[key]
        for cond in conditions:
            odometry, corruption = CONDITIONS[cond]
            datasets.append({"label": f"{key}/{cond}", "configs": [cfg_name], "corruption": corruption,
                             "dataset": {"name": "carmen",
                                         "params": {"path": str(data / rel), "odometry": odometry}}})
    if breezy:
        datasets.append({"label": "mines", "configs": [BREEZY[0]], "corruption": False,
                         "dataset": {"name": "breezy", "params": {"path": str(data / BREEZY[1])}}})
    return {"name": "eval-carmen", "datasets": datasets, "seeds": seeds,
            "set": {"particles": particles, "output.map_png": False},
            # the data set is fixed (corruption seed 0), the filter seed varies
            "corruption": {"seeds": [0]}}


def _dead_reckoning(out: Path, row: dict[str, Any]) -> Trajectory:
    return read_tum(out / "dead_reckoning" / row["dr_key"] / "trajectory.tum")


def _pfslam_runs(rows, out: Path, points, proj, ref, png_prefix: str, particles: list[int],
                 dr: Trajectory | None) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for n in particles:
        runs = []
        for r in sorted((r for r in rows if r["particles"] == n), key=lambda r: r["seed"]):
            if r["status"] != "ok":
                raise SystemExit(f"{r['dataset']} N={n} seed {r['seed']}: {r['error']}")
            _, traj, grid = load_run(r["run_dir"])
            run = {"seed": int(r["seed"]), "crispness": crispness(traj.poses, points, proj.origin),
                   "wall_s": r["run_s"], "scans_per_s": 1e3 / r["ms_per_scan"]}
            if ref is not None:
                run["ate_rmse"] = r["ate_aligned_rmse"]
            else:
                run["end_offset_from_odometry_m"] = float(np.hypot(*(traj.poses[-1, :2] - dr.poses[-1, :2])))
            if not runs:
                save_png(out / f"{png_prefix}-N{n}-seed{r['seed']}.png",
                         map_image(grid, traj, ref if ref is not None else dr))
            runs.append(run)
        res[str(n)] = {"runs": runs, "hits_in_free": summary([r["crispness"]["hits_in_free"] for r in runs])}
        if ref is not None:
            res[str(n)]["ate_rmse"] = summary([r["ate_rmse"] for r in runs])
    return res


def analyse(plugins, rows, out: Path, logs, conditions, particles, data: Path) -> dict[str, Any]:
    """Reference maps, crispness and the summaries, from the sweep's rows and run directories."""
    results: dict[str, Any] = {"carmen": {}}
    for key in logs:
        cfg_name, rel = {**LOGS, **OTHER_LOGS}[key]
        cfg, _ = cfgmod.load_config(REPO / "configs" / cfg_name, [f"dataset.params.path={data / rel}"])
        seq = plugins.registry.build("dataset", cfg.dataset).load()
        points, proj = scan_points(cfg, seq)
        ref = seq.reference
        save_png(out / f"{key}-reference.png", map_image(reference_map(plugins, cfg, seq), None, ref))
        entry: dict[str, Any] = {"scans": int(len(seq.lidar.t)), "path_length_m": ref.path_length(),
                                 "reference_map": {"crispness": crispness(ref.poses, points, proj.origin),
                                                   "png": f"{key}-reference.png"}, "conditions": {}}
        for cond in conditions:
            rs = [r for r in rows if r["dataset"] == f"{key}/{cond}"]
            dr = _dead_reckoning(out, rs[0])
            entry["conditions"][cond] = {
                "dead_reckoning": {"ate_rmse": rs[0]["dr_ate_aligned_rmse"],
                                   "crispness": crispness(dr.poses, points, proj.origin)},
                "pfslam": _pfslam_runs(rs, out, points, proj, ref, f"{key}-{cond}", particles, None),
            }
        results["carmen"][key] = entry
    mines = [r for r in rows if r["dataset"] == "mines"]
    if mines:
        cfg, _ = cfgmod.load_config(REPO / "configs" / BREEZY[0], [f"dataset.params.path={data / BREEZY[1]}"])
        seq = plugins.registry.build("dataset", cfg.dataset).load()
        points, proj = scan_points(cfg, seq)
        dr = _dead_reckoning(out, mines[0])
        save_png(out / "mines-odometry.png", map_image(load_run(out / "dead_reckoning" / mines[0]["dr_key"])[2], dr))
        results["breezy"] = {
            "scans": int(len(seq.lidar.t)),
            "odometry": {"crispness": crispness(dr.poses, points, proj.origin),
                         "path_length_m": dr.path_length(), "png": "mines-odometry.png"},
            "pfslam": _pfslam_runs(mines, out, points, proj, None, "mines-pfslam", particles, dr),
        }
    return results


def print_table(results: dict[str, Any], particles: list[int]) -> None:
    print("\nATE RMSE (m, SE(2)-aligned, vs the GMapping-corrected reference); pfslam: median [min-max] "
          "over seeds; crispness hits_in_free (lower = crisper)")
    head = f"{'log':14s} {'condition':13s} {'dead reck.':>10s} " + " ".join(
        f"{'pfslam N=' + str(n):>24s}" for n in particles)
    print(head)
    print("-" * len(head))
    for key, r in results.get("carmen", {}).items():
        print(f"{key:14s} {'(reference)':13s} {'':>10s} {'':24s} hits_in_free "
              f"{r['reference_map']['crispness']['hits_in_free']:.3f}")
        for cond, e in r["conditions"].items():
            cells = []
            for n in particles:
                a = e["pfslam"][str(n)]["ate_rmse"]
                cells.append(f"{a['median']:7.3f} [{a['min']:.2f}-{a['max']:.2f}]")
            print(f"{'':14s} {cond:13s} {e['dead_reckoning']['ate_rmse']:10.3f} "
                  + " ".join(f"{c:>24s}" for c in cells))
    b = results.get("breezy")
    if b:
        print(f"\nmines (no reference): hits_in_free odometry {b['odometry']['crispness']['hits_in_free']:.3f}; "
              + ", ".join(f"pfslam N={n} median {b['pfslam'][str(n)]['hits_in_free']['median']:.3f}"
                          for n in particles))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "eval_carmen")
    ap.add_argument("--logs", default=",".join(LOGS),
                    help=f"comma-separated; also {', '.join(OTHER_LOGS)} (no config tuned on them)")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--particles", default="30,100")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--no-breezy", action="store_true")
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (default: one per core)")
    ap.add_argument("--scheduler", default=None, help="a running Dask scheduler, tcp://HOST:PORT")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    particles = [int(n) for n in a.particles.split(",")]
    conditions = [c for c in a.conditions.split(",") if c]
    for c in conditions:
        if c not in CONDITIONS:
            ap.error(f"unknown condition {c!r}; choose from {', '.join(CONDITIONS)}")
    logs = [k for k in a.logs.split(",") if k]
    for k in logs:
        if k not in LOGS and k not in OTHER_LOGS:
            ap.error(f"unknown log {k!r}; choose from {', '.join([*LOGS, *OTHER_LOGS])}")
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    spec = a.out / "spec.yaml"
    write_text(spec, yaml.safe_dump(sweep_spec(logs, a.data.resolve(), seeds, particles, conditions,
                                               not a.no_breezy), sort_keys=False))
    res = run_sweep(spec, a.out, scheduler=a.scheduler, workers=a.workers)
    results: dict[str, Any] = {"seeds": seeds, "particles": particles,
                               **analyse(load_plugins(), res.rows, a.out, logs, conditions, particles,
                                         a.data.resolve())}
    results["wall_s"] = time.perf_counter() - t0
    write_json(a.out / "eval_carmen.json", results)
    print_table(results, particles)
    print(f"\nwrote {a.out / 'eval_carmen.json'}, {a.out / 'results.csv'} and PNGs "
          f"({results['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
