"""Run directories, atomic writes, trajectory files (TUM / CSV), a run's outputs and reading them
back.

The texture pass's outputs (:class:`TextureOutputs`) are written by :func:`write_texture_outputs`:
the texture map as PNG (north up, :func:`texture_image`) and npy, the coloured cloud as PLY
(:func:`write_cloud`) and a top-down view of it (:func:`cloud_topdown`).
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from dataclasses import asdict
from datetime import datetime
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

from pfslam.errors import DataError, PfslamError
from pfslam.types import (NS_PER_S, GridGeometry, GroundTruth, OccupancyGrid, RunResult,
                          TextureOutputs, Trajectory)

CHECKPOINT = "checkpoint.npz"
FILTER_TRAJECTORY = "trajectory_filter.tum"  # before loop closure (written only with one)
ONLINE_TRAJECTORY = "trajectory_online.tum"  # scan by scan, with a per-particle mapper only


@contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that needs a file name (Open3D, OpenCV);
    renamed into place when the block succeeds, removed when it fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


@contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """Write to a temporary file beside ``path`` and rename it into place on success."""
    with atomic_path(path) as tmp:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | Path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def save_npy(path: str | Path, array: np.ndarray) -> None:
    with atomic_open(path, "wb") as f:
        np.save(f, array)


def save_npz(path: str | Path, **arrays: Any) -> None:
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write an ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8 image atomically."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = img[:, :, ::-1]  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:  # pragma: no cover
        raise OSError(f"{path}: PNG encoding failed")
    with atomic_open(path, "wb") as f:
        f.write(buf.tobytes())


# --------------------------------------------------------------------------- trajectories


def _quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], -1)


def tum_text(traj: Trajectory) -> str:
    """The TUM text of ``traj``: ``t x y z qx qy qz qw`` per line (t in seconds), as evo reads it."""
    t = traj.t.astype(np.float64) / NS_PER_S
    q = _quat_from_yaw(traj.poses[:, 2])
    lines = [
        f"{ti:.9f} {p[0]:.6f} {p[1]:.6f} 0.000000 {qi[0]:.9f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f}"
        for ti, p, qi in zip(t, traj.poses, q)
    ]
    return "\n".join(lines) + "\n"


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """TUM format ``t x y z qx qy qz qw`` (t in seconds), readable by evo."""
    write_text(path, tum_text(traj))


def read_tum(path: str | Path) -> Trajectory:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    return parse_tum(text, path)


def as_written(traj: Trajectory) -> Trajectory:
    """``traj`` as :func:`read_tum` reads it back from :func:`write_tum`'s file: metrics computed
    from it are the metrics of the file (TUM text keeps 1 um and 1e-9 of a quaternion)."""
    return parse_tum(tum_text(traj), "<TUM text>")


def parse_tum(text: str, path: str | Path) -> Trajectory:
    """TUM text -> trajectory (``path`` names the source in errors)."""
    rows = []
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 8:
            raise DataError(path, f"expected 8 columns (t x y z qx qy qz qw), got {len(parts)}", i)
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise DataError(path, "non-numeric field", i) from None
        if not np.all(np.isfinite(vals)):
            raise DataError(path, "non-finite value", i)
        rows.append(vals)
    if not rows:
        raise DataError(path, "no poses")
    a = np.asarray(rows)
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    t = np.round(a[:, 0] * NS_PER_S).astype(np.int64)
    if np.any(np.diff(t) <= 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 2
        raise DataError(path, "time stamps must increase", bad)
    return Trajectory(t=t, poses=np.stack([a[:, 1], a[:, 2], yaw], axis=1))


def reference_at_scans(traj: Trajectory, ref: Trajectory) -> Trajectory | None:
    """The reference on the estimate's time base: interpolated at the scan times it covers
    (``reference.tum``); ``None`` when it covers none of them."""
    t = traj.t
    inside = (t >= ref.t[0]) & (t <= ref.t[-1])
    if not np.any(inside):
        return None
    return Trajectory(t=t[inside], poses=ref.interpolate(t[inside]))


def write_trajectory_csv(path: str | Path, traj: Trajectory) -> None:
    lines = ["t_ns,x,y,yaw"] + [
        f"{int(ti)},{p[0]:.6f},{p[1]:.6f},{p[2]:.9f}" for ti, p in zip(traj.t, traj.poses)
    ]
    write_text(path, "\n".join(lines) + "\n")


def kitti_text(traj: Trajectory) -> str:
    """KITTI odometry poses: per scan one line, the 3x4 matrix ``[R | t]`` row-major (z = 0, a
    rotation about z by the yaw). The positions carry the TUM file's six decimals, so the two
    files hold the same trajectory; the time stamps are those of ``trajectory.tum``."""
    c, s = np.cos(traj.poses[:, 2]), np.sin(traj.poses[:, 2])
    s = s + 0.0  # no "-0.000000000" for the exact zeros below
    lines = [
        f"{ci:.9f} {0.0 - si:.9f} 0.000000000 {p[0]:.6f} {si:.9f} {ci:.9f} 0.000000000 {p[1]:.6f} "
        "0.000000000 0.000000000 1.000000000 0.000000"
        for ci, si, p in zip(c, s, traj.poses)
    ]
    return "\n".join(lines) + "\n"


def write_kitti(path: str | Path, traj: Trajectory) -> None:
    write_text(path, kitti_text(traj))


def read_kitti(path: str | Path) -> np.ndarray:
    """``(N, 3, 4)`` pose matrices of a KITTI poses file."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    rows = []
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            vals = [float(v) for v in line.split()]
        except ValueError:
            raise DataError(path, "non-numeric field", i) from None
        if len(vals) != 12:
            raise DataError(path, f"expected 12 values (a 3x4 matrix, row-major), got {len(vals)}", i)
        rows.append(vals)
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)


