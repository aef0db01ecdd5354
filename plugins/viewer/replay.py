"""``pfslam view RUN``: a finished run directory into a rerun recording.

What a run directory holds is shown as a run would have shown it: the pose, the trajectory so far
and (when the data set can be loaded again from the run's config) the scan endpoints at each scan
time; the final map, the reference, and the texture pass's texture, cloud and mesh when present.
The particles are not in a run directory, so a replay has none.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import numpy as np

from pfslam.errors import PfslamError
from pfslam.plugins.viewer.recorder import EST_RGB, REF_RGB, SCAN_RGB, Recorder


def replay(rec: Recorder, run_dir: str | Path, *, scans: bool = True) -> Iterator[str]:
    """Log ``run_dir`` into ``rec``; yields a note for each part that cannot be shown."""
    from pfslam import results
    from pfslam.filter import build_components, scan_projector

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PfslamError(f"pfslam view {run_dir}: no such run directory")
    cfg, traj, grid = results.load_run(run_dir)
    rr = rec.rr
    rec.grid(grid, static=True)
    if (run_dir / "reference.tum").is_file():
        rec.strip("world/reference", results.read_tum(run_dir / "reference.tum").poses, REF_RGB, 0.15,
                  static=True)
    project = ranges = None
    if scans:
        try:
            from pfslam import config as cfgmod
            from pfslam.manager import load_plugins

            plugins = load_plugins()
            cfg = cfgmod.resolve(cfg, plugins.registry, str(run_dir / "config.yaml"))
            seq = build_components(cfg, plugins, str(run_dir / "config.yaml"), roles=("dataset",))["dataset"].load()
            project, ranges, times = scan_projector(cfg, seq.calibration), seq.lidar.ranges, seq.lidar.t
        except PfslamError as e:
            yield f"note: the scans are not shown (the data set cannot be loaded: {e})"
    # trajectory.tum keeps the stamps to the microsecond: a run's scans match them to that
    if project is not None and (len(times) < len(traj) or np.max(np.abs(
            times[: len(traj)].astype(np.float64) - traj.t), initial=0.0) > 1e4):
        yield "note: the scans are not shown (the data set's scan times differ from the trajectory's)"
        project = None
    every = max(1, rec.map_every)
    for k in range(len(traj)):
        pose = traj.poses[k]
        rec.at(int(traj.t[k]), k)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rec.rec.log("world/pose", rr.Arrows2D(origins=[pose[:2]], vectors=[[c, s]], colors=[EST_RGB]))
        if project is not None:
            pts = project(int(traj.t[k]), ranges[k]).points
            world = np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1],
                              pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=1).astype(np.float32)
            rec.rec.log("world/scan", rr.Points2D(world, colors=[SCAN_RGB], radii=0.05))
        if k % every == 0 or k + 1 == len(traj):
            rec.strip("world/trajectory", traj.poses[: k + 1], EST_RGB, 0.08)
    yield from _texture(rec, run_dir)


def _texture(rec: Recorder, run_dir: Path) -> Iterator[str]:
    """The texture pass's outputs of ``run_dir``, when it has them."""
    from pfslam.types import GridGeometry, TextureOutputs

    if (run_dir / "texture.npy").is_file() and (run_dir / "texture.json").is_file():
        try:
            geo = json.loads((run_dir / "texture.json").read_text())["metrics"]["texture_geometry"]
            geometry = GridGeometry(geo["x0"], geo["y0"], geo["resolution"], tuple(geo["shape"]))
            out = TextureOutputs(texture=np.load(run_dir / "texture.npy"),
                                 count=np.load(run_dir / "texture_count.npy"), geometry=geometry,
                                 cloud_points=np.zeros((0, 3)), cloud_colors=np.zeros((0, 3), np.uint8),
                                 voxel_size=0.0, frames=[], timings={}, metrics={})
        except (OSError, KeyError, ValueError) as e:
            yield f"note: the texture is not shown ({run_dir / 'texture.json'}: {e})"
        else:
            from pfslam.results import image_step, texture_image

            step = image_step(geometry.shape)
            rec.raster("world/texture", texture_image(out, None, step), geometry, north_first=True,
                       step=step, static=True)
    if (run_dir / "cloud.ply").is_file():
        from pfslam.o3d import open3d

        pc = open3d().io.read_point_cloud(str(run_dir / "cloud.ply"))
        cols = (np.clip(np.asarray(pc.colors), 0, 1) * 255).astype(np.uint8) if pc.has_colors() else None
        pts = np.asarray(pc.points)
        rec.cloud(pts, cols if cols is not None else np.full((len(pts), 3), 200, np.uint8))
    if (run_dir / "mesh.ply").is_file():
        rec.mesh(run_dir / "mesh.ply")
