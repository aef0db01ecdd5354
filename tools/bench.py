"""Benchmark of the real filter's per-scan stages, an N sweep, and whole runs of shipped configs.

    python tools/bench.py [--quick] [--json out.json]
    python tools/bench.py --particles 100,1000 --repeat 7 --scans 300 --threads 2
    python tools/bench.py --config sim-degraded --set dataset.params.preset=tiny
    python tools/bench.py --end-to-end default --end-to-end sim-degraded --e2e-set dataset.params.preset=tiny
    python tools/bench.py --no-sweep --end-to-end "carmen particles=30" --end-to-end kaist-length
    python tools/bench.py --no-sweep --no-startup --drive-km 0 --all-configs --json e2e.json
    python tools/bench.py --no-sweep --no-startup --drive-km 0 --end-to-end "rbpf particles=30" \
        --end-to-end "rbpf particles=100" --e2e-set 'dataset.params.odometry_noise={}'
    python tools/bench.py --no-sweep --no-startup --drive-km 0 \
        --end-to-end "default particles=30 mapper.name=rbpf map_pose=best"

N sweep. ``pfslam.filter.Filter`` runs on a config's data (default: ``configs/default.yaml`` on
the simulator's ``tiny`` preset, KAIST-like: 286 beams at 100 Hz, a weight update on every scan),
its components built through ``pfslam.filter.build_components`` and stepped as
``pfslam.runner.run`` steps it, for the first ``--scans`` scans, with N = 30, 100, 300, 1000,
3000 particles. Per scan, by the filter's own stage timers:

* ``predict``     the config's motion model
* ``project``     lidar ranges -> vehicle-frame endpoints
* ``correlate``   the observation model (+ the motion model's correction hook, normalization);
                  for the likelihood-field model also by sub-stage: the whole-cell ``search``,
                  the ``field`` refresh and the Gauss-Newton ``refine``
* ``resample``    weights, N_eff, the map pose and, when due, resampling
* ``map``         the mapper's update
* ``bookkeeping`` the ``pfslam_step_end`` hook and the loop (what the stages do not measure)

Each N runs ``--repeat`` times (after one discarded warm-up run); the table shows the median, the
JSON also min / max. ``err m`` is the run's largest distance from the data set's reference. A
linear fit of time against N (N = 100..3000) gives the cost per particle.

Also measured: a course-style implementation of the correlation and the map update (see
``benchlib/reference.py``; a speed reference, not the filter) against ours on the sweep's scans
and map; the start-up time with a cold and a warm numba cache; the mapper's memory after a long
synthetic city drive (``--drive-km``); and, with ``--end-to-end "CONFIG [KEY=VALUE ...]"``
(repeatable: one row per config), a whole ``pfslam.runner.run`` of each config in a process of
its own, from the repository root (ms per scan by stage, loop closure, peak RSS).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchlib.city import map_memory, startup
from benchlib.endtoend import ALL_CONFIGS, end_to_end, parse_row
from benchlib.filterbench import STAGES, fit, load_case, time_filter
from benchlib.reference import reference_comparison

DEFAULT_SWEEP_SET = ["dataset.params.preset=tiny"]


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer scans and repeats (~1 min)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument("--config", default="default",
                    help="config of the N sweep (a name under configs/ or a path; default: default)")
    ap.add_argument("--set", dest="overrides", action="append", default=None, metavar="KEY=VALUE",
                    help="override of the sweep's config, repeatable (default: "
                         f"{' '.join(DEFAULT_SWEEP_SET)})")
    ap.add_argument("--particles", default="30,100,300,1000,3000", help="comma-separated N")
    ap.add_argument("--scans", type=int, default=None, help="scans per timed run (default 200, quick 60)")
    ap.add_argument("--repeat", type=int, default=None, help="timed runs per N (default 5, quick 3)")
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--no-sweep", action="store_true", help="skip the N sweep and the reference")
    ap.add_argument("--no-startup", action="store_true", help="skip the cold/warm start-up runs")
    ap.add_argument("--drive-km", type=float, default=None,
                    help="length of the mapper-memory drive (default 8 km, quick 2 km; 0 skips)")
    ap.add_argument("--end-to-end", metavar="'CONFIG [KEY=VALUE ...]'", action="append", default=[],
                    help="also run CONFIG (with these overrides) through pfslam.runner.run (no "
                         "outputs); repeatable, one table row each")
    ap.add_argument("--all-configs", action="store_true",
                    help="an --end-to-end row for every shipped config (the set in "
                         "benchlib/endtoend.py ALL_CONFIGS; docs/benchmarks.md)")
    ap.add_argument("--e2e-set", action="append", default=[], metavar="KEY=VALUE",
                    help="override for every --end-to-end config, repeatable")
    return ap.parse_args(argv)


def sweep(case, ns: list[int], scans: int, repeat: int) -> dict[str, Any]:
    """The N sweep on ``case``; with several numba threads, also N = 100 forced onto all of
    them (the models score small particle sets on one thread, and the likelihood-field model
    larger ones too while one thread is faster: ``parallel_auto``)."""
    import numba

    out: dict[str, Any] = {"per_n": {}}
    time_filter(case, 10, min(scans, 20), 1)  # compile every kernel before timing
    for n in ns:
        r = time_filter(case, n, scans, repeat)
        out["per_n"][str(n)] = r
        print(f"  N={n:5d}: total {r['total']['median_ms']:.3f} ms/scan", flush=True)
    params = case.cfg.observation.params
    if numba.get_num_threads() > 1 and 100 in ns and "parallel_min_particles" in params:
        forced = {"parallel_min_particles": 1}
        if "parallel_auto" in params:
            forced["parallel_auto"] = False
        out["n100_all_threads"] = time_filter(case, 100, scans, repeat, observation_params=forced)
    fit_ns = [n for n in ns if 100 <= n <= 3000]
    out["fit"] = {}
    if len(fit_ns) >= 2:
        for key in ("correlate", "total"):
            out["fit"][key] = fit(fit_ns, [out["per_n"][str(n)][key]["median_ms"] for n in fit_ns])
    return out


def print_sweep(res: dict[str, Any], case, repeat: int, threads: int, layer: str) -> None:
    ns = [int(n) for n in res["per_n"]]
    scans = res["per_n"][str(ns[0])]["scans"] if ns else 0
    print(f"\nper-scan cost, ms: {case.label} ({case.cfg.observation.name}, {case.cfg.mapper.name} "
          f"{case.cfg.mapper.params.get('resolution')} m), median of {repeat} runs x {scans} scans; "
          f"{threads} numba threads ({layer}); err = largest distance from the reference")
    print(f"{'N':>6} " + " ".join(f"{s:>11}" for s in STAGES)
          + f" {'total':>9} {'scans/s':>8} {'min-max':>13} {'err m':>6}")
    for n in ns:
        r = res["per_n"][str(n)]
        tot = r["total"]
        err = r["max_position_error_m"]
        print(f"{n:6d} " + " ".join(f"{r[s]['median_ms']:11.3f}" for s in STAGES)
              + f" {tot['median_ms']:9.3f} {1e3 / tot['median_ms']:8.0f}"
              f" {tot['min_ms']:6.2f}-{tot['max_ms']:<6.2f} "
              + (f"{err:6.2f}" if err is not None else f"{'-':>6}"))
    for n in ns:
        sub = res["per_n"][str(n)].get("observation_stages") or {}
        if sub:
            share = res["per_n"][str(n)].get("parallel_share")
            print(f"{'':6s}   correlate of N={n}: " + ", ".join(
                f"{name} {v['median_ms']:.3f}" for name, v in sub.items())
                + (f"; on all threads: {100 * share:.0f}% of the kernel calls"
                   if share is not None else ""))
    forced = res.get("n100_all_threads")
    if forced is not None:
        par = case.cfg.observation.params["parallel_min_particles"]
        print(f"(the observation runs on one thread below N={par}; N=100 forced onto {threads} "
              f"threads: "
              f"correlate {forced['correlate']['median_ms']:.3f} ms "
              f"[{forced['correlate']['min_ms']:.3f}-{forced['correlate']['max_ms']:.3f}], "
              f"total {forced['total']['median_ms']:.3f} ms)")
    for k, f in res["fit"].items():
        print(f"fit {k:9s}: {f['per_particle_us']:.2f} us/particle + {f['intercept_ms']:.3f} ms "
              f"(N {f['range'][0]}..{f['range'][1]})")


def print_reference(ref: dict[str, Any]) -> None:
    c, m = ref["correlate_ms"], ref["map_ms"]
    print(f"\ncourse-style reference (N={ref['particles']}, {ref['scans']} scans of the sweep's data, "
          f"{ref['points_per_scan']:.0f} points/scan, 9x9 window):")
    print(f"  correlation  ours {c['ours']:.3f} ms   course {c['course']:.1f} ms   "
          f"speedup {c['speedup']:.0f}x   (same best scores: {ref['correlation_scores_agree']})")
    if m is not None:
        print(f"  map update   ours {m['ours']:.3f} ms   course {m['course']:.1f} ms   "
              f"speedup {m['speedup']:.0f}x")


def print_end_to_end(rows: list[dict[str, Any]]) -> None:
    print("\nend to end (pfslam.runner.run, one process per config; ms per scan by stage):")
    print(f"{'config':<24} {'scans':>6} {'N':>5} " + " ".join(f"{s[:7]:>7}" for s in STAGES)
          + f" {'scans/s':>8} {'load s':>7} {'loop s':>7} {'lc s':>6} {'cpu s':>7} {'RSS MB':>7}")
    for r in rows:
        name = r["config"] + (" *" if r.get("overrides") else "")
        if "error" in r:
            print(f"{name:<24} failed: {r['error']}")
            continue
        t = r["timing"]
        ms = t["per_scan_ms"]
        print(f"{name:<24} {r['scans']:6d} {r['particles']:5d} "
              + " ".join(f"{ms[s]:7.3f}" for s in STAGES)
              + f" {t['scans_per_s']:8.0f} {t['load_s']:7.2f} {t['loop_s']:7.2f}"
              + (f" {t['loop_closure_s']:6.2f}" if "loop_closure_s" in t else f" {'-':>6}")
              + f" {r.get('cpu_s', float('nan')):7.1f} {r['peak_rss_MB']:7.0f}")
    for r in rows:
        sub = r.get("observation_ms") or {}
        if sub:
            print(f"({r['config']}{' *' if r.get('overrides') else ''}: correlate by sub-stage, ms "
                  "per scan: " + ", ".join(f"{k} {v:.3f}" for k, v in sub.items()) + ")")
    for r in rows:
        if r.get("overrides"):
            print(f"(* {r['config']}: {' '.join(r['overrides'])})")


def main(argv: list[str] | None = None) -> int:
    args = _args(argv)
    os.environ.setdefault("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", "1")
    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    repeat = args.repeat or (3 if args.quick else 5)
    scans = args.scans or (60 if args.quick else 200)
    ns = [int(v) for v in args.particles.split(",") if v.strip()]
    overrides = DEFAULT_SWEEP_SET if args.overrides is None else args.overrides
    results: dict[str, Any] = {}
    case = None
    if not args.no_sweep:
        t0 = time.perf_counter()
        case = load_case(args.config, overrides)
        print(f"sweep: {case.label}, {len(case.seq.lidar.t)} scans in the data, {scans} timed "
              f"(load {case.load_s:.1f} s, setup {time.perf_counter() - t0:.1f} s)", flush=True)
        results["sweep"] = sweep(case, ns, scans, repeat)
        results["reference"] = reference_comparison(case, scans, 3 if args.quick else 10)
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel region ran (one thread)
        layer = "none"
    st = {} if args.no_startup else startup()
    drive_km = args.drive_km if args.drive_km is not None else (2.0 if args.quick else 8.0)
    mem: dict[str, Any] = {}
    if drive_km > 0:
        from pfslam.manager import load_plugins

        reg = load_plugins().registry
        mapper_spec = case.cfg.mapper if case is not None else {"name": "logodds", "params": {}}
        if case is None or mapper_spec.name == "logodds":
            mem = map_memory(lambda: reg.build("mapper", mapper_spec, np.random.default_rng(0)),
                             drive_km)
    rows = []
    for text in (list(ALL_CONFIGS) if args.all_configs else []) + args.end_to_end:
        config, row_sets = parse_row(text)
        rows.append(end_to_end(config, row_sets + args.e2e_set, args.threads))

    results.update({
        "machine": {"python": platform.python_version(), "numba": numba.__version__,
                    "numpy": np.__version__, "cpu_count": os.cpu_count(),
                    "numba_threads": numba.get_num_threads(), "threading_layer": layer,
                    "platform": platform.platform(), "load_average": os.getloadavg()[0]},
        "setup": {"quick": args.quick, "repeat": repeat, "scans_per_run": scans,
                  "config": None if case is None else case.source, "overrides": overrides,
                  "dataset": None if case is None else case.seq.name,
                  "resolved_config": None if case is None else case.cfg.model_dump(mode="json")},
        "startup": st, "map_memory": mem, "end_to_end": rows,
    })

    if case is not None:
        print_sweep(results["sweep"], case, repeat, numba.get_num_threads(), layer)
        print_reference(results["reference"])
    for k, d in st.items():
        if "error" in d:
            print(f"startup {k}: failed: {d['error']}")
        else:
            print(f"startup {k:10s}: process {d['process_wall_s']:.2f} s (import {d['import_s']:.2f} s, "
                  f"first map update {d['first_map_update_s']:.2f} s, first correlation "
                  f"{d['first_correlation_s']:.2f} s)")
    if mem:
        print(f"map memory, {mem['drive_km']:g} km synthetic drive ({mem['scans']} scans, "
              f"{mem['map_ms_per_scan']:.3f} ms/scan): {mem['tiles']} tiles = {mem['tiles_MB']:.0f} MB "
              f"({mem['area_seen_km2']:.2f} km2 seen; pool {mem['tile_pool_MB']:.0f} MB), bitmap "
              f"{mem['bitmap_MB']:.0f} MB {tuple(mem['bitmap_shape'])} + known cells "
              f"{mem['known_MB']:.0f} MB, grid() {mem['grid_MB']:.0f} MB; bench process peak RSS "
              f"{mem['peak_rss_MB']:.0f} MB")
    if rows:
        print_end_to_end(rows)
    if args.json:
        from pfslam.results import write_json

        write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
