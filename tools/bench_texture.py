"""Benchmark: bare SGBM vs the full texture pass on the same stereo frames.

    python tools/bench_texture.py                      # the KAIST sample pair as an N-frame drive
    python tools/bench_texture.py --frames 20 --repeat 3
    python tools/bench_texture.py --source sim --preset tiny --sim-rate 2   # simulated frames

"bare SGBM" is ``cv2.StereoSGBM.compute`` (the ``sgbm`` component's matcher, same parameters) on
the frames' demosaiced, rectified gray images, i.e. the disparity alone. The texture pass is
:func:`pfslam.texturing.texture_pass` on the same frames: image reading, demosaicing,
rectification, SGBM, reprojection, camera -> vehicle -> world, ground painting and the voxel
cloud, the cloud's cleaning (outliers, normals) and, with ``--surface tsdf`` (the default), the
TSDF fusion and its mesh. Target: texture pass, mesh included, <= 1.6 x bare SGBM. The pass is
timed by its own clock (``timings["total_s"]``, ``["cpu_s"]``): on a simulated drive it then
scores the mesh and the texture against the true world, which is evaluation and is printed apart.
The best of ``--repeat`` runs is reported (the machine is shared); numba kernels are compiled
before timing.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _shared_data() -> Path | None:
    import os

    env = os.environ.get("PFSLAM_SHARED_DATA")
    for c in ([Path(env)] if env else []) + [REPO.parent / "shared" / "data"]:
        if c.is_dir():
            return c
    return None


def kaist_sample_sequence(frames: int, work: Path, speed: float = 5.0, fps: float = 10.0):
    """The KAIST sample pair repeated as a straight ``frames``-frame drive (real images + calibration)."""
    from pfslam.plugins.datasets.kaist.calib import read_calibration
    from pfslam.types import LidarStream, NS_PER_S, Sequence, StereoStream, Trajectory

    data = _shared_data()
    if data is None:
        sys.exit("shared data not found: set PFSLAM_SHARED_DATA")
    kaist = data / "ece276a_pr2_kaist"
    calib = read_calibration(kaist / "param")
    t0 = 1_544_582_648_000_000_000
    dt = int(NS_PER_S / fps)
    t = t0 + dt * np.arange(frames, dtype=np.int64)
    (work / "stereo_left").mkdir(parents=True)
    (work / "stereo_right").mkdir(parents=True)
    left, right = [], []
    for ti in t:  # real copies, so the page cache behaves as on a real sequence
        lp, rp = work / "stereo_left" / f"{ti}.png", work / "stereo_right" / f"{ti}.png"
        shutil.copyfile(kaist / "stereo_sample" / "image_left.png", lp)
        shutil.copyfile(kaist / "stereo_sample" / "image_right.png", rp)
        left.append(lp)
        right.append(rp)
    s = (t - t0) / NS_PER_S * speed
    poses = np.stack([s, np.zeros_like(s), np.zeros_like(s)], axis=1)
    traj = Trajectory(t=t, poses=poses)
    seq = Sequence(name="kaist-sample-repeated", calibration=calib,
                   lidar=LidarStream(t=t.copy(), ranges=np.zeros((frames, calib.lidar.n_beams), np.float32)),
                   stereo=StereoStream(t=t, left=left, right=right), reference=traj)
    return seq, traj


def sim_sequence(preset: str, rate: float | None):
    from pfslam.manager import load_plugins

    plugins = load_plugins(autoload=False)
    params = {"preset": preset} if rate is None else {"preset": preset, "stereo_rate_hz": rate}
    ds = plugins.registry.build("dataset", {"name": "sim", "params": params})
    seq = ds.load()
    if seq.stereo is None or seq.reference is None:
        sys.exit(f"sim preset {preset!r} has no stereo frames or no true trajectory")
    return seq, seq.reference


class _ComputeOnly:
    """A stereo component seen through compute() alone (no stage_* methods)."""

    def __init__(self, stereo):
        self.name, self._stereo = stereo.name, stereo

    def compute(self, left, right, rig):
        res = self._stereo.compute(left, right, rig)
        self.last_timings = self._stereo.last_timings
        return res


def bare_sgbm(seq, stereo, frames: np.ndarray) -> tuple[float, float, float, float]:
    """Seconds of (matcher.compute alone, read + demosaic + rectify + compute, read + the stereo
    component's whole compute(), i.e. also the reprojection to points), and the CPU seconds (all
    threads) of matcher.compute alone."""
    import cv2

    from pfslam.images import read_stereo_image

    rig = seq.calibration.stereo
    match = full = component = match_cpu = 0.0
    for k in frames:
        t0 = time.perf_counter()
        left = read_stereo_image(seq.stereo.left[k], rig, "left")
        right = read_stereo_image(seq.stereo.right[k], rig, "right")
        t_read = time.perf_counter() - t0
        a, b, _ = stereo.prepare(left, right, rig)
        a = a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
        b = b if b.ndim == 2 else cv2.cvtColor(b, cv2.COLOR_BGR2GRAY)
        c1, t1 = time.process_time(), time.perf_counter()
        stereo.matcher.compute(a, b)
        t2 = time.perf_counter()
        match_cpu += time.process_time() - c1
        match += t2 - t1
        full += t2 - t0
        t3 = time.perf_counter()
        stereo.compute(left, right, rig)
        component += t_read + time.perf_counter() - t3
    return match, full, component, match_cpu


def _surface_params(items: list[str]) -> dict[str, object]:
    """``KEY=VALUE`` strings as a dict, each value read as YAML (numbers, booleans, null)."""
    import yaml

    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            sys.exit(f"--surface-param {item!r}: expected KEY=VALUE")
        out[key.strip()] = yaml.safe_load(value)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("kaist-sample", "sim"), default="kaist-sample")
    ap.add_argument("--preset", default="tiny", help="sim preset (with --source sim)")
    ap.add_argument("--sim-rate", type=float, default=2.0, help="sim stereo pairs per second")
    ap.add_argument("--frames", type=int, default=12, help="frames to use")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each; the best is reported")
    ap.add_argument("--voxel", type=float, default=0.2, help="cloud voxel size (m)")
    ap.add_argument("--resolution", type=float, default=0.1, help="texture cell size (m)")
    ap.add_argument("--mode", default="3way", help="SGBM mode")
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    ap.add_argument("--no-pipeline", action="store_true", help="run the pass's stages one after another")
    ap.add_argument("--match-threads", type=int, default=None,
                    help="frames matched at once by a staged stereo component (default: the pass's, 2)")
    ap.add_argument("--opencv-threads", type=int, default=None,
                    help="OpenCV threads during the pass (default: the pass's, 1 while frames are "
                         "matched concurrently)")
    ap.add_argument("--no-stages", action="store_true",
                    help="hide the stereo component's stages: the pass calls compute() (prepare, match "
                         "and reprojection on one thread)")
    ap.add_argument("--surface", choices=("tsdf", "none"), default="tsdf",
                    help="surface component of the pass (none: no mesh)")
    ap.add_argument("--surface-param", action="append", default=[], metavar="KEY=VALUE",
                    help="a parameter of the surface component, e.g. voxel_size=0.1 (repeatable)")
    args = ap.parse_args()
    import cv2

    if args.threads is not None:
        cv2.setNumThreads(args.threads)

    from pfslam.plugins.surface import NoSurface, TsdfSurface
    from pfslam.plugins.texture import GroundPainter, SgbmStereo
    from pfslam.texturing import texture_pass
    from pfslam.types import GridGeometry

    work = Path(tempfile.mkdtemp(prefix="pfslam-bench-texture-"))
    try:
        if args.source == "kaist-sample":
            seq, traj = kaist_sample_sequence(args.frames, work)
        else:
            seq, traj = sim_sequence(args.preset, args.sim_rate)
        rng = np.random.default_rng(0)
        stereo = SgbmStereo(SgbmStereo.Params(mode=args.mode), rng=rng)
        painter = GroundPainter(GroundPainter.Params(), rng=rng)
        surf_cls = TsdfSurface if args.surface == "tsdf" else NoSurface
        surface = surf_cls(surf_cls.Params(**_surface_params(args.surface_param)), rng=rng)
        xy = traj.poses[:, :2]
        lo, hi = xy.min(axis=0) - 60.0, xy.max(axis=0) + 60.0
        res = args.resolution
        geo = GridGeometry(float(lo[0]), float(lo[1]), res,
                           (int(np.ceil((hi[1] - lo[1]) / res)), int(np.ceil((hi[0] - lo[0]) / res))))
        n_all = len(seq.stereo.t)
        frames = np.arange(min(args.frames, n_all))

        texture_pass(seq, traj, geo, stereo, painter, max_frames=1, voxel_size=args.voxel)  # compile

        best_match = best_full = best_comp = best_pass = best_match_cpu = best_pass_cpu = np.inf
        out, score_s = None, 0.0
        for _ in range(args.repeat):
            m, f, c, mc = bare_sgbm(seq, stereo, frames)
            best_match, best_full, best_comp = min(best_match, m), min(best_full, f), min(best_comp, c)
            best_match_cpu = min(best_match_cpu, mc)
            c0, t0 = time.process_time(), time.perf_counter()
            out = texture_pass(seq, traj, geo, _ComputeOnly(stereo) if args.no_stages else stereo, painter,
                               max_frames=len(frames), voxel_size=args.voxel,
                               pipeline=not args.no_pipeline, match_threads=args.match_threads,
                               opencv_threads=args.opencv_threads, surface=surface)
            # the pass's own clock: its scores against a simulator's true world (computed after
            # it, and only for a simulated drive) are evaluation, timed apart
            best_pass = min(best_pass, out.timings["total_s"])
            best_pass_cpu = min(best_pass_cpu, out.timings["cpu_s"])
            score_s = time.perf_counter() - t0 - out.timings["total_s"]
        n = len(frames)
        tm = out.timings
        print(f"source: {seq.name}, {n} frames of {seq.calibration.stereo.left.width}x"
              f"{seq.calibration.stereo.left.height}, SGBM mode {args.mode}, "
              f"{stereo.params.num_disparities} disparities, best of {args.repeat}")
        print(f"bare SGBM (matcher.compute only)           : {best_match:8.3f} s  {1e3 * best_match / n:7.1f} ms/frame")
        print(f"read + demosaic + rectify + SGBM           : {best_full:8.3f} s  {1e3 * best_full / n:7.1f} ms/frame")
        print(f"read + stereo component (SGBM + 3D points) : {best_comp:8.3f} s  {1e3 * best_comp / n:7.1f} ms/frame")
        print(f"texture pass (everything)                  : {best_pass:8.3f} s  {1e3 * best_pass / n:7.1f} ms/frame")
        print(f"ratio texture pass / bare SGBM             : {best_pass / best_match:8.3f}  (target <= 1.6)")
        if score_s > 0.01:
            print(f"(then scoring against the true world, not in the pass: {score_s:.2f} s)")
        print(f"ratio texture pass / read+rectify+SGBM     : {best_pass / best_full:8.3f}")
        print(f"ratio texture pass / read+stereo component : {best_pass / best_comp:8.3f}")
        print(f"CPU time (all threads): bare SGBM {1e3 * best_match_cpu / n:.1f} ms/frame, texture pass "
              f"{1e3 * best_pass_cpu / n:.1f} ms/frame, ratio {best_pass_cpu / best_match_cpu:.3f}")
        mode = ("pipelined: a reader thread and a paint/cloud thread overlap the SGBM of the calling thread"
                if out.metrics["pipeline"] else "sequential: one stage after another")
        print(f"texture pass stages ({mode}; frames matched at once: {out.metrics['match_threads']}, "
              f"OpenCV threads during the pass: {out.metrics['opencv_threads'] or cv2.getNumThreads()}; "
              f"bare SGBM: {cv2.getNumThreads()})")
        print(f"  last pass: wall {1e3 * tm['wall_s'] / n:.1f} ms/frame, CPU {1e3 * tm['cpu_s'] / n:.1f} ms/frame "
              f"(all threads); stage CPU (ms/frame): " + ", ".join(
                  f"{k[:-2]} {1e3 * tm[k] / n:.1f}" for k in ("read_s", "transform_s", "paint_s", "cloud_s"))
              + f", surface {1e3 * tm['surface_s'] / n:.1f}; after the frames: cloud cleaning "
              f"{tm['cloud_clean_s']:.2f} s, mesh extraction {tm['mesh_extract_s']:.2f} s"
              + f"; stereo component wall {1e3 * tm['stereo_s'] / n:.1f} (of which SGBM {1e3 * tm['sgbm_s'] / n:.1f})")
        print(f"points/frame {out.metrics['points_total'] / n:.0f}, cloud {out.metrics['points']} "
              f"voxels ({args.voxel} m), painted cells {out.metrics['painted_cells']}, mesh triangles "
              f"{out.metrics.get('mesh_triangles', 0)}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