# --------------------------------------------------------------------------- run directories


def new_run_dir(parent: str | Path, name: str | None = None) -> Path:
    """A fresh run directory under ``parent`` (time-stamped unless ``name``) + a ``latest`` link."""
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    base = name or datetime.now().strftime("%Y%m%d-%H%M%S")
    run = parent / base
    i = 1
    while run.exists():
        run = parent / f"{base}-{i}"
        i += 1
    run.mkdir()
    latest = parent / "latest"
    try:
        tmp = parent / f".latest.{os.getpid()}"
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(run.name)
        os.replace(tmp, latest)
    except OSError:
        pass  # file systems without symlinks: no `latest` link
    return run


def write_status(run_dir: Path, state: str, **extra: Any) -> None:
    """``status.json``: ``running`` / ``complete`` / ``failed`` / ``interrupted``, with a reason."""
    write_json(run_dir / "status.json", {"state": state, **extra})


# --------------------------------------------------------------------------- a run's outputs


def write_run(result: RunResult) -> None:
    """Write a finished run's outputs into its run directory and mark it complete."""
    run_dir = result.run_dir
    assert run_dir is not None
    write_tum(run_dir / "trajectory.tum", result.trajectory)
    write_trajectory_csv(run_dir / "trajectory.csv", result.trajectory)
    if result.filter_trajectory is not None:
        write_tum(run_dir / FILTER_TRAJECTORY, result.filter_trajectory)
    if result.online_trajectory is not None:
        write_tum(run_dir / ONLINE_TRAJECTORY, result.online_trajectory)
    grid = result.grid
    save_npy(run_dir / "map.npy", grid.log_odds)
    write_json(run_dir / "map.json", {"geometry": grid.geometry.to_dict(),
                                      "values": "log-odds", "dtype": str(grid.log_odds.dtype)})
    ref = result.sequence.reference
    if ref is not None:
        at_scans = reference_at_scans(result.trajectory, ref)
        if at_scans is not None:
            write_tum(run_dir / "reference.tum", at_scans)
    from pfslam.maps import write_standard_formats

    write_standard_formats(run_dir, result.trajectory, grid)
    if result.config.output.map_png:
        from pfslam import figures

        figures.save(run_dir / "map.png", figures.map_figure(grid, result.trajectory, ref))
    write_json(run_dir / "metrics.json", result.metrics)
    try:
        (run_dir / CHECKPOINT).unlink()
    except FileNotFoundError:
        pass
    write_status(run_dir, "complete")


