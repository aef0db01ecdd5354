"""The `ground-painter` texture component: cells, colours, modes, filters."""

from __future__ import annotations

import numpy as np
import pytest

from pfslam.errors import ConfigError, PluginError
from pfslam.plugins.texture import GroundPainter
from pfslam.testing import check_component
from pfslam.types import GridGeometry

GEO = GridGeometry(-5.0, -5.0, 0.5, (20, 24))  # x in [-5, 7), y in [-5, 5)


def make(**params) -> GroundPainter:
    """A painter on the cells of the geometry it is given (unless ``resolution`` says otherwise)."""
    params.setdefault("resolution", None)
    return GroundPainter(GroundPainter.Params(**params), rng=np.random.default_rng(0))


def pattern(rc: np.ndarray) -> np.ndarray:
    """A distinct RGB colour per cell (row, col)."""
    r, c = rc[..., 0], rc[..., 1]
    return np.stack([(r * 12) % 256, (c * 10) % 256, ((r + c) % 2) * 200 + 20], axis=-1).astype(np.uint8)


def ground_points(rng, n: int, geo: GridGeometry = GEO, z: float = 0.1) -> np.ndarray:
    xmin, xmax, ymin, ymax = geo.extent()
    return np.stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n), rng.uniform(-z, z, n)], 1)


def test_contract_and_registration(plugins):
    assert plugins.registry.get("texture", "ground-painter").cls is GroundPainter
    check_component("texture", GroundPainter)


def test_points_land_in_their_cells_with_their_colours():
    rng = np.random.default_rng(0)
    pts = ground_points(rng, 5000)
    rc = GEO.cell_of(pts[:, :2])
    cols = pattern(rc)
    # distractors: above the band, below it, and outside the grid
    high = ground_points(rng, 500) + [0, 0, 1.5]
    low = ground_points(rng, 500) - [0, 0, 1.0]
    outside = ground_points(rng, 300) + [30.0, 0, 0]
    bad = np.full((1300, 3), 255, np.uint8)
    p = make(max_distance=None)
    p.begin(GEO)
    p.add_frame(np.vstack([pts, high, low, outside]), np.vstack([cols, bad]), np.zeros(3))
    tex, count, geo = p.result()
    assert geo == GEO and tex.shape == (3, 20, 24) and tex.dtype == np.uint8 and count.dtype == np.int32
    ref = np.zeros((20, 24), np.int64)
    np.add.at(ref, (rc[:, 0], rc[:, 1]), 1)
    np.testing.assert_array_equal(count, ref)
    painted = count > 0
    assert painted.mean() > 0.99
    rr, cc = np.nonzero(painted)
    np.testing.assert_array_equal(tex[:, rr, cc].T, pattern(np.stack([rr, cc], 1)))
    assert np.all(tex[:, ~painted] == 0)
    assert p.points_painted == 5000 and p.frames == 1


def test_average_mode_is_the_running_mean_independent_of_frames():
    rng = np.random.default_rng(1)
    pts = ground_points(rng, 20000)
    cols = rng.integers(0, 256, (20000, 3)).astype(np.uint8)
    one = make(max_distance=None)
    one.begin(GEO)
    one.add_frame(pts, cols, np.zeros(3))
    split = make(max_distance=None)
    split.begin(GEO)
    for part in np.array_split(np.arange(20000), 7):
        split.add_frame(pts[part], cols[part], np.zeros(3))
    t1, c1, _ = one.result()
    t2, c2, _ = split.result()
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(c1, c2)
    rc = GEO.cell_of(pts[:, :2])
    flat = rc[:, 0] * 24 + rc[:, 1]
    for ch in range(3):
        s = np.bincount(flat, weights=cols[:, ch], minlength=480)
        n = np.bincount(flat, minlength=480)
        mean = np.rint(s / np.maximum(n, 1)).reshape(20, 24)
        np.testing.assert_array_equal(t1[ch], mean.astype(np.uint8))


