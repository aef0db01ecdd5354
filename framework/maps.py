"""The map and trajectory in the formats other tools open: nav2 / map_server's PGM + YAML, PLY
point sets, and the standard files every run writes beside its own (map.pgm, map.yaml,
trajectory.kitti)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pfslam.errors import DataError
from pfslam.results import as_written, atomic_open, write_kitti, write_text
from pfslam.types import OccupancyGrid, Trajectory


# --------------------------------------------------------------------------- maps for other tools

# nav2 / ROS map_server "trinary" images: free 254, occupied 0, unknown 205 (map_saver's shades).
# A cell is written occupied when its occupancy in percent (rint(100 p), as an OccupancyGrid
# message holds it) is at least 65 and free when it is at most 20 (rint of 19.6). The YAML's
# free_thresh is 0.196, ROS 1 map_saver's value: map_server reads a shade s as occupancy
# 1 - s/255, and 205 gives 0.19608, which must not count as free (with nav2's default of 0.25,
# unknown space would load as free).
NAV2_OCCUPIED_THRESH = 0.65
NAV2_FREE_THRESH = 0.196
PGM_FREE, PGM_OCCUPIED, PGM_UNKNOWN = 254, 0, 205


def nav2_image(log_odds: np.ndarray) -> np.ndarray:
    """``(rows, cols)`` uint8 trinary image of a log-odds grid, north up (the grid's last row is
    the image's first): 254 free, 0 occupied, 205 unknown. Converted a band of rows at a time, so
    that the float64 temporaries stay small beside a large map (a 7.5 km drive's grid)."""
    log_odds = np.asarray(log_odds)
    img = np.full(log_odds.shape, PGM_UNKNOWN, dtype=np.uint8)
    rows = max(1, _BAND_CELLS // max(1, log_odds.shape[1])) if log_odds.ndim == 2 else 0
    for r0 in range(0, log_odds.shape[0], rows or 1):
        band = log_odds[r0:r0 + rows] if rows else log_odds
        p = 1.0 / (1.0 + np.exp(-np.clip(np.asarray(band, dtype=np.float64), -60.0, 60.0)))
        pct = np.rint(100.0 * p)
        out = img[r0:r0 + rows] if rows else img
        out[pct <= np.rint(100.0 * NAV2_FREE_THRESH)] = PGM_FREE
        out[pct >= np.rint(100.0 * NAV2_OCCUPIED_THRESH)] = PGM_OCCUPIED
        if not rows:
            break
    return np.ascontiguousarray(img[::-1])


_BAND_CELLS = 1 << 20  # cells per band of nav2_image (8 MB per float64 temporary)


def write_pgm(path: str | Path, image: np.ndarray, comment: str = "") -> None:
    """Binary 8-bit PGM (P5), written atomically."""
    img = np.ascontiguousarray(np.asarray(image, dtype=np.uint8))
    if img.ndim != 2:
        raise ValueError(f"write_pgm: need a 2-D image, got shape {img.shape}")
    head = "P5\n" + (f"# {comment}\n" if comment else "") + f"{img.shape[1]} {img.shape[0]}\n255\n"
    with atomic_open(path, "wb") as f:
        f.write(head.encode("ascii"))
        f.write(img.tobytes())


def read_pgm(path: str | Path) -> np.ndarray:
    """An 8-bit binary PGM (P5) as a ``(rows, cols)`` uint8 array."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.find(b"\n", pos) + 1 or len(data)
            continue
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise DataError(path, "truncated PGM header")
        fields.append(data[pos:end])
        pos = end
    if fields[0] != b"P5" or fields[3] != b"255":
        raise DataError(path, f"expected a binary 8-bit PGM (P5, maxval 255), got {fields[0]!r} {fields[3]!r}")
    w, h = int(fields[1]), int(fields[2])
    body = data[pos + 1:pos + 1 + w * h]
    if len(body) != w * h:
        raise DataError(path, f"expected {w * h} bytes of pixels, got {len(body)}")
    return np.frombuffer(body, dtype=np.uint8).reshape(h, w).copy()


def write_nav2_map(run_dir: str | Path, grid: OccupancyGrid, stem: str = "map") -> None:
    """``map.pgm`` + ``map.yaml`` as nav2's map_server loads them: the image north up, the
    origin the pose of its lower-left corner (the grid's ``x0, y0``, yaw 0)."""
    run_dir = Path(run_dir)
    geo = grid.geometry
    write_pgm(run_dir / f"{stem}.pgm", nav2_image(grid.log_odds),
              comment=f"pfslam occupancy, {geo.resolution!r} m/pixel")
    text = (f"image: {stem}.pgm\n"
            "mode: trinary\n"
            f"resolution: {float(geo.resolution)!r}\n"
            f"origin: [{float(geo.x0)!r}, {float(geo.y0)!r}, 0.0]\n"
            "negate: 0\n"
            f"occupied_thresh: {NAV2_OCCUPIED_THRESH}\n"
            f"free_thresh: {NAV2_FREE_THRESH}\n")
    write_text(run_dir / f"{stem}.yaml", text)


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY of ``(N, 3)`` points (float64) with optional uint8 RGB colours."""
    pts = np.asarray(points, dtype="<f8").reshape(-1, 3)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(pts.shape[0], dtype=fields)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None:
        cols = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        rec["red"], rec["green"], rec["blue"] = cols[:, 0], cols[:, 1], cols[:, 2]
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {pts.shape[0]}"]
    head += [f"property {'double' if t == '<f8' else 'uchar'} {n}" for n, t in fields]
    head.append("end_header")
    with atomic_open(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode("ascii"))
        f.write(rec.tobytes())


def write_standard_formats(run_dir: str | Path, traj: Trajectory, grid: OccupancyGrid) -> list[str]:
    """The files other tools open, written into every run directory: ``map.pgm`` + ``map.yaml``
    (nav2 map_server) and ``trajectory.kitti``, whose poses are those of ``trajectory.tum`` as
    read back (so that ``pfslam export`` of the run writes the same file). Returns their names."""
    run_dir = Path(run_dir)
    write_nav2_map(run_dir, grid)
    write_kitti(run_dir / "trajectory.kitti", as_written(traj))
    return ["map.pgm", "map.yaml", "trajectory.kitti"]
