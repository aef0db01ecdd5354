"""``pfslam export``: a finished run directory's trajectory and map in the formats other tools
open (nav2 map_server, KITTI poses, TUM, PLY), e.g. for runs written before these files were."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pfslam import maps, results
from pfslam.errors import ConfigError

FORMATS = ("nav2", "kitti", "tum", "ply")


def export_run(run_dir: str | Path, fmt: str, out_dir: str | Path | None = None) -> list[Path]:
    """Write the run's files in ``fmt`` into ``out_dir`` (default: the run directory itself).

    * ``nav2``: ``map.pgm`` + ``map.yaml`` (map_server, trinary);
    * ``kitti``: ``trajectory.kitti`` (3x4 ``[R | t]`` per scan);
    * ``tum``: ``trajectory.tum``, and ``reference.tum`` when the run has one (copies);
    * ``ply``: ``map.ply`` (the occupied cells' centres at z = 0, darker the more certain) and
      ``trajectory.ply`` (the poses at z = 0).

    Returns the paths written.
    """
    from pfslam.results import load_run

    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    run_dir = Path(run_dir)
    _, traj, grid = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "nav2":
        maps.write_nav2_map(out, grid)
        return [out / "map.pgm", out / "map.yaml"]
    if fmt == "kitti":
        results.write_kitti(out / "trajectory.kitti", traj)
        return [out / "trajectory.kitti"]
    if fmt == "tum":  # the run's files as they are (rewriting them would round them again)
        written = []
        for name in ("trajectory.tum", "reference.tum"):
            src = run_dir / name
            if src.exists():
                written.append(out / name)
                if src.resolve() != (out / name).resolve():
                    results.write_text(out / name, src.read_text())
        return written
    occ = grid.log_odds > 0.0
    rows, cols = np.nonzero(occ)
    centres = grid.geometry.center_of(np.stack([rows, cols], axis=-1))
    p = 1.0 / (1.0 + np.exp(-np.asarray(grid.log_odds[rows, cols], dtype=np.float64)))
    shade = np.rint(255.0 * (1.0 - p)).astype(np.uint8)  # p = 1: black
    maps.write_ply(out / "map.ply", np.column_stack([centres, np.zeros(len(rows))]),
                      np.repeat(shade[:, None], 3, axis=1))
    maps.write_ply(out / "trajectory.ply",
                      np.column_stack([traj.poses[:, :2], np.zeros(len(traj))]),
                      np.tile(np.array([[220, 40, 40]], np.uint8), (len(traj), 1)))
    return [out / "map.ply", out / "trajectory.ply"]
