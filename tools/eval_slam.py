"""Accuracy of pfslam against dead reckoning on the simulator (issue: SLAM core targets), as a sweep.

    python tools/eval_slam.py [--seeds 0 1 2 3] [--profiles degraded kaist] [--preset city-loop]
                              [--particles 100] [--set KEY=VALUE ...] [--filter-seed 0]
                              [--out runs/eval_slam] [--workers N | --scheduler tcp://HOST:PORT]
                              [--json out.json]

For every noise profile and world seed, the simulated drive is run by the filter configured for
that profile's sensors (FILTER_CONFIG: configs/default.yaml for the navigation-grade ``kaist``
sensors, configs/sim-degraded.yaml for the ``degraded`` ones) and, by the sweep, as dead reckoning
on the same input with the same mapper (so the two maps compare cell for cell). The matrix is a
sweep spec (written to OUT/spec.yaml and run by ``pfslam.sweep``: resumable, on Dask); this script
only prints the table: ATE RMSE (unaligned: both start at the true first pose), the ratio, the
occupied-cell precision / recall of both maps against the true grid, and the targets: degraded --
filter ATE <= DR/4 and <= 1.0 m; kaist -- filter ATE <= DR + half a cell. The filter seed is
``--filter-seed`` for every drive (the world seed varies the data set).

The same matrix on the held-out world seeds 100-109: ``pfslam sweep tools/sweeps/sim-validation.yaml``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from pfslam import config as cfgmod
from pfslam.results import write_json, write_text
from pfslam.sweep import run_sweep

# the filter's config per noise profile (the motion model's noise is the sensors' own)
FILTER_CONFIG = {"kaist": "default", "degraded": "sim-degraded", "none": "default"}


def spec_of(profiles: list[str], seeds: list[int], preset: str, particles: int | None,
            sets: list[str], filter_seed: int) -> dict:
    extra = {}
    for s in sets:
        parts, value = cfgmod.parse_override(s)
        extra[".".join(parts)] = [value] if isinstance(value, list) else value
    if particles is not None:
        extra["particles"] = particles
    return {
        "name": "eval-slam",
        "datasets": [{"label": f"{preset}-{p}",
                      "dataset": {"name": "sim", "params": {"preset": preset, "noise": p,
                                                            "seed": list(seeds)}},
                      "configs": [FILTER_CONFIG.get(p, "default")]} for p in profiles],
        "set": {"output.map_png": False, **extra},
        "seeds": [filter_seed],
        "metric": "ate_rmse",
    }


def _num(x: float | None) -> str:
    return "-" if x is None or x != x else f"{x:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3], help="world seeds")
    ap.add_argument("--profiles", nargs="+", default=["degraded", "kaist"])
    ap.add_argument("--preset", default="city-loop")
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra filter override")
    ap.add_argument("--filter-seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/eval_slam"))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    args.out.mkdir(parents=True, exist_ok=True)
    spec = args.out / "spec.yaml"
    write_text(spec, yaml.safe_dump(spec_of(args.profiles, args.seeds, args.preset, args.particles,
                                            args.sets, args.filter_seed), sort_keys=False))
    res = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers)
    print(f"{'profile':9} {'seed':>4} {'DR ATE':>8} {'PF ATE':>8} {'PF/DR':>6} {'DR prec':>7} "
          f"{'PF prec':>7} {'DR rec':>7} {'PF rec':>7}  target")
    ok_all = True
    out_rows = []
    for r in res.rows:
        profile, seed = r["dataset"].rsplit("-", 1)[1], r["data.seed"]
        if r["status"] != "ok" or r.get("dr_ate_rmse") is None:
            print(f"{profile:9} {seed:>4} {r['status']}: {r.get('error')}")
            ok_all = False
            continue
        pf, dr = r["ate_rmse"], r["dr_ate_rmse"]
        ratio = pf / dr if dr > 0 else float("inf")
        cell = cfgmod.RunConfig.model_validate(
            yaml.safe_load((Path(r["run_dir"]) / "config.yaml").read_text())).mapper.params
        if profile == "degraded":
            ok = pf <= dr / 4 and pf <= 1.0
        else:
            ok = pf <= dr + cell["resolution"] / 2
        ok_all &= ok
        out_rows.append({**r, "ratio": ratio, "ate_target_met": ok})
        print(f"{profile:9} {seed:>4} {dr:>8.3f} {pf:>8.3f} {ratio:>6.2f} {_num(r['dr_map_precision']):>7} "
              f"{_num(r['map_precision']):>7} {_num(r['dr_map_recall']):>7} {_num(r['map_recall']):>7}  "
              f"{'met' if ok else 'NOT met'}", flush=True)
    print(f"table: {res.out / 'results.csv'}")
    if args.json:
        write_json(args.json, {"rows": out_rows, "all_targets_met": ok_all})
    return 0


if __name__ == "__main__":
    sys.exit(main())