def load_run(run_dir: str | Path) -> tuple[Any, Trajectory, OccupancyGrid]:
    """Read a finished run directory back: its config (a ``RunConfig``), trajectory and map."""
    from pfslam import config as cfgmod

    run_dir = Path(run_dir)
    status = run_dir / "status.json"
    if status.exists():
        state = json.loads(status.read_text()).get("state")
        if state != "complete":
            raise PfslamError(f"{run_dir}: the run is not complete (status: {state})")
    cfg, _ = cfgmod.load_config(run_dir / "config.yaml")
    traj = read_tum(run_dir / "trajectory.tum")
    try:
        meta = json.loads((run_dir / "map.json").read_text())["geometry"]
        geo = GridGeometry(meta["x0"], meta["y0"], meta["resolution"], tuple(meta["shape"]))
        grid = OccupancyGrid(geo, np.load(run_dir / "map.npy"))
    except (OSError, KeyError, ValueError) as e:
        raise PfslamError(f"{run_dir}: cannot read the map (map.npy / map.json): {e}") from None
    return cfg, traj, grid


# --------------------------------------------------------------------------- texture pass outputs


MAX_SIDE = 8192  # texture images larger than this are written at a coarser scale


def image_step(shape: tuple[int, int], max_side: int = MAX_SIDE) -> int:
    """Cells per image pixel so that neither side exceeds ``max_side``."""
    return max(1, int(np.ceil(max(shape) / max_side)))


def texture_image(outputs: TextureOutputs, occupancy: OccupancyGrid | None = None,
                  step: int | None = None) -> np.ndarray:
    """North-up RGB image of the texture; unpainted cells show the occupancy map's gray (if given).

    With ``step > 1`` (default: :func:`image_step`) each pixel is the mean of a ``step x step``
    block of cells (painted cells only, where any is painted).
    """
    step = image_step(outputs.geometry.shape) if step is None else int(step)
    rgb = outputs.texture.transpose(1, 2, 0)
    painted = outputs.count > 0
    if occupancy is not None:
        from pfslam.render import occupancy_gray

        from pfslam.evaluation import resample_nearest

        lo, _ = resample_nearest(occupancy.log_odds, occupancy.geometry, outputs.geometry, fill=0.0)
        back = occupancy_gray(lo)
    else:
        back = np.zeros(painted.shape, np.uint8)
    if step > 1:
        h, w = (painted.shape[0] // step) * step, (painted.shape[1] // step) * step

        def blocks(a: np.ndarray) -> np.ndarray:
            a = a[:h, :w]
            return a.reshape(h // step, step, w // step, step, *a.shape[2:]).sum(axis=(1, 3))

        n = blocks(painted.astype(np.int64))
        rgb = np.rint(blocks(rgb.astype(np.float64) * painted[:, :, None]) / np.maximum(n, 1)[:, :, None])
        back = np.rint(blocks(back.astype(np.float64)) / (step * step))
        painted = n > 0
    out = np.where(painted[:, :, None], rgb, np.asarray(back)[:, :, None])
    return np.ascontiguousarray(np.clip(out, 0, 255).astype(np.uint8)[::-1])


def cloud_topdown(points: np.ndarray, colors: np.ndarray, resolution: float,
                  max_side: int = 4096) -> tuple[np.ndarray, GridGeometry]:
    """Top-down (north-up) RGB image of a coloured cloud: each pixel shows its highest point."""
    if points.shape[0] == 0:
        return np.zeros((1, 1, 3), np.uint8), GridGeometry(0.0, 0.0, resolution, (1, 1))
    lo = points[:, :2].min(axis=0)
    hi = points[:, :2].max(axis=0)
    res = max(float(resolution), float(np.max(hi - lo)) / max_side)
    shape = (int(np.floor((hi[1] - lo[1]) / res)) + 1, int(np.floor((hi[0] - lo[0]) / res)) + 1)
    geo = GridGeometry(float(lo[0]), float(lo[1]), res, shape)
    c = np.minimum(((points[:, 0] - lo[0]) / res).astype(np.int64), shape[1] - 1)
    r = np.minimum(((points[:, 1] - lo[1]) / res).astype(np.int64), shape[0] - 1)
    cell = r * shape[1] + c
    order = np.lexsort((points[:, 2], cell))  # by cell, then by height (highest last)
    cs = cell[order]
    last = np.ones(cs.shape[0], dtype=bool)
    last[:-1] = cs[1:] != cs[:-1]  # the last (highest) point of each cell
    top = order[last]
    img = np.zeros((shape[0] * shape[1], 3), dtype=np.uint8)
    img[cell[top]] = colors[top]
    return np.ascontiguousarray(img.reshape(shape[0], shape[1], 3)[::-1]), geo


def write_cloud(path: str | Path, points: np.ndarray, colors: np.ndarray,
                normals: np.ndarray | None = None) -> None:
    """Binary PLY (or any Open3D format by extension) written atomically (temp name + rename)."""
    from pfslam.o3d import open3d

    o3d = open3d()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if len(points) == 0 and path.suffix.lower() == ".ply":  # Open3D refuses to write no points
        header = ("ply\nformat binary_little_endian 1.0\nelement vertex 0\n"
                  + "".join(f"property double {a}\n" for a in "xyz")
                  + "".join(f"property uchar {c}\n" for c in ("red", "green", "blue"))
                  + "end_header\n")
        with atomic_open(path, "wb") as f:
            f.write(header.encode("ascii"))
        return
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64) / 255.0)
    if normals is not None and len(normals) == len(points):
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    with atomic_path(path, suffix=path.suffix) as tmp:  # Open3D picks the format by suffix
        if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=False, compressed=False):
            raise OSError(f"{path}: Open3D could not write the point cloud")


