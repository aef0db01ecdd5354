"""Accuracy of pfslam against dead reckoning on the simulator (issue: SLAM core targets).

    python tools/eval_slam.py [--seeds 0 1 2 3] [--profiles degraded kaist] [--preset city-loop]
                              [--particles 100] [--json out.json] [--set KEY=VALUE ...]

For every noise profile and seed: the same simulated drive (world, route and sensor noise from
the seed) is run once as dead reckoning (configs/dead-reckoning.yaml) and once with the filter
configured for that profile's sensors (FILTER_CONFIG: configs/default.yaml for the navigation-grade
``kaist`` sensors, configs/sim-degraded.yaml for the ``degraded`` ones: the motion noise describes
the sensors), and the table reports ATE RMSE (unaligned: both start at the true first
pose), the ratio, and the occupied-cell precision / recall of both maps against the true grid
(dead reckoning maps at the filter's resolution, so that the two are compared cell for cell);
where the config has a loop closure (sim-degraded.yaml), "no LC" is the ATE of the filter's own
trajectory before it. Targets: degraded -- filter ATE <= DR/4 and <= 1.0 m; kaist -- filter ATE <= DR + half a cell.
"""

from __future__ import annotations

import argparse
import sys
import time

from pfslam import config as cfgmod
from pfslam.manager import load_plugins
from pfslam.runner import run


# the filter's config per noise profile (the motion model's noise is the sensors' own)
FILTER_CONFIG = {"kaist": "default", "degraded": "sim-degraded", "none": "default"}


def overrides(profile: str, seed: int, preset: str, extra: list[str]) -> list[str]:
    return [f"seed={seed}", f"dataset.params.seed={seed}", f"dataset.params.noise={profile}",
            f"dataset.params.preset={preset}", "output.map_png=false", *extra]


def filter_resolution(profile: str, extra: list[str]) -> float:
    """The map resolution the filter's config (with the user's overrides) runs at."""
    cfg, src = cfgmod.load_config(FILTER_CONFIG.get(profile, "default"), overrides(profile, 0, "tiny", extra))
    cfg = cfgmod.resolve(cfg, load_plugins().registry, src)  # the mapper's own default if unset
    return float(cfg.mapper.params["resolution"])


def one(config: str, profile: str, seed: int, preset: str, particles: int | None, extra: list[str]):
    ov = overrides(profile, seed, preset, extra)
    if particles is not None and config != "dead-reckoning":
        ov.append(f"particles={particles}")
    cfg, src = cfgmod.load_config(config, ov)
    t0 = time.perf_counter()
    res = run(cfg, source=src, plugins=load_plugins(), write=False)
    m = res.metrics
    return {
        "ate_rmse": m["accuracy"]["ate"]["rmse"],
        "ate_aligned_rmse": m["accuracy"].get("ate_aligned", {}).get("rmse"),
        # with a loop closure: the filter's own trajectory, before the correction
        "filter_ate_rmse": m.get("accuracy_filter", {}).get("ate", {}).get("rmse"),
        "precision": m["map_accuracy"]["precision"],
        "recall": m["map_accuracy"]["recall"],
        "precision_1cell": m["map_accuracy"]["precision_1cell"],
        "recall_1cell": m["map_accuracy"]["recall_1cell"],
        "resolution": m["map"]["resolution"],
        "loop_s": m["timing"]["loop_s"],
        "wall_s": time.perf_counter() - t0,
        "path_m": res.sequence.reference.path_length() if res.sequence.reference is not None else None,
    }


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--profiles", nargs="+", default=["degraded", "kaist"])
    ap.add_argument("--preset", default="city-loop")
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra filter override")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    rows = []
    print(f"{'profile':9} {'seed':>4} {'path m':>7} {'DR ATE':>8} {'PF ATE':>8} {'PF/DR':>6} "
          f"{'DR prec':>7} {'PF prec':>7} {'DR rec':>7} {'PF rec':>7} {'no LC':>6}  target")
    ok_all = True
    for profile in args.profiles:
        # dead reckoning maps at the filter's resolution: the precision / recall of the two maps
        # are compared cell for cell
        res = filter_resolution(profile, args.sets)
        for seed in args.seeds:
            dr = one("dead-reckoning", profile, seed, args.preset, None, [f"mapper.params.resolution={res}"])
            pf = one(FILTER_CONFIG.get(profile, "default"), profile, seed, args.preset, args.particles, args.sets)
            ratio = pf["ate_rmse"] / dr["ate_rmse"] if dr["ate_rmse"] > 0 else float("inf")
            if profile == "degraded":
                ok = pf["ate_rmse"] <= dr["ate_rmse"] / 4 and pf["ate_rmse"] <= 1.0
            else:
                ok = pf["ate_rmse"] <= dr["ate_rmse"] + pf["resolution"] / 2
            ok_map = pf["precision"] >= dr["precision"] or pf["recall"] >= dr["recall"]
            ok_all &= ok
            rows.append({"profile": profile, "seed": seed, "dead_reckoning": dr, "filter": pf,
                         "ratio": ratio, "ate_target_met": ok, "map_better": ok_map})
            print(f"{profile:9} {seed:>4} {dr['path_m']:>7.0f} {dr['ate_rmse']:>8.3f} {pf['ate_rmse']:>8.3f} "
                  f"{ratio:>6.2f} {dr['precision']:>7.3f} {pf['precision']:>7.3f} {dr['recall']:>7.3f} "
                  f"{pf['recall']:>7.3f} {_num(pf['filter_ate_rmse']):>6}  {'met' if ok else 'NOT met'}",
                  flush=True)
    if args.json:
        from pfslam.results import write_json

        write_json(args.json, {"rows": rows, "all_targets_met": ok_all})
    return 0


if __name__ == "__main__":
    sys.exit(main())