def test_average_vs_latest():
    pts = np.array([[0.1, 0.1, 0.0], [0.2, 0.3, 0.0], [2.2, 1.1, 0.0]])
    red = np.array([[200, 0, 0]] * 3, np.uint8)
    blue = np.array([[0, 0, 100]] * 3, np.uint8)
    green = np.array([[0, 250, 0], [0, 150, 0]], np.uint8)
    r0, c0 = GEO.cell_of(pts[:1, :2])[0]
    r2, c2 = GEO.cell_of(pts[2:, :2])[0]
    avg, lat = make(), make(mode="latest")
    for p in (avg, lat):
        p.begin(GEO)
        p.add_frame(pts, red, np.zeros(3))
        p.add_frame(pts[:2], blue[:2], np.zeros(3))  # only the first cell is seen again
        p.add_frame(pts[:2], green, np.zeros(3))
    ta, ca, _ = avg.result()
    tl, cl, _ = lat.result()
    np.testing.assert_array_equal(ca, cl)
    assert ca[r0, c0] == 6 and ca[r2, c2] == 1
    # average: (2*200, 0, 0) + (0, 0, 2*100) + (0, 250+150, 0) over 6 points
    assert tuple(ta[:, r0, c0]) == (67, 67, 33)
    # latest: the mean colour of the last frame that saw the cell
    assert tuple(tl[:, r0, c0]) == (0, 200, 0)
    assert tuple(tl[:, r2, c2]) == tuple(ta[:, r2, c2]) == (200, 0, 0)


def test_distance_filters_use_the_vehicle_pose():
    xs = np.arange(-4.75, 7.0, 0.5)
    pts = np.stack([xs, np.full_like(xs, 0.25), np.zeros_like(xs)], 1)
    cols = np.full((len(xs), 3), 90, np.uint8)
    p = make(max_distance=3.0, min_distance=1.0)
    p.begin(GEO)
    pose = np.array([2.0, 0.25, 1.0])
    p.add_frame(pts, cols, pose)
    _, count, _ = p.result()
    painted_x = GEO.center_of(np.argwhere(count > 0))[:, 0]
    d = np.abs(painted_x - pose[0])
    assert len(painted_x) == int(np.sum((np.abs(xs - 2.0) <= 3.0) & (np.abs(xs - 2.0) >= 1.0)))
    assert np.all((d >= 1.0) & (d <= 3.0))


def test_height_band_is_configurable():
    pts = np.array([[0.1, 0.1, 0.45], [1.1, 0.1, -0.05]])
    cols = np.array([[10, 20, 30], [40, 50, 60]], np.uint8)
    narrow, wide = make(), make(z_min=-0.1, z_max=0.5)
    for p in (narrow, wide):
        p.begin(GEO)
        p.add_frame(pts, cols, np.zeros(3))
    assert narrow.result()[1].sum() == 1 and wide.result()[1].sum() == 2


def test_resolution_param_makes_its_own_grid_over_the_same_extent():
    p = make(resolution=0.1)
    p.begin(GEO)
    pts = np.array([[0.05, 0.05, 0.0], [0.15, 0.05, 0.0], [6.95, 4.95, 0.0]])
    p.add_frame(pts, np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8), np.zeros(3))
    tex, count, geo = p.result()
    assert geo.resolution == 0.1 and geo.shape == (100, 120)
    assert geo.extent() == pytest.approx(GEO.extent())
    assert count.sum() == 3 and count[50, 50] == 1 and count[50, 51] == 1 and count[99, 119] == 1
    assert tuple(tex[:, 50, 51]) == (4, 5, 6)


