"""Run directories, atomic writes, trajectory files (TUM / CSV), a run's outputs and reading them back."""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

from pfslam.errors import DataError, PfslamError
from pfslam.types import NS_PER_S, GridGeometry, OccupancyGrid, RunResult, Trajectory

CHECKPOINT = "checkpoint.npz"
FILTER_TRAJECTORY = "trajectory_filter.tum"  # before loop closure (written only with one)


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


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """TUM format ``t x y z qx qy qz qw`` (t in seconds), readable by evo."""
    t = traj.t.astype(np.float64) / NS_PER_S
    q = _quat_from_yaw(traj.poses[:, 2])
    lines = [
        f"{ti:.9f} {p[0]:.6f} {p[1]:.6f} 0.000000 {qi[0]:.9f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f}"
        for ti, p, qi in zip(t, traj.poses, q)
    ]
    write_text(path, "\n".join(lines) + "\n")


def read_tum(path: str | Path) -> Trajectory:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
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


def write_trajectory_csv(path: str | Path, traj: Trajectory) -> None:
    lines = ["t_ns,x,y,yaw"] + [
        f"{int(ti)},{p[0]:.6f},{p[1]:.6f},{p[2]:.9f}" for ti, p in zip(traj.t, traj.poses)
    ]
    write_text(path, "\n".join(lines) + "\n")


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


def reference_at_scans(traj: Trajectory, ref: Trajectory) -> Trajectory | None:
    """The reference on the estimate's time base: interpolated at the scan times it covers."""
    t = traj.t
    inside = (t >= ref.t[0]) & (t <= ref.t[-1])
    if not np.any(inside):
        return None
    return Trajectory(t=t[inside], poses=ref.interpolate(t[inside]))


def write_run(result: RunResult) -> None:
    """Write a finished run's outputs into its run directory and mark it complete."""
    run_dir = result.run_dir
    assert run_dir is not None
    write_tum(run_dir / "trajectory.tum", result.trajectory)
    write_trajectory_csv(run_dir / "trajectory.csv", result.trajectory)
    if result.filter_trajectory is not None:
        write_tum(run_dir / FILTER_TRAJECTORY, result.filter_trajectory)
    grid = result.grid
    save_npy(run_dir / "map.npy", grid.log_odds)
    write_json(run_dir / "map.json", {"geometry": grid.geometry.to_dict(),
                                      "values": "log-odds", "dtype": str(grid.log_odds.dtype)})
    ref = result.sequence.reference
    if ref is not None:
        at_scans = reference_at_scans(result.trajectory, ref)
        if at_scans is not None:
            write_tum(run_dir / "reference.tum", at_scans)
    if result.config.output.map_png:
        from pfslam.render import map_image

        save_png(run_dir / "map.png", map_image(grid, result.trajectory, ref))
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
