"""The map outputs that work a band of rows at a time give what a whole-array pass gives."""

from __future__ import annotations

import numpy as np

from pfslam import evaluation, maps
from pfslam.types import GridGeometry, OccupancyGrid


def random_grid(rng, shape=(53, 41)):
    lo = rng.normal(0.0, 2.0, shape).astype(np.float32)
    lo[rng.random(shape) < 0.4] = 0.0  # unobserved cells
    return OccupancyGrid(GridGeometry(-1.3, 2.2, 0.1, shape), lo)


def test_nav2_image_by_bands(monkeypatch):
    grid = random_grid(np.random.default_rng(0))
    whole = maps.nav2_image(grid.log_odds)
    for cells in (1, 41, 100, 41 * 7):
        monkeypatch.setattr(maps, "_BAND_CELLS", cells)
        assert np.array_equal(maps.nav2_image(grid.log_odds), whole)
    assert set(np.unique(whole)) <= {maps.PGM_FREE, maps.PGM_OCCUPIED, maps.PGM_UNKNOWN}


def test_map_accuracy_by_bands(monkeypatch):
    rng = np.random.default_rng(1)
    grid = random_grid(rng)
    truth = rng.random((70, 60)) < 0.2
    truth_geo = GridGeometry(-2.0, 1.5, 0.1, (70, 60))
    whole = evaluation.map_accuracy(grid, truth, truth_geo)
    assert whole["occupied_cells"] > 0 and whole["recall"] is not None
    for cells in (1, 41, 41 * 3 + 5, 1000):
        monkeypatch.setattr(evaluation, "MAP_BAND_CELLS", cells)
        assert evaluation.map_accuracy(grid, truth, truth_geo) == whole
