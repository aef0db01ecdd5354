"""Figures: maps, rasters (texture, cloud top view) and trajectories in metres with a legend, a
scale bar and a north arrow; the reference visible under the estimate; summary text helpers."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam import figures
from pfslam.cli import plural, progress_columns
from pfslam.types import GridGeometry, OccupancyGrid, Trajectory

pytest.importorskip("matplotlib")


def _colour_mask(img: np.ndarray, rgb) -> np.ndarray:
    return np.all(img == np.asarray(rgb, np.uint8), axis=2)


def _loop(n: int = 200, r: float = 20.0) -> Trajectory:
    a = np.linspace(0.0, 1.5 * np.pi, n)
    t = np.arange(n, dtype=np.int64) * 10**8
    return Trajectory(t=t, poses=np.stack([r * np.cos(a), r * np.sin(a), a + np.pi / 2], 1))


def test_decorations_legend_scale_bar_north_arrow_axes_in_metres():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    est = _loop()
    figures.draw_trajectories(ax, est, _loop(r=20.5))
    figures.decorate(ax, (-25.0, 25.0, -25.0, 25.0), title="a loop")
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["reference", "estimate"]
    bars = [a for a in ax.artists if isinstance(a, AnchoredSizeBar)]
    assert len(bars) == 1 and bars[0].txt_label.get_text() == "10 m"
    assert any(t.get_text() == "N" for t in ax.texts)
    assert "(m)" in ax.get_xlabel() and "(m)" in ax.get_ylabel() and ax.get_title() == "a loop"
    # the reference is wider and drawn below the estimate
    lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
    assert lines["reference"].get_linewidth() > 2 * lines["estimate"].get_linewidth()
    assert lines["reference"].get_zorder() < lines["estimate"].get_zorder()
    assert [figures._nice_length(s) for s in (50.0, 7.0, 1000.0)] == [10.0, 1.0, 200.0]


def test_map_figure_shows_both_paths_north_up_at_a_readable_size():
    geo = GridGeometry(-30.0, -30.0, 0.1, (600, 600))
    lo = np.zeros(geo.shape, np.float32)
    lo[500:510, :] = 3.0  # a wall in the north
    est = _loop()
    img = figures.map_figure(OccupancyGrid(geo, lo), est, _loop(r=20.0))
    assert min(img.shape[:2]) >= 1000 and img.dtype == np.uint8
    red, blue = _colour_mask(img, figures.EST_RGB), _colour_mask(img, figures.REF_RGB)
    # the same path twice: the wider reference still shows on both sides of the estimate
    assert red.sum() > 1000 and blue.sum() > red.sum()
    dark = np.all(img < 40, axis=2)
    rows = np.nonzero(dark[:, img.shape[1] // 2 - 100: img.shape[1] // 2 + 100].any(axis=1))[0]
    wall_rows = rows[(rows > 0.05 * img.shape[0]) & (rows < 0.5 * img.shape[0])]
    assert wall_rows.size > 0  # the northern wall is in the upper half


def test_raster_figure_of_a_top_view_marks_empty_pixels(tmp_path):
    top = np.zeros((200, 300, 3), np.uint8)
    top[50:150, 100:200] = (10, 200, 10)  # some green points, the rest empty (black)
    geo = GridGeometry(0.0, 0.0, 0.05, (200, 300))
    img = figures.raster_figure(top, geo, estimate=_loop(r=3.0), empty_rgb=(0, 0, 0))
    # 5/6 of the raster is empty, 1/6 green: light gray, not black, where nothing is
    assert _colour_mask(img, figures.EMPTY_RGB).sum() > 3 * _colour_mask(img, (10, 200, 10)).sum()
    assert _colour_mask(img, (10, 200, 10)).sum() > 1000
    assert figures.raster_extent(top.shape, geo, 1) == (0.0, 15.0, 0.0, 10.0)
    assert figures.raster_extent((100, 150), geo, 2) == (0.0, 15.0, 0.0, 10.0)
    out = figures.save(tmp_path / "f" / "top.png", img)
    import cv2

    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "f" / "top.png"))[:, :, ::-1], out)


def test_plural_and_progress_columns_follow_the_terminal():
    assert plural(1, "particle") == "1 particle"
    assert plural(100, "particle") == "100 particles"
    assert plural(0, "loop") == "0 loops"
    assert plural(1234, "scan") == "1,234 scans"
    from rich.progress import BarColumn, TimeRemainingColumn

    for width in (50, 80, 120, 200):
        cols = progress_columns(width)
        bar = [c for c in cols if isinstance(c, BarColumn)]
        assert len(bar) == 1 and bar[0].bar_width is None  # the bar takes the width left
    assert len(progress_columns(50)) < len(progress_columns(80)) < len(progress_columns(120))
    assert any(isinstance(c, TimeRemainingColumn) for c in progress_columns(80))
