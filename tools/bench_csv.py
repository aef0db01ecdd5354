"""Time the KAIST CSV parser against numpy.loadtxt, pandas.read_csv and pyarrow.csv.read_csv.

Writes KAIST-size files with the layout's own writers (``lidar.csv``: ``--lidar-rows`` rows of
t_ns + 286 ranges with 3 decimals, 10 % no-returns; ``encoder.csv``: as many rows of integer
counts; ``fog.csv``: ``--fog-rows`` rows of lossless float64 increments), then reads each one with
every available reader and prints the best and the median of ``--repeat`` runs (seconds) and the
throughput. Each library is asked for what the layout needs: int64 time stamps (exact; a float64
column cannot hold 19-digit nanoseconds), float32 ranges, float64 FOG increments, int64 ticks.
``pfslam parse_csv`` is the bare kernel; ``pfslam read_*`` adds the time-stamp checks (no cache).
pyarrow is timed single-threaded (like the kernel) and with its thread pool. pandas and pyarrow
are not pfslam dependencies (``pip install pandas pyarrow`` to time them); readers whose package
is missing are skipped. The check column compares each result with the kernel's
(``same``: bit-identical arrays).

    python tools/bench_csv.py                       # 1e5 lidar rows, 1e6 FOG rows, best of 3
    python tools/bench_csv.py --lidar-rows 20000 --fog-rows 200000 --repeat 5
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from importlib.util import find_spec
from pathlib import Path
from typing import Callable

import numpy as np

from pfslam.plugins.datasets.kaist.parse import parse_csv
from pfslam.plugins.datasets.kaist.reader import read_encoder, read_fog, read_lidar
from pfslam.plugins.datasets.kaist.writer import write_encoder, write_fog, write_lidar
from pfslam.types import EncoderStream, FogStream, LidarStream

T0 = 1_544_582_648_000_000_000
N_BEAMS = 286


def write_files(d: Path, n_lidar: int, n_fog: int) -> dict[str, Path]:
    rng = np.random.default_rng(0)
    t = T0 + np.arange(n_lidar, dtype=np.int64) * 10_000_000 + rng.integers(0, 9999, n_lidar)
    ranges = rng.uniform(0.5, 80.0, (n_lidar, N_BEAMS)).astype(np.float32)
    ranges[rng.random(ranges.shape) < 0.1] = 0.0
    write_lidar(d / "lidar.csv", LidarStream(t=t, ranges=ranges))
    ticks = np.cumsum(rng.integers(0, 60, (n_lidar, 2)), axis=0).astype(np.int64) + 1_000_000
    write_encoder(d / "encoder.csv", EncoderStream(t=t, ticks=ticks))
    tf = T0 + np.arange(n_fog, dtype=np.int64) * 1_000_000 + rng.integers(0, 999, n_fog)
    write_fog(d / "fog.csv", FogStream(t=tf, delta=rng.normal(0.0, 2e-5, (n_fog, 3))))
    return {k: d / f"{k}.csv" for k in ("lidar", "encoder", "fog")}


# Every reader returns (t int64 (N,), values (N, C)) in the dtype the layout stores.
LAYOUT = {"lidar": (1, np.float32), "encoder": (3, None), "fog": (1, np.float64)}


def kernel(kind: str, path: Path):
    n_int, dt = LAYOUT[kind]
    ints, floats, _ = parse_csv(path, n_int, None if kind == "lidar" else (0 if n_int == 3 else 3),
                                dt or np.float64, kind)
    return ints[:, 0], (ints[:, 1:] if n_int == 3 else floats)


def reader(kind: str, path: Path):
    if kind == "lidar":
        s = read_lidar(path, N_BEAMS, cache=False)
        return s.t, s.ranges
    if kind == "encoder":
        s = read_encoder(path, cache=False)
        return s.t, s.ticks
    s = read_fog(path, cache=False)
    return s.t, s.delta


def numpy_loadtxt(kind: str, path: Path):
    n_int, dt = LAYOUT[kind]
    t = np.loadtxt(path, delimiter=",", usecols=0, dtype=np.int64)
    if n_int == 3:
        return t, np.loadtxt(path, delimiter=",", usecols=(1, 2), dtype=np.int64)
    ncol = N_BEAMS + 1 if kind == "lidar" else 4
    return t, np.loadtxt(path, delimiter=",", usecols=range(1, ncol), dtype=dt)


def pandas_read_csv(engine: str):
    def read(kind: str, path: Path):
        import pandas as pd

        n_int, dt = LAYOUT[kind]
        ncol = {"lidar": N_BEAMS + 1, "encoder": 3, "fog": 4}[kind]
        dtype = {i: (np.int64 if i < n_int else dt) for i in range(ncol)}
        df = pd.read_csv(path, header=None, dtype=dtype, engine=engine)
        t = df[0].to_numpy()  # per column: a whole-frame to_numpy() would upcast t to float64
        return t, df.iloc[:, 1:].to_numpy(dtype=np.int64 if n_int == 3 else dt)
    return read


def pyarrow_read_csv(threads: bool):
    def read(kind: str, path: Path):
        import pyarrow as pa
        import pyarrow.csv as pc

        n_int, dt = LAYOUT[kind]
        ncol = {"lidar": N_BEAMS + 1, "encoder": 3, "fog": 4}[kind]
        ftype = pa.float32() if dt == np.float32 else pa.float64()
        types = {f"f{i}": (pa.int64() if i < n_int else ftype) for i in range(ncol)}
        bad: list[int] = []

        def on_bad_row(row):
            bad.append(row.number)
            return "error"

        tab = pc.read_csv(path, read_options=pc.ReadOptions(autogenerate_column_names=True,
                                                            use_threads=threads),
                          parse_options=pc.ParseOptions(invalid_row_handler=on_bad_row),
                          convert_options=pc.ConvertOptions(column_types=types))
        t = tab.column(0).to_numpy()
        vals = np.column_stack([tab.column(i).to_numpy() for i in range(1, ncol)])
        return t, vals
    return read


def readers() -> dict[str, Callable]:
    out: dict[str, Callable] = {"pfslam parse_csv": kernel, "pfslam read_*": reader,
                                "numpy.loadtxt": numpy_loadtxt}
    if find_spec("pandas") is not None:
        out["pandas.read_csv (c)"] = pandas_read_csv("c")
        if find_spec("pyarrow") is not None:
            out["pandas.read_csv (pyarrow)"] = pandas_read_csv("pyarrow")
    if find_spec("pyarrow") is not None:
        out["pyarrow.csv 1 thread"] = pyarrow_read_csv(False)
        out["pyarrow.csv threads"] = pyarrow_read_csv(True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lidar-rows", type=int, default=100_000)
    ap.add_argument("--fog-rows", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", nargs="*", help="reader names to run (substrings)")
    ap.add_argument("--skip-slow", action="store_true", help="skip numpy.loadtxt on lidar.csv")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_csv-") as tmp:
        files = write_files(Path(tmp), args.lidar_rows, args.fog_rows)
        (Path(tmp) / "warm").mkdir()
        small = write_files(Path(tmp) / "warm", 50, 50)
        for kind in files:  # compile the numba kernels outside the timings
            kernel(kind, small[kind])
            reader(kind, small[kind])
        for kind, path in files.items():
            mb = path.stat().st_size / 1e6
            print(f"\n{path.name}: {mb:.1f} MB, "
                  f"{args.lidar_rows if kind != 'fog' else args.fog_rows} rows")
            ref = kernel(kind, path)
            for name, fn in readers().items():
                if args.only and not any(s in name for s in args.only):
                    continue
                if args.skip_slow and name == "numpy.loadtxt" and kind == "lidar":
                    continue
                times = []
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    got = fn(kind, path)
                    times.append(time.perf_counter() - t0)
                same = (np.array_equal(got[0], ref[0]) and got[1].dtype == ref[1].dtype
                        and np.array_equal(got[1], ref[1]))
                if not same and np.array_equal(got[0], ref[0]) and got[1].shape == ref[1].shape:
                    diff = int(np.count_nonzero(got[1] != ref[1]))
                    check = f"{diff} values differ"
                else:
                    check = "same" if same else "differs"
                best = min(times)
                print(f"  {name:28s} best {best:7.3f} s  median {statistics.median(times):7.3f} s  "
                      f"{mb / best:7.1f} MB/s  {check}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
