"""How long the ``rosbag`` dataset takes to read N scans (default 10^5) from a synthetic bag.

    python tools/bench_rosbag.py                       # ROS 2 sqlite3, 100000 scans x 360 beams
    python tools/bench_rosbag.py --kind ros1 --kind mcap --scans 100000 --beams 720

The bag (LaserScan at 10 Hz, Odometry at 20 Hz, one static TF) is written once per kind with
rosbags' writers into --dir (default: a temporary directory) and then read with the dataset
component exactly as ``pfslam run --data BAG`` does; the times printed are ``load()``'s wall
and CPU time (they differ when other processes share the cores).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pfslam.manager import load_plugins
from pfslam.plugins.datasets.rosbag.writer import BagOut


def write_synthetic(path: Path, kind: str, scans: int, beams: int) -> float:
    t0 = time.perf_counter()
    out = BagOut(path, kind)
    m = out.m
    LS, OD = m.T["sensor_msgs/msg/LaserScan"], m.T["nav_msgs/msg/Odometry"]
    out.add("/tf_static", "tf2_msgs/msg/TFMessage")
    out.add("/scan", "sensor_msgs/msg/LaserScan")
    out.add("/odom", "nav_msgs/msg/Odometry")
    from pfslam.types import Extrinsic

    start = 1_700_000_000 * 10**9
    out.write("/tf_static", start, m.T["tf2_msgs/msg/TFMessage"](
        transforms=[m.transform(start, "base_link", "laser", Extrinsic(np.eye(3), np.array([0.2, 0, 0.3])))]))
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.5, 25.0, (64, beams)).astype(np.float32)
    cov = np.zeros(36)
    twist = m.T["geometry_msgs/msg/TwistWithCovariance"](
        twist=m.T["geometry_msgs/msg/Twist"](linear=m.vec(0, 0, 0), angular=m.vec(0, 0, 0)), covariance=cov)
    inc = 2 * np.pi / beams
    for k in range(scans):
        t = start + k * 100_000_000
        for j in range(2):
            to = t + j * 50_000_000
            pose = m.T["geometry_msgs/msg/PoseWithCovariance"](pose=m.pose(0.01 * (2 * k + j), 0.0, 0.0), covariance=cov)
            out.write("/odom", to, OD(header=m.header(to, "odom"), child_frame_id="base_link", pose=pose, twist=twist))
        out.write("/scan", t, LS(header=m.header(t, "laser"), angle_min=-np.pi, angle_max=np.pi - inc,
                                 angle_increment=inc, time_increment=0.0, scan_time=0.1, range_min=0.1,
                                 range_max=30.0, ranges=ranges[k % 64], intensities=np.zeros(0, np.float32)))
    out.close()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=100_000)
    ap.add_argument("--beams", type=int, default=360)
    ap.add_argument("--kind", action="append", choices=("ros1", "sqlite3", "mcap"))
    ap.add_argument("--dir", type=Path, default=None, help="keep the bags here (default: a temp dir)")
    a = ap.parse_args(argv)
    kinds = a.kind or ["sqlite3"]
    root = a.dir or Path(tempfile.mkdtemp(prefix="bench-rosbag-"))
    root.mkdir(parents=True, exist_ok=True)
    plugins = load_plugins(autoload=False)
    try:
        for kind in kinds:
            path = root / (f"synthetic-{a.scans}.bag" if kind == "ros1" else f"synthetic-{a.scans}-{kind}")
            wrote = None
            if not path.exists():
                wrote = write_synthetic(path, kind, a.scans, a.beams)
            ds = plugins.registry.build("dataset", {"name": "rosbag", "params": {"path": str(path)}})
            t0, c0 = time.perf_counter(), time.process_time()
            seq = ds.load()
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            n = seq.lidar.t.shape[0]
            print(f"{kind}: read {n} scans x {seq.lidar.ranges.shape[1]} beams + "
                  f"{seq.odometry.t.shape[0]} odometry messages in {dt:.2f} s "
                  f"({n / dt:,.0f} scans/s; {cpu:.2f} s of CPU: on a loaded machine the wall time "
                  f"includes waiting)" + (f"; writing took {wrote:.1f} s" if wrote else ""))
    finally:
        if a.dir is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
