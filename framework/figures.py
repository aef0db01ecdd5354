"""Figures a person can show: maps, textures and trajectories in metres, north up, with a legend
(estimate, reference), a scale bar and a north arrow. One module draws these decorations for
every figure pfslam writes (``map.png``, ``texture.png``, ``cloud_topdown.png``, ``pfslam eval
--plot``).

matplotlib's object API on the Agg canvas (no pyplot, no display, no global state). The
reference is drawn first, wide and light, and the estimate thin on top of it, so that both stay
visible where they coincide. A figure is returned as an ``(H, W, 3)`` RGB array and written with
:func:`pfslam.results.save_png` (atomically).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pfslam.types import GridGeometry, Trajectory

EST_RGB = (220, 40, 40)
REF_RGB = (30, 90, 220)
EMPTY_RGB = (235, 235, 235)  # where a raster has nothing (no cloud point)
EST_WIDTH, REF_WIDTH = 1.6, 4.5  # line widths in points: the reference shows on both sides
DPI = 150
LONG_SIDE_IN = 9.0  # the data area's longer side (inches): 1350 px at DPI
MAX_RASTER = 3000  # rasters are reduced to at most this many pixels a side before drawing


def _rgb(c: tuple[int, int, int]) -> tuple[float, float, float]:
    return (c[0] / 255.0, c[1] / 255.0, c[2] / 255.0)


def _new_figure(extent: tuple[float, float, float, float]):
    """A figure whose data area has the aspect of ``extent`` (xmin, xmax, ymin, ymax)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w = max(extent[1] - extent[0], 1e-6)
    h = max(extent[3] - extent[2], 1e-6)
    aspect = float(np.clip(h / w, 0.25, 4.0))
    if aspect <= 1.0:
        wi, hi = LONG_SIDE_IN, max(LONG_SIDE_IN * aspect, 3.0)
    else:
        wi, hi = max(LONG_SIDE_IN / aspect, 3.0), LONG_SIDE_IN
    fig = Figure(figsize=(wi + 1.6, hi + 1.6), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    return fig, ax


def _nice_length(span: float) -> float:
    """A round length (1, 2 or 5 x 10^k) close to a fifth of ``span``."""
    target = max(span / 5.0, 1e-9)
    base = 10.0 ** np.floor(np.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * base <= target:
            return float(m * base)
    return float(base)


def decorate(ax, extent: tuple[float, float, float, float], title: str = "",
             legend: bool = True) -> None:
    """Axes in metres, equal scale, a scale bar (lower left), a north arrow (upper right) and a
    legend of the labelled lines: the decorations every pfslam figure carries."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x, east (m)", fontsize=11)
    ax.set_ylabel("y, north (m)", fontsize=11)
    ax.tick_params(labelsize=10)
    if title:
        ax.set_title(title, fontsize=13)
    span = max(extent[1] - extent[0], extent[3] - extent[2])
    bar = _nice_length(span)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar, f"{bar:g} m", "lower left", pad=0.6,
                                  color="black", frameon=True, size_vertical=span / 250.0,
                                  fontproperties={"size": 11}))
    ax.annotate("N", xy=(0.95, 0.96), xytext=(0.95, 0.84), xycoords="axes fraction",
                ha="center", va="center", fontsize=13, fontweight="bold",
                arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 2},
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8})
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=11, framealpha=0.9)


def draw_trajectories(ax, estimate: Trajectory | None, reference: Trajectory | None) -> None:
    """The reference (wide, below) and the estimate (thin, above), with start and end marks."""
    for traj, rgb, width, label, z in ((reference, REF_RGB, REF_WIDTH, "reference", 2),
                                       (estimate, EST_RGB, EST_WIDTH, "estimate", 3)):
        if traj is None or len(traj) == 0:
            continue
        xy = traj.poses[:, :2]
        ax.plot(xy[:, 0], xy[:, 1], color=_rgb(rgb), lw=width, label=label, zorder=z,
                solid_capstyle="round")
        ax.plot(xy[0, 0], xy[0, 1], "o", color=_rgb(rgb), ms=7, zorder=z)
        ax.plot(xy[-1, 0], xy[-1, 1], "s", color=_rgb(rgb), ms=7, mfc="none", mew=2, zorder=z)


def to_array(fig) -> np.ndarray:
    """The rendered figure as an ``(H, W, 3)`` uint8 RGB array."""
    fig.canvas.draw()
    return np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3])


def raster_extent(image_shape: tuple[int, ...], geometry: GridGeometry,
                  step: int = 1) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of a north-up raster of ``geometry`` at ``step`` cells a pixel
    (the grid's first rows and columns, as the image makers keep them)."""
    res = geometry.resolution * step
    return (geometry.x0, geometry.x0 + image_shape[1] * res,
            geometry.y0, geometry.y0 + image_shape[0] * res)


def _reduce(image: np.ndarray) -> np.ndarray:
    """Every k-th pixel so that no side exceeds MAX_RASTER (the figure has fewer pixels anyway)."""
    k = int(np.ceil(max(image.shape[:2]) / MAX_RASTER))
    return image[::k, ::k] if k > 1 else image


def raster_figure(image: np.ndarray, geometry: GridGeometry, step: int = 1, *,
                  estimate: Trajectory | None = None, reference: Trajectory | None = None,
                  title: str = "", empty_rgb: tuple[int, int, int] | None = None) -> np.ndarray:
    """A north-up raster (gray or RGB, first row north) of ``geometry`` in metres, with the
    trajectories and the decorations. ``empty_rgb``: pixels of exactly this colour hold nothing
    and are drawn light gray (a top view's background)."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if empty_rgb is not None:
        empty = np.all(img == np.asarray(empty_rgb, dtype=img.dtype), axis=2)
        img = img.copy()
        img[empty] = EMPTY_RGB
    extent = raster_extent(img.shape, geometry, step)
    fig, ax = _new_figure(extent)
    small = max(img.shape[:2]) < 1000
    ax.imshow(_reduce(img), extent=extent, origin="upper",
              interpolation="nearest" if small else "antialiased", zorder=1)
    draw_trajectories(ax, estimate, reference)
    decorate(ax, extent, title)
    return to_array(fig)


def map_figure(grid, estimate: Trajectory | None = None, reference: Trajectory | None = None,
               title: str = "occupancy map") -> np.ndarray:
    """``map.png``: the occupancy grid (free white, occupied black, unknown gray) with the
    estimate and the reference."""
    from pfslam.render import MAX_SIDE, occupancy_gray

    lo = grid.log_odds
    step = max(1, int(np.ceil(max(lo.shape) / min(MAX_SIDE, MAX_RASTER))))
    if step > 1:  # a block's most occupied cell, so that thin walls survive the reduction
        h, w = (lo.shape[0] // step) * step, (lo.shape[1] // step) * step
        # the maximum over the step x step offsets, view by view: no copy of a large grid
        red = lo[0:h:step, 0:w:step].copy()
        for i in range(step):
            for j in range(step):
                if i or j:
                    np.maximum(red, lo[i:h:step, j:w:step], out=red)
        lo = red
    gray = occupancy_gray(lo)[::-1]
    return raster_figure(gray, grid.geometry, step, estimate=estimate, reference=reference,
                         title=title)


def trajectory_figure(estimate: Trajectory, reference: Trajectory | None = None,
                      title: str = "") -> np.ndarray:
    """The trajectories alone on white (``pfslam eval --plot``)."""
    xy = [t.poses[:, :2] for t in (estimate, reference) if t is not None and len(t) > 0]
    pts = np.concatenate(xy, axis=0)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.06 * max(float(np.max(hi - lo)), 1.0)
    extent = (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))
    fig, ax = _new_figure(extent)
    ax.grid(True, color="0.9", zorder=0)
    draw_trajectories(ax, estimate, reference)
    decorate(ax, extent, title)
    return to_array(fig)


def save(path: str | Path, image: np.ndarray) -> np.ndarray:
    """Write a figure's array as PNG (atomically) and return it."""
    from pfslam.results import save_png

    save_png(path, image)
    return image
