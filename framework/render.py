"""Images of maps and trajectories with numpy + OpenCV (no display, no matplotlib)."""

from __future__ import annotations

import numpy as np

from pfslam.types import GridGeometry, OccupancyGrid, Trajectory

MAX_SIDE = 8192  # larger maps are shown at a coarser scale


def occupancy_gray(log_odds: np.ndarray) -> np.ndarray:
    """Log-odds -> uint8 gray: free white, occupied black, unknown mid gray (rows as stored)."""
    p = 1.0 / (1.0 + np.exp(-np.clip(log_odds.astype(np.float32), -30, 30)))
    return np.round(255.0 * (1.0 - p)).astype(np.uint8)


def _scale(shape: tuple[int, int]) -> int:
    return max(1, int(np.ceil(max(shape) / MAX_SIDE)))


def to_pixels(xy: np.ndarray, geo: GridGeometry, step: int = 1) -> np.ndarray:
    """World (x, y) -> integer pixel (u, v) in a north-up image of the grid."""
    rows = geo.shape[0]
    u = (xy[:, 0] - geo.x0) / geo.resolution / step
    v = (rows - (xy[:, 1] - geo.y0) / geo.resolution) / step
    return np.stack([u, v], -1).round().astype(np.int32)


def draw_path(img: np.ndarray, traj: Trajectory, geo: GridGeometry, color: tuple[int, int, int],
              step: int = 1, thickness: int = 1) -> None:
    import cv2

    if len(traj) < 2:
        return
    pts = to_pixels(traj.poses[:, :2], geo, step)
    cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, color, thickness, lineType=cv2.LINE_AA)


def map_image(grid: OccupancyGrid, traj: Trajectory | None = None, ref: Trajectory | None = None) -> np.ndarray:
    """RGB image (north up) of the occupancy map with the estimate (red) and reference (green)."""
    step = _scale(grid.geometry.shape)
    lo = grid.log_odds
    if step > 1:
        h, w = (lo.shape[0] // step) * step, (lo.shape[1] // step) * step
        lo = lo[:h, :w].reshape(h // step, step, w // step, step).max(axis=(1, 3))
    gray = occupancy_gray(lo)[::-1]
    img = np.repeat(gray[:, :, None], 3, axis=2).copy()
    thick = 1 if max(img.shape[:2]) < 1500 else 2
    if ref is not None:
        draw_path(img, ref, grid.geometry, (0, 160, 0), step, thick)
    if traj is not None:
        draw_path(img, traj, grid.geometry, (220, 0, 0), step, thick)
    return img