def write_mesh(path: str | Path, vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray) -> None:
    """A coloured triangle mesh as binary PLY (vertex normals included), written atomically and in
    chunks (:func:`pfslam.plugins.surface.ply.write_ply_mesh`: no second copy of a big mesh)."""
    from pfslam.plugins.surface.ply import write_ply_mesh

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        write_ply_mesh(f, np.asarray(vertices), np.asarray(triangles), np.asarray(colors, np.uint8))


def write_texture_outputs(run_dir: str | Path, outputs: TextureOutputs, occupancy: OccupancyGrid | None,
                          trajectory: Trajectory | None, *, truth: GroundTruth | None = None,
                          reference: Trajectory | None = None) -> dict[str, Any]:
    """Write texture.png / texture_trajectory.png / texture.npy / texture_count.npy / cloud.ply /
    cloud_topdown.png / texture.json into ``run_dir``; return the texture metrics.

    texture.png and cloud_topdown.png are figures (:mod:`pfslam.figures`: metres, legend of the
    ``trajectory`` and the ``reference``, scale bar, north arrow); texture_trajectory.png is the
    texture at one pixel per cell (:func:`texture_image`) with the trajectory drawn in.
    """
    from pfslam import figures

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    step = image_step(outputs.geometry.shape)
    img = texture_image(outputs, occupancy, step)
    figures.save(run_dir / "texture.png", figures.raster_figure(
        img, outputs.geometry, step, estimate=trajectory, reference=reference, title="texture map"))
    if trajectory is not None and len(trajectory) >= 2:
        from pfslam.render import draw_path

        with_traj = img.copy()
        draw_path(with_traj, trajectory, outputs.geometry, (220, 0, 0), step,
                  1 if max(img.shape[:2]) < 1500 else 2)
        save_png(run_dir / "texture_trajectory.png", with_traj)
    save_npy(run_dir / "texture.npy", outputs.texture)
    save_npy(run_dir / "texture_count.npy", outputs.count)
    write_cloud(run_dir / "cloud.ply", outputs.cloud_points, outputs.cloud_colors, outputs.cloud_normals)
    top, top_geo = cloud_topdown(outputs.cloud_points, outputs.cloud_colors, outputs.voxel_size)
    # the pixels that no point reaches are black in the raw top view: drawn light gray
    figures.save(run_dir / "cloud_topdown.png", figures.raster_figure(
        top, top_geo, estimate=trajectory, reference=reference, title="point cloud, top view",
        empty_rgb=(0, 0, 0)))
    metrics = dict(outputs.metrics)
    from pfslam.evaluation import texture_metrics

    if truth is not None and truth.texture is not None:
        metrics.update(texture_metrics(outputs.texture, outputs.count, outputs.geometry, truth))
    metrics["timings"] = dict(outputs.timings)
    metrics["files"] = ["texture.png", "texture.npy", "texture_count.npy", "cloud.ply", "cloud_topdown.png"] + (
        ["texture_trajectory.png"] if trajectory is not None and len(trajectory) >= 2 else [])
    mesh = outputs.mesh
    if mesh is not None:
        from pfslam.plugins.surface.view import mesh_view

        write_mesh(run_dir / "mesh.ply", mesh.vertices, mesh.triangles, mesh.colors)
        save_png(run_dir / "mesh_view.png", mesh_view(mesh.vertices, mesh.triangles, mesh.colors))
        metrics["files"] += ["mesh.ply", "mesh_view.png"]
    write_json(run_dir / "texture.json", {
        "metrics": metrics, "frames": [asdict(f) for f in outputs.frames]})
    return metrics