def test_sparse_points_over_a_large_grid():
    """Few points spread over a big map take the compacted (unique) path; same result."""
    geo = GridGeometry(0.0, 0.0, 0.1, (1500, 1500))
    rng = np.random.default_rng(3)
    pts = np.stack([rng.uniform(0, 150, 40), rng.uniform(0, 150, 40), np.zeros(40)], 1)
    pts = np.vstack([pts, pts[:5]])  # some cells hit twice
    cols = rng.integers(0, 256, (45, 3)).astype(np.uint8)
    p = make(max_distance=None)
    p.begin(geo)
    p.add_frame(pts, cols, np.zeros(3))
    tex, count, _ = p.result()
    rc = geo.cell_of(pts[:, :2])
    assert count.sum() == 45
    for k in range(5, 40):  # cells hit once keep their colour
        assert tuple(tex[:, rc[k, 0], rc[k, 1]]) == tuple(cols[k])
    for k in range(5):
        want = np.rint((cols[k].astype(float) + cols[40 + k]) / 2).astype(np.uint8)
        assert count[rc[k, 0], rc[k, 1]] == 2
        assert tuple(tex[:, rc[k, 0], rc[k, 1]]) == tuple(want)


def test_empty_frames_and_misuse():
    p = make()
    with pytest.raises(PluginError, match="before begin"):
        p.add_frame(np.zeros((1, 3)), np.zeros((1, 3), np.uint8), np.zeros(3))
    p.begin(GEO)
    p.add_frame(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(3))
    with pytest.raises(PluginError, match=r"\(P, 3\)"):
        p.add_frame(np.zeros((4, 2)), np.zeros((4, 2), np.uint8), np.zeros(3))
    tex, count, _ = p.result()
    assert count.sum() == 0 and tex.sum() == 0


def test_params_are_validated(plugins):
    with pytest.raises(ConfigError, match="z_max"):
        plugins.registry.params("texture", "ground-painter", {"z_min": 0.5, "z_max": 0.1})
    with pytest.raises(ConfigError, match="mode"):
        plugins.registry.params("texture", "ground-painter", {"mode": "median"})
    with pytest.raises(ConfigError, match="unknown key"):
        plugins.registry.params("texture", "ground-painter", {"zmin": 0.0})


def test_state_dict_round_trip():
    rng = np.random.default_rng(4)
    pts = ground_points(rng, 1000)
    cols = rng.integers(0, 256, (1000, 3)).astype(np.uint8)
    a = make()
    a.begin(GEO)
    a.add_frame(pts[:500], cols[:500], np.zeros(3))
    b = make()
    b.load_state_dict(a.state_dict())
    b.add_frame(pts[500:], cols[500:], np.zeros(3))
    whole = make()
    whole.begin(GEO)
    whole.add_frame(pts, cols, np.zeros(3))
    tb, cb, gb = b.result()
    tw, cw, gw = whole.result()
    np.testing.assert_array_equal(tb, tw)
    np.testing.assert_array_equal(cb, cw)
    assert gb == gw
    assert a.result()[1].sum() == 500  # a is not touched by b (the state was copied)


def test_distance_weight_favours_near_views():
    geo = GridGeometry(0.0, 0.0, 1.0, (2, 20))
    pts = np.array([[5.5, 0.5, 0.0]])
    res = {}
    for dw in (0.0, 2.0):
        p = make(distance_weight=dw, max_distance=None)
        p.begin(geo)
        p.add_frame(pts, np.array([[200, 0, 0]], np.uint8), np.array([4.5, 0.5, 0.0]))  # 1 m away
        p.add_frame(pts, np.array([[0, 0, 200]], np.uint8), np.array([-10.5, 0.5, 0.0]))  # 16 m away
        tex, count, _ = p.result()
        assert count[0, 5] == 2
        res[dw] = tuple(int(v) for v in tex[:, 0, 5])
    assert res[0.0] == (100, 0, 100)
    w_far = 1.0 / 16.0 ** 2
    assert res[2.0] == (round(200 / (1 + w_far)), 0, round(200 * w_far / (1 + w_far)))


