"""The tiled log-odds mapper: numba kernel == plain-Python reference, growth, clipping, state."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from pydantic import ValidationError

from pfslam.errors import ConfigError, PluginError
from pfslam.plugins.mapping.logodds import LogOddsMapper
from pfslam.types import Scan

# --------------------------------------------------------------------------- reference


def reference_ray(a, b):
    """Cells from ``a`` to ``b`` (inclusive), closed form, vectorized: cell ``i`` is ``i`` steps
    along the major axis and ``floor((2*i*m + M) / (2*M))`` steps along the minor one."""
    (r0, c0), (r1, c1) = a, b
    dr, dc = r1 - r0, c1 - c0
    big, small = max(abs(dr), abs(dc)), min(abs(dr), abs(dc))
    if big == 0:
        return np.array([[r0, c0]], dtype=np.int64)
    i = np.arange(big + 1, dtype=np.int64)
    minor = (2 * i * small + big) // (2 * big)
    sr, sc = (1 if dr > 0 else -1), (1 if dc > 0 else -1)
    if abs(dr) >= abs(dc):
        return np.stack([r0 + sr * i, c0 + sc * minor], axis=1)
    return np.stack([r0 + sr * minor, c0 + sc * i], axis=1)


def reference_cell(pose, pt, res):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    wx = c * pt[0] - s * pt[1] + pose[0]
    wy = s * pt[0] + c * pt[1] + pose[1]
    return (math.floor(wy / res), math.floor(wx / res))


class ReferenceMap:
    """A dict of global cell -> float32 log-odds, updated in the documented order."""

    def __init__(self, p: LogOddsMapper.Params):
        self.p = p
        self.cells: dict[tuple[int, int], np.float32] = {}

    def _add(self, cell, inc):
        v = float(self.cells.get(cell, np.float32(0.0))) + inc
        self.cells[cell] = np.float32(min(max(v, self.p.clip_min), self.p.clip_max))

    def update(self, pose, scan):
        p, res = self.p, self.p.resolution
        s = reference_cell(pose, scan.origin, res)
        ends = [reference_cell(pose, q, res) for q in scan.points]
        frees = ([reference_cell(pose, q, res) for q in scan.free]
                 if p.mark_free_for_no_return else [])
        for e in ends:
            for cell in reference_ray(s, e)[:-1]:
                self._add(tuple(int(v) for v in cell), p.l_free)
        for e in frees:
            for cell in reference_ray(s, e):
                self._add(tuple(int(v) for v in cell), p.l_free)
        for e in ends:
            self._add(e, p.l_occ)


def assert_matches_reference(m: LogOddsMapper, ref: ReferenceMap):
    g = m.grid()
    res = g.geometry.resolution
    row0, col0 = round(g.geometry.y0 / res), round(g.geometry.x0 / res)
    expect = np.zeros_like(g.log_odds)
    for (r, c), v in ref.cells.items():
        expect[r - row0, c - col0] = v
    np.testing.assert_array_equal(g.log_odds, expect)
    # the view's bitmap is log_odds > threshold over its own (larger) area, zero elsewhere
    v = m.view()
    vr0, vc0 = round(v.geometry.y0 / res), round(v.geometry.x0 / res)
    bm = np.zeros(v.occupied.shape, dtype=np.uint8)
    for (r, c), lo in ref.cells.items():
        bm[r - vr0, c - vc0] = lo > ref.p.occupied_threshold
    np.testing.assert_array_equal(v.occupied, bm)
    assert m.n_occupied == int(bm.sum())
    assert v.empty == (bm.sum() == 0)


def make(**kw) -> LogOddsMapper:
    return LogOddsMapper(LogOddsMapper.Params(**kw), rng=np.random.default_rng(0))


def scan(points, free=(), origin=(0.4, -0.1)) -> Scan:
    return Scan(t=0, points=np.asarray(points, dtype=np.float64).reshape(-1, 2),
                origin=np.asarray(origin, dtype=np.float64),
                free=np.asarray(free, dtype=np.float64).reshape(-1, 2))


def random_scan(rng, k=80, f=10, rmax=25.0):
    a = rng.uniform(-np.pi, np.pi, k)
    r = rng.uniform(0.0, rmax, k)
    b = rng.uniform(-np.pi, np.pi, f)
    return scan(np.stack([r * np.cos(a), r * np.sin(a)], 1),
                np.stack([rmax * np.cos(b), rmax * np.sin(b)], 1))


# --------------------------------------------------------------------------- kernel == reference


@pytest.mark.parametrize("seed", range(5))
def test_random_scans_equal_reference(seed):
    rng = np.random.default_rng(seed)
    kw = [{}, {"resolution": 0.5, "tile_size": 16}, {"mark_free_for_no_return": False},
          {"l_occ": 2.0, "l_free": -1.3, "clip_min": -3.0, "clip_max": 4.0,
           "occupied_threshold": 1.0, "tile_size": 32},
          {"resolution": 0.1, "tile_size": 16, "margin_tiles": 1}][seed]
    m = make(**kw)
    ref = ReferenceMap(m.params)
    pose = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-np.pi, np.pi)])
    for _ in range(12):
        pose = pose + np.array([rng.normal(0, 8), rng.normal(0, 8), rng.normal(0, 0.5)])
        sc = random_scan(rng)
        m.update(pose, sc)
        ref.update(pose, sc)
    assert_matches_reference(m, ref)


def test_rays_of_every_octant_and_zero_length():
    m = make(resolution=1.0, tile_size=16)
    ref = ReferenceMap(m.params)
    pose = np.array([0.0, 0.0, 0.0])
    ends = [(7, 3), (3, 7), (-3, 7), (-7, 3), (-7, -3), (-3, -7), (3, -7), (7, -3),  # octants
            (5, 5), (-5, 5), (5, -5), (-5, -5), (9, 0), (0, 9), (-9, 0), (0, -9),  # diagonals/axes
            (0.3, 0.2), (0.9, 0.9), (40.5, -17.2)]  # the sensor's own cell; a long ray
    for e in ends:  # one ray per scan, so each ray's cells can be checked alone
        single = make(resolution=1.0, tile_size=16)
        sc = scan([e], origin=(0.5, 0.5))
        single.update(pose, sc)
        cells = reference_ray(reference_cell(pose, (0.5, 0.5), 1.0), reference_cell(pose, e, 1.0))
        g = single.grid()
        r0, c0 = round(g.geometry.y0), round(g.geometry.x0)
        touched = {(r + r0, c + c0) for r, c in zip(*np.nonzero(g.log_odds))}
        assert touched == {tuple(map(int, c)) for c in cells}
        end = tuple(map(int, cells[-1]))
        assert g.log_odds[end[0] - r0, end[1] - c0] == np.float32(m.params.l_occ)
        assert np.sum(g.log_odds < 0) == len(cells) - 1
        m.update(pose, sc)
        ref.update(pose, sc)
    assert_matches_reference(m, ref)


def test_reference_ray_is_bresenham():
    # independent sanity of the closed form: 8-connected, no repeated cells, both ends included,
    # and within half a cell of the ideal line (integer math: 2*|cross| <= major length)
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = tuple(int(v) for v in rng.integers(-30, 30, 2))
        b = tuple(int(v) for v in rng.integers(-30, 30, 2))
        cells = reference_ray(a, b)
        assert tuple(cells[0]) == a and tuple(cells[-1]) == b
        d = np.abs(np.diff(cells, axis=0))
        assert np.all(d.max(axis=1) == 1)
        dr, dc = b[0] - a[0], b[1] - a[1]
        cross = (cells[:, 0] - a[0]) * dc - (cells[:, 1] - a[1]) * dr
        assert np.all(2 * np.abs(cross) <= max(abs(dr), abs(dc)))


# --------------------------------------------------------------------------- the map


def test_clipping():
    m = make(resolution=0.5)
    pose = np.array([3.0, 4.0, 0.3])
    sc = scan([[10.0, 0.0], [0.0, 6.0]], origin=(0.0, 0.0))
    for _ in range(40):
        m.update(pose, sc)
    g = m.grid().log_odds
    assert g.max() == np.float32(m.params.clip_max)
    assert g.min() == np.float32(m.params.clip_min)
    assert set(np.unique(g).tolist()) == {np.float32(m.params.clip_min), 0.0,
                                          np.float32(m.params.clip_max)}
    assert m.n_occupied == 2


def test_grows_with_the_drive_and_memory_follows_the_area_seen():
    m = make(resolution=0.25, tile_size=64)
    rng = np.random.default_rng(2)
    a = np.deg2rad(np.arange(0, 360, 2.0))
    heading = np.deg2rad(30.0)
    rng_m = 30.0
    pts = np.stack([rng_m * np.cos(a), rng_m * np.sin(a)], 1)
    for i in range(0, 2000, 2):  # 2 km, a scan every 2 m
        d = float(i)
        pose = np.array([d * np.cos(heading), d * np.sin(heading), rng.uniform(-np.pi, np.pi)])
        m.update(pose, scan(pts))
    tile_m = 64 * 0.25
    seen_m2 = 2000 * 2 * rng_m + np.pi * rng_m ** 2  # the swept corridor
    v = m.view().geometry
    bbox_tiles = (v.shape[0] // 64) * (v.shape[1] // 64)
    assert seen_m2 / tile_m ** 2 <= m.n_tiles <= 2.0 * seen_m2 / tile_m ** 2
    assert m.n_tiles < 0.15 * bbox_tiles
    # log-odds memory is the tiles (pool capacity grows by half at most), not the bounding box
    assert m.tiles.nbytes <= 1.6 * m.n_tiles * 64 * 64 * 4 + 16 * 64 * 64 * 4
    xmin, xmax, ymin, ymax = v.extent()
    assert xmin <= -rng_m and xmax >= 2000 * np.cos(heading) + rng_m
    assert ymin <= -rng_m and ymax >= 2000 * np.sin(heading) + rng_m
    # the view is the live bitmap (no copy) and stays valid for reading
    assert m.view().occupied is m.bitmap


def test_view_consistent_with_grid_and_empty_before_mapping():
    m = make()
    v = m.view()
    assert v.empty and v.occupied.size == 0
    g0 = m.grid()
    assert g0.log_odds.shape == (64, 64) and not g0.log_odds.any()
    rng = np.random.default_rng(3)
    for k in range(5):
        m.update(np.array([5.0 * k, -2.0 * k, 0.1 * k]), random_scan(rng))
    g, v = m.grid(), m.view()
    assert not v.empty
    res = g.geometry.resolution
    dr = round((g.geometry.y0 - v.geometry.y0) / res)
    dc = round((g.geometry.x0 - v.geometry.x0) / res)
    sub = v.occupied[dr:dr + g.geometry.shape[0], dc:dc + g.geometry.shape[1]]
    np.testing.assert_array_equal(sub, (g.log_odds > m.params.occupied_threshold).astype(np.uint8))
    assert v.occupied.sum() == sub.sum()  # nothing occupied outside the touched tiles
    # geometry conventions: a world point maps to the same cell in both
    p = np.array([[3.3, -1.7]])
    assert np.all(v.geometry.cell_of(p) - g.geometry.cell_of(p) == [[dr, dc]])


def test_state_round_trip_is_exact():
    rng = np.random.default_rng(4)
    m = make(tile_size=32)
    for k in range(6):
        m.update(np.array([8.0 * k, 3.0 * k, 0.2 * k]), random_scan(rng))
    state = pickle.loads(pickle.dumps(m.state_dict()))
    assert all(isinstance(v, np.ndarray) for v in state.values())
    m2 = make(tile_size=32)
    m2.load_state_dict(state)
    np.testing.assert_array_equal(m2.grid().log_odds, m.grid().log_odds)
    assert m2.grid().geometry == m.grid().geometry
    np.testing.assert_array_equal(m2.view().occupied, m.view().occupied)
    assert m2.view().geometry == m.view().geometry and m2.n_occupied == m.n_occupied
    for k in range(6, 10):  # both continue identically, including growth
        pose, sc = np.array([30.0 * k, -5.0 * k, 0.3 * k]), random_scan(rng)
        m.update(pose, sc)
        m2.update(pose, sc)
    np.testing.assert_array_equal(m2.grid().log_odds, m.grid().log_odds)
    np.testing.assert_array_equal(m2.view().occupied, m.view().occupied)
    for key, val in m.state_dict().items():
        np.testing.assert_array_equal(m2.state_dict()[key], val)


def test_state_of_another_resolution_is_refused():
    m = make(resolution=0.5)
    m.update(np.zeros(3), scan([[5.0, 1.0]]))
    with pytest.raises(ConfigError, match="resolution"):
        make(resolution=0.25).load_state_dict(m.state_dict())
    with pytest.raises(ConfigError, match="lacks"):
        make(resolution=0.5).load_state_dict({"version": np.array(1)})


def test_bad_pose_is_a_clear_error():
    m = make()
    with pytest.raises(PluginError, match="non-finite"):
        m.update(np.array([np.nan, 0.0, 0.0]), scan([[1.0, 0.0]]))
    with pytest.raises(PluginError, match="non-finite"):
        m.update(np.array([1e300, 0.0, 0.0]), scan([[1.0, 0.0]]))


def test_params_validation():
    for bad in ({"tile_size": 48}, {"tile_size": 8}, {"clip_min": 1.0}, {"l_free": 0.2},
                {"occupied_threshold": -0.5}, {"occupied_threshold": 9.0}, {"resolutoin": 1.0}):
        with pytest.raises(ValidationError):
            LogOddsMapper.Params(**bad)


def test_registered(plugins):
    m = plugins.registry.build("mapper", {"name": "logodds", "params": {"resolution": 0.5}})
    assert isinstance(m, LogOddsMapper) and m.resolution == 0.5


def test_mapper_and_correlation_together():
    """Map a few scans of a wall, then the correlation pulls a shifted particle back onto it."""
    from pfslam.plugins.observation.correlation import CorrelationObservation

    m = make(resolution=0.25)
    ys = np.linspace(-10, 10, 160)
    wall = np.concatenate([np.stack([np.full_like(ys, 12.0), ys], 1),
                           np.stack([ys + 2.0, np.full_like(ys, 9.0)], 1)])
    true = np.array([1.0, 2.0, 0.0])
    for _ in range(3):
        m.update(true, scan(wall - true[:2], origin=(0.0, 0.0)))
    obs = CorrelationObservation(CorrelationObservation.Params(), rng=np.random.default_rng(0))
    poses = np.array([[1.5, 1.75, 0.0], [0.5, 2.75, 0.0], [1.0, 2.0, 0.0]])
    obs.update(poses, np.zeros(3), scan(wall - true[:2], origin=(0.0, 0.0)), m.view())
    np.testing.assert_allclose(poses, np.tile(true, (3, 1)), atol=1e-9)
