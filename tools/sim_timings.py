"""Time the simulator per preset and report what it writes.

    python tools/sim_timings.py                      # tiny and city-loop
    python tools/sim_timings.py kaist-length         # the benchmark-length drive (~19 min of data)
    python tools/sim_timings.py tiny --set noise=degraded --keep /tmp/sims

Each preset is generated into a fresh temporary directory (removed afterwards unless --keep), with
the numba kernels already compiled (a warm-up run of ``tiny`` first, not counted).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def _fmt(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:,.0f} {unit}" if unit == "B" else f"{n:,.1f} {unit}"
        n /= 1024.0
    return str(n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("presets", nargs="*", default=["tiny", "city-loop"],
                    choices=["tiny", "city-loop", "kaist-length"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    help="another simulator parameter KEY=VALUE (as `pfslam simulate --set`)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the outputs under this directory")
    args = ap.parse_args(argv)

    from pfslam.plugins.datasets.sim.dataset import gen_params_of, simulate_params
    from pfslam.plugins.datasets.sim.generate import GenParams, generate

    work = Path(tempfile.mkdtemp(prefix="sim-timings-"))
    try:
        t = time.perf_counter()
        generate(work / "warmup", GenParams(preset="tiny", duration_s=1.0, stereo_rate_hz=1.0),
                 progress=False)
        print(f"warm-up (numba kernels, Open3D import): {time.perf_counter() - t:.1f} s")
        print(f"machine: {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f}")
        for preset in args.presets:
            noise = "kaist"
            over = []
            for o in args.overrides:
                if o.startswith("noise="):
                    noise = o.split("=", 1)[1]
                else:
                    over.append(o)
            gp = gen_params_of(simulate_params(preset, args.seed, noise, over))
            out = (args.keep / preset) if args.keep else work / preset
            if out.exists():
                shutil.rmtree(out)
            t = time.perf_counter()
            rep = generate(out, gp, progress=False)
            wall = time.perf_counter() - t
            c = rep.counts
            print(f"\n== {preset} (seed {gp.seed}, noise {gp.noise}): {wall:.1f} s wall")
            print(f"   data: {rep.duration_s:.1f} s of driving, {rep.path_length_m:.0f} m; "
                  f"encoder {c['encoder']:,} rows, fog {c['fog']:,}, lidar {c['lidar']:,} scans, "
                  f"stereo {c['stereo']} pairs")
            print("   time: " + ", ".join(f"{k} {v:.2f} s" for k, v in rep.seconds.items()))
            if c["lidar"]:
                print(f"   lidar: {c['lidar'] / max(rep.seconds['lidar'], 1e-9):,.0f} scans/s ray cast "
                      f"({c['lidar'] * 286 / max(rep.seconds['lidar'], 1e-9) / 1e6:.1f} M rays/s)")
            if c["stereo"]:
                print(f"   stereo: {rep.seconds['stereo'] / c['stereo']:.2f} s per pair (render + PNG)")
            print("   size: " + ", ".join(f"{k} {_fmt(v)}" for k, v in rep.sizes.items())
                  + f"; total {_fmt(rep.total_bytes)}")
            if not args.keep:
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
