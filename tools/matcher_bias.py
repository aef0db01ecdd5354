"""How far, and which way, the configured scan matcher pulls a pose that is already right.

    python tools/matcher_bias.py CONFIG [--set KEY=VALUE ...] [--window 100] [--json out.json]
    python tools/matcher_bias.py configs/carmen.yaml
    python tools/matcher_bias.py configs/sim-degraded.yaml --set max_scans=3000

The mapper is fed with the data set's reference poses (the simulator's ground truth, a CARMEN
log's corrected poses); before each scan is added, the observation model refines one particle
placed at that scan's reference pose (:func:`pfslam.diagnostics.matcher_bias`). The table gives
the corrections in the vehicle frame: their mean is the matcher's pull at a correct pose,
``std`` its noise (on the CARMEN logs also the reference's own: it is a SLAM estimate), ``total``
their sum. A mean far from zero next to a small std is a bias of the method (of the map it
builds or of the residual), not of the data set's noise. In the filter the map moves with the
pulled poses, so a steady pull can settle as an offset instead of adding up (see
:mod:`pfslam.diagnostics`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from pfslam import config as cfgmod
from pfslam.diagnostics import AXES, matcher_bias
from pfslam.errors import PfslamError
from pfslam.manager import load_plugins
from pfslam.results import write_json


def print_summary(name: str, s: dict) -> None:
    print(f"{name}: {s['scans']} scans matched over {s['distance_m']:.1f} m")
    if s["scans"] == 0:
        return
    print(f"{'':10s} {'mean':>9s} {'median':>9s} {'std':>9s} {'|.| p50':>9s} {'|.| p90':>9s} {'total':>9s}")
    for axis in AXES:
        a = s[axis]
        print(f"{axis:10s} {a['mean']:9.4f} {a['median']:9.4f} {a['std']:9.4f} {a['abs_p50']:9.4f} "
              f"{a['abs_p90']:9.4f} {a['total']:9.2f}")
    if "forward_per_m" in s:
        print(f"forward correction per metre driven: {100.0 * s['forward_per_m']:+.2f} %")
    w = s["worst_window"]
    print(f"largest mean forward correction over {w['scans']} scans: {w['forward_mean_m']:+.4f} m "
          f"per scan, from scan {w['first_scan']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="run config (a path or a built-in name such as sim-degraded)")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="config override KEY=VALUE")
    ap.add_argument("--window", type=int, default=100, help="scans per window for the worst window")
    ap.add_argument("--json", type=Path, default=None, help="write the summary here")
    args = ap.parse_args(argv)
    try:
        cfg, source = cfgmod.load_config(args.config, args.sets)
        t0 = time.perf_counter()
        with Progress(TextColumn("[bold]matching at the reference poses"), BarColumn(),
                      MofNCompleteColumn(), TimeRemainingColumn(), transient=True,
                      console=Console(stderr=True)) as prog:
            task = prog.add_task("match", total=None)
            result = matcher_bias(cfg, load_plugins(), source,
                                  progress=lambda k, n: prog.update(task, completed=k, total=n))
    except PfslamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = result.summary(window=args.window)
    summary["config"] = str(args.config)
    summary["overrides"] = list(args.sets)
    summary["wall_s"] = time.perf_counter() - t0
    print_summary(str(args.config), summary)
    print(f"({summary['wall_s']:.1f} s)")
    if args.json is not None:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
