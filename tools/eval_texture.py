"""Texture accuracy on the simulator: the same drive textured along the true and the estimated trajectory.

    python tools/eval_texture.py [--config default] [--seed 0] [--every 1] [--json out.json]
                                 [--set KEY=VALUE ...]

The run's config (``configs/default.yaml``: the ``city-loop`` preset) is run once by the filter
(``pfslam.runner.run``); its stereo frames then go through :func:`pfslam.texturing.texture_pass`
twice, along the simulator's true trajectory and along the filter's, onto the same grid (the
filter's occupancy grid). For each the table gives the texture metrics of
:func:`pfslam.evaluation.texture_metrics` against the simulator's true ground texture:
``color_mae`` (mean absolute RGB error, 0..255, over painted cells) and ``painted_fraction`` (the
share of the whole world's uncovered ground that gets painted: parks and courtyards the drive
never sees included), plus ``painted_in_view``: the share of the uncovered ground *in view* that
gets painted -- cells within ``--view-range`` metres (default 20) of the left camera of a used
frame and inside its horizontal field of view --, the cloud's size, and the filter's ATE for
context. The lane-marking check (markings within one cell of their true place
with the true trajectory) is a test: ``tests/framework/test_texturing.py``.

The pass also builds the ``surface`` component's mesh, scored against the simulator's true world
(``mesh_accuracy_median`` / ``_p90``, ``mesh_completeness``); ``--breakdown`` splits the vertices'
distances to the true surfaces by the class of the nearest true triangle (ground, facade, other),
by the range to the nearest camera and by height, for both trajectories: what the two share is
the stereo and the fusion's error, what only the estimated one has is the SLAM pose error's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from pfslam import config as cfgmod
from pfslam.manager import load_plugins
from pfslam.filter import build_components
from pfslam.runner import run
from pfslam.evaluation import resample_nearest
from pfslam.texturing import texture_pass


def in_view(seq, traj, geometry, every: int, view_range: float) -> np.ndarray:
    """Cells of ``geometry`` within ``view_range`` of the left camera of each used stereo frame
    (posed along ``traj``) and inside its horizontal field of view."""
    rig = seq.calibration.stereo
    K = np.asarray(rig.left.K, dtype=np.float64).reshape(3, 3)
    half_fov = float(np.arctan2(rig.left.width / 2.0, K[0, 0]))
    t = seq.stereo.t[::every]
    t = t[(t >= traj.t[0]) & (t <= traj.t[-1])]
    poses = traj.interpolate(t)
    off = np.asarray(rig.vehicle_from_left.T, dtype=np.float64)[:2]
    rows, cols = geometry.shape
    res = geometry.resolution
    seen = np.zeros(geometry.shape, dtype=bool)
    n = int(np.ceil(view_range / res))
    for x, y, yaw in poses:
        c, s = np.cos(yaw), np.sin(yaw)
        cx, cy = x + c * off[0] - s * off[1], y + s * off[0] + c * off[1]
        r0 = max(0, int(np.floor((cy - geometry.y0) / res)) - n)
        c0 = max(0, int(np.floor((cx - geometry.x0) / res)) - n)
        r1, c1 = min(rows, r0 + 2 * n + 2), min(cols, c0 + 2 * n + 2)
        if r1 <= r0 or c1 <= c0:
            continue
        yy = geometry.y0 + (np.arange(r0, r1) + 0.5) * res - cy
        xx = geometry.x0 + (np.arange(c0, c1) + 0.5) * res - cx
        dx, dy = np.meshgrid(xx, yy)
        fwd, side = c * dx + s * dy, -s * dx + c * dy
        seen[r0:r1, c0:c1] |= (np.hypot(dx, dy) <= view_range) & (fwd > 0) & (
            np.abs(np.arctan2(side, fwd)) <= half_fov)
    return seen


def mesh_error_breakdown(mesh, cams: np.ndarray, truth) -> list[tuple[str, int, float, float, float]]:
    """``(group, vertices, median, p90, share of all vertices > 0.3 m off)`` of the mesh vertices'
    distances to the true surfaces, by class of the nearest true triangle, range and height."""
    from scipy.spatial import cKDTree

    from pfslam.o3d import open3d

    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(truth.vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(truth.triangles, np.uint32)))
    v = np.asarray(mesh.vertices, np.float64)
    hit = scene.compute_closest_points(o3d.core.Tensor(v.astype(np.float32)))
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    dist = np.linalg.norm(v - hit["points"].numpy(), axis=1)
    ground = truth.ground[prim]
    facade = truth.scored[prim] & ~ground
    rng, _ = cKDTree(cams[:, 9:]).query(v)
    z, bad = v[:, 2], dist > 0.3
    groups = [("ground", ground), ("facade", facade), ("other", ~ground & ~facade)]
    groups += [(f"range {a}-{b} m", (rng >= a) & (rng < b)) for a, b in ((0, 5), (5, 10), (10, 15), (15, 99))]
    groups += [(f"height {a}..{b} m", (z >= a) & (z < b))
               for a, b in ((-9, -0.1), (-0.1, 0.1), (0.1, 1), (1, 3), (3, 99))]
    out = []
    for name, sel in groups:
        d = dist[sel]
        out.append((name, int(sel.sum()), float(np.median(d)) if d.size else float("nan"),
                    float(np.percentile(d, 90)) if d.size else float("nan"),
                    float(np.sum(bad & sel) / max(1, np.sum(bad)))))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="default", help="run config (a simulator data set)")
    ap.add_argument("--seed", type=int, default=0, help="simulator and filter seed")
    ap.add_argument("--every", type=int, default=1, help="use every k-th stereo frame")
    ap.add_argument("--view-range", type=float, default=20.0,
                    help="ground within this distance of a camera (m) counts as in view")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--breakdown", action="store_true",
                    help="the mesh vertices' error by class, range and height, per trajectory")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="config override KEY=VALUE")
    a = ap.parse_args()

    plugins = load_plugins()
    overrides = [f"seed={a.seed}", f"dataset.params.seed={a.seed}", "output.map_png=false", *a.sets]
    cfg, src = cfgmod.load_config(a.config, overrides)
    t0 = time.perf_counter()
    res = run(cfg, source=src, plugins=plugins, write=False)
    slam_s = time.perf_counter() - t0
    seq = res.sequence
    if seq.stereo is None or seq.reference is None or seq.truth is None or seq.truth.texture is None:
        sys.exit(f"{seq.name}: needs a simulated drive with stereo frames, a true trajectory and a "
                 "true ground texture")
    ate = res.metrics.get("accuracy", {}).get("ate", {}).get("rmse")
    rows, breakdowns = {}, {}
    for name, traj in (("true trajectory", seq.reference), ("estimated trajectory", res.trajectory)):
        comps = build_components(res.config, plugins, src, roles=("stereo", "texture", "surface"))
        t1 = time.perf_counter()
        out = texture_pass(seq, traj, res.grid.geometry, comps["stereo"], comps["texture"], every=a.every,
                           surface=comps["surface"])
        m = out.metrics
        rows[name] = {k: m.get(k) for k in ("frames", "color_mae", "color_mae_rgb", "painted_fraction",
                                            "painted_cells", "drivable_cells", "points", "voxel_size",
                                            "mesh_accuracy_median", "mesh_accuracy_p90",
                                            "mesh_completeness", "sky_points_fraction")}
        if a.breakdown and out.mesh is not None:
            from pfslam.plugins.surface.truth import true_surface

            truth = true_surface(seq.source)
            if truth is not None:
                breakdowns[name] = mesh_error_breakdown(out.mesh, out.camera_path, truth)
        rows[name]["texture_s"] = time.perf_counter() - t1
        # the truth's uncovered ground, sampled at the texture's cells, within view of a camera
        ground, inside = resample_nearest(np.asarray(seq.truth.drivable, dtype=bool),
                                          seq.truth.texture_geometry, out.geometry, fill=False)
        view = ground & inside & in_view(seq, traj, out.geometry, a.every, a.view_range)
        n_view = int(np.count_nonzero(view))
        rows[name]["view_cells"] = n_view
        rows[name]["painted_in_view"] = (float(np.count_nonzero(view & (out.count > 0))) / n_view
                                         if n_view else None)
    print(f"{seq.name} (seed {a.seed}): {len(seq.stereo.t)} stereo frames, filter ATE "
          f"{ate:.3f} m, SLAM {slam_s:.1f} s")
    print(f"{'trajectory':22s} {'frames':>6s} {'colour MAE':>10s} {'painted, world':>15s} "
          f"{'painted, in view':>17s} {'cloud pts':>10s} {'time':>7s}")

    def pct(v):
        return "-" if v is None else f"{100 * v:.1f} %"

    for name, r in rows.items():
        mae = "-" if r["color_mae"] is None else f"{r['color_mae']:.1f}"
        print(f"{name:22s} {r['frames']:6d} {mae:>10s} {pct(r['painted_fraction']):>15s} "
              f"{pct(r['painted_in_view']):>17s} {r['points']:10d} {r['texture_s']:6.1f}s")
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    print(f"{'trajectory':22s} {'mesh median':>11s} {'mesh p90':>9s} {'complete':>9s} {'sky pts':>8s}")
    for name, r in rows.items():
        print(f"{name:22s} {num(r['mesh_accuracy_median'], '.3f'):>11s} {num(r['mesh_accuracy_p90'], '.3f'):>9s} "
              f"{pct(r['mesh_completeness']):>9s} {pct(r['sky_points_fraction']):>8s}")
    for name, table in breakdowns.items():
        print(f"\nmesh vertex error, {name}: {'vertices':>9s} {'median':>7s} {'p90':>6s} {'of > 0.3 m':>10s}")
        for group, n, med, p90, share in table:
            print(f"  {group:34s} {n:9d} {med:7.3f} {p90:6.3f} {100 * share:9.1f} %")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"sequence": seq.name, "seed": a.seed, "ate_rmse": ate, "rows": rows,
                       "breakdown": breakdowns}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