class NumpyPainter(GroundPainter):
    """The plain numpy reference of the painting kernels (np.bincount over the frame's cells,
    array expressions for the mean colours)."""

    def add_frame(self, points_world, colors, vehicle_pose):
        self.frames += 1
        pts, cols, pose, p, geo = np.asarray(points_world), np.asarray(colors), vehicle_pose, self.params, self.geometry
        z = pts[:, 2]
        sel = np.flatnonzero((z >= p.z_min) & (z <= p.z_max))
        x, y = pts[sel, 0], pts[sel, 1]
        dx, dy = x - pose[0], y - pose[1]
        d2 = dx * dx + dy * dy
        near = (d2 <= (np.inf if p.max_distance is None else p.max_distance ** 2)) & (d2 >= p.min_distance ** 2)
        sel, x, y, d2 = sel[near], x[near], y[near], d2[near]
        with np.errstate(invalid="ignore"):  # NaN / inf coordinates: outside the grid
            col = np.floor((x - geo.x0) / geo.resolution).astype(np.int64)
            row = np.floor((y - geo.y0) / geo.resolution).astype(np.int64)
        h, w = geo.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        sel, row, col, d2 = sel[inside], row[inside], col[inside], d2[inside]
        if sel.shape[0] == 0:
            return
        full, flat = np.unique(row * w + col, return_inverse=True)
        wt = np.maximum(d2, 1.0) ** (-0.5 * p.distance_weight) if p.distance_weight > 0 else np.ones(len(sel))
        c = cols[sel]
        s = np.stack([np.bincount(flat, weights=c[:, j] * wt) for j in range(3)], axis=1)
        ws = np.bincount(flat, weights=wt)
        self._count.reshape(-1)[full] += np.bincount(flat).astype(np.int32)
        self.points_painted += int(sel.shape[0])
        if self._sums is not None:
            self._sums.reshape(-1, 3)[full] += s.astype(np.float32)
            if self._wsum is not None:
                self._wsum.reshape(-1)[full] += ws.astype(np.float32)
        else:
            self._latest.reshape(-1, 3)[full] = np.clip(np.rint(s / ws[:, None]), 0, 255).astype(np.uint8)

    def result(self):
        count = self._count.copy()
        if self._sums is None:
            return self._latest.transpose(2, 0, 1).copy(), count, self.geometry
        n = np.where(count > 0, count if self._wsum is None else self._wsum, 1).astype(np.float64)[:, :, None]
        mean = np.where(count[:, :, None] > 0, np.rint(self._sums / n), 0)
        return np.clip(mean, 0, 255).astype(np.uint8).transpose(2, 0, 1).copy(), count, self.geometry


@pytest.mark.parametrize("params", [
    {}, {"mode": "latest"}, {"distance_weight": 1.5}, {"mode": "latest", "distance_weight": 2.0},
    {"max_distance": None, "min_distance": 0.0}, {"min_distance": 2.0, "max_distance": 4.0, "z_min": 0.0},
])
@pytest.mark.parametrize("geo", [GEO, GridGeometry(-300.0, -300.0, 0.25, (2400, 2400))],
                         ids=["window", "distinct-cells"])
def test_kernels_equal_the_numpy_reference(params, geo):
    """Same counts, colours and state as np.bincount, frame after frame, on both compaction paths."""
    rng = np.random.default_rng(5)
    kernel = make(**params)
    ref = NumpyPainter(GroundPainter.Params(**{"resolution": None, **params}), rng=rng)
    for p in (kernel, ref):
        p.begin(geo)
    for f in range(4):
        n = int(rng.integers(1, 3000))
        pts = np.vstack([ground_points(rng, n, GEO, z=0.5), [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.1]]])
        if geo is not GEO:
            pts[: n // 3, :2] *= 40.0  # spread over the big grid: the distinct-cells path
        cols = rng.integers(0, 256, (pts.shape[0], 3)).astype(np.uint8)
        pose = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), 0.0])
        for p in (kernel, ref):
            p.add_frame(pts, cols, pose)
    assert kernel.points_painted == ref.points_painted > 0
    tk, ck, _ = kernel.result()
    tr, cr, _ = ref.result()
    np.testing.assert_array_equal(ck, cr)
    np.testing.assert_array_equal(tk, tr)
    sk, sr = kernel.state_dict(), ref.state_dict()
    for key in ("sums", "latest", "wsum"):
        if sr[key] is not None:
            np.testing.assert_array_equal(sk[key], sr[key])
